"""What the fusion service remembers of its inputs, without Zenoh or the pipeline.

- :class:`FrameHistory` and :class:`ScanHistory`: the last camera frames (by frame id; bounded in
  count and in the bytes they keep alive; a frame id is taken once) and LiDAR scans (by stamp,
  with the LiDAR's period as the stamps show it), bounded.
- :class:`DetectorPolicy`: whose detections are fused, from when each detector was last seen.
- :class:`FusedCache`: fused depths of the last few (frame, scan) pairs.

All stamps are integer nanoseconds of the wall clock, the clock the sensors stamp with.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, deque
from dataclasses import dataclass

import numpy as np


@dataclass(eq=False)
class FrameEntry:
    """A camera frame kept for fusion: its depth (still as the wire image) and identity;
    ``nbytes`` is what keeping it keeps alive (the received payload its depth views)."""

    frame_id: str
    seq: int
    stamp_ns: int
    depth: object  # schemas.Image | None
    depth_scale_m: float
    nbytes: int = 0
    T_odom_cam: np.ndarray | None = None  # (4, 4) the camera's pose (odometry frame), or None


def retained_bytes(image) -> int:
    """Bytes that holding the wire ``image`` (or None) keeps alive: a received image's data is a
    view of its whole payload (see ``schemas.views``), a built one holds its own bytes."""
    if image is None:
        return 0
    data = image.data
    if isinstance(data, memoryview) and data.obj is not None:
        return memoryview(data.obj).nbytes
    return len(data)


def detached(image):
    """``image`` (a wire image, or None) holding its own bytes: a received image's data views its
    whole payload (see ``schemas.views``), the RGB and everything else of the message included,
    so a frame history of views would keep 2.5x the depth's bytes alive (45 640x480 frames:
    69 MB against 28). The depth's bytes are copied once (0.6 MB, tenths of a millisecond)."""
    if image is None:
        return None
    data = image.data
    if isinstance(data, memoryview) and data.obj is not None and retained_bytes(image) > len(data):
        return image.model_copy(update={"data": bytes(data)})
    return image


class FrameHistory:
    """The last ``size`` camera frames by frame id, holding at most ``max_bytes`` (oldest
    evicted first; the newest is kept whatever its size).

    A frame id is taken once: :meth:`add` refuses one seen among the last ``remember`` ids
    (default: 4 x ``size``, at least 1024), kept or evicted, so a frame re-published with an
    existing id (another depth under the id a detection names) never replaces the first.
    """

    def __init__(self, size: int, max_bytes: int | None = None, remember: int | None = None):
        self._d: OrderedDict[str, FrameEntry] = OrderedDict()
        self._size = max(1, size)
        self._max_bytes = max_bytes
        self._bytes = 0
        self._seen: OrderedDict[str, None] = OrderedDict()
        self._remember = remember or max(1024, 4 * self._size)
        self._lock = threading.Lock()

    def add(self, e: FrameEntry) -> bool:
        """Keep ``e``; False (nothing changed) when its frame id was taken already."""
        with self._lock:
            if e.frame_id in self._seen:
                return False
            self._seen[e.frame_id] = None
            if len(self._seen) > self._remember:
                self._seen.popitem(last=False)
            self._d[e.frame_id] = e
            self._bytes += e.nbytes
            while len(self._d) > self._size or (
                self._max_bytes is not None and self._bytes > self._max_bytes and len(self._d) > 1
            ):
                _, old = self._d.popitem(last=False)
                self._bytes -= old.nbytes
            return True

    def nbytes(self) -> int:
        """Bytes the frames held keep alive."""
        with self._lock:
            return self._bytes

    def __len__(self) -> int:
        with self._lock:
            return len(self._d)

    def get(self, frame_id: str) -> FrameEntry | None:
        with self._lock:
            return self._d.get(frame_id)

    def newest(self) -> FrameEntry | None:
        """The frame added last (None when there is none)."""
        with self._lock:
            return next(reversed(self._d.values())) if self._d else None

    def newest_stamp(self) -> int:
        """Stamp of the frame added last (0 when there is none)."""
        e = self.newest()
        return 0 if e is None else e.stamp_ns


