"""Bags through the services: ``serve ingest --bag`` (and ``up --bag``) with fusion as real
processes on loopback Zenoh; the test stands in for the detector, answering every frame ingest
publishes with fixed boxes (detector id ``gt``), so the depths depend on the bag alone.

Each depth must equal what ``wastedepth fuse`` gives on the original files with the same boxes,
within 1 mm: the KITTI frame (camera + LiDAR, ROS 1 bag, calibration from CameraInfo and
/tf_static), the RealSense frame (colour + aligned depth, ROS 2 sqlite3, CameraInfo) and the
real VLP-16 + camera litter frame (ROS 2 mcap; no calibration in the bag, ``--calib`` fills in),
the last also through ``wastedepth up --bag``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
from factories import detections_message
from harness import Collector, Pipeline, free_port, interrupt, wait_for
from test_bag import T0, kitti_messages, load_kitti, realsense_messages, write_bag
from test_real_epvelasco import K as EPV_K
from test_real_epvelasco import R as EPV_R
from test_real_epvelasco import T as EPV_T
from test_rosmsg import FLOAT32, ROS2, UINT16, cloud_msg, compressed_msg
from wastedepth.schemas import keys
from wastedepth.schemas.messages import CameraFrame, ObjectDepthsMsg

from wastedepth.eval.real.litter import LITTER_BOXES
from wastedepth.io import read_pcd
from wastedepth.transport import Transport, make_config

pytestmark = pytest.mark.timeout(240)
KITTI_BOXES = [[614, 181, 727, 284], [300, 170, 420, 230], [900, 150, 1100, 300]]
REALSENSE_BOXES = [[250, 200, 420, 380], [60, 300, 220, 460], [400, 60, 560, 200]]
EPV_BOXES = [list(b["xyxy"]) for b in LITTER_BOXES]
# the litter frame's cloud: x, y, z, intensity, ring, time, out of the PCD's order
EPV_LAYOUT = (("time", FLOAT32), ("ring", UINT16), ("z", FLOAT32), ("intensity", FLOAT32),
              ("y", FLOAT32), ("x", FLOAT32))  # fmt: skip


def fuse_cli(*args: str) -> list[dict]:
    """``wastedepth fuse ... --json`` as a user runs it."""
    out = subprocess.run(
        [sys.executable, "-m", "wastedepth", "fuse", *args, "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


class BoxDetector:
    """Answers each frame on the robot's ``camera/rgb`` with ``boxes`` as detector ``gt``."""

    def __init__(self, client, robot: str, boxes, size: tuple[int, int]):
        self.robot, self.boxes, self.size = robot, boxes, size
        self.frames = Collector(client, keys.camera_rgb(robot), CameraFrame)
        self.objects = Collector(client, keys.objects(robot), ObjectDepthsMsg)
        self.pub = client.publisher(keys.detections(robot, "gt"))
        self.answered: set[str] = set()

    def answer(self) -> None:
        for f in self.frames.snapshot():
            if f.frame_id not in self.answered:
                self.answered.add(f.frame_id)
                self.pub.put(detections_message(
                    f.frame_id, f.stamp_ns, self.boxes, robot=self.robot, seq=f.seq,
                    detector_id="gt", size=self.size))  # fmt: skip

    def results(self, lidar: bool) -> list[ObjectDepthsMsg]:
        """Fused (not stale) results for our boxes, LiDAR-backed when ``lidar``."""
        self.answer()
        return [
            m for m in self.objects.snapshot()
            if not m.stale and m.detector_id == "gt" and len(m.objects) == len(self.boxes)
            and m.lidar == lidar
        ]  # fmt: skip


def _two(results: list) -> list | None:
    """``results`` once two frames are in (a second pass of the loop has been fused too)."""
    return results if len(results) >= 2 else None


