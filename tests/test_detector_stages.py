"""The staged detector (wastedepth/detect/stages.py): the bundled model's batches through three
overlapping stages on their threads give the boxes ``detect`` gives each image alone, in order,
with at most a bounded number of batches in flight; a failing stage ends the run with its
error. The real Detector and onnxruntime, no transport."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from fleet_helpers import sim_rgbs
from wastedepth.services.detector import build_parser, robots_of, session_count, session_threads

from wastedepth.detect import Detector, default_model_path
from wastedepth.detect.stages import Handover, InOrder, StagedBatches


@pytest.fixture(scope="module")
def det():
    return Detector.load(default_model_path(), intra_op_threads=1)


@pytest.fixture(scope="module")
def rgbs():
    frames = sim_rgbs(4)
    odd = np.ascontiguousarray(frames[0][40:400, 10:600])  # letterboxed: another transform
    return [*frames, odd]


def _same_boxes(a, b) -> None:
    np.testing.assert_array_equal(a.class_id, b.class_id)
    np.testing.assert_allclose(a.xyxy, b.xyxy, atol=1e-4)
    np.testing.assert_allclose(a.score, b.score, atol=1e-4)


def _run(det, batches, sink_extra=None, sessions=1):
    """``batches`` (lists of (tag, rgb)) through StagedBatches; returns ([(tag, dets)] in the
    order the sink got them, the most batches gathered and not yet delivered at a gather)."""
    todo = list(batches)
    n_frames = sum(len(b) for b in todo)
    stop = threading.Event()
    got, in_flight = [], []
    counts = {"gathered": 0, "delivered": 0}
    asked = set()

    def source(n):
        asked.add(n)
        if not todo:
            stop.wait(0.05)
            return []
        in_flight.append(counts["gathered"] - counts["delivered"])
        counts["gathered"] += 1
        return todo.pop(0)

    def sink(tags, dets, timing_ms):
        assert set(timing_ms) == {"pre", "infer", "post"}
        if sink_extra is not None:
            sink_extra()
        got.extend(zip(tags, dets, strict=True))
        counts["delivered"] += 1
        if len(got) == n_frames:
            stop.set()

    StagedBatches(det, source, sink, stop, sessions=sessions).run()
    assert asked == {det.session_batch or 8}  # one session call's frames at a time
    return got, max(in_flight)


@pytest.mark.parametrize("sessions", [1, 3])
def test_staged_batches_give_each_frame_its_single_image_boxes_in_order(det, rgbs, sessions):
    single = [det.detect(r) for r in rgbs]
    assert sum(len(s) for s in single) > 10
    rng = np.random.default_rng(3)
    batches, k = [], 0
    for size in (1, 5, 3, 2, 4, 1, 5, 2):  # session calls of 2: a batch of 5 is 3 calls
        idx = rng.integers(0, len(rgbs), size)
        batches.append([((k + j, int(i)), rgbs[i]) for j, i in enumerate(idx)])
        k += size
    det.session_batch = 2
    try:
        got, _ = _run(det, batches, sessions=sessions)
    finally:
        det.session_batch = None
    assert [tag for tag, _ in got] == [tag for b in batches for tag, _ in b]
    for (_, i), d in got:
        _same_boxes(d, single[i])


def test_batches_prepared_while_others_wait_keep_their_own_tensors(det, rgbs):
    """Three batches of different sizes prepared before any runs (three pooled tensors), run
    in another order, then again from the pool: each gives its own frames' boxes."""
    single = [det.detect(r) for r in rgbs]
    for _ in range(2):
        sizes = [(0, 1), (2, 3, 4), (1, 0)]
        prepared = [det.prepare([rgbs[i] for i in idx]) for idx in sizes]
        for k in (2, 0, 1):
            dets = det.finish(prepared[k], det.infer(prepared[k]))
            for d, i in zip(dets, sizes[k], strict=True):
                _same_boxes(d, single[i])


def test_a_slow_sink_holds_the_gatherer_back_instead_of_queueing_stale_frames(det, rgbs):
    """With the last stage slow, frames are gathered only as batches leave: besides the one
    being gathered, at most one handed to the session or in it, one handed to the last stage
    and one there (a job leaves the session only once the last stage took the one before)."""
    batches = [[(i, rgbs[i % len(rgbs)])] for i in range(8)]
    got, most = _run(det, batches, sink_extra=lambda: time.sleep(0.05))  # a slow publisher
    assert [t for t, _ in got] == list(range(8))
    assert most <= 3


def test_a_failing_stage_ends_the_run_with_its_error(det, rgbs):
    stop = threading.Event()

    def sink(tags, dets, timing_ms):
        raise RuntimeError("sink broke")

    with pytest.raises(RuntimeError, match="sink broke"):
        StagedBatches(det, lambda _n: [(0, rgbs[0])], sink, stop).run()
    assert stop.is_set()
    assert not [t for t in threading.enumerate() if t.name.startswith("detect-")]


def test_in_order_hands_jobs_over_in_number_order_and_bounds_the_later_ones():
    stop = threading.Event()
    q = InOrder(stop, cap=2)
    assert q.put(2, "c") and q.put(1, "b")
    late = threading.Thread(target=lambda: q.put(3, "d"))  # two later jobs wait: it waits too
    late.start()
    assert q.put(0, "a")  # the next in order always gets in
    assert [q.take() for _ in range(4)] == ["a", "b", "c", "d"]
    late.join()
    stop.set()
    assert q.take() is None


def test_handover_passes_one_item_and_gives_up_when_stopped():
    stop = threading.Event()
    h = Handover(stop)
    assert h.put("a")
    putter = threading.Thread(target=lambda: h.put("b"))  # waits until "a" was taken
    putter.start()
    assert h.take() == "a" and h.take() == "b"
    putter.join()
    stop.set()
    assert h.take() is None and h.put("c") and not h.put("d")


@pytest.mark.parametrize(
    ("flags", "want"),
    [
        (["--robot", "r1"], (None, 1)),  # one robot: one call on every core
        (["--robot", "*"], (1, "cores")),  # a fleet: one 1-thread call per core
        (["--robot", "r1,r2"], (1, "cores")),
        (["--robot", "r1", "--sessions", "2"], (1, 2)),  # asked: a fleet's threads
        (["--robot", "*", "--threads", "2"], (2, "cores/2")),
        (["--robot", "*", "--max-batch", "1"], (None, 1)),  # serial: onnxruntime's threads
    ],
)
def test_session_threads_and_count_by_default_suit_one_robot_or_a_fleet(flags, want):
    args = build_parser().parse_args(flags)
    robots = robots_of(args.robot)
    staged = args.max_batch > 1
    cores = len(os.sched_getaffinity(0))
    count = {"cores": cores, "cores/2": max(1, cores // 2)}.get(want[1], want[1])
    got = (
        session_threads(args, robots),
        session_count(args, "CPUExecutionProvider", robots) if staged else 1,
    )
    assert got == (want[0], count)
