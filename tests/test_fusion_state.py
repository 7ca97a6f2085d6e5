"""The fusion service's decisions without Zenoh: the plan for one detection (fuse, hold for its
frame or a nearer scan, drop) and for a batch, and the queue that wakes the worker."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from factories import detections_message
from wastedepth.services.fusion_history import FrameEntry, FrameHistory, ScanHistory
from wastedepth.services.fusion_state import (
    CLOCK_JUMP_NS,
    FRAME_WAIT_NS,
    DetectionQueue,
    Drop,
    Fuse,
    Hold,
    Pending,
    WaitRules,
    cap_boxes,
    detections_problem,
    nearer_scan_may_come,
    plan,
    plan_all,
    scan_wait_met,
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


def test_plan_waits_for_the_nearest_scan_when_a_farther_one_is_in_tolerance():
    """Frame at T, the scan at T-90 ms in, the T+10 ms one in flight: the detection (T+40) is
    held for the nearer one and fused with it, not fused at once with the -90 ms scan."""
    for scan_stamps in ((T0 - 190 * MS, T0 - 90 * MS), (T0 - 90 * MS,)):  # period known or not
        frames, scans = _histories(scan_stamps=scan_stamps)
        item = _item(recv_ns=T0 + 40 * MS)
        todo = plan(item, T0 + 40 * MS, frames, scans, None, RULES)
        assert todo == Hold("scan", T0 + 100 * MS, -90 * MS), scan_stamps
        item.waits_for, item.offset_at_wait_ns = "scan", todo.offset_ns
        scans.add(7, _scan(T0 + 10 * MS))
        todo = plan(item, T0 + 52 * MS, frames, scans, None, RULES)
        assert isinstance(todo, Fuse) and todo.scan[0] == 7 and todo.offset_ns == 10 * MS
        assert scan_wait_met(item, todo)
    # The T+10 ms scan was lost: at the deadline, the -90 ms one (the wait missed).
    frames, scans = _histories(scan_stamps=(T0 - 190 * MS, T0 - 90 * MS))
    todo = plan(item, T0 + 100 * MS, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and todo.offset_ns == -90 * MS
    assert not scan_wait_met(item, todo)


def test_plan_on_time_lidar_waits_only_for_a_next_scan_nearer_by_half_a_period():
    """A 10 Hz LiDAR on time, at every phase: a detection planned 20 ms after its frame waits
    only when the next scan is not in yet and nearer than the one before by over half a period
    (``scan_gain``): due less than a quarter period after the frame; it is then fused with it.
    Otherwise it is fused at once with the nearest scan in, the one before when the next is
    nearer by no more than that (due 25-50 ms after the frame), which the former rule
    (``scan_gain=0``) waited for."""
    for rules, want_waits in ((RULES, range(21, 25)), (replace(RULES, scan_gain=0), range(21, 50))):
        waited = []
        for d_ms in range(100):  # the first scan at or after the frame comes d ms after it
            stamps = [T0 + (d_ms + k * 100) * MS for k in range(-3, 1)]  # stamps[3]: the next
            frames, scans = _histories()
            for j, s in enumerate(stamps):
                if s <= T0 + 20 * MS:  # what has arrived by the plan
                    scans.add(j, _scan(s))
            nearest = min(stamps, key=lambda s: abs(s - T0))
            if rules.scan_gain and 25 <= d_ms < 50:
                nearest = stamps[2]  # the scan before
            todo = plan(_item(), T0 + 20 * MS, frames, scans, None, rules)
            if isinstance(todo, Hold):
                waited.append(d_ms)
                scans.add(3, _scan(stamps[3]))
                todo = plan(_item(), stamps[3], frames, scans, None, rules)
            assert isinstance(todo, Fuse) and todo.scan[1].stamp_ns == nearest, d_ms
        assert waited == list(want_waits)


def test_plan_after_the_clock_stepped_back_starts_over():
    """Published up to T+5 s (the clock before NTP stepped it back, or one bogus future stamp):
    the newest frame, that far behind, is fused and flagged; older frames are still late."""
    frames, scans = _histories(frame_stamps=(T0 - 67 * MS, T0))
    ahead = T0 + 5 * 10**9
    todo = plan(_item(1, T0), T0 + 20 * MS, frames, scans, ahead, RULES)
    assert isinstance(todo, Fuse) and todo.clock_jump and todo.entry.frame_id == "f-1"
    late = _item(0, T0 - 67 * MS)
    assert plan(late, T0 + 20 * MS, frames, scans, ahead, RULES) == Drop("older_than_published")
    # Behind by no more than the bound: late (or a small step back), not a jump.
    near = T0 + CLOCK_JUMP_NS
    assert plan(_item(1, T0), T0, frames, scans, near, RULES) == Drop("older_than_published")
    todo = plan(_item(1, T0), T0, frames, scans, None, RULES)
    assert isinstance(todo, Fuse) and not todo.clock_jump


@pytest.mark.parametrize(
    ("best_ms", "newest_ms", "period_ms", "now_ms", "expected"),
    [
        (None, None, None, 0, False),  # no LiDAR
        (None, -150, None, 0, True),  # the frame's scan is late
        (None, -150, 100, 99, True),
        (None, -150, 100, 100, False),  # waited scan_wait
        (None, -201, None, 0, False),  # silent for longer than tolerance + wait: dead
        (None, -200, None, 0, True),
        (None, 99, None, 0, True),  # period unknown: one within tolerance may still come...
        (None, 100, None, 0, False),  # ...but not once one at frame + tolerance is in
        (None, -50, 150, 0, False),  # the next one is due past frame + tolerance
        (-90, -90, None, 0, True),  # a nearer one may come right after the newest
        (-90, -90, 100, 0, True),  # the next one is due at +10 ms
        (-67, -67, 100, 0, False),  # due at +33 ms: nearer by 34 ms, under half a period
        (-40, -40, 100, 0, False),  # the next one, due at +60 ms, is farther: no wait
        (-50, -50, 100, 0, False),  # as near: no wait
        (10, 10, 100, 0, False),  # the nearest is in
        (0, 0, None, 0, False),
    ],
)
def test_nearer_scan_may_come(best_ms, newest_ms, period_ms, now_ms, expected):
    ns = lambda ms: None if ms is None else ms * MS  # noqa: E731
    newest = None if newest_ms is None else T0 + newest_ms * MS
    got = nearer_scan_may_come(T0, ns(best_ms), newest, ns(period_ms), T0 + now_ms * MS, RULES)
    assert got is expected


def test_scan_gain_0_waits_for_any_nearer_scan():
    rules = WaitRules(lidar_tolerance_ns=100 * MS, scan_wait_ns=100 * MS, scan_gain=0)
    frame_67 = (T0, -67 * MS, T0 - 67 * MS, 100 * MS, T0)
    assert nearer_scan_may_come(*frame_67, rules) and not nearer_scan_may_come(*frame_67, RULES)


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


def test_plan_all_orders_by_the_frames_stamps():
    """A detection's stamp disagrees with its frame's: the frame's decides (the drop rule
    compares frames' stamps); a detection whose frame has not come goes by its own."""
    frames, scans = _histories(frame_stamps=(T0, T0 + 67 * MS))
    a = _item(0, T0 + 500 * MS)  # frame f-0 is at T0
    b = _item(1, T0 - 500 * MS)  # frame f-1 is at T0 + 67 ms
    c = _item(2, T0 + 100 * MS, recv_ns=T0 + 90 * MS)  # frame not in yet
    todos = plan_all([c, b, a], T0 + 90 * MS, frames, scans, None, RULES)
    assert [it for it, _ in todos] == [a, b, c]
    assert [type(t) for _, t in todos] == [Fuse, Fuse, Hold]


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
    """As the worker does: take, plan, hold back; again each round until the wait ends."""
    clock = _Clock()
    q = DetectionQueue(max_held=2, clock=clock)
    q.put(detections_message("f-1", T0 + 1, detector_id="a"), T0)
    (item,) = q.take(0.0)
    assert q.hold(item, Hold("frame", T0 + 10**9)) is None and item.held_since_ns == T0
    clock.t += 5 * MS
    assert q.take(0.0) == [item]  # woken (here: not waiting at all), its frame still not in
    q.hold(item, Hold("frame", T0 + 10**9))  # the same wait goes on
    assert item.held_since_ns == T0
    clock.t += 5 * MS
    assert q.take(0.0) == [item]  # its frame came; a nearer scan than the one in is due
    q.hold(item, Hold("scan", T0 + 10**9, -90 * MS))  # a new wait, from now
    assert item.held_since_ns == T0 + 10 * MS and item.waits_for == "scan"
    assert item.offset_at_wait_ns == -90 * MS
    assert q.take(0.0) == [item]
    q.hold(item, Hold("scan", T0 + 10**9, -50 * MS))  # a nearer scan came, not yet the nearest
    assert item.held_since_ns == T0 + 10 * MS and item.offset_at_wait_ns == -90 * MS
    # Three detectors' detections held in one round (oldest frame first): the oldest makes
    # room.
    q.put(detections_message("f-2", T0 + 2, detector_id="b"), T0)
    q.put(detections_message("f-0", T0, detector_id="c"), T0)
    items = q.take(0.0)
    assert [p.det.frame_id for p in items] == ["f-0", "f-1", "f-2"]
    assert q.hold(items[0], Hold("frame", T0 + 10**9)) is None
    assert q.hold(items[1], Hold("scan", T0 + 10**9)) is None
    assert q.hold(items[2], Hold("frame", T0 + 10**9)) is items[0]
    assert q.held() == 2


