"""`wastedepth fuse` on real frames: KITTI (image + 64-beam scan + calib) and a RealSense RGB-D
frame (camera only). The runs that write overlays go through a subprocess, as a user runs the
command; the checks of boxes, methods and errors call the same ``cli.main`` in this process
(``harness.cli``), without an interpreter's start-up each."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from harness import cli

from wastedepth.estimate import DEFAULT_METHOD


def fuse(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "wastedepth", "fuse", *args],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=120,
    )


def fuse_here(*args: str, stdin: str = "") -> subprocess.CompletedProcess:
    """``wastedepth fuse ARGS`` in this process."""
    return cli("fuse", *args, stdin=stdin)


def kitti_cars(root, frame: str) -> list[tuple[list[float], float]]:
    """(box xyxy, label depth z) of the labelled Cars of a KITTI frame."""
    out = []
    for line in (root / "label_2" / f"{frame}.txt").read_text().splitlines():
        f = line.split()
        if f[0] == "Car":
            out.append(([float(v) for v in f[4:8]], float(f[13])))
    return out


def _kitti_inputs(root, frame: str) -> list[str]:
    """``--image --lidar --calib`` of one KITTI object frame."""
    return [
        "--image",
        str(root / "image_2" / f"{frame}.png"),
        "--lidar",
        str(root / "velodyne" / f"{frame}.bin"),
        "--calib",
        str(root / "calib" / f"{frame}.txt"),
    ]


@pytest.fixture(scope="module")
def kitti(shared_data):
    root = shared_data / "kitti_object_samples" / "training"
    frame = "000004"
    cars = kitti_cars(root, frame)
    assert len(cars) == 2
    return root, frame, cars


def test_kitti_json_in_order_with_null_for_no_data(kitti, tmp_path):
    root, frame, cars = kitti
    boxes = [
        {"xyxy": cars[0][0], "label": "car A"},
        {"xyxy": [0, 0, 40, 30], "label": "sky"},
        {"xyxy": cars[1][0], "label": "car B"},
    ]
    overlay = tmp_path / "overlay.png"
    sources = tmp_path / "sources.png"
    p = fuse(
        *_kitti_inputs(root, frame),
        "--boxes",
        json.dumps(boxes),
        "--json",
        "--overlay",
        str(overlay),
        "--sources",
        str(sources),
    )
    assert p.returncode == 0, p.stderr
    recs = json.loads(p.stdout)
    assert [r["label"] for r in recs] == ["car A", "sky", "car B"]
    assert recs[1]["depth_m"] is None and recs[1]["valid"] is False and recs[1]["xyz_m"] is None
    assert recs[1]["reason"] == "no depth data in the region"
    assert recs[1]["occluded"] is None and recs[1]["confidence"] is None
    for rec, (_, z_label) in zip((recs[0], recs[2]), cars, strict=True):
        # The label's z is the 3D box centre; the visible surface lies up to a half car in front.
        assert z_label - 2.5 < rec["depth_m"] < z_label + 0.3
        assert rec["frac_lidar"] == 1.0 and rec["frac_camera"] == 0.0
        assert rec["n_points"] >= 5 and rec["method"] == DEFAULT_METHOD
        assert 0 <= rec["occluded"] <= 1 and 0 <= rec["confidence"] <= 1
        assert len(rec["xyz_m"]) == 3 and rec["xyz_m"][2] == pytest.approx(rec["depth_m"])
    # KITTI's scan has no ring field: the beams were inferred, and the user was told.
    assert "no ring field" in p.stderr
    assert "looks like a 64-beam scan" in p.stderr  # an HDL-64E, whatever the peak count
    img = cv2.imread(str(overlay))
    assert img is not None and img.shape == (375, 1242, 3)
    assert cv2.imread(str(sources)).shape == (375, 1242, 3)


def test_kitti_methods_boxes_from_stdin_and_file(kitti, tmp_path):
    root, frame, cars = kitti
    boxes = json.dumps([{"xyxy": b, "label": "car"} for b, _ in cars])
    args = [*_kitti_inputs(root, frame), "--lidar-model", "auto"]
    a = fuse_here(
        *args, "--json", "--boxes", "-", "--method", "median", "--densify", "1", stdin=boxes
    )
    f = tmp_path / "boxes.json"
    f.write_text(boxes)
    b = fuse_here(*args, "--json", "--boxes", str(f), "--method", "median", "--densify", "1")
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    assert json.loads(a.stdout) == json.loads(b.stdout)
    assert all(r["method"] == "median" for r in json.loads(a.stdout))
    # the table form names every box
    t = fuse_here(*args, "--boxes", boxes)
    assert t.returncode == 0 and t.stdout.count(" car ") == 2


def test_realsense_camera_only(shared_data, tmp_path):
    d = shared_data / "rgbd_realsense_6dposeannotator"
    boxes = [
        {"xyxy": [290, 240, 600, 425], "label": "carton"},
        {"xyxy": [338, 368, 478, 455], "label": "mallet"},
    ]
    overlay = tmp_path / "rs.png"
    p = fuse(
        "--image",
        str(d / "rgb.png"),
        "--depth",
        str(d / "depth.png"),
        "--depth-scale",
        "0.001",
        "--calib",
        str(d / "realsense_intrinsic.json"),
        "--boxes",
        json.dumps(boxes),
        "--json",
        "--overlay",
        str(overlay),
    )
    assert p.returncode == 0, p.stderr
    recs = json.loads(p.stdout)
    raw = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED)
    for rec, box in zip(recs, boxes, strict=True):
        x0, y0, x1, y1 = box["xyxy"]
        crop = raw[y0:y1, x0:x1].astype(float) * 0.001
        lo, hi = np.percentile(crop[crop > 0], [1, 99])
        assert lo <= rec["depth_m"] <= hi and 0.3 < rec["depth_m"] < 1.6
        assert rec["frac_camera"] == 1.0 and rec["frac_lidar"] == 0.0
    assert (
        recs[1]["depth_m"] > recs[0]["depth_m"] - 0.05
    )  # the mallet head lies in front of the carton's foot
    assert cv2.imread(str(overlay)).shape == (480, 640, 3)


def test_errors_are_clear(shared_data, tmp_path):
    d = shared_data / "rgbd_realsense_6dposeannotator"
    base = ["--image", str(d / "rgb.png"), "--calib", str(d / "realsense_intrinsic.json")]
    p = fuse_here(*base, "--boxes", '[{"xyxy": [1, 2, 3]}]')
    assert p.returncode == 2 and "entry 0" in p.stderr
    p = fuse_here(*base, "--boxes", "not json")
    assert p.returncode == 2 and "neither JSON nor a readable file" in p.stderr
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint16))
    p = fuse_here(*base, "--depth", str(small), "--boxes", "[]")
    assert p.returncode == 2 and "320x240" in p.stderr and "640x480" in p.stderr
    p = fuse_here(*base, "--boxes", '[{"xyxy": [NaN, 0, 10, 10]}]')
    assert p.returncode == 2 and "non-finite" in p.stderr


@pytest.mark.parametrize(
    "boxes, words",
    [
        ('[{"xyxy": [412, 220, 400, 330], "label": "bottle"}]', "corners in the wrong order"),
        ('[{"xyxy": [10, 50, 20, 40]}]', "expected x1 <= x2 and y1 <= y2"),
        ('[{"xyxy": [1, 2, 30, 40], "lable": "bottle"}]', "unknown key(s) 'lable'"),
    ],
)
def test_bad_boxes_are_refused_before_any_file_is_read(tmp_path, boxes, words):
    # The image does not even exist: the boxes are checked first, one line, exit 2.
    p = fuse_here("--image", str(tmp_path / "no.png"), "--calib", "x.json", "--boxes", boxes)
    assert p.returncode == 2 and words in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_what_detect_json_prints_is_accepted_as_boxes(shared_data):
    d = shared_data / "rgbd_realsense_6dposeannotator"
    boxes = '[{"xyxy": [1, 2, 30, 40], "score": 0.9, "class_id": 0, "label": "a", "id": 3}]'
    p = fuse_here("--image", str(d / "rgb.png"), "--calib", str(d / "realsense_intrinsic.json"),
             "--boxes", boxes, "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda t: t.mkdir(), "is a folder"),
        (lambda t: t.write_bytes(bytes(19)), "19 bytes is not a whole number"),
    ],
)
def test_bad_lidar_files_are_named(shared_data, tmp_path, make, words):
    d = shared_data / "kitti_object_samples/training"
    lidar = tmp_path / "scan.bin"
    make(lidar)
    p = fuse_here("--image", str(d / "image_2/000003.png"), "--calib", str(d / "calib/000003.txt"),
             "--lidar", str(lidar))  # fmt: skip
    assert p.returncode == 2 and str(lidar) in p.stderr and words in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_a_folder_as_image_is_called_a_folder(tmp_path):
    p = fuse_here("--image", str(tmp_path), "--calib", "x.json")
    assert p.returncode == 2 and "is a folder" in p.stderr and "not found" not in p.stderr
