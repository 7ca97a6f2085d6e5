"""A RealSense recording through the real services: ingest (``--realsense FILE``) and fusion.

The recording is written here with pyrealsense2's software device from the real D435 frame
(see ``test_realsense.py``). Ingest plays it in a loop; the test checks that the camera frame
and the calibration ingest publishes equal the source files, then acts as the detector: it
publishes two boxes (the carton and the mallet of the frame) on the frames it hears, and
fusion's depths of those boxes must equal ``wastedepth fuse`` on rgb.png, depth.png and
realsense_intrinsic.json within 1 mm: the camera path, exactly. A second test runs the bundled
detector too, which has seen real litter photos: it must find the carton.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from factories import detections_message
from harness import Collector, Pipeline, wait_for
from test_realsense import FRAME_DIR, T0_MS, Frame, load_real_frame, write_recording
from wastedepth.schemas import keys
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    ObjectDepthsMsg,
    ServiceStatus,
)

from wastedepth.boxes import box_iou

pytestmark = pytest.mark.timeout(240)
ROBOT = "rs"
BOXES = [[290, 240, 600, 425], [338, 368, 478, 455]]  # carton, mallet (as in test_cli_fuse)


@pytest.fixture(scope="module")
def real(shared_data):
    return load_real_frame(shared_data)


def fuse_depths(shared_data) -> list[float | None]:
    d = shared_data / FRAME_DIR
    boxes = [{"xyxy": b, "label": f"box {i}"} for i, b in enumerate(BOXES)]
    cmd = [sys.executable, "-m", "wastedepth", "fuse", "--image", str(d / "rgb.png")]
    cmd += ["--depth", str(d / "depth.png"), "--depth-scale", "0.001"]
    cmd += ["--calib", str(d / "realsense_intrinsic.json"), "--boxes", json.dumps(boxes)]
    p = subprocess.run([*cmd, "--json"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return [r["depth_m"] for r in json.loads(p.stdout)]


def test_recording_through_ingest_and_fusion_gives_the_depths_of_fuse(tmp_path, real, shared_data):
    rgb, depth, cam = real
    # Frame 3 was dropped by the camera: ingest's status counts it, once per pass of the loop.
    frames = [Frame(n, T0_MS + 66.7 * (n - 1), rgb, depth) for n in (1, 2, 4)]
    rec = write_recording(tmp_path / "d435.db3", frames, cam)
    expected = fuse_depths(shared_data)
    assert all(d is not None and 0.3 < d < 1.6 for d in expected), expected

    p = Pipeline(tmp_path)
    try:
        heard = Collector(p.client, keys.camera_frame(ROBOT), CameraFrame)
        calib = Collector(p.client, keys.camera_calibration(ROBOT), CameraCalibration)
        objects = Collector(p.client, keys.objects(ROBOT), ObjectDepthsMsg)
        status = Collector(p.client, keys.status(ROBOT, "ingest"), ServiceStatus)
        p.start("fusion", ROBOT)
        p.start("ingest", ROBOT, "--realsense", rec, "--loop", "--frame-rgb")

        first = wait_for(heard.snapshot, 90, "camera frames from ingest", p.logs)[0]
        np.testing.assert_array_equal(first.rgb.to_numpy(), rgb)
        np.testing.assert_array_equal(first.depth.to_numpy(), depth)
        assert first.depth_scale_m == pytest.approx(0.001, rel=1e-6)
        c = wait_for(calib.snapshot, 30, "the calibration from ingest", p.logs)[0]
        assert (c.width, c.height) == (640, 480) and c.dist == []
        np.testing.assert_array_equal(np.array(c.K), cam.K)

        pub = p.client.publisher(keys.detections(ROBOT, "gt"))
        answered: set[str] = set()

        def fused():
            for f in heard.snapshot()[-3:]:
                if f.frame_id not in answered:
                    answered.add(f.frame_id)
                    det = detections_message(
                        f.frame_id, f.stamp_ns, BOXES, robot=ROBOT, seq=f.seq, detector_id="gt"
                    )
                    pub.put(det)
            return [m for m in objects.snapshot() if m.objects and not m.stale]

        msg = wait_for(fused, 90, "objects from fusion", p.logs, period=0.1)[0]
        drops = wait_for(
            lambda: [
                d for s in status.snapshot() if (d := s.counters.get("realsense.frames_dropped"))
            ],
            30,
            "realsense.frames_dropped in ingest's status",
            p.logs,
        )
    finally:
        p.close()
    assert msg.camera_depth and not msg.lidar
    got = [o.depth_m for o in sorted(msg.objects, key=lambda o: o.id)]
    assert len(got) == 2 and all(g is not None for g in got), msg.objects
    for g, e in zip(got, expected, strict=True):
        assert abs(g - e) <= 1e-3, (got, expected)
    assert [list(o.box) for o in sorted(msg.objects, key=lambda o: o.id)] == BOXES
    assert drops == sorted(drops) and drops[0] >= 1  # one per pass: it grows with the loop
    last = status.snapshot()[-1].counters
    for name in ("out_of_order", "depth_unmatched", "frames_overrun", "decode_errors"):
        assert last[f"realsense.{name}"] == 0, last
    assert last["realsense.depth_frames_dropped"] >= 1  # the depth stream lost frame 3 too


@pytest.mark.parametrize(
    "command, flags, line",
    [
        (["serve", "ingest"], ["--realsense"], "realsense: no camera connected; connected: none"),
        (
            ["serve", "ingest"],
            ["--realsense", "838212070123"],
            "realsense: no camera with serial 838212070123; connected: none",
        ),
        (["up"], ["--realsense", "{junk}"], "{junk}: not a RealSense recording the SDK can read ("),
    ],
)
def test_a_missing_camera_or_a_bad_recording_is_one_line_and_exit_2(tmp_path, command, flags, line):
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a recording " * 64)
    flags = [f.format(junk=junk) for f in flags]
    cmd = [sys.executable, "-m", "wastedepth", *command, "--robot", ROBOT, *flags]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, (p.stdout, p.stderr)
    (err,) = p.stderr.strip().splitlines()  # one line, before any service starts
    assert err.startswith(f"wastedepth {command[0]}: error: {line.format(junk=junk)}"), err


def test_the_bundled_detector_finds_the_carton_of_a_real_recording(tmp_path, real):
    """The whole chain on a real frame with waste in it: a RealSense recording of the D435
    frame (a tissue box, i.e. a carton, on carpet) through ingest, the bundled detector and
    fusion; an object must cover the carton, with its depth from the camera."""
    rgb, depth, cam = real
    rec = write_recording(tmp_path / "d435.db3", [Frame(n, T0_MS + 66.7 * (n - 1), rgb, depth)
                                                  for n in (1, 2, 3)], cam)  # fmt: skip
    p = Pipeline(tmp_path)
    try:
        objects = Collector(p.client, keys.objects(ROBOT), ObjectDepthsMsg)
        p.start("fusion", ROBOT)
        p.start("detector", ROBOT, "--threads", "1")
        p.start("ingest", ROBOT, "--realsense", rec, "--loop")

        def carton():
            for m in objects.snapshot()[-5:]:
                for o in m.objects:
                    # measured 0.55: the box also takes in the mallet in front of the carton
                    if box_iou(np.array([o.box]), np.array([BOXES[0]]))[0, 0] >= 0.4:
                        return o
            return None

        o = wait_for(carton, 120, "an object on the carton from the bundled detector", p.logs)
    finally:
        p.close()
    assert o.depth_m is not None and 0.4 < o.depth_m < 1.6, o