@pytest.mark.parametrize(
    "box, score, problem",
    [
        ([10, 10, np.nan, 50], 0.9, "non-finite"),
        ([10, 10, np.inf, 50], 0.9, "non-finite"),
        ([10, 10, 50, 50], np.nan, "score 1"),
        ([10, 10, 50, 50], 1.5, "score 1"),
        ([10, 10, 50, 50], -0.1, "score 1"),
        ([-1, 10, 50, 50], 0.9, "box 1"),
        ([10, 10, 641, 50], 0.9, "box 1"),
        ([10, 10, 50, 481], 0.9, "box 1"),
        ([50, 10, 50, 60], 0.9, "box 1"),  # empty
        ([50, 60, 80, 10], 0.9, "box 1"),  # upside down
    ],
)
def test_detections_problem_names_the_bad_box_or_score(box, score, problem):
    boxes = np.array([[0, 0, 640, 480], box], np.float32)
    why = detections_problem(boxes, np.array([0.5, score], np.float32), 640, 480)
    assert why is not None and problem in why, why


def test_detections_problem_accepts_boxes_in_the_image_and_the_empty_message():
    boxes = np.array([[0, 0, 640, 480], [10.5, 20.25, 11, 21]], np.float32)
    assert detections_problem(boxes, np.array([0.0, 1.0], np.float32), 640, 480) is None
    assert detections_problem(np.zeros((0, 4), np.float32), np.zeros(0), 640, 480) is None


