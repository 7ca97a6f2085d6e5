"""Real KITTI frames: projected LiDAR lands where the camera sees it.

For labelled cars the check is the one of the issue: the median projected LiDAR depth inside
the 2D box shrunk by 40% about its centre (the central 60% of width and height). Label ``z``
is the centre of the car's 3D box, while the LiDAR sees the near surface, so for close cars
seen end-on the two differ by about half the car's length (000003: 1.8 m, 000134: 2.0 m),
and a 58 m car hit by 4 points is off by 1.65 m. The test therefore compares with the depth
of the car's own surface, the median camera Z of the LiDAR points inside the labelled 3D box
(the ground truth issue 5 suggests), within 1.5 m, and checks that the estimate lies within
1.5 m of the span between the box's nearest corner and its centre.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wastedepth.calib_io import load_calibration
from wastedepth.io import read_image_rgb, read_kitti_bin
from wastedepth.projection import lidar_depth_image, transform_points

FRAMES = [f"training/{i:06d}" for i in range(1, 6)] + ["pointpillars_demo_000134"]


def _files(root: Path, frame: str) -> tuple[Path, Path, Path, Path]:
    if frame.startswith("training/"):
        i = frame.split("/")[1]
        t = root / "training"
        return (
            t / f"calib/{i}.txt",
            t / f"velodyne/{i}.bin",
            t / f"image_2/{i}.png",
            t / f"label_2/{i}.txt",
        )
    d = root / frame
    return d / "000134.txt", d / "000134.bin", d / "000134.png", d / "000134_gt.txt"


def _labels(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        f = line.split()
        if f and f[0] != "DontCare":
            v = list(map(float, f[1:]))
            out.append({"type": f[0], "box": v[3:7], "hwl": v[7:10], "loc": v[10:13], "ry": v[13]})
    return out


def _in_3d_box(p_cam: np.ndarray, lab: dict) -> np.ndarray:
    """Points (camera-2 frame ~ rectified frame) inside the label's 3D box."""
    h, w, length = lab["hwl"]
    d = p_cam - np.asarray(lab["loc"])
    c, s = np.cos(lab["ry"]), np.sin(lab["ry"])
    x = c * d[:, 0] - s * d[:, 2]  # rotate by -ry about the camera y axis
    z = s * d[:, 0] + c * d[:, 2]
    return (np.abs(x) <= length / 2) & (np.abs(z) <= w / 2) & (d[:, 1] <= 0) & (d[:, 1] >= -h)


def _box_corners_z(lab: dict) -> np.ndarray:
    h, w, length = lab["hwl"]
    c, s = np.cos(lab["ry"]), np.sin(lab["ry"])
    xs, zs = np.array([1, 1, -1, -1]) * length / 2, np.array([1, -1, 1, -1]) * w / 2
    return lab["loc"][2] - s * xs + c * zs


@pytest.fixture(scope="module")
def kitti(shared_data):
    return shared_data / "kitti_object_samples"


@pytest.mark.parametrize("frame", FRAMES)
def test_projected_lidar_matches_labelled_cars(kitti, frame):
    calib_p, bin_p, img_p, lab_p = _files(kitti, frame)
    img = read_image_rgb(img_p)
    h, w = img.shape[:2]
    calib = load_calibration(calib_p, image_size=(w, h))
    scan = read_kitti_bin(bin_p)
    depth = lidar_depth_image(scan.xyz, calib)
    n = np.count_nonzero(depth)
    assert 15_000 < n < 21_000, n  # SOURCE.md: 18k-20k in-image points per scan
    p_cam = transform_points(calib.T_cam_lidar, scan.xyz.astype(np.float64))
    cars = [lab for lab in _labels(lab_p) if lab["type"] == "Car"]  # 000005 has none
    for lab in cars:
        x1, y1, x2, y2 = lab["box"]
        cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, 0.3 * (x2 - x1), 0.3 * (y2 - y1)
        roi = depth[
            max(int(round(cy - hh)), 0) : int(round(cy + hh)),
            max(int(round(cx - hw)), 0) : int(round(cx + hw)),
        ]
        vals = roi[roi > 0]
        assert len(vals) >= 3, (frame, lab)
        est = float(np.median(vals))
        inside = _in_3d_box(p_cam, lab)
        assert inside.sum() >= 3
        truth = float(np.median(p_cam[inside, 2]))
        assert abs(est - truth) < 1.5, (frame, lab, est, truth)
        # and against the label itself: between the box's nearest corner and its centre
        z_near = _box_corners_z(lab).min()
        assert z_near - 1.5 <= est <= lab["loc"][2] + 1.5, (frame, est, z_near, lab["loc"][2])


def test_every_labelled_car_is_checked(kitti):
    n = sum(lab["type"] == "Car" for f in FRAMES for lab in _labels(_files(kitti, f)[3]))
    assert n == 8


def test_reduced_scan_and_other_calibration(kitti):
    """000134: a camera-frustum-only scan, a different calibration (fx 707) and image size."""
    calib_p, bin_p, img_p, _ = _files(kitti, "pointpillars_demo_000134")
    img = read_image_rgb(img_p)
    assert img.shape == (370, 1224, 3)
    calib = load_calibration(calib_p, image_size=(1224, 370))
    assert calib.camera.fx == pytest.approx(707.0493)
    scan = read_kitti_bin(bin_p)
    depth = lidar_depth_image(scan.xyz, calib)
    # nearly every point of a frustum-cropped scan lands in the image
    assert np.count_nonzero(depth) > 0.85 * len(scan)
