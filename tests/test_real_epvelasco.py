"""The litter frame of EPVelasco/Lidar3D_and_camera (a real VLP-16 + 1280x720 camera).

The calibration is the one in the data's SOURCE.md, written in the project format with
``"lidar_axes": "optical"`` (their convention remaps LiDAR points to ``[-y, -z, x]`` first).
The camera looks about 20 degrees down; the LiDAR, about 1.1 m above the path, reaches the
ground from 3.5 m (its -15 degree beam) onwards, so its points fill the upper half of the
image, the ground with depth growing towards the top.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from wastedepth.calib import R_OPTICAL_FROM_LIDAR
from wastedepth.calib_io import load_calibration
from wastedepth.densify import camera_azimuth_window, densify
from wastedepth.io import read_image_rgb, read_lidar
from wastedepth.projection import lidar_depth_image, project_to_pixels
from wastedepth.sensors import VLP16

K = [[893.509583, 0.0, 632.748104], [0.0, 910.772888, 393.341688], [0.0, 0.0, 1.0]]
R = [
    [0.999478, 0.0301283, 0.0116781],
    [-0.0240397, 0.9348230, -0.3542980],
    [-0.0215914, 0.3538320, 0.9350600],
]
T = [0.0103788, -0.00362065, -0.0790913]


@pytest.fixture(scope="module")
def frame(shared_data, tmp_path_factory):
    d = shared_data / "vlp16_camera_epvelasco"
    path = tmp_path_factory.mktemp("calib") / "epvelasco.json"
    path.write_text(
        json.dumps(
            {
                "format": "wastedepth.calibration/1",
                "camera": {"width": 1280, "height": 720, "K": K},
                "T_cam_lidar": {"rotation": R, "translation": T},
                "lidar_axes": "optical",
            }
        )
    )
    image = read_image_rgb(d / "frame0.jpg")
    calib = load_calibration(path, image_size=(image.shape[1], image.shape[0]))
    scan = read_lidar(d / "1621940222454757.pcd")
    return calib, scan


def test_calibration_composes_the_axis_remap(frame):
    calib, _ = frame
    np.testing.assert_allclose(calib.T_cam_lidar[:3, :3], np.asarray(R) @ R_OPTICAL_FROM_LIDAR)
    np.testing.assert_allclose(calib.T_cam_lidar[:3, 3], T)
    # their formula, uvw = K [R|T] [-y, -z, x, 1], gives the same pixels as ours
    p = np.array([[5.0, 1.0, -1.0], [8.0, -2.0, 0.5]])
    q = np.c_[-p[:, 1], -p[:, 2], p[:, 0]]
    uvw = (np.asarray(K) @ (q @ np.asarray(R).T + T).T).T
    from wastedepth.projection import project_points

    uv, _ = project_points(p, calib)
    np.testing.assert_allclose(uv, uvw[:, :2] / uvw[:, 2:], rtol=1e-12)


def test_about_3000_points_land_in_the_image(frame):
    calib, scan = frame
    flat, z, idx = project_to_pixels(scan.xyz, calib)
    assert 2950 <= len(flat) <= 3050  # SOURCE.md: 2,997 with x > 0 (it truncates, we round)
    assert np.all(scan.xyz[idx, 0] > 0)  # only points in front of the robot
    depth = lidar_depth_image(scan.xyz, calib)
    assert np.count_nonzero(depth) == len(np.unique(flat))
    assert 3.0 < depth[depth > 0].min() and depth.max() < 60


def test_ground_depth_grows_towards_the_top_of_the_image(frame):
    calib, scan = frame
    flat, z, idx = project_to_pixels(scan.xyz, calib)
    rows, p, ring = flat // calib.camera.width, scan.xyz[idx], scan.ring[idx]
    assert rows.max() < calib.camera.height / 2 + 30  # nothing below: ground nearer than 3.5 m
    band_medians = [np.median(z[(rows >= r) & (rows < r + 60)]) for r in range(60, 361, 60)]
    assert np.all(np.diff(band_medians) < 0), band_medians  # deeper higher up
    # rows below 180 see the path: points 0.8 m or more under the LiDAR, the lowest beam lowest
    low = rows >= 180
    assert np.mean(p[low, 2] < -0.8) > 0.9
    assert np.median(rows[ring == 0]) > np.median(rows[ring == 3]) > np.median(rows[ring == 6])


def _path_points(calib, scan) -> np.ndarray:
    """The in-image points of the four lowest beams: the paved path in front of the robot."""
    idx = project_to_pixels(scan.xyz, calib)[2]
    return scan.xyz[idx[scan.ring[idx] <= 3]]


def _ground_plane(points: np.ndarray) -> np.ndarray:
    """Least-squares plane z = a x + b y + c."""
    A = np.c_[points[:, 0], points[:, 1], np.ones(len(points))]
    coef, *_ = np.linalg.lstsq(A, points[:, 2], rcond=None)
    return coef


def _plane_residual(points: np.ndarray, coef: np.ndarray) -> np.ndarray:
    return np.abs(points[:, 2] - np.c_[points[:, 0], points[:, 1], np.ones(len(points))] @ coef)


def _split(calib, scan, **kw):
    """(original, interpolated) points that land in the image, densified in the camera window."""
    win = camera_azimuth_window(calib)
    out = densify(scan, VLP16, 2, azimuth_range_deg=win, **kw)
    n0 = len(densify(scan, VLP16, 1, azimuth_range_deg=win))
    orig, extra = out[:n0], out[n0:]
    return orig[project_to_pixels(orig, calib)[2]], extra[project_to_pixels(extra, calib)[2]]


def test_densify_x2_roughly_doubles_the_points_in_the_image(frame):
    calib, scan = frame
    orig, extra = _split(calib, scan)
    assert len(orig) == len(project_to_pixels(scan.xyz, calib)[0])  # the crop loses nothing
    ratio = (len(orig) + len(extra)) / len(orig)
    assert 1.6 < ratio < 2.05, ratio
    d1 = lidar_depth_image(scan.xyz, calib)
    d2 = lidar_depth_image(densify(scan, VLP16, 2), calib)
    assert 1.6 < np.count_nonzero(d2) / np.count_nonzero(d1) < 2.05


def test_interpolated_ground_stays_on_the_ground(frame):
    calib, scan = frame
    orig, extra = _split(calib, scan)
    path = _path_points(calib, scan)
    coef = _ground_plane(path)
    assert len(path) > 500 and np.median(_plane_residual(path, coef)) < 0.02
    low = extra[extra[:, 2] < -0.8]  # interpolated points on or near the path
    res = _plane_residual(low, coef)
    assert len(low) > 500 and np.median(res) < 0.02 and np.percentile(res, 90) < 0.05


def test_no_interpolated_point_floats_between_object_and_background(frame):
    """A point off the path and farther than 0.3 m + 10% of its range from every measured point
    would be a bridge across a depth discontinuity; the unguarded interpolation makes some."""
    calib, scan = frame
    coef = _ground_plane(_path_points(calib, scan))

    def floating(extra, orig):
        nearest = np.sqrt(((extra[:, None, :] - orig[None, :, :]) ** 2).sum(-1)).min(axis=1)
        r = np.linalg.norm(extra, axis=1)
        return np.count_nonzero((nearest > 0.3 + 0.1 * r) & (_plane_residual(extra, coef) > 0.1))

    orig, extra = _split(calib, scan)
    assert floating(extra, orig) == 0
    orig, naive = _split(calib, scan, max_range_jump_rel=1e9)
    assert floating(naive, orig) >= 10


def test_litter_between_two_rings_gets_no_depth_not_the_grounds(frame):
    """Issue 22: the can (9x11 px at ~11 m) and the white carton get no LiDAR return, the beams
    passing above and below them; densified x8, their boxes fill with the ground's chord
    between those returns, which segment3d once read as their depth (the can 10.14 m). Now
    they have none, with the reason; the juice and brown cartons, which returns do reach,
    keep the depth of those returns."""
    from wastedepth.estimate import RobustParams, Status, estimate_depths
    from wastedepth.eval.real.lidar_rings import lidar_model_from_scan
    from wastedepth.eval.real.litter import LITTER_BOXES
    from wastedepth.fusion import FusionConfig
    from wastedepth.pipeline import DepthPipeline

    calib, scan = frame
    model = lidar_model_from_scan(scan, "VLP-16 (rings by elevation)")
    boxes = np.array([b["xyxy"] for b in LITTER_BOXES], float)
    labels = [b["label"] for b in LITTER_BOXES]
    can, white = labels.index("can"), labels.index("carton (white)")

    def read(factor, params=None):
        fused = DepthPipeline(calib, model, FusionConfig(densify_factor=factor)).fuse(
            None, 0.001, scan
        )
        est = estimate_depths(fused, boxes, calib.camera, shrink=0.0, params=params)
        return fused.copy(), est

    raw = read(1)[1]
    assert not raw.valid[can] and not raw.valid[white]  # no return on them
    fused, est = read(8)
    for k in (can, white):
        x0, y0, x1, y1 = est.region_xyxy[k]
        has = fused.depth_m[y0:y1, x0:x1] > 0
        assert has.sum() >= 9 and fused.interpolated[y0:y1, x0:x1][has].all()  # only densified
        assert est.status[k] == Status.GROUND_ONLY and np.isnan(est.depth_m[k])
    for k in set(range(len(boxes))) - {can, white}:  # the items a return reaches
        assert est.valid[k] and abs(est.depth_m[k] - raw.depth_m[k]) < 0.05, labels[k]
    old = read(8, RobustParams(seg_keep_interp_ground=True))[1]  # the rule off
    assert old.valid[can] and abs(old.depth_m[can] - 10.14) < 0.05
