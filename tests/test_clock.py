"""Sensor clocks mapped to the host clock, and the order checks of a stream."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.sources.clock import ClockMapper, StreamMonitor

MS = 1_000_000


def _arrivals(rng, stamps, offset, delay_ms=(0.2, 5.0)):
    """Arrival times: capture + offset + a positive transport delay (a few ms, heavy-tailed)."""
    d = rng.exponential(delay_ms[1] / 3, len(stamps)) + delay_ms[0]
    return stamps + offset + (d * MS).astype(np.int64)


def test_offset_is_the_least_delayed_sample_and_mapped_stamps_keep_their_spacing():
    rng = np.random.default_rng(0)
    stamps = np.arange(300, dtype=np.int64) * 66 * MS  # a 15 FPS camera on its own clock
    offset = 1_700_000_000 * 10**9 - 12_345 * MS
    m = ClockMapper(window=64)
    mapped = [
        m.map(int(s), int(a)) for s, a in zip(stamps, _arrivals(rng, stamps, offset), strict=True)
    ]
    # After the first window the estimate is within the smallest delay (0.2 ms) + a little.
    assert abs(m.offset_ns - offset) < 1 * MS
    tail = np.array(mapped[64:]) - stamps[64:]
    assert np.ptp(tail) < 1.5 * MS  # one offset for every frame, not the jitter of each arrival


def test_drift_is_followed_as_the_window_slides():
    rng = np.random.default_rng(1)
    stamps = np.arange(2000, dtype=np.int64) * 50 * MS  # 100 s at 20 Hz
    drift = (stamps * 50e-6).astype(np.int64)  # 50 ppm: 5 ms over the run
    arrivals = _arrivals(rng, stamps, 3 * 10**9, delay_ms=(0.1, 1.0)) + drift
    m = ClockMapper(window=100)
    for s, a in zip(stamps, arrivals, strict=True):
        m.observe(int(s), int(a))
    assert abs(m.offset_ns - (3 * 10**9 + drift[-1])) < 1 * MS


def test_a_clock_step_is_confirmed_before_it_is_followed():
    m = ClockMapper(window=16, step_ns=10**9, step_confirm=3)
    for k in range(20):
        m.observe(k * 100 * MS, k * 100 * MS + 5 * 10**9)
    assert m.offset_ns == 5 * 10**9
    m.observe(2_000 * MS, 2_000 * MS + 5 * 10**9 + 3 * 10**9)  # one stalled arrival: ignored
    assert m.offset_ns == 5 * 10**9 and m.steps == 0
    for k in range(3):  # the sensor's clock jumped back by an hour: three in a row confirm it
        s = (21 + k) * 100 * MS - 3600 * 10**9
        m.observe(s, (21 + k) * 100 * MS + 5 * 10**9)
    assert m.steps == 1 and m.offset_ns == 3600 * 10**9 + 5 * 10**9


@settings(max_examples=50, deadline=None)
@given(
    offset=st.integers(-(10**18), 10**18),
    delays=st.lists(st.integers(0, 50 * MS), min_size=1, max_size=50),
)
def test_mapped_stamps_are_never_before_capture_on_the_host_clock(offset, delays):
    """With the minimum filter, host(stamp) = capture + smallest delay seen: never earlier than
    the capture, never later than the sample's own arrival."""
    m = ClockMapper(window=len(delays))
    for k, d in enumerate(delays):
        stamp = k * 10 * MS
        host = m.map(stamp, stamp + offset + d)
        assert stamp + offset <= host <= stamp + offset + d


def test_stream_monitor_counts_gaps_late_and_out_of_order():
    mon = StreamMonitor(late_ns=100 * MS)
    assert mon.check(0, 1 * MS, seq=0)
    assert mon.check(66 * MS, 67 * MS, seq=3)  # frames 1, 2 lost upstream
    assert not mon.check(66 * MS, 70 * MS, seq=4)  # same stamp again: dropped
    assert not mon.check(10 * MS, 71 * MS, seq=5)  # going back: dropped
    assert mon.check(132 * MS, 400 * MS, seq=6)  # arrived 268 ms after capture: late
    assert mon.counts == {"dropped_upstream": 2, "out_of_order": 2, "late": 1}


def test_stream_monitor_counts_number_gaps_and_a_late_frame_makes_no_gap():
    """The RealSense source's use (frame numbers, nothing dropped by the caller)."""
    mon = StreamMonitor()
    for n, t in [(1, 10), (2, 20), (5, 50), (6, 45), (7, 70)]:
        mon.check(t, seq=n)
    assert mon.counts == {"dropped_upstream": 2, "out_of_order": 1}
    mon.restart()  # a new pass: neither a gap nor a step back
    mon.check(5, seq=1)
    mon.check(30, seq=3)
    assert mon.counts == {"dropped_upstream": 3, "out_of_order": 1}
    mon.check(40, seq=2)  # a late frame: it does not move the highest number seen
    mon.check(50, seq=4)
    assert mon.count("dropped_upstream") == 3 and mon.count("late") == 0


def test_stream_monitor_infers_losses_from_the_steps_of_a_periodic_stream():
    """The Velodyne decoder's use: packets at a known period, without sequence numbers."""
    us = 1000
    mon = StreamMonitor()
    assert all(mon.check(t * us, period_ns=10 * us) for t in (0, 10, 20, 50, 60))
    assert mon.counts == {"dropped_upstream": 2}  # 30 and 40 lost
    assert not mon.check(55 * us, period_ns=10 * us)  # late: dropped, the newest stays 60
    assert mon.check(70 * us, period_ns=10 * us)
    assert mon.counts == {"dropped_upstream": 2, "out_of_order": 1}


def test_a_forward_clock_step_costs_only_its_confirmation_samples():
    """A sensor clock jumping 10 s ahead: the events seen before the step is confirmed are
    mapped with the old offset (10 s in the future), then the stream starts over instead of
    dropping the next 10 s of events as out of order (what ingest does on a confirmed step)."""
    m, mon = ClockMapper(window=32, step_confirm=3), StreamMonitor()
    kept = 0
    for k in range(400):  # 100 Hz
        host = k * 10 * MS
        sensor = host + (10 * 10**9 if k >= 100 else 0)
        steps = m.steps
        stamp = m.map(sensor, host + MS)
        if m.steps != steps:
            mon.restart()
        kept += mon.check(stamp, host + MS)
    assert m.steps == 1 and kept >= 397, (kept, mon.counts)