class ScanHistory:
    """The last ``size`` LiDAR scans as ``(seq, scan)``; ``scan`` has a ``stamp_ns``."""

    def __init__(self, size: int = 10):
        self._d: deque = deque(maxlen=size)
        self._lock = threading.Lock()

    def add(self, seq: int, scan) -> None:
        with self._lock:
            self._d.append((seq, scan))

    def nearest(self, stamp_ns: int, tol_ns: int):
        """(seq, scan) of the scan nearest ``stamp_ns``, or None when none is within ``tol_ns``."""
        with self._lock:
            best = min(self._d, key=lambda s: abs(s[1].stamp_ns - stamp_ns), default=None)
        if best is None or abs(best[1].stamp_ns - stamp_ns) > tol_ns:
            return None
        return best

    def newest_stamp(self) -> int | None:
        """The latest scan stamp held, None before the first scan (a robot without LiDAR)."""
        with self._lock:
            return max((s.stamp_ns for _, s in self._d), default=None)

    def period_ns(self) -> int | None:
        """The LiDAR's period: the median gap between consecutive stamps held (robust to a
        dropped or delayed scan); None with fewer than two distinct stamps."""
        with self._lock:
            stamps = sorted(s.stamp_ns for _, s in self._d)
        gaps = np.diff(np.asarray(stamps, np.int64))
        gaps = gaps[gaps > 0]
        return int(np.median(gaps)) if gaps.size else None


class DetectorPolicy:
    """Which detector's detections to fuse (thread-safe).

    ``preferred`` ``*`` uses whichever detector delivers, sticking to one while it stays fresh
    (seen within ``stale_after_s``) and moving to another when it goes stale; a comma-separated
    list is an order of preference: the first fresh one in the list is used, others are ignored.
    Only fresh detectors are remembered, at most ``max_detectors`` of them (a flood of made-up
    detector ids is refused, not remembered), so ids that come and go do not accumulate.
    """

    def __init__(self, preferred: str, stale_after_s: float, max_detectors: int = 64):
        self.preferred = [d for d in preferred.split(",") if d and d != "*"] or None
        self.stale_after = stale_after_s
        self.last_seen: dict[str, float] = {}
        self.current: str | None = None
        self._max = max_detectors
        self._lock = threading.Lock()

    def accept(self, detector_id: str, now: float) -> bool:
        """Whether a detection of ``detector_id`` arriving at ``now`` (s) is to be fused."""
        if self.preferred is not None and detector_id not in self.preferred:
            return False
        with self._lock:
            fresh = {d: t for d, t in self.last_seen.items() if now - t <= self.stale_after}
            if detector_id not in fresh and len(fresh) >= self._max:
                self.last_seen = fresh
                return False
            fresh[detector_id] = now
            self.last_seen = fresh
            if self.preferred is not None:
                self.current = next(d for d in self.preferred if d in fresh)
            elif self.current not in fresh:
                self.current = detector_id
            return detector_id == self.current


class FusedCache:
    """Fused depths of the last ``size`` (frame id, scan seq) pairs, for one pipeline.

    Several detectors' detections of one frame fuse it once. Entries belong to the pipeline they
    were computed with: :meth:`reset` (a new calibration) empties the cache, and a result computed
    with a pipeline replaced meanwhile is not stored.
    """

    def __init__(self, size: int = 4):
        self._d: OrderedDict[tuple, object] = OrderedDict()
        self._size = size
        self._owner: object = None
        self._lock = threading.Lock()

    def reset(self, owner) -> None:
        with self._lock:
            self._d.clear()
            self._owner = owner

    def get(self, owner, key: tuple):
        with self._lock:
            return self._d.get(key) if owner is self._owner else None

    def put(self, owner, key: tuple, value) -> None:
        with self._lock:
            if owner is not self._owner:
                return
            self._d[key] = value
            while len(self._d) > self._size:
                self._d.popitem(last=False)
