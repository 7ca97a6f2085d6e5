"""Late detections: a detector that publishes every result 4 frames late (as a slow remote GPU).

Fusion must fuse each detection with the frame it was computed on. The simulator is
deterministic per frame index (fresh noise per frame), so the test renders the published frame
again, fuses it with the published LiDAR scan and checks the published depths exactly; the
neighbouring frames give different depths, so a mis-fusion would show. Depths are also checked
against the ground truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from harness import YOLOX, YOLOX_NAMES, Collector, Pipeline, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ObjectDepthsMsg, ServiceStatus

pytestmark = pytest.mark.timeout(180)

DELAY = 4


def _recompute(sim, pipe, seq: int, lidar_seq, msg: ObjectDepthsMsg) -> np.ndarray:
    _, depth_raw = sim.camera(seq)
    scan = None if lidar_seq is None else sim.scan(lidar_seq)
    fused = pipe.fuse(depth_raw, sim.rig.depth_camera.depth_scale_m, scan)
    boxes = np.array([o.box for o in msg.objects], np.float32).reshape(-1, 4)
    est = pipe.estimate(fused, boxes, method=msg.method, shrink=msg.shrink)
    return np.where(est.valid, est.depth_m, np.nan)


def test_late_detections_fuse_with_their_own_frame(tmp_path, shared_data):
    from wastedepth.pipeline import DepthPipeline
    from wastedepth.simulate import SimRig, Simulator, load_scenario

    p = Pipeline(tmp_path)
    try:
        objects = Collector(p.client, keys.objects("late"), ObjectDepthsMsg)
        status = Collector(p.client, keys.status("late", "fusion"), ServiceStatus)
        p.start("fusion", "late")
        p.start("ingest", "late", "--scenario", "paper_exp1", "--camera-fps", "10")
        p.start(
            "detector",
            "late",
            "--model",
            YOLOX,
            "--names",
            YOLOX_NAMES,
            "--conf",
            "0.2",
            "--delay-frames",
            DELAY,
            "--threads",
            "1",
        )
        wait_for(
            lambda: len([m for m in objects.snapshot() if m.objects]) >= 15,
            90,
            "15 fused frames",
            p.logs,
        )
        wait_for(lambda: status.snapshot(), 30, "fusion status", p.logs)
    finally:
        p.close()

    sim = Simulator(load_scenario("paper_exp1"), SimRig.default())
    pipe = DepthPipeline(sim.rig.calib, sim.rig.lidar)
    msgs = [m for m in objects.snapshot() if m.objects and not m.stale]
    truth = {o.id: o for o in sim.truth}
    discriminating = 0
    for m in msgs:
        # Delivered at least DELAY frames (10 FPS) after capture.
        assert m.latency.detection_ms >= DELAY * 100 * 0.9, m.latency
        got = np.array([math.nan if o.depth_m is None else o.depth_m for o in m.objects])
        want = _recompute(sim, pipe, m.seq, m.lidar_seq, m)
        np.testing.assert_allclose(
            got,
            want,
            rtol=0,
            atol=1e-9,
            equal_nan=True,
            err_msg=f"frame {m.seq}: depths are not those of its own frame",
        )
        for other in (m.seq - DELAY, m.seq + DELAY):
            if other >= 0 and not np.allclose(
                _recompute(sim, pipe, other, m.lidar_seq, m), got, rtol=0, atol=1e-9, equal_nan=True
            ):
                discriminating += 1
                break
        for o in m.objects:
            t = min(
                truth.values(),
                key=lambda t: abs((t.xyxy[0] + t.xyxy[2]) / 2 - (o.box[0] + o.box[2]) / 2),
            )
            if o.depth_m is not None and abs(o.depth_m - t.depth_m) < 0.5:
                assert abs(o.depth_m - t.depth_m) <= max(0.05, 0.02 * t.depth_m)
    assert discriminating >= len(msgs) // 2, "the check could not tell neighbouring frames apart"
    dropped = status.snapshot()[-1].dropped
    assert dropped.get("frame_not_in_history", 0) == 0, dropped


SEQ_FRAMES = 8


def test_late_detections_match_ground_truth_of_their_own_frame(tmp_path):
    """Each frame of the replayed recording is a different random scene, so a detection fused
    with any frame but its own gives depths far from its frame's ground truth. A test detector
    publishes the ground-truth boxes of frame k only once frame k + DELAY has been captured."""
    import threading

    from wastedepth.schemas.array import Array
    from wastedepth.schemas.messages import DetectionsMsg, GroundTruth

    from wastedepth.pipeline import DepthPipeline
    from wastedepth.simulate import read_recording, write_random_sequence
    from wastedepth.transport import Rejects

    folder = write_random_sequence(tmp_path / "seq", SEQ_FRAMES, seed=11)
    rec = read_recording(folder)
    frames = list(rec)
    p = Pipeline(tmp_path)
    sent: dict[str, list] = {}  # frame id -> the truth boxes published as its detections
    lock = threading.Lock()
    pending: list[GroundTruth] = []
    pub = p.client.publisher(keys.detections("seqr", "gt"))
    names = ["plastic", "glass", "metal", "carton"]

    def on_truth(key, msg: GroundTruth) -> None:
        with lock:
            pending.append(msg)
            if len(pending) <= DELAY:
                return
            t = pending.pop(0)
            sent[t.frame_id] = [o.box for o in t.objects]
        boxes = np.array([o.box for o in t.objects], np.float32).reshape(-1, 4)
        pub.put(
            DetectionsMsg(
                robot="seqr",
                frame_id=t.frame_id,
                seq=t.seq,
                stamp_ns=t.stamp_ns,
                detector_id="gt",
                model_id="truth@test",
                names=names,
                image_width=640,
                image_height=480,
                boxes=Array.from_numpy(boxes),
                scores=Array.from_numpy(np.ones(len(boxes), np.float32)),
                class_ids=Array.from_numpy(
                    np.array([names.index(o.class_name) for o in t.objects], np.int32)
                ),
                inference_ms=0.0,
                received_ns=t.stamp_ns,
                published_ns=0,
            )
        )

    try:
        objects = Collector(p.client, keys.objects("seqr"), ObjectDepthsMsg)
        p.client.subscribe(keys.sim_truth("seqr"), GroundTruth, on_truth, Rejects())
        p.start("fusion", "seqr")
        p.start("ingest", "seqr", "--recording", folder, "--camera-fps", "10", "--no-lidar")
        wait_for(
            lambda: len({m.seq for m in objects.snapshot() if m.objects}) >= 2 * SEQ_FRAMES,
            90,
            f"{2 * SEQ_FRAMES} fused frames",
            p.logs,
        )
    finally:
        p.close()

    from wastedepth.simulate import SimRig

    pipe = DepthPipeline(rec.calib, SimRig.default().lidar)
    tol = lambda d: max(0.05, 0.02 * d)  # noqa: E731
    checked = discriminating = 0
    for m in [m for m in objects.snapshot() if m.objects and not m.stale]:
        assert m.frame_id in sent, f"fused frame {m.frame_id} has no detection of its own"
        assert [o.box for o in m.objects] == [tuple(b) for b in sent[m.frame_id]]
        assert m.latency.detection_ms >= DELAY * 100 * 0.9, m.latency
        own = frames[m.seq % SEQ_FRAMES]
        boxes = np.array([o.box for o in m.objects], np.float32)
        others = []
        for k in (m.seq - DELAY, m.seq - 1, m.seq + 1, m.seq + DELAY):
            f = frames[k % SEQ_FRAMES]
            if f is own:
                continue
            est = pipe.estimate(
                pipe.fuse(f.depth_raw, f.depth_scale, None),
                boxes,
                method=m.method,
                shrink=m.shrink,
            )
            others.append(np.where(est.valid, est.depth_m, np.nan))
        for i, (o, t) in enumerate(zip(m.objects, own.truth, strict=True)):
            if t.visible_fraction < 0.5:
                continue
            checked += 1
            assert o.depth_m is not None and abs(o.depth_m - t.depth_m) <= tol(t.depth_m), (
                f"frame {m.seq}: {o.class_name} at {o.depth_m} m, its frame's truth {t.depth_m} m"
            )
            if all(not abs(d[i] - t.depth_m) <= tol(t.depth_m) for d in others):
                discriminating += 1
    assert checked >= 2 * SEQ_FRAMES, checked
    assert discriminating >= 0.8 * checked, (
        f"only {discriminating}/{checked} objects would have a wrong depth in another frame"
    )
