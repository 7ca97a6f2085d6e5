"""Densification between beams: the range image, interpolation on surfaces, no bridging of
depth discontinuities, ring conventions, azimuth crop, degenerate scans."""

from __future__ import annotations

import numpy as np
import pytest
from factories import Box, Scene, make_calibration, small_lidar, synthetic_scan

from wastedepth.densify import camera_azimuth_window, densify, interpolate_beams, range_image
from wastedepth.errors import InputError
from wastedepth.projection import lidar_depth_image
from wastedepth.sensors import VLP16
from wastedepth.types import LidarScan

GROUND = Scene(sensor_height_m=1.0)
BOX = Box(lo=(4.0, -1.0, -1.0), hi=(5.0, 1.0, 0.3))
CLUTTER = Scene(sensor_height_m=1.0, wall_x_m=10.0, boxes=(BOX,))


def _interpolated(scan, model=VLP16, **kw):
    out = densify(scan, model, **kw)
    n0 = np.count_nonzero(np.isfinite(scan.xyz).all(axis=1))
    return out[:n0], out[n0:]


def _distance_to_clutter(p: np.ndarray) -> np.ndarray:
    """Distance of points to the nearest surface of CLUTTER (ground, wall, box)."""
    ground = np.abs(p[:, 2] + 1.0)
    wall = np.abs(p[:, 0] - 10.0)
    lo, hi = np.array(BOX.lo), np.array(BOX.hi)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0), axis=1)
    inside = np.min(np.minimum(p - lo, hi - p), axis=1)
    box = np.where(outside > 0, outside, np.abs(inside))
    return np.minimum(np.minimum(ground, wall), box)


def test_range_image_layout():
    scan = synthetic_scan(VLP16, GROUND)
    ri = range_image(scan, VLP16)
    assert ri.range_m.shape == (16, 1800) and ri.xyz.shape == (16, 1800, 3)
    np.testing.assert_array_equal(ri.elevations_deg, np.arange(-15, 16, 2))
    assert ri.azimuth_deg[0] == pytest.approx(-179.9) and ri.azimuth_deg[-1] == pytest.approx(179.9)
    assert ri.valid[:8].all() and not ri.valid[8:].any()  # ground below the horizon only
    assert VLP16.elevations_deg[ri.ring_ids[0]] == -15
    np.testing.assert_allclose(
        np.linalg.norm(ri.xyz[ri.valid], axis=1), ri.range_m[ri.valid], rtol=1e-6
    )


def test_range_image_keeps_the_nearest_return_per_cell():
    scan = synthetic_scan(VLP16, GROUND)
    far = LidarScan(
        np.concatenate([scan.xyz, scan.xyz[:100] * 1.5]),
        ring=np.concatenate([scan.ring, scan.ring[:100]]),
    )
    np.testing.assert_array_equal(range_image(far, VLP16).range_m, range_image(scan, VLP16).range_m)


def test_ground_is_densified_on_the_plane():
    scan = synthetic_scan(VLP16, GROUND)
    orig, extra = _interpolated(scan)
    assert len(orig) == len(scan) == 8 * 1800
    assert len(extra) == 7 * 1800  # every pair of adjacent ground beams, none rejected
    np.testing.assert_allclose(extra[:, 2], -1.0, atol=1e-4)  # on the ground plane (chord)
    # each new point lies between its two beams in elevation
    el = np.degrees(np.arcsin(extra[:, 2] / np.linalg.norm(extra, axis=1)))
    assert np.all(np.abs(np.round((el + 15) / 2) * 2 - 15 - el) > 0.5)
    # linear-in-range interpolation (the authors' node) puts far points well off the ground
    _, lin = _interpolated(scan, interpolation="linear")
    assert len(lin) == len(extra) and np.abs(lin[:, 2] + 1).max() > 0.3


@pytest.mark.parametrize("factor", [1, 2, 3, 10])
def test_factor_gives_factor_minus_one_points_per_pair(factor):
    scan = synthetic_scan(VLP16, GROUND)
    _, extra = _interpolated(scan, factor=factor)
    assert len(extra) == (factor - 1) * 7 * 1800
    if factor > 1:
        np.testing.assert_allclose(extra[:, 2], -1.0, atol=1e-4)


def test_discontinuities_are_not_bridged():
    scan = synthetic_scan(VLP16, CLUTTER)
    assert np.all(_distance_to_clutter(scan.xyz.astype(float)) < 1e-3)
    _, extra = _interpolated(scan, factor=4)
    # interpolated points lie on a surface, up to the chord across a concave corner (ground
    # meets wall: a continuous surface, interpolated on purpose), which grows with range
    tol = 0.1 + 0.02 * np.linalg.norm(extra, axis=1)
    assert len(extra) > 3 * 7 * 1000
    assert np.all(_distance_to_clutter(extra.astype(float)) < tol)
    # without rejection the box's edges are bridged to the wall: points float in free space
    _, naive = _interpolated(scan, factor=4, max_range_jump_rel=1e9)
    tol = 0.1 + 0.02 * np.linalg.norm(naive, axis=1)
    assert np.count_nonzero(_distance_to_clutter(naive.astype(float)) > tol) > 50


