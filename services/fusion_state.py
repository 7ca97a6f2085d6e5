"""The fusion service's state, without Zenoh or the pipeline: what it remembers and decides.

- :class:`FrameHistory` and :class:`ScanHistory`: the last camera frames (by frame id) and LiDAR
  scans (by stamp), bounded.
- :class:`DetectorPolicy`: whose detections are fused.
- :func:`plan`: what to do with one detection now: fuse it (with its own frame and the scan
  nearest that frame's stamp), hold it (its frame, or a scan within tolerance of it, is still on
  the way), or drop it (with the reason counted in the status); :func:`plan_all` for a batch,
  in which no held detection is overtaken by a newer one.
- :class:`DetectionQueue`: the detections between their arrival (Zenoh threads) and their fusion
  (the worker), woken by a new detection or by the frame or scan a held one waits for.

All times are integer nanoseconds of the wall clock, the clock the sensors stamp with.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

# How long after its arrival a detection waits for a camera frame that has not come yet.
FRAME_WAIT_NS = 300_000_000


@dataclass(eq=False)
class FrameEntry:
    """A camera frame kept for fusion: its depth (still as the wire image) and identity."""

    frame_id: str
    seq: int
    stamp_ns: int
    depth: object  # schemas.Image | None
    depth_scale_m: float


class FrameHistory:
    """The last ``size`` camera frames by frame id (bounded; oldest evicted first)."""

    def __init__(self, size: int):
        self._d: OrderedDict[str, FrameEntry] = OrderedDict()
        self._size = max(1, size)
        self._lock = threading.Lock()

    def add(self, e: FrameEntry) -> None:
        with self._lock:
            self._d[e.frame_id] = e
            while len(self._d) > self._size:
                self._d.popitem(last=False)

    def get(self, frame_id: str) -> FrameEntry | None:
        with self._lock:
            return self._d.get(frame_id)

    def newest_stamp(self) -> int:
        """Stamp of the frame added last (0 when there is none)."""
        with self._lock:
            return next(reversed(self._d.values())).stamp_ns if self._d else 0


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


class DetectorPolicy:
    """Which detector's detections to fuse.

    ``preferred`` ``*`` uses whichever detector delivers, sticking to one while it stays fresh
    (seen within ``stale_after_s``) and moving to another when it goes stale; a comma-separated
    list is an order of preference: the first fresh one in the list is used, others are ignored.
    """

    def __init__(self, preferred: str, stale_after_s: float):
        self.preferred = [d for d in preferred.split(",") if d and d != "*"] or None
        self.stale_after = stale_after_s
        self.last_seen: dict[str, float] = {}
        self.current: str | None = None

    def accept(self, detector_id: str, now: float) -> bool:
        """Whether a detection of ``detector_id`` arriving at ``now`` (s) is to be fused."""
        if self.preferred is not None and detector_id not in self.preferred:
            return False
        self.last_seen[detector_id] = now
        fresh = {d for d, t in self.last_seen.items() if now - t <= self.stale_after}
        if self.preferred is not None:
            self.current = next(d for d in self.preferred if d in fresh)
        elif self.current not in fresh:
            self.current = detector_id
        return detector_id == self.current


# ------------------------------------------------------------------------- one detection


@dataclass(frozen=True)
class WaitRules:
    """How far a frame and a scan may be apart, and how long a detection may wait for either.

    Attributes:
        lidar_tolerance_ns: max |scan stamp - frame stamp| for a scan to be fused with a frame.
        scan_wait_ns: a frame with no scan within tolerance is held for one until it is this old
            (0 = never hold: fuse camera-only at once); see :func:`scan_may_still_come`.
        frame_wait_ns: a detection whose frame has not come is held this long after arriving.
    """

    lidar_tolerance_ns: int
    scan_wait_ns: int
    frame_wait_ns: int = FRAME_WAIT_NS


@dataclass(eq=False)
class Pending:
    """A detection on its way to fusion: the message, when it arrived, what it waits for."""

    det: object  # schemas.Detections: frame_id, stamp_ns, detector_id
    recv_ns: int
    waits_for: str | None = None  # None (new), "frame" or "scan"
    held_since_ns: int = 0
    deadline_ns: int = 0


@dataclass(frozen=True, eq=False)
class Fuse:
    """Fuse now: with ``entry`` (the detection's own frame) and ``scan`` ((seq, scan) or None)."""

    entry: FrameEntry
    scan: tuple | None


@dataclass(frozen=True)
class Hold:
    """Hold until the frame or scan named by ``reason`` comes, or until ``deadline_ns``."""

    reason: str  # "frame" or "scan"
    deadline_ns: int


@dataclass(frozen=True)
class Drop:
    """Drop, counted under ``reason`` in the status."""

    reason: str


def scan_may_still_come(
    frame_stamp_ns: int, newest_scan_ns: int | None, now_ns: int, rules: WaitRules
) -> bool:
    """Whether a scan within tolerance of a frame that has none may still arrive in time.

    Scans arrive in stamp order, so none will once a scan at or past ``frame + tolerance`` is
    held. There is nothing to wait for without any scan yet (no LiDAR), once the frame is
    ``scan_wait`` old, or when the scans stopped before ``frame - tolerance - scan_wait`` (the
    LiDAR is silent: waiting would only delay the camera-only answer).
    """
    tol, wait = rules.lidar_tolerance_ns, rules.scan_wait_ns
    return (
        newest_scan_ns is not None
        and now_ns < frame_stamp_ns + wait
        and frame_stamp_ns - tol - wait <= newest_scan_ns < frame_stamp_ns + tol
    )


def plan(
    item: Pending,
    now_ns: int,
    frames: FrameHistory,
    scans: ScanHistory,
    published_stamp_ns: int | None,
    rules: WaitRules,
    may_wait_for_scan: bool = True,
) -> Fuse | Hold | Drop:
    """What to do with ``item`` now, given the histories and the stamp of the last published
    frame (published objects never go back in time; a detection is only ever fused with its own
    frame). ``may_wait_for_scan`` False fuses without a scan rather than hold for one."""
    det = item.det
    entry = frames.get(det.frame_id)
    if entry is None:
        if det.stamp_ns > frames.newest_stamp() and now_ns - item.recv_ns < rules.frame_wait_ns:
            return Hold("frame", item.recv_ns + rules.frame_wait_ns)
        return Drop("frame_not_in_history")
    if published_stamp_ns is not None and entry.stamp_ns < published_stamp_ns:
        return Drop("older_than_published")
    scan = scans.nearest(entry.stamp_ns, rules.lidar_tolerance_ns)
    if (
        scan is None
        and may_wait_for_scan
        and scan_may_still_come(entry.stamp_ns, scans.newest_stamp(), now_ns, rules)
    ):
        return Hold("scan", entry.stamp_ns + rules.scan_wait_ns)
    return Fuse(entry, scan)


def plan_all(
    items: list[Pending],
    now_ns: int,
    frames: FrameHistory,
    scans: ScanHistory,
    published_stamp_ns: int | None,
    rules: WaitRules,
) -> list[tuple[Pending, Fuse | Hold | Drop]]:
    """:func:`plan` for ``items`` (oldest frame first), to be carried out in that order.

    A detection held for a scan is never overtaken: when a newer one is fused now (its scan came,
    or the LiDAR counts as silent from its frame on), publishing it would make the held one
    older than published, so the held one is fused first with what there is.
    """
    todos = [(it, plan(it, now_ns, frames, scans, published_stamp_ns, rules)) for it in items]
    newest_fused = max((i for i, (_, t) in enumerate(todos) if isinstance(t, Fuse)), default=0)
    for i, (it, t) in enumerate(todos[:newest_fused]):
        if isinstance(t, Hold) and t.reason == "scan":
            todos[i] = (it, plan(it, now_ns, frames, scans, published_stamp_ns, rules, False))
    return todos


# ------------------------------------------------------------------------- the queue


class DetectionQueue:
    """Detections between arrival and fusion, thread-safe.

    New arrivals are kept one per detector: a newer one replaces one the worker has not taken
    yet (it would only be fused to be superseded). Held detections (see :func:`plan`) are kept
    in a bounded list; :meth:`take` wakes on a new arrival, on the frame or scan a held one
    waits for, or at the earliest held deadline.
    """

    def __init__(self, max_held: int = 16, clock: Callable[[], int] = time.time_ns):
        self._cond = threading.Condition()
        self._new: dict[str, Pending] = {}
        self._held: list[Pending] = []
        self._wake = False
        self._max_held = max_held
        self._clock = clock
        # Frames and scans seen, in all and at the last take: one that came while the worker
        # was planning a detection it then holds must still wake it.
        self._seen = {"frame": 0, "scan": 0}
        self._seen_at_take = dict(self._seen)

    def put(self, det, recv_ns: int) -> bool:
        """Queue a new detection; True when it replaced an untaken one of the same detector."""
        with self._cond:
            replaced = det.detector_id in self._new
            self._new[det.detector_id] = Pending(det, recv_ns)
            self._cond.notify()
        return replaced

    def hold(self, item: Pending, h: Hold) -> Pending | None:
        """Hold ``item`` as ``h`` says; returns the oldest held one if it had to make room."""
        with self._cond:
            if item.waits_for != h.reason:
                item.held_since_ns = self._clock()
            item.waits_for, item.deadline_ns = h.reason, h.deadline_ns
            self._held.append(item)
            if self._seen[h.reason] != self._seen_at_take[h.reason]:
                self._wake = True
            if len(self._held) > self._max_held:
                oldest = min(self._held, key=lambda p: p.det.stamp_ns)
                self._held.remove(oldest)
                return oldest
        return None

    def frame_arrived(self, frame_id: str) -> None:
        """Note that frame ``frame_id`` came (after it joined the history); wakes the worker if
        a held detection waits for it."""
        with self._cond:
            self._seen["frame"] += 1
            if any(p.waits_for == "frame" and p.det.frame_id == frame_id for p in self._held):
                self._wake = True
                self._cond.notify()

    def scan_arrived(self) -> None:
        """Note that a scan came (after it joined the history); wakes the worker if a held
        detection waits for a scan."""
        with self._cond:
            self._seen["scan"] += 1
            if any(p.waits_for == "scan" for p in self._held):
                self._wake = True
                self._cond.notify()

    def held(self) -> int:
        """How many detections are held."""
        with self._cond:
            return len(self._held)

    def take(self, max_wait_s: float) -> list[Pending]:
        """Wait for something to do (at most ``max_wait_s``, less to the earliest held
        deadline), then hand over every new and held detection, oldest frame first; the
        caller plans each again and holds back those that still wait."""
        with self._cond:
            timeout = max_wait_s
            if self._held:
                due = min(p.deadline_ns for p in self._held)
                timeout = min(timeout, max(0.0, (due - self._clock()) / 1e9))
            self._cond.wait_for(lambda: self._new or self._wake, timeout)
            out = [*self._new.values(), *self._held]
            self._new.clear()
            self._held.clear()
            self._wake = False
            self._seen_at_take = dict(self._seen)
        return sorted(out, key=lambda p: p.det.stamp_ns)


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
