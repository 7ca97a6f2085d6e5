"""The fusion service's decisions, without Zenoh or the pipeline: what to do with a detection.

- :func:`plan`: what to do with one detection now: fuse it (with its own frame and the scan
  nearest that frame's stamp), hold it (its frame, or a scan nearer that frame than any held, is
  still on the way), or drop it (with the reason counted in the status); :func:`plan_all` for a
  batch, in which no held detection is overtaken by a newer one.
- :class:`DetectionQueue`: the detections between their arrival (Zenoh threads) and their fusion
  (the worker), woken by a new detection or by the frame or scan a held one waits for; bounded
  per detector, so that a flood under one detector's id cannot push out its real detections,
  and taking one detection per detector and frame (the first).
- :class:`StampWindow`: how far from the robot's clock a stamp may be before it is refused.
- :func:`detections_problem`: why a detection message cannot be fused, found before it takes
  its frame; :func:`cap_boxes`: the boxes of one message that fusion reads (the best
  ``--max-boxes``), so that a message's cost is bounded whatever its box count.
- :func:`choose_calibration`: which of the calibrations that the robot's ingest queryable (or
  anyone else) answered to take.

What it decides from (frames, scans, detectors seen) is :mod:`fusion_history`'s. All times are
integer nanoseconds of the wall clock, the clock the sensors stamp with.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from wastedepth.services.fusion_history import FrameEntry, FrameHistory, ScanHistory

from wastedepth.scan_wait import DEFAULT_GAIN, min_gain_ns, worth_waiting

# The boxes of one message fused hold at most this many images' pixels (see cap_boxes): a
# real frame's boxes, a few objects, hold well under one image; a whole-image box costs 1-3 ms.
BOX_IMAGES = 4
# How long after its arrival a detection waits for a camera frame that has not come yet.
FRAME_WAIT_NS = 300_000_000
# How far behind the last published frame the newest frame may be before the clock counts as
# having stepped back (NTP, or one bogus future stamp) instead of that frame being late.
CLOCK_JUMP_NS = 1_000_000_000


@dataclass(frozen=True)
class WaitRules:
    """How far a frame and a scan may be apart, and how long a detection may wait for either.

    Attributes:
        lidar_tolerance_ns: max |scan stamp - frame stamp| for a scan to be fused with a frame.
        scan_wait_ns: a frame is held for a nearer scan than those in the history until it is
            this old (0 = never hold); see :func:`nearer_scan_may_come`.
        frame_wait_ns: a detection whose frame has not come is held this long after arriving.
        scan_gain: a frame with a scan within tolerance is held only for one nearer by more
            than this many LiDAR periods (0: for any nearer one); see :mod:`wastedepth.scan_wait`.
        clock_jump_ns: the newest frame older than the last published one by more than this
            means the clock stepped back: it is fused, and publication starts over from it.
    """

    lidar_tolerance_ns: int
    scan_wait_ns: int
    frame_wait_ns: int = FRAME_WAIT_NS
    clock_jump_ns: int = CLOCK_JUMP_NS
    scan_gain: float = DEFAULT_GAIN


@dataclass(frozen=True)
class StampWindow:
    """Stamps are accepted from ``behind_ns`` before to ``ahead_ns`` after the robot's clock.

    Fusion runs on the robot beside ingest, whose stamps are this host's wall clock: a frame,
    scan or detection stamped a day ahead or an hour behind is not the robot's (or is broken)
    and would otherwise win the newest-frame logic or count as a clock step back.
    """

    ahead_ns: int
    behind_ns: int

    def refuse(self, stamp_ns: int, now_ns: int) -> str | None:
        """Why ``stamp_ns`` is outside the window at ``now_ns`` (None when inside)."""
        d = stamp_ns - now_ns
        if d > self.ahead_ns:
            return f"stamp {d / 1e9:.3f} s ahead of this clock (at most {self.ahead_ns / 1e9:g})"
        if -d > self.behind_ns:
            return f"stamp {-d / 1e9:.3f} s behind this clock (at most {self.behind_ns / 1e9:g})"
        return None


def detections_problem(
    boxes: np.ndarray, scores: np.ndarray, width: int, height: int
) -> str | None:
    """Why boxes (N, 4) xyxy and scores (N,) of an image ``width`` x ``height`` cannot be fused
    (None when they can): a non-finite value, a score outside [0, 1], a box that is empty or
    reaches outside the image (a detector clips its boxes to the image and drops empty ones).

    Fusion asks this before a message takes its frame or makes its detector the current one:
    a message found invalid only when fused would have refused the real one of that frame as a
    duplicate (issue 24: 225 NaN-box messages blacked out objects for 14.6 s).
    """
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    s = np.asarray(scores, np.float64).reshape(-1)
    if not np.isfinite(b).all():
        i = int(np.flatnonzero(~np.isfinite(b).all(axis=1))[0])
        return f"box {i} has non-finite coordinates {b[i].tolist()}"
    if not np.isfinite(s).all() or ((s < 0) | (s > 1)).any():
        i = int(np.flatnonzero(~(np.isfinite(s) & (s >= 0) & (s <= 1)))[0])
        return f"score {i} is {s[i]}: expected a number in [0, 1]"
    bad = (
        (b[:, 0] < 0)
        | (b[:, 1] < 0)
        | (b[:, 2] > width)
        | (b[:, 3] > height)
        | (b[:, 2] <= b[:, 0])
        | (b[:, 3] <= b[:, 1])
    )
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        return (
            f"box {i} {b[i].tolist()}: expected 0 <= x1 < x2 <= {width}, "
            f"0 <= y1 < y2 <= {height} (the image)"
        )
    return None


def cap_boxes(
    boxes: np.ndarray, scores: np.ndarray, max_boxes: int, max_pixels: float = np.inf
) -> np.ndarray:
    """The indices (ascending) of the boxes (N, 4) xyxy with ``scores`` (N,) that fusion reads
    of one message: all of them when they are at most ``max_boxes`` and hold at most
    ``max_pixels`` pixels in all, else the best-scored ones (ties: the earlier box) as many
    as both allow.

    The per-frame work grows with the boxes and their pixels (each box's region is read, and
    the occlusion step reads pairs of them); a message of 1000 boxes, a buggy model's or an
    attacker's, must not cost what 1000 do. The schema's ``max_boxes`` limit refuses more
    than that; this cap is below it. Fusion caps the pixels at :data:`BOX_IMAGES` images.
    """
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    area = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    if len(b) <= max_boxes and area.sum() <= max_pixels:
        return np.arange(len(b))
    best = np.argsort(-np.asarray(scores, np.float64), kind="stable")[:max_boxes]
    fits = int(np.searchsorted(np.cumsum(area[best]), max_pixels, side="right"))
    return np.sort(best[:fits])


@dataclass(eq=False)
class Pending:
    """A detection on its way to fusion: the message, when it arrived, what it waits for."""

    det: object  # schemas.DetectionsMsg: frame_id, stamp_ns, detector_id
    recv_ns: int
    waits_for: str | None = None  # None (new), "frame" or "scan"
    held_since_ns: int = 0
    deadline_ns: int = 0
    # For a scan wait: the offset (scan - frame stamp) of the scan it had when the wait began,
    # None when it had none within tolerance; the wait is met by a nearer one.
    offset_at_wait_ns: int | None = None


@dataclass(frozen=True, eq=False)
class Fuse:
    """Fuse now: with ``entry`` (the detection's own frame) and ``scan`` ((seq, scan) or None);
    ``clock_jump`` when the frame is older than the last published one because the clock
    stepped back (see :attr:`WaitRules.clock_jump_ns`)."""

    entry: FrameEntry
    scan: tuple | None
    clock_jump: bool = False

    @property
    def offset_ns(self) -> int | None:
        """Scan stamp - frame stamp, None without a scan."""
        return None if self.scan is None else self.scan[1].stamp_ns - self.entry.stamp_ns


@dataclass(frozen=True)
class Hold:
    """Hold until the frame or scan named by ``reason`` comes, or until ``deadline_ns``; for a
    scan, ``offset_ns`` is that of the farther scan it would be fused with now (or None)."""

    reason: str  # "frame" or "scan"
    deadline_ns: int
    offset_ns: int | None = None


@dataclass(frozen=True)
class Drop:
    """Drop, counted under ``reason`` in the status."""

    reason: str


def nearer_scan_may_come(
    frame_stamp_ns: int,
    best_offset_ns: int | None,
    newest_scan_ns: int | None,
    scan_period_ns: int | None,
    now_ns: int,
    rules: WaitRules,
) -> bool:
    """Whether a scan nearer a frame than the best one held, by enough to wait for, may still
    arrive in time.

    ``best_offset_ns`` is the best scan's stamp - frame stamp, None when no scan is within
    tolerance (then any scan within tolerance is nearer). Scans arrive in stamp order, the next
    one about ``scan_period_ns`` after the newest (right after it while the period is unknown):
    :func:`wastedepth.scan_wait.worth_waiting` decides from those stamps, holding a frame that
    has a scan within tolerance only for one nearer by ``rules.scan_gain`` periods, so a scan on
    time costs no wait. There is nothing to wait for without any scan yet (no LiDAR), once the
    frame is
    ``scan_wait`` old, or when the scans stopped before ``frame - tolerance - scan_wait`` (the
    LiDAR is silent: waiting would only delay the camera-only answer).
    """
    tol, wait = rules.lidar_tolerance_ns, rules.scan_wait_ns
    if newest_scan_ns is None or now_ns >= frame_stamp_ns + wait:
        return False
    if newest_scan_ns < frame_stamp_ns - tol - wait:
        return False
    return worth_waiting(
        frame_stamp_ns,
        best_offset_ns,
        newest_scan_ns,
        scan_period_ns,
        tol,
        min_gain_ns(scan_period_ns, rules.scan_gain),
    )


def scan_wait_met(item: Pending, todo: Fuse) -> bool:
    """Whether ``item``, held for a scan, is fused with one nearer its frame than it had."""
    if todo.scan is None:
        return False
    return item.offset_at_wait_ns is None or abs(todo.offset_ns) < abs(item.offset_at_wait_ns)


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
    frame (published objects never go back in time, unless the clock did; a detection is only
    ever fused with its own frame). ``may_wait_for_scan`` False fuses with the nearest scan
    there is rather than hold for a nearer one."""
    det = item.det
    entry = frames.get(det.frame_id)
    if entry is None:
        if det.stamp_ns > frames.newest_stamp() and now_ns - item.recv_ns < rules.frame_wait_ns:
            return Hold("frame", item.recv_ns + rules.frame_wait_ns)
        return Drop("frame_not_in_history")
    jump = False
    if published_stamp_ns is not None and entry.stamp_ns < published_stamp_ns:
        # Behind the last published frame, yet the newest received, by far: the clock stepped
        # back, or that frame's stamp was bogus; without this nothing would be published again.
        jump = (
            entry is frames.newest() and published_stamp_ns - entry.stamp_ns > rules.clock_jump_ns
        )
        if not jump:
            return Drop("older_than_published")
    scan = scans.nearest(entry.stamp_ns, rules.lidar_tolerance_ns)
    offset = None if scan is None else scan[1].stamp_ns - entry.stamp_ns
    if may_wait_for_scan and nearer_scan_may_come(
        entry.stamp_ns, offset, scans.newest_stamp(), scans.period_ns(), now_ns, rules
    ):
        return Hold("scan", entry.stamp_ns + rules.scan_wait_ns, offset)
    return Fuse(entry, scan, jump)


def plan_all(
    items: list[Pending],
    now_ns: int,
    frames: FrameHistory,
    scans: ScanHistory,
    published_stamp_ns: int | None,
    rules: WaitRules,
) -> list[tuple[Pending, Fuse | Hold | Drop]]:
    """:func:`plan` for ``items``, ordered by their frames' stamps (the detection's own stamp
    while its frame has not come), to be carried out in that order.

    A detection held for a scan is never overtaken: when a newer one is fused now (its scan came,
    or the LiDAR counts as silent from its frame on), publishing it would make the held one
    older than published, so the held one is fused first with what there is.
    """

    def frame_stamp(it: Pending) -> int:
        e = frames.get(it.det.frame_id)
        return it.det.stamp_ns if e is None else e.stamp_ns

    items = sorted(items, key=frame_stamp)
    todos = [(it, plan(it, now_ns, frames, scans, published_stamp_ns, rules)) for it in items]
    newest_fused = max((i for i, (_, t) in enumerate(todos) if isinstance(t, Fuse)), default=0)
    for i, (it, t) in enumerate(todos[:newest_fused]):
        if isinstance(t, Hold) and t.reason == "scan":
            todos[i] = (it, plan(it, now_ns, frames, scans, published_stamp_ns, rules, False))
    return todos


# ------------------------------------------------------------------------- the queue


class DetectionQueue:
    """Detections between arrival and fusion, thread-safe, bounded per detector.

    New arrivals whose frame is in the history are kept one per detector: a newer one replaces
    one the worker has not taken yet (it would only be fused to be superseded); those whose
    frame has not come (yet, or ever: a flood of made-up frame ids) wait apart, at most
    ``max_waiting`` per detector, so they never push out a detection that can be fused. A
    detector's detection of a frame is taken once: a second one for the same frame id is
    refused (the first wins). Held detections (see :func:`plan`) are kept in a bounded list, at
    most ``max_held_per_detector`` of each; :meth:`take` wakes on a new arrival, on the frame or
    scan a held one waits for, or at the earliest held deadline.
    """

    def __init__(
        self,
        max_held: int = 16,
        clock: Callable[[], int] = time.time_ns,
        *,
        max_waiting: int = 4,
        max_held_per_detector: int = 8,
        remember: int = 4096,
    ):
        self._cond = threading.Condition()
        self._ready: dict[str, Pending] = {}
        self._waiting: dict[str, list[Pending]] = {}
        self._held: list[Pending] = []
        self._wake = False
        self._max_held = max_held
        self._max_waiting = max_waiting
        self._max_held_each = max_held_per_detector
        self._clock = clock
        self._taken: OrderedDict[tuple[str, str], None] = OrderedDict()
        self._remember = remember
        # Frames and scans seen, in all and at the last take: one that came while the worker
        # was planning a detection it then holds must still wake it.
        self._seen = {"frame": 0, "scan": 0}
        self._seen_at_take = dict(self._seen)

    def put(self, det, recv_ns: int, frame_known: bool = True) -> str | None:
        """Queue a new detection (``frame_known``: its frame is in the history). Returns None
        when queued, ``"overwritten"`` when it replaced an untaken one of its detector (or was
        the older of the two), ``"duplicate"`` when that detector's detection of that frame
        came before (this one is refused)."""
        key = (det.detector_id, det.frame_id)
        outcome = None
        with self._cond:
            if key in self._taken:
                return "duplicate"
            self._taken[key] = None
            if len(self._taken) > self._remember:
                self._taken.popitem(last=False)
            item = Pending(det, recv_ns)
            if frame_known:
                old = self._ready.get(det.detector_id)
                if old is not None:
                    outcome = "overwritten"
                    if old.det.stamp_ns > det.stamp_ns:
                        return outcome
                self._ready[det.detector_id] = item
            else:
                waiting = self._waiting.setdefault(det.detector_id, [])
                waiting.append(item)
                if len(waiting) > self._max_waiting:
                    waiting.remove(min(waiting, key=lambda p: p.det.stamp_ns))
                    outcome = "overwritten"
            self._cond.notify()
        return outcome

    def hold(self, item: Pending, h: Hold) -> Pending | None:
        """Hold ``item`` (handed over by :meth:`take`) as ``h`` says; a new wait (for another
        thing than before) starts now. Returns the oldest held one if it had to make room."""
        with self._cond:
            if item.waits_for != h.reason:
                item.held_since_ns = self._clock()
                item.offset_at_wait_ns = h.offset_ns
            item.waits_for, item.deadline_ns = h.reason, h.deadline_ns
            self._held.append(item)
            if self._seen[h.reason] != self._seen_at_take[h.reason]:
                self._wake = True
            mine = [p for p in self._held if p.det.detector_id == item.det.detector_id]
            if len(mine) > self._max_held_each:
                # A detector over its share loses its own: those waiting for a frame first.
                victim = min(mine, key=lambda p: (p.waits_for != "frame", p.det.stamp_ns))
                self._held.remove(victim)
                return victim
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
        deadline), then hand over every new and held detection, by stamp; the caller plans
        each again (:func:`plan_all`) and holds back those that still wait."""
        with self._cond:
            timeout = max_wait_s
            if self._held:
                due = min(p.deadline_ns for p in self._held)
                timeout = min(timeout, max(0.0, (due - self._clock()) / 1e9))
            self._cond.wait_for(lambda: self._ready or self._waiting or self._wake, timeout)
            out = [*self._ready.values(), *(p for w in self._waiting.values() for p in w)]
            out += self._held
            self._ready.clear()
            self._waiting.clear()
            self._held.clear()
            self._wake = False
            self._seen_at_take = dict(self._seen)
        return sorted(out, key=lambda p: p.det.stamp_ns)


# ------------------------------------------------------------------------- calibration


def same_calibration(a, b) -> bool:
    """Whether two CameraCalibration messages (or None) say the same but for their stamp."""
    if a is None or b is None:
        return a is b
    return a.model_copy(update={"stamp_ns": 0}) == b.model_copy(update={"stamp_ns": 0})


def choose_calibration(answers: list[tuple[str | None, object]], pinned: str | None):
    """``(source, calibration)`` to take from ``answers`` (``(Zenoh id, CameraCalibration)``
    each), or None.

    The ingest the service is pinned to wins whatever others say (when it answers several
    times, the answers must agree). With no pinned ingest among them (the first query, or the
    ingest restarted with a new id), the answers must all agree: the first answerer (by id) is
    then pinned; answers that disagree take nothing (someone else serves the key: refuse both).
    """
    if not answers:
        return None
    mine = [m for src, m in answers if pinned is not None and src == pinned]
    pool = mine or [m for _, m in answers]
    first = pool[0]
    if any(not same_calibration(first, m) for m in pool[1:]):
        return None
    if mine:
        return pinned, first
    return min((str(src) for src, _ in answers)), first