def test_noisy_ground_still_densified():
    scan = synthetic_scan(VLP16, CLUTTER, noise_m=0.03, seed=4)
    _, extra = _interpolated(scan)
    _, clean = _interpolated(synthetic_scan(VLP16, CLUTTER))
    assert len(extra) > 0.85 * len(clean)
    tol = 0.1 + 0.02 * np.linalg.norm(extra, axis=1)
    assert np.mean(_distance_to_clutter(extra.astype(float)) < tol) > 0.99


def test_ring_conventions_and_missing_rings_give_the_same_result():
    scan = synthetic_scan(VLP16, CLUTTER)
    ref = np.sort(densify(scan, VLP16).view("f4,f4,f4").ravel(), order=["f0", "f1", "f2"])
    # ROS velodyne_pointcloud numbers rings by elevation rank instead of laser id
    rank = np.argsort(VLP16.ring_order)
    ros = LidarScan(scan.xyz, ring=rank[scan.ring])
    no_ring = LidarScan(scan.xyz)
    for s in (ros, no_ring):
        got = np.sort(densify(s, VLP16).view("f4,f4,f4").ravel(), order=["f0", "f1", "f2"])
        np.testing.assert_array_equal(got, ref)


def test_any_ring_count():
    model = small_lidar(32, (-25.0, 15.0), azimuth_step_deg=0.4)
    scan = synthetic_scan(model, GROUND)
    n_ground = int(np.sum(np.asarray(model.elevations_deg) < 0))
    assert range_image(scan, model).range_m.shape == (32, 900)
    _, extra = _interpolated(scan, model)
    assert len(extra) == (n_ground - 1) * 900
    np.testing.assert_allclose(extra[:, 2], -1.0, atol=1e-4)
    single = small_lidar(1, (0.0, 0.0))
    assert len(interpolate_beams(range_image(synthetic_scan(single, CLUTTER), single))) == 0


def test_camera_azimuth_window():
    calib = make_calibration()  # camera looking along LiDAR x, 640 px at f = 615: +-27.5 deg
    lo, hi = camera_azimuth_window(calib, margin_deg=0.0, near_m=1e9)
    assert lo == pytest.approx(-27.5, abs=0.2) and hi == pytest.approx(27.5, abs=0.2)
    lo2, hi2 = camera_azimuth_window(calib)  # margin + parallax of the 11 cm offset at 1 m
    assert lo2 < lo - 8 and hi2 > hi + 8
    back = make_calibration(rpy_deg=(0, 0, 180))
    lo, hi = camera_azimuth_window(back, margin_deg=0.0, near_m=1e9)
    assert (lo + hi) / 2 % 360 == pytest.approx(180, abs=0.5)
    down = make_calibration(rpy_deg=(0, 90, 0))  # optical axis straight down: every azimuth
    assert camera_azimuth_window(down) is None


def test_azimuth_crop_keeps_the_depth_image():
    calib = make_calibration(rpy_deg=(0, 0, 170))  # window straddles +-180
    scan = synthetic_scan(VLP16, Scene(sensor_height_m=1.0, wall_x_m=-8.0))
    win = camera_azimuth_window(calib)
    full = densify(scan, VLP16, 2)
    crop = densify(scan, VLP16, 2, azimuth_range_deg=win)
    assert len(crop) < 0.4 * len(full)
    az = np.degrees(np.arctan2(crop[:, 1], crop[:, 0]))
    assert np.all((az - win[0]) % 360 <= win[1] - win[0] + 1e-3)
    a, b = lidar_depth_image(full, calib), lidar_depth_image(crop, calib)
    assert np.count_nonzero(a) > 1000
    np.testing.assert_array_equal(a, b)


def test_degenerate_scans():
    empty = LidarScan(np.zeros((0, 3), np.float32))
    assert densify(empty, VLP16).shape == (0, 3)
    assert range_image(empty, VLP16).valid.sum() == 0
    nan = LidarScan(np.full((10, 3), np.nan, np.float32), ring=np.zeros(10))
    assert densify(nan, VLP16).shape == (0, 3)
    scan = synthetic_scan(VLP16, GROUND)
    with_nan = LidarScan(np.concatenate([scan.xyz, [[np.nan, 1, 1]]]), ring=np.append(scan.ring, 0))
    np.testing.assert_array_equal(densify(with_nan, VLP16), densify(scan, VLP16))
    for bad in (0, 1.5, True):
        with pytest.raises(InputError, match="factor"):
            densify(scan, VLP16, bad)
    with pytest.raises(InputError, match="interpolation"):
        densify(scan, VLP16, interpolation="cubic")
    with pytest.raises(InputError, match="lo < hi"):
        densify(scan, VLP16, azimuth_range_deg=(10, -10))
    assert np.array_equal(densify(scan, VLP16, 1), scan.xyz)


def test_out_of_range_points_are_kept_but_not_interpolated():
    scan = synthetic_scan(VLP16, GROUND)
    far = LidarScan(
        np.concatenate([scan.xyz, [[200.0, 0, 0], [0.1, 0, 0]]]), ring=np.append(scan.ring, [1, 1])
    )
    out = densify(far, VLP16)
    assert len(out) == len(densify(scan, VLP16)) + 2
    assert range_image(far, VLP16).valid.sum() == range_image(scan, VLP16).valid.sum()


def test_plain_points_are_accepted():
    scan = synthetic_scan(VLP16, GROUND)
    assert len(densify(scan.xyz, VLP16)) == len(densify(scan, VLP16))