def test_cap_boxes_keeps_the_best_scores_in_message_order():
    scores = np.array([0.1, 0.9, 0.5, 0.9, 0.3], np.float32)
    boxes = np.array([[0, 0, 10, 10]] * 5, np.float32)  # 100 pixels each
    assert cap_boxes(boxes, scores, 5).tolist() == [0, 1, 2, 3, 4]
    assert cap_boxes(boxes, scores, 10, max_pixels=500).tolist() == [0, 1, 2, 3, 4]
    assert cap_boxes(boxes, scores, 3).tolist() == [1, 2, 3]
    assert cap_boxes(boxes, scores, 1).tolist() == [1]  # a tie: the earlier box
    assert cap_boxes(boxes, scores, 5, max_pixels=250).tolist() == [1, 3]  # as many as fit
    assert cap_boxes(np.zeros((0, 4)), np.zeros(0, np.float32), 3).tolist() == []


def test_a_queue_claims_a_frame_per_detector_not_for_every_detector():
    """Detections of one frame are keyed by detector: another id's message (a flood of forged
    ones under a made-up id) cannot take the frame from the real detector."""
    q = DetectionQueue()
    assert q.put(detections_message("f1", 1, detector_id="evil"), 1) is None
    assert q.put(detections_message("f1", 1, detector_id="det"), 2) is None
    assert q.put(detections_message("f1", 1, detector_id="det"), 3) == "duplicate"
    assert sorted(p.det.detector_id for p in q.take(0)) == ["det", "evil"]
