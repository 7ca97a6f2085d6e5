"""Sensor clocks mapped to the host clock, and the order checks of one sensor stream.

Real sensors are not synchronised with the host or with each other: a RealSense stamps frames in
its global time domain, a Velodyne in microseconds past the hour of its own (or a GPS) clock.
Fusion matches each camera frame with the nearest LiDAR scan, so both must be on one clock.

:class:`ClockMapper` estimates ``offset = host - sensor`` from pairs (sensor stamp, host arrival
time). Every arrival is the capture plus a transport delay that is never negative, so the least
delayed of the recent samples bounds the offset best: the estimate is the minimum of
``arrival - stamp`` over a sliding window (the usual one-way clock-offset estimator, as in NTP's
minimum filter). It follows drift as the window slides, and a step of the sensor clock (a device
reset, a GPS fix) by starting over once ``step_confirm`` samples in a row disagree by more than
``step_ns``. Mapped stamps are thus late by the smallest transport delay seen (typically well
under a millisecond for USB and Ethernet), the same for every frame.

:class:`StreamMonitor` counts what arrives wrong: stamps that go back (out of order, dropped by
ingest), gaps in the sensor's own sequence numbers or in the stamps of a stream at a known period
(items dropped upstream), and events that arrive later than ``late_ns`` after their mapped stamp.
It is the one stream counter: ingest, the RealSense source and the Velodyne decoder use it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field


class ClockMapper:
    """Sensor time -> host time, ``host = sensor + offset``, offset estimated continuously.

    Args:
        window: samples the minimum is taken over (at 15-754 events/s, a few seconds).
        step_ns: a sample whose offset differs by more than this from the estimate is a step
            candidate (default 1 s: no transport delay is that long on a robot).
        step_confirm: consecutive step candidates that confirm a clock step.

    >>> m = ClockMapper(window=4)
    >>> [m.map(s, s + 5_000 + d) for s, d in [(0, 300), (1_000, 0), (2_000, 900)]]
    [5300, 6000, 7000]
    >>> m.offset_ns
    5000
    """

    def __init__(self, window: int = 256, step_ns: int = 1_000_000_000, step_confirm: int = 3):
        self._window: deque[int] = deque(maxlen=window)
        self._step_ns = int(step_ns)
        self._confirm = int(step_confirm)
        self._candidates = 0
        self.steps = 0
        self.offset_ns: int | None = None

    def observe(self, stamp_ns: int, arrival_ns: int) -> None:
        """Take one (sensor stamp, host arrival) sample into the estimate."""
        d = int(arrival_ns) - int(stamp_ns)
        if self.offset_ns is not None and abs(d - self.offset_ns) > self._step_ns:
            self._candidates += 1
            if self._candidates < self._confirm:
                return  # one wild sample (a stalled host) does not move the estimate
            self._window.clear()
            self.steps += 1
        self._candidates = 0
        self._window.append(d)
        self.offset_ns = min(self._window)

    def to_host(self, stamp_ns: int) -> int:
        """The host time of a sensor stamp (the stamp itself before any sample)."""
        return int(stamp_ns) + (self.offset_ns or 0)

    def map(self, stamp_ns: int, arrival_ns: int | None) -> int:
        """Observe the sample (when it has an arrival time) and map the stamp to host time."""
        if arrival_ns is not None:
            self.observe(stamp_ns, arrival_ns)
        return self.to_host(stamp_ns)


@dataclass
class StreamMonitor:
    """Order and loss counts of one stream: the one counter of ingest's streams, the RealSense
    source's colour and depth streams and the Velodyne packet decoder.

    :meth:`check` returns False for an item to drop: its stamp is not after the newest one seen
    (counted ``out_of_order``; the newest stamp stays, so one late item costs one count). Items
    lost upstream are counted in ``dropped_upstream`` from gaps in the sensor's sequence numbers
    (``seq`` past the highest seen by more than one) or, for a stream without them that runs at
    a known period, from the stamp step (``period_ns``: a step of ``n`` periods is ``n - 1``
    items lost). A sequence number at or below the highest seen (a late item, a counter that
    restarted) moves nothing; a known restart (a clock step, a recording's next loop) is
    :meth:`restart`. ``late`` counts items that arrived more than ``late_ns`` after their stamp.
    """

    late_ns: int = 200_000_000
    last_stamp_ns: int | None = None
    last_seq: int | None = None
    counts: dict[str, int] = field(default_factory=dict)

    def _count(self, name: str, n: int = 1) -> None:
        self.counts[name] = self.counts.get(name, 0) + n

    def count(self, name: str) -> int:
        """One count (0 before the first)."""
        return self.counts.get(name, 0)

    def restart(self) -> None:
        """Forget the last stamp and sequence number (the sensor's clock or counter started
        over: a confirmed clock step, a recording's next loop), keeping the counts."""
        self.last_stamp_ns = self.last_seq = None

    def check(
        self,
        stamp_ns: int,
        arrival_ns: int | None = None,
        seq: int | None = None,
        period_ns: float | None = None,
    ) -> bool:
        if seq is not None:
            if self.last_seq is not None and seq > self.last_seq + 1:
                self._count("dropped_upstream", seq - self.last_seq - 1)
            if self.last_seq is None or seq > self.last_seq:
                self.last_seq = seq
        if arrival_ns is not None and arrival_ns - stamp_ns > self.late_ns:
            self._count("late")
        last = self.last_stamp_ns
        if last is not None and stamp_ns <= last:
            self._count("out_of_order")
            return False
        if period_ns and last is not None:
            lost = int(round((stamp_ns - last) / period_ns)) - 1
            if lost > 0:
                self._count("dropped_upstream", lost)
        self.last_stamp_ns = stamp_ns
        return True
