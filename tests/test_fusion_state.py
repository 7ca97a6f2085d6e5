"""The fusion service's state without Zenoh: histories, detector policy, the plan for one
detection (fuse, hold for its frame or a late scan, drop) and the queue that wakes the worker."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from factories import detections_message
from wastedepth.services.fusion_state import (
    FRAME_WAIT_NS,
    DetectionQueue,
    DetectorPolicy,
    Drop,
    FrameEntry,
    FrameHistory,
    Fuse,
    FusedCache,
    Hold,
    Pending,
    ScanHistory,
    WaitRules,
    plan,
    plan_all,
    scan_may_still_come,
)

from wastedepth.types import LidarScan

MS = 1_000_000
T0 = 1_700_000_000_000_000_000  # a frame stamp, ns
RULES = WaitRules(lidar_tolerance_ns=100 * MS, scan_wait_ns=100 * MS)


def _frame(i: int, stamp_ns: int) -> FrameEntry:
    return FrameEntry(f"f-{i}", i, stamp_ns, None, 0.001)


def _scan(stamp_ns: int) -> LidarScan:
    return LidarScan(np.zeros((0, 3), np.float32), stamp_ns=stamp_ns)


def _histories(frame_stamps=(T0,), scan_stamps=()):
    frames, scans = FrameHistory(8), ScanHistory(8)
    for i, s in enumerate(frame_stamps):
        frames.add(_frame(i, s))
    for j, s in enumerate(scan_stamps):
        scans.add(j, _scan(s))
    return frames, scans


def _item(i: int = 0, stamp_ns: int = T0, recv_ns: int = T0 + 20 * MS, det: str = "det"):
    return Pending(detections_message(f"f-{i}", stamp_ns, detector_id=det), recv_ns)


# ------------------------------------------------------------------------- histories


def test_frame_history_is_bounded_and_keeps_the_newest():
    h = FrameHistory(3)
    assert h.get("f-0") is None and h.newest_stamp() == 0
    for i in range(5):
        h.add(_frame(i, T0 + i))
    assert h.get("f-0") is None and h.get("f-1") is None
    assert h.get("f-4").seq == 4 and h.newest_stamp() == T0 + 4


def test_scan_history_nearest_within_tolerance_and_newest():
    h = ScanHistory(3)
    assert h.nearest(T0, 10**9) is None and h.newest_stamp() is None
    for j, s in enumerate((T0 - 90 * MS, T0 + 30 * MS, T0 - 10 * MS)):
        h.add(j, _scan(s))
    seq, scan = h.nearest(T0, 100 * MS)
    assert seq == 2 and scan.stamp_ns == T0 - 10 * MS
    assert h.nearest(T0 + 500 * MS, 100 * MS) is None
    assert h.newest_stamp() == T0 + 30 * MS  # the latest stamp, not the last added
    h.add(3, _scan(T0 + 40 * MS))  # bounded: the oldest (seq 0) leaves
    assert h.nearest(T0 - 90 * MS, 5 * MS) is None


def test_detector_policy_any_sticks_then_moves_when_stale():
    p = DetectorPolicy("*", stale_after_s=0.5)
    assert p.accept("a", 0.0) and not p.accept("b", 0.1) and p.accept("a", 0.2)
    assert p.accept("b", 1.0)  # a stale since 0.7: b takes over
    assert not p.accept("a", 1.1)


def test_detector_policy_preference_order():
    p = DetectorPolicy("gpu,cpu", stale_after_s=0.5)
    assert not p.accept("other", 0.0)
    assert p.accept("cpu", 0.0) and p.accept("gpu", 0.1) and not p.accept("cpu", 0.2)
    assert p.accept("cpu", 1.0)  # gpu silent since 0.1


# ------------------------------------------------------------------------- plan


def test_plan_fuses_with_the_scan_within_tolerance():
    frames, scans = _histories(scan_stamps=(T0 - 300 * MS, T0 - 40 * MS))
    todo = plan(_item(), T0 + 20 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.entry.frame_id == "f-0" and todo.scan[0] == 1


def test_plan_without_any_lidar_fuses_camera_only_at_once():
    frames, scans = _histories()
    todo = plan(_item(), T0 + 1 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.scan is None


def test_plan_holds_a_frame_whose_scan_may_still_come_then_fuses_with_it():
    frames, scans = _histories(scan_stamps=(T0 - 150 * MS,))  # 10 Hz LiDAR, scan T0-50 late
    item = _item()
    todo = plan(item, T0 + 20 * MS, frames, scans, None, RULES)
    assert todo == Hold("scan", T0 + 100 * MS)
    scans.add(1, _scan(T0 - 50 * MS))
    todo = plan(item, T0 + 60 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.scan[0] == 1 and todo.entry.frame_id == "f-0"


def test_plan_stops_waiting_for_a_scan():
    item = _item()
    frames, scans = _histories(scan_stamps=(T0 - 150 * MS,))
    # The frame is scan_wait old: camera-only now.
    todo = plan(item, T0 + 100 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.scan is None
    # Scans have moved past the frame's window: none within tolerance will come.
    scans.add(1, _scan(T0 + 101 * MS))
    todo = plan(item, T0 + 20 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.scan is None
    # The LiDAR went silent well before the frame (dead): no wait at all.
    frames, scans = _histories(scan_stamps=(T0 - 201 * MS,))
    todo = plan(item, T0 + 1 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.scan is None
    # --scan-wait-ms 0: never wait.
    frames, scans = _histories(scan_stamps=(T0 - 150 * MS,))
    todo = plan(item, T0 + 1 * MS, frames, scans, None, WaitRules(100 * MS, 0))
    assert isinstance(todo, Fuse) and todo.scan is None


@pytest.mark.parametrize(
    ("newest_ms", "now_ms", "expected"),
    [
        (None, 0, False),  # no LiDAR
        (-150, 0, True),  # the frame's scan is late
        (-150, 99, True),
        (-150, 100, False),  # waited scan_wait
        (99, 0, True),  # a scan inside the window may still come... (newest < frame + tol)
        (100, 0, False),  # ...but not once one at frame + tol is here
        (-200, 0, True),
        (-201, 0, False),  # silent for longer than tolerance + wait: dead
    ],
)
def test_scan_may_still_come(newest_ms, now_ms, expected):
    newest = None if newest_ms is None else T0 + newest_ms * MS
    assert scan_may_still_come(T0, newest, T0 + now_ms * MS, RULES) is expected


def test_plan_holds_a_detection_until_its_frame_comes():
    frames, scans = _histories(frame_stamps=(T0,))
    item = _item(1, T0 + 67 * MS, recv_ns=T0 + 70 * MS)  # frame f-1 not here yet
    assert plan(item, T0 + 80 * MS, frames, scans, None, RULES) == Hold(
        "frame", T0 + 70 * MS + FRAME_WAIT_NS
    )
    frames.add(_frame(1, T0 + 67 * MS))
    todo = plan(item, T0 + 90 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.entry.frame_id == "f-1"


def test_plan_drops_what_must_not_be_fused():
    frames, scans = _histories(frame_stamps=(T0, T0 + 67 * MS))
    # Its frame never came (waited FRAME_WAIT_NS), or has left the history (older than newest).
    late = _item(5, T0 + 300 * MS, recv_ns=T0 + 310 * MS)
    assert plan(late, T0 + 310 * MS + FRAME_WAIT_NS, frames, scans, None, RULES) == Drop(
        "frame_not_in_history"
    )
    gone = _item(9, T0 - 67 * MS)
    assert plan(gone, T0 + 100 * MS, frames, scans, None, RULES) == Drop("frame_not_in_history")
    # Older than the frame last published: never back in time.
    older = _item(0, T0)
    assert plan(older, T0 + 100 * MS, frames, scans, T0 + 67 * MS, RULES) == Drop(
        "older_than_published"
    )
    same = plan(older, T0 + 100 * MS, frames, scans, T0, RULES)  # a second detector, same frame
    assert isinstance(same, Fuse)


def test_plan_all_never_lets_a_newer_frame_overtake_one_held_for_a_scan():
    """The LiDAR died: frame 0 (167 ms after the last scan) may still get one, frame 2 (300 ms
    after) counts it as silent and is fused at once; frame 0 is then fused first, camera-only,
    rather than be dropped as older than published. Frame 3 still waits for its frame."""
    frames, scans = _histories(frame_stamps=(T0,), scan_stamps=(T0 - 167 * MS,))
    frames.add(_frame(2, T0 + 133 * MS))
    held = _item(0, T0)
    alone = plan_all([held], T0 + 20 * MS, frames, scans, None, RULES)
    assert alone == [(held, Hold("scan", T0 + 100 * MS))]
    newer = _item(2, T0 + 133 * MS)
    waits_frame = _item(3, T0 + 200 * MS, recv_ns=T0 + 140 * MS)
    todos = plan_all([held, newer, waits_frame], T0 + 140 * MS, frames, scans, None, RULES)
    assert [type(t) for _, t in todos] == [Fuse, Fuse, Hold]
    assert todos[0][1].entry.frame_id == "f-0" and todos[0][1].scan is None
    assert todos[2][1].reason == "frame"
    # Held for a scan with nothing newer fused: it keeps waiting.
    todos = plan_all([held, waits_frame], T0 + 40 * MS, frames, scans, None, RULES)
    assert [t.reason for _, t in todos] == ["scan", "frame"]


# ------------------------------------------------------------------------- queue


class _Clock:
    def __init__(self, t: int = T0):
        self.t = t

    def __call__(self) -> int:
        return self.t


def test_queue_keeps_the_newest_detection_per_detector_oldest_frame_first():
    q = DetectionQueue()
    assert q.take(0.0) == []
    assert not q.put(detections_message("f-1", T0 + 1, detector_id="a"), T0)
    assert q.put(detections_message("f-2", T0 + 2, detector_id="a"), T0)  # replaces f-1
    q.put(detections_message("f-0", T0, detector_id="b"), T0)
    assert [p.det.frame_id for p in q.take(0.0)] == ["f-0", "f-2"]
    assert q.take(0.0) == []


def test_queue_take_is_woken_by_the_awaited_frame():
    q = DetectionQueue()
    q.put(detections_message("f-1", T0), T0)
    (item,) = q.take(0.0)
    q.hold(item, Hold("frame", time.time_ns() + 60 * 10**9))
    threading.Timer(0.05, q.frame_arrived, ("f-0",)).start()  # not the one it waits for
    threading.Timer(0.2, q.frame_arrived, ("f-1",)).start()
    t0 = time.monotonic()
    (again,) = q.take(30.0)
    waited = time.monotonic() - t0
    assert again is item and again.waits_for == "frame"
    assert 0.15 <= waited < 10.0, waited  # woken by f-1, not by f-0, nor by the 30 s bound


def test_queue_take_is_woken_by_a_scan_or_at_the_deadline():
    q = DetectionQueue()
    q.put(detections_message("f-1", T0), T0)
    (item,) = q.take(0.0)
    q.hold(item, Hold("scan", time.time_ns() + 60 * 10**9))
    threading.Timer(0.05, q.scan_arrived).start()
    t0 = time.monotonic()
    assert q.take(30.0) == [item] and time.monotonic() - t0 < 10.0
    q.hold(item, Hold("scan", time.time_ns() + 50 * MS))  # nothing comes: the deadline wakes
    t0 = time.monotonic()
    assert q.take(30.0) == [item] and time.monotonic() - t0 < 10.0


def test_queue_wakes_for_a_frame_that_came_while_planning():
    """The frame arrives after take() handed the detection over but before it is held."""
    q = DetectionQueue()
    q.put(detections_message("f-1", T0), T0)
    (item,) = q.take(0.0)
    q.frame_arrived("f-1")  # nobody held yet
    q.hold(item, Hold("frame", time.time_ns() + 60 * 10**9))
    t0 = time.monotonic()
    assert q.take(30.0) == [item] and time.monotonic() - t0 < 10.0


def test_queue_hold_keeps_when_the_wait_began_and_is_bounded():
    clock = _Clock()
    q = DetectionQueue(max_held=2, clock=clock)
    items = [_item(i, T0 + i) for i in range(3)]
    assert q.hold(items[1], Hold("frame", T0 + 10**9)) is None
    clock.t += 5 * MS
    q.hold(items[1], Hold("frame", T0 + 10**9))  # held again for the same reason
    assert items[1].held_since_ns == T0
    q.hold(items[1], Hold("scan", T0 + 10**9))  # now for a scan: a new wait
    assert items[1].held_since_ns == T0 + 5 * MS and items[1].waits_for == "scan"
    q.take(0.0)
    q.hold(items[1], Hold("scan", T0 + 10**9))
    q.hold(items[2], Hold("scan", T0 + 10**9))
    assert q.hold(items[0], Hold("frame", T0 + 10**9)) is items[0]  # the oldest makes room
    assert q.held() == 2


def test_fused_cache_belongs_to_one_pipeline():
    old, new = object(), object()
    c = FusedCache(size=2)
    c.reset(old)
    c.put(old, ("f-0", None), "a")
    assert c.get(old, ("f-0", None)) == "a" and c.get(old, ("f-0", 3)) is None
    c.reset(new)
    assert c.get(new, ("f-0", None)) is None
    c.put(old, ("f-1", None), "stale")  # computed with the replaced pipeline: not kept
    assert c.get(new, ("f-1", None)) is None and c.get(old, ("f-1", None)) is None
    for i in range(3):
        c.put(new, (f"f-{i}", 1), i)
    assert c.get(new, ("f-0", 1)) is None and c.get(new, ("f-2", 1)) == 2
