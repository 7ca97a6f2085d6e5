"""Recorded time onto the host's: the one pacing rule of ingest's
:class:`~wastedepth.sources.base.Pacer` (sensor recordings: bags, pcaps, SDK recordings) and of
the wire replay (``services/replay.py``).

A recorded time ``t`` is due at host monotonic ``mono_start + (t - rec_start) / rate`` and is
stamped with host wall-clock time ``wall_start + (t - rec_start) / rate``: at rate 1 the recorded
spacing is kept exactly, so that downstream a replay looks like a live run (fusion measures
staleness and latency against the host clock) and the frame-to-scan offsets, and so the pairs
fusion makes, are the recorded ones. At another rate all offsets scale by ``1 / rate``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

#: a loop's gap after its last event when the recording has only one (no interval to measure).
ONE_EVENT_GAP_NS = 100_000_000


@dataclass(frozen=True)
class PaceClock:
    """Recorded times -> host times: ``wall_start_ns + (t - rec_start_ns) / rate``, due at
    ``mono_start_ns + (t - rec_start_ns) / rate`` on the monotonic clock.

    Attributes:
        rec_start_ns: the recorded time due at the start (a recording's first stamp or log time).
        wall_start_ns: the host wall-clock time (``time.time_ns()``) it is stamped with.
        mono_start_ns: the host monotonic time (``time.monotonic_ns()``) it is due at.
        rate: replay speed (> 0; 2 = twice as fast).

    >>> c = PaceClock(rec_start_ns=1_000, wall_start_ns=10**18, mono_start_ns=0, rate=2.0)
    >>> c(3_000) - 10**18, c.due_s(2 * 10**9 + 1_000)
    (1000, 1.0)
    """

    rec_start_ns: int
    wall_start_ns: int
    mono_start_ns: int = 0
    rate: float = 1.0

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")

    @classmethod
    def starting_now(cls, rec_start_ns: int, rate: float = 1.0) -> PaceClock:
        """A clock on which ``rec_start_ns`` is due now."""
        return cls(int(rec_start_ns), time.time_ns(), time.monotonic_ns(), float(rate))

    def __call__(self, t_ns: int) -> int:
        """The host wall-clock stamp of recorded time ``t_ns``."""
        return self.wall_start_ns + round((int(t_ns) - self.rec_start_ns) / self.rate)

    def due_s(self, t_ns: int) -> float:
        """Seconds after the start at which recorded time ``t_ns`` is due."""
        return (int(t_ns) - self.rec_start_ns) / self.rate / 1e9

    def wait(self, t_ns: int, stop: threading.Event) -> int | None:
        """Wait until ``t_ns`` is due; how late it already was (ns; 0 when it had to wait), or
        None when ``stop`` was set meanwhile."""
        due = self.mono_start_ns + round((int(t_ns) - self.rec_start_ns) / self.rate)
        ahead = due - time.monotonic_ns()
        if ahead > 0:
            return None if stop.wait(ahead / 1e9) else 0
        return -ahead


def loop_period_ns(span_ns: int, n: int) -> int:
    """How long after one pass's first event the next pass begins, for a recording that does
    not know its length: the span of its ``n`` events plus their mean interval (``n`` 1:
    :data:`ONE_EVENT_GAP_NS`).

    >>> loop_period_ns(900, 10), loop_period_ns(0, 1)
    (1000, 100000000)
    """
    return int(span_ns) + (int(span_ns) // (n - 1) if n > 1 else ONE_EVENT_GAP_NS)
