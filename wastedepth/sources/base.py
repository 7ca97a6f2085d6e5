"""The interface every sensor source implements, and the pacer that replays recordings.

A source yields :data:`Event` s: :class:`CameraEvent` (RGB, aligned depth) and :class:`ScanEvent`
(one LiDAR revolution), stamped in the *sensor's* clock. A live source (a camera, a UDP socket)
also stamps each event with its arrival on the host, from which ingest estimates the sensor-to-host
clock offset (:class:`wastedepth.sources.clock.ClockMapper`). A recording yields its events in
recorded
order as fast as it can read them; :class:`Pacer` gives them recorded timing (scaled by a rate)
and host stamps, and loops.

What a source knows of the calibration (intrinsics read from the device or a CameraInfo, a
``T_cam_lidar`` from ``/tf_static``, the LiDAR model decoded) is a :class:`CalibParts`; a
calibration file fills in the rest (:func:`wastedepth.sources.options.merge_calibration`).
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.sensors import LidarModel
from wastedepth.sources.pacing import PaceClock, loop_period_ns
from wastedepth.types import LidarScan

CAMERA = "camera"
LIDAR = "lidar"


@dataclass(frozen=True, eq=False)
class CameraEvent:
    """One camera capture.

    Attributes:
        rgb: (H, W, 3) uint8, RGB order.
        depth_raw: (H, W) uint16 depth aligned to ``rgb`` in ``depth_scale_m`` units, 0 = no data;
            or None (no depth stream).
        depth_scale_m: metres per depth unit (0.001 for z16 in millimetres).
        stamp_ns: capture time in the sensor's clock (device time, a bag's header stamp).
        arrival_ns: host ``time.time_ns()`` when the capture arrived (live sources); None when
            recorded.
        seq: the sensor's own frame counter, if it has one (a gap = frames dropped upstream).
        truth: the simulator's ground-truth objects (empty for real sensors).
        T_odom_cam: (4, 4) the camera's pose at ``stamp_ns`` in the robot's odometry frame
            (camera optical frame -> odom; :mod:`wastedepth.sources.pose`), None: unknown.
    """

    rgb: np.ndarray
    depth_raw: np.ndarray | None
    depth_scale_m: float
    stamp_ns: int
    arrival_ns: int | None = None
    seq: int | None = None
    truth: tuple = ()
    T_odom_cam: np.ndarray | None = None

    kind = CAMERA

    def restamped(self, stamp_ns: int) -> CameraEvent:
        return replace(self, stamp_ns=int(stamp_ns))


@dataclass(frozen=True, eq=False)
class ScanEvent:
    """One LiDAR revolution: ``scan.stamp_ns`` is the first firing in the sensor's clock and
    ``scan.time_s`` the firing times after it."""

    scan: LidarScan
    arrival_ns: int | None = None
    seq: int | None = None

    kind = LIDAR

    @property
    def stamp_ns(self) -> int:
        return int(self.scan.stamp_ns)

    def restamped(self, stamp_ns: int) -> ScanEvent:
        s = self.scan
        return replace(self, scan=LidarScan(s.xyz, s.intensity, s.ring, s.time_s, int(stamp_ns)))


Event = CameraEvent | ScanEvent


@dataclass(frozen=True, eq=False)
class CalibParts:
    """What a source knows of the calibration; every field may be unknown (None).

    Attributes:
        camera: intrinsics of the colour stream the depth is aligned to.
        T_cam_lidar: (4, 4) LiDAR frame -> camera optical frame.
        lidar: the LiDAR's model (rings, elevations, rate).
        depth_scale_m: metres per depth unit.
        image_size: (width, height) of the colour images, pixels, where the source knows it
            (a bag's first frame): what a ``--calib`` file without one (KITTI) is read with.
    """

    camera: CameraIntrinsics | None = None
    T_cam_lidar: np.ndarray | None = None
    lidar: LidarModel | None = None
    depth_scale_m: float | None = None
    image_size: tuple[int, int] | None = None


class Source(ABC):
    """A camera and/or LiDAR input.

    Construction opens and validates (a missing file or device, a bad format, a missing topic
    raise :class:`wastedepth.errors.InputError` with one line naming it); :meth:`events` then
    streams. At run time nothing a sensor sends may raise out of :meth:`events`: undecodable
    data is counted in :meth:`stats` and dropped.
    """

    name: str = "source"
    kinds: frozenset[str] = frozenset()
    live: bool = True
    #: a recording's length for loops (first event of one pass to the first of the next), when
    #: the recording knows it; None: the span of its events plus their mean interval.
    loop_period_ns: int | None = None

    def calib_parts(self) -> CalibParts:
        """What this source knows of the calibration, once constructed."""
        return CalibParts()

    @abstractmethod
    def events(self) -> Iterator[Event]:
        """Blocking generator of events. A recording yields them in recorded order without
        pacing and may be iterated again (for a loop); a live source yields them as they arrive.
        Ends at the end of a recording or after :meth:`close`."""

    def close(self) -> None:  # noqa: B027 - most sources hold nothing to release
        """Unblock :meth:`events` and release the device, socket or file; idempotent."""

    def stats(self) -> dict[str, int]:
        """Counters for the service status, e.g. ``{"decode_errors": 3}``."""
        return {}

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ReplayClock:
    """The replay origin shared by the recordings of one ingest, so that recordings made on one
    clock (a camera recording and a pcap of the same run) stay in step: the first event of any
    of them fixes ``(recorded stamp, host monotonic, host wall)``, and the others count their
    stamps from it. A recording whose first stamp is more than ``apart_ns`` from it was not
    made on that clock (another day, a free-running sensor): it starts now instead, and is
    listed in :attr:`unsynced`."""

    def __init__(self, apart_ns: int = 600 * 10**9):
        self._lock = threading.Lock()
        self._origin: tuple[int, int, int] | None = None
        self.apart_ns = int(apart_ns)
        self.unsynced: list[str] = []

    def origin(self, first_stamp_ns: int, name: str = "") -> tuple[int, int, int]:
        now = (int(first_stamp_ns), time.monotonic_ns(), time.time_ns())
        with self._lock:
            if self._origin is None:
                self._origin = now
            elif abs(first_stamp_ns - self._origin[0]) > self.apart_ns:
                self.unsynced.append(name)
                return now
            return self._origin


class Pacer:
    """Replays a recorded source at recorded timing, scaled by ``rate``, optionally in a loop.

    Events leave at ``start + (t - t0) / rate`` on the host's monotonic clock
    (:class:`~wastedepth.sources.pacing.PaceClock`, the wire replay's rule too), where ``t`` is
    the event's recorded stamp and ``(t0, start)`` the origin (the source's first event, or a
    :class:`ReplayClock` shared with the other recordings of the run); ``rate`` 0 replays as
    fast as the source reads. Each event is restamped with the host wall-clock time it is due
    at, so that downstream a replay looks like a live run (fusion's staleness and latency are
    measured against the host clock) with the recorded spacing; an event that leaves more than
    ``late_ns`` after it was due (a source slower than real time) is stamped when it leaves,
    like a live sensor's frame, and counted in :attr:`late`. A loop starts the next pass
    ``source.loop_period_ns`` after the previous one or, when the source does not know its
    length, one mean event interval after its last event
    (:func:`~wastedepth.sources.pacing.loop_period_ns`). Recorded stamps that go back within a
    pass (an unsorted file) are counted in :attr:`out_of_order` and sent at once.
    """

    def __init__(
        self,
        source: Source,
        *,
        rate: float = 1.0,
        loop: bool = False,
        stop=None,
        clock: ReplayClock | None = None,
        late_ns: int = 500_000_000,
    ):
        if not (rate >= 0 and np.isfinite(rate)):
            raise ValueError(f"rate must be a finite number >= 0, got {rate}")
        self.source = source
        self.rate = float(rate)
        self.loop = loop
        self.stop = stop or threading.Event()
        self.clock = clock
        self.late_ns = int(late_ns)
        self.passes = 0
        self.out_of_order = 0
        self.late = 0

    def _origin(self, t: int) -> tuple[int, int, int]:
        if self.clock is not None:
            return self.clock.origin(t, self.source.name)
        return t, time.monotonic_ns(), time.time_ns()

    def _stamp(self, t: int, clock: PaceClock) -> int | None:
        """Wait until recorded time ``t`` is due; its host stamp, or None when stopped
        meanwhile."""
        if self.rate <= 0:
            return time.time_ns()
        late_ns = clock.wait(t, self.stop)
        if late_ns is None:
            return None
        if late_ns > self.late_ns:
            self.late += 1
            return time.time_ns()
        return clock(t)

    def events(self) -> Iterator[Event]:
        origin = None
        offset = 0  # added to (t - t0) in loop passes, so that each pass follows the last
        next_start = 0
        while not self.stop.is_set():
            first = last = clock = None
            n = 0
            for ev in self.source.events():
                if self.stop.is_set():
                    return
                t = ev.stamp_ns
                if origin is None:
                    origin = self._origin(t)
                if first is None:
                    first = t
                    if self.passes:
                        offset = next_start - (t - origin[0])
                    clock = PaceClock(origin[0] - offset, origin[2], origin[1], self.rate or 1.0)
                if last is not None and t < last:
                    self.out_of_order += 1
                    t = last
                last = t
                n += 1
                stamp = self._stamp(t, clock)
                if stamp is None:
                    return
                yield ev.restamped(stamp)
            self.passes += 1
            if not self.loop or first is None:
                return
            period = self.source.loop_period_ns or loop_period_ns(last - first, n)
            next_start = first - origin[0] + offset + period
