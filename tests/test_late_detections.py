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
from wastedepth.schemas.messages import ObjectDepths, ServiceStatus

pytestmark = pytest.mark.timeout(180)

DELAY = 4


def _recompute(sim, pipe, seq: int, lidar_seq, msg: ObjectDepths) -> np.ndarray:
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
        objects = Collector(p.client, keys.objects("late"), ObjectDepths)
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
        wait_for(lambda: status.snapshot(), 5, "fusion status")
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