def _check_depths(results: list[ObjectDepthsMsg], want: list[dict], boxes) -> None:
    assert any(w["depth_m"] is not None for w in want), want  # the check means something
    worst = 0.0
    for msg in results:
        got = {tuple(o.box): o.depth_m for o in msg.objects}
        for box, w in zip(boxes, want, strict=True):
            d = got[tuple(float(v) for v in box)]
            if w["depth_m"] is None:
                assert d is None, (box, d)
            else:
                assert d is not None and abs(d - w["depth_m"]) <= 1e-3, (box, d, w["depth_m"])
                worst = max(worst, abs(d - w["depth_m"]))
    print(f"fuse depths {[w['depth_m'] for w in want]}; worst difference {worst * 1e3:.4f} mm")


def _run_ingest(tmp_path, robot, bag, boxes, size, *, lidar, ingest_args=(), fusion_args=()):
    p = Pipeline(tmp_path)
    try:
        det = BoxDetector(p.client, robot, boxes, size)
        p.start("fusion", robot, *fusion_args)
        p.start("ingest", robot, "--bag", str(bag), "--loop", *ingest_args)
        return wait_for(lambda: _two(det.results(lidar)), 150, f"fused {robot} frames", p.logs)
    finally:
        p.close()


# --------------------------------------------------------------------------------------------


def test_kitti_ros1_bag_through_the_services_equals_fuse(tmp_path, shared_data):
    kitti = load_kitti(shared_data)
    path = write_bag(tmp_path / "kitti", "ros1", kitti_messages("ros1", kitti)[:4])  # frame 0
    d = shared_data / "kitti_object_samples/training"
    boxes = json.dumps([{"xyxy": b} for b in KITTI_BOXES])
    want = fuse_cli("--image", str(d / "image_2/000003.png"), "--lidar",
                    str(d / "velodyne/000003.bin"), "--calib", str(d / "calib/000003.txt"),
                    "--densify", "1", "--boxes", boxes)  # fmt: skip
    # KITTI's HDL-64 scan has no ring field: densification would need its beam model, so both
    # sides fuse the points as they are (--densify 1)
    results = _run_ingest(tmp_path, "kitti", path, KITTI_BOXES, (1242, 375), lidar=True,
                          fusion_args=("--densify", "1"))  # fmt: skip
    _check_depths(results, want, KITTI_BOXES)


def test_realsense_sqlite3_bag_through_the_services_equals_fuse(tmp_path, shared_data):
    from wastedepth.calib_io import load_intrinsics
    from wastedepth.io import read_depth, read_image_rgb

    d = shared_data / "rgbd_realsense_6dposeannotator"
    frame = (read_image_rgb(d / "rgb.png"), read_depth(d / "depth.png", 0.001)[0],
             load_intrinsics(d / "realsense_intrinsic.json"))  # fmt: skip
    path = write_bag(tmp_path / "rs", "sqlite3", realsense_messages("sqlite3", frame, n=1))
    want = fuse_cli("--image", str(d / "rgb.png"), "--depth", str(d / "depth.png"), "--calib",
                    str(d / "realsense_intrinsic.json"),
                    "--boxes", json.dumps([{"xyxy": b} for b in REALSENSE_BOXES]))  # fmt: skip
    results = _run_ingest(tmp_path, "rs", path, REALSENSE_BOXES, (640, 480), lidar=False)
    assert all(m.camera_depth for m in results)
    _check_depths(results, want, REALSENSE_BOXES)


# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def epvelasco(shared_data, tmp_path_factory):
    # ingest computes the cut azimuth from --calib with wastedepth.sources.velodyne_packets (the
    # velodyne branch)
    pytest.importorskip("wastedepth.sources.velodyne_packets")
    """The litter frame in a ROS 2 mcap bag (the original JPEG bytes as a CompressedImage, the
    PCD as a PointCloud2 in another field order; three frames 0.3 s apart), its calibration
    file, and ``fuse`` on the original files with the litter boxes."""
    d = shared_data / "vlp16_camera_epvelasco"
    tmp = tmp_path_factory.mktemp("epv")
    calib = tmp / "epvelasco.json"
    calib.write_text(json.dumps({
        "format": "wastedepth.calibration/1",
        "camera": {"width": 1280, "height": 720, "K": EPV_K},
        "T_cam_lidar": {"rotation": EPV_R, "translation": EPV_T},
        "lidar_axes": "optical",
    }))  # fmt: skip
    jpg = (d / "frame0.jpg").read_bytes()
    scan = read_pcd(d / "1621940222454757.pcd")
    msgs = []
    for i in range(3):
        s = T0 + i * 300_000_000
        image = compressed_msg(ROS2, jpg, "bgr8; jpeg compressed bgr8", s, "camera")
        cloud = cloud_msg(ROS2, scan, EPV_LAYOUT, s + 20_000_000)
        msgs += [("/camera/image_raw/compressed", s, image), ("/velodyne_points", s + 1, cloud)]
    bag = write_bag(tmp / "litter", "mcap", msgs)
    boxes = json.dumps([{"xyxy": b} for b in EPV_BOXES])
    want = fuse_cli("--image", str(d / "frame0.jpg"), "--lidar", str(d / "1621940222454757.pcd"),
                    "--calib", str(calib), "--boxes", boxes)  # fmt: skip
    # the original image decodes to the same pixels from the bag
    assert np.array_equal(
        cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1],
        cv2.cvtColor(cv2.imread(str(d / "frame0.jpg")), cv2.COLOR_BGR2RGB),
    )
    return bag, calib, want


def test_litter_frame_mcap_bag_through_serve_ingest_equals_fuse(tmp_path, epvelasco):
    bag, calib, want = epvelasco
    # the litter a LiDAR return reaches: the can and the white carton lie between two rings
    # (only interpolated ground in their boxes: no depth, issue 22)
    assert sum(w["depth_m"] is not None for w in want) == 2
    results = _run_ingest(tmp_path, "epv", bag, EPV_BOXES, (1280, 720), lidar=True,
                          ingest_args=("--calib", str(calib)))  # fmt: skip
    _check_depths(results, want, EPV_BOXES)


def test_litter_frame_through_up_bag_equals_fuse(tmp_path, epvelasco):
    bag, calib, want = epvelasco
    port = free_port()
    # --no-standby: spares are test_supervise's; here they would only take CPU.
    argv = [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--robot", "upbag",
            "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(tmp_path),
            "--detector-args", "--threads 1", "--fusion-args", "--detectors gt",
            "--bag", str(bag), "--calib", str(calib), "--loop",
            "--no-standby"]  # fmt: skip
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT,
                              env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    client = None
    try:
        client = Transport.open(
            make_config(connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
        )
        det = BoxDetector(client, "upbag", EPV_BOXES, (1280, 720))
        results = wait_for(lambda: _two(det.results(True)), 180, "fused frames from up",
                           lambda: log.read_text(errors="replace")[-3000:])  # fmt: skip
        _check_depths(results, want, EPV_BOXES)
    finally:
        if client is not None:
            client.close()
        interrupt(up)


# --------------------------------------------------------------------------------------------


def test_bad_bags_stop_serve_ingest_and_up_with_one_line_and_exit_2(tmp_path, shared_data):
    """Before any service starts: a missing topic, a PointCloud2 without x, a damaged file."""
    kitti = load_kitti(shared_data)
    good = write_bag(tmp_path / "good", "ros1", kitti_messages("ros1", kitti)[:4])
    no_x = (("intensity", FLOAT32), ("z", FLOAT32), ("y", FLOAT32))
    nox = write_bag(tmp_path / "nox", "sqlite3", kitti_messages("sqlite3", kitti, layout=no_x)[:4])
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    cases = [
        (["--bag", str(good), "--rgb-topic", "/camera/color/image_raw"],
         f"{good}: no topic /camera/color/image_raw"),
        (["--bag", str(nox)], f"{nox}: /kitti/velodyne_points: PointCloud2 has no x field"),
        (["--bag", str(damaged)], f"{damaged}: not a readable ROS bag"),
    ]  # fmt: skip
    up = ["up", "--no-tty", "--listen", f"tcp/127.0.0.1:{free_port()}"]
    for command in (["serve", "ingest"], up):
        for flags, line in cases:
            out = subprocess.run(
                [sys.executable, "-m", "wastedepth", *command, *flags],
                capture_output=True, text=True, timeout=120, cwd=tmp_path,
            )  # fmt: skip
            err = out.stderr.strip().splitlines()
            assert out.returncode == 2 and len(err) == 1 and line in err[0], (command, out)
