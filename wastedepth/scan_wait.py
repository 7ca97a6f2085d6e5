"""Whether a camera frame is worth holding for a LiDAR scan that has not come yet.

Fusion pairs each frame with the scan whose stamp is nearest the frame's, within a tolerance.
Scans arrive in stamp order, one per LiDAR period, so when a frame comes between two scans the
one after it is still on the way: holding the frame for it costs the wait (with a 15 FPS camera
and a 10 Hz LiDAR a third of the frames waited ~33 ms, the p99 of stamp -> objects, issue 25).
This module decides from the stamps alone, as pure functions of integer nanoseconds:

- :func:`best_future_offset_ns`: the nearest a scan still to come can be to the frame, with the
  next one due a period after the newest held and then every period;
- :func:`worth_waiting`: hold only when no scan held is within tolerance and one to come may be
  (so that every frame that has a scan within tolerance gets LiDAR), or when the scan to come
  would be nearer than the best held by more than ``min_gain_ns``.

>>> ms = 1_000_000
>>> # frame at 66.7 ms; scans at 0 (held, newest) and, a 100 ms period later, at 100 (to come)
>>> worth_waiting(66_700_000, -66_700_000, 0, 100 * ms, 100 * ms, min_gain_ns=50 * ms)
False
>>> worth_waiting(66_700_000, -66_700_000, 0, 100 * ms, 100 * ms, min_gain_ns=0)
True
"""

from __future__ import annotations

# The gain a scan to come must bring, as a fraction of the LiDAR period, to be waited for: half
# a period (50 ms at 10 Hz, 2.5 cm of motion at 0.5 m/s) is no more than the stamp gap between
# the two scans around any frame already allows, while the wait costs every such frame.
DEFAULT_GAIN = 0.5


def best_future_offset_ns(frame_ns: int, newest_scan_ns: int, period_ns: int | None) -> int:
    """The smallest ``|stamp - frame_ns|`` (ns, >= 0) of a scan after the newest one held.

    The next scan is due ``period_ns`` after ``newest_scan_ns`` and the others every period
    after it; with the period unknown (``None`` or 0), one may come right after the newest.

    >>> best_future_offset_ns(70, 0, 100), best_future_offset_ns(230, 0, 100)
    (30, 30)
    >>> best_future_offset_ns(70, 0, None), best_future_offset_ns(70, 90, None)
    (0, 20)
    """
    if not period_ns:
        return max(0, newest_scan_ns - frame_ns)
    nxt = newest_scan_ns + period_ns
    if nxt >= frame_ns:
        return nxt - frame_ns
    after = nxt + -(-(frame_ns - nxt) // period_ns) * period_ns  # first due at or after the frame
    return min(after - frame_ns, frame_ns - (after - period_ns))


def worth_waiting(
    frame_ns: int,
    best_offset_ns: int | None,
    newest_scan_ns: int,
    period_ns: int | None,
    tolerance_ns: int,
    min_gain_ns: int = 0,
) -> bool:
    """Whether to hold the frame stamped ``frame_ns`` for a scan still to come.

    ``best_offset_ns`` is the nearest held scan's stamp - frame stamp, None when no held scan
    is within ``tolerance_ns``: then hold while one to come may be within it. Otherwise hold
    only when one to come would be nearer by more than ``min_gain_ns`` (0: by anything).
    """
    future = best_future_offset_ns(frame_ns, newest_scan_ns, period_ns)
    if best_offset_ns is None:
        return future < tolerance_ns
    return abs(best_offset_ns) - future > min_gain_ns


def min_gain_ns(period_ns: int | None, gain: float = DEFAULT_GAIN) -> int:
    """``gain`` periods in ns (0 while the period is unknown: any nearer scan is waited for)."""
    return int(gain * period_ns) if period_ns else 0
