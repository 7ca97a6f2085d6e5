"""Projection (paper eq. 1-2): round trips, the z-buffer, the pixel convention, lens distortion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from factories import make_calibration, make_camera, random_calibration, vlp16_like_points
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.calib import Calibration
from wastedepth.errors import InputError
from wastedepth.projection import (
    distort_normalized,
    lidar_depth_image,
    project_points,
    project_to_pixels,
    transform_points,
    unproject,
    zbuffer,
)

seeds = st.integers(0, 2**32 - 1)


def _points_in_view(rng, calib: Calibration, n: int, z_range=(0.5, 40.0)) -> np.ndarray:
    """LiDAR-frame points whose projection is inside the image (built in the camera frame)."""
    cam = calib.camera
    uv = rng.uniform([0, 0], [cam.width - 1, cam.height - 1], (n, 2))
    z = rng.uniform(*z_range, n)
    p_cam = unproject(uv, z, cam.K)
    return transform_points(calib.T_lidar_cam, p_cam)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_project_unproject_round_trip(seed):
    rng = np.random.default_rng(seed)
    calib = random_calibration(rng)
    xyz = rng.uniform(-30, 30, (200, 3))
    uv, z = project_points(xyz, calib)
    front = z > 0.1
    back = transform_points(calib.T_lidar_cam, unproject(uv[front], z[front], calib.camera.K))
    np.testing.assert_allclose(back, xyz[front], atol=1e-6)
    assert np.isnan(uv[~front & (z <= 0)]).all()


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_round_trip_with_distortion(seed):
    rng = np.random.default_rng(seed)
    calib = random_calibration(rng, distortion=True)
    xyz = _points_in_view(
        rng,
        Calibration(
            make_camera(calib.camera.width, calib.camera.height, calib.camera.fx), calib.T_cam_lidar
        ),
        100,
    )
    p = transform_points(calib.T_cam_lidar, xyz)
    xyz = xyz[np.hypot(p[:, 0], p[:, 1]) < 0.6 * p[:, 2]]  # where the inverse model converges
    uv, z = project_points(xyz, calib)
    back = transform_points(calib.T_lidar_cam, unproject(uv, z, calib.camera.K, calib.camera.dist))
    np.testing.assert_allclose(back, xyz, atol=1e-6 * np.abs(z).max())


@settings(max_examples=50, deadline=None)
@given(seeds, st.integers(1, 400))
def test_zbuffer_keeps_the_nearest_point_per_pixel(seed, n):
    rng = np.random.default_rng(seed)
    cam = make_camera(32, 24, 20.0)  # a tiny image: many points share a pixel
    calib = make_calibration(cam)
    xyz = _points_in_view(rng, calib, n, (0.2, 10.0))
    xyz = np.concatenate([xyz, xyz[: n // 3] * 1.5])  # same rays, farther: exact collisions
    depth = lidar_depth_image(xyz.astype(np.float32), calib)
    # reference: float64 projection, rounding to the nearest pixel centre, min per pixel
    uv, z = project_points(xyz.astype(np.float32).astype(np.float64), calib)
    col, row = np.floor(uv[:, 0] + 0.5).astype(int), np.floor(uv[:, 1] + 0.5).astype(int)
    ok = (z > 0.05) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    ref = np.full((cam.height, cam.width), np.inf)
    np.minimum.at(ref, (row[ok], col[ok]), z[ok])
    ref[np.isinf(ref)] = 0
    # float32 vs float64 can move a point that sits within 1e-4 px of a pixel edge
    edge = (np.abs((uv[:, 0] + 0.5) % 1 - 0.5) > 0.4999) | (
        np.abs((uv[:, 1] + 0.5) % 1 - 0.5) > 0.4999
    )
    if not edge.any():
        np.testing.assert_allclose(depth, ref, rtol=1e-5)
    assert depth.dtype == np.float32 and depth.shape == (24, 32)


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_zbuffer_result_independent_of_point_order(seed):
    rng = np.random.default_rng(seed)
    flat = rng.integers(0, 50, 300)
    z = rng.uniform(1, 5, 300).astype(np.float32)
    a = zbuffer(flat, z, np.zeros((5, 10), np.float32))
    perm = rng.permutation(300)
    b = zbuffer(flat[perm], z[perm], np.full((5, 10), 7.0, np.float32))  # stale buffer content
    np.testing.assert_array_equal(a, b)
    for p in range(50):
        sel = flat == p
        assert a.reshape(-1)[p] == (z[sel].min() if sel.any() else 0.0)


def test_pixel_convention_rounds_to_the_nearest_centre():
    cam = make_camera(10, 8, 100.0, cx=0.0, cy=0.0)
    calib = Calibration(cam)  # LiDAR = camera frame here
    u = np.array([-0.51, -0.49, 0.49, 0.51, 9.49, 9.51])
    xyz = np.stack([u / 100.0, np.full(6, 0.02), np.ones(6)], 1)
    flat, z, idx = project_to_pixels(xyz, calib)
    assert idx.tolist() == [1, 2, 3, 4] and (flat % 10).tolist() == [0, 0, 1, 9]
    assert (flat // 10).tolist() == [2, 2, 2, 2]


def test_points_behind_too_near_or_nan_are_dropped():
    calib = Calibration(make_camera(64, 48, 50.0))
    xyz = np.array(
        [[0, 0, 2.0], [0, 0, -2.0], [0, 0, 0.01], [np.nan, 0, 2], [0, 0, np.inf], [0.1, 0.1, 3.0]],
        np.float32,
    )
    flat, z, idx = project_to_pixels(xyz, calib, min_depth_m=0.05, max_depth_m=100)
    assert idx.tolist() == [0, 5]
    depth = lidar_depth_image(xyz, calib)
    assert np.count_nonzero(depth) == 2 and sorted(depth[depth > 0].tolist()) == [2.0, 3.0]
    assert np.count_nonzero(lidar_depth_image(xyz, calib, max_depth_m=2.5)) == 1


def test_empty_input_gives_an_empty_image_and_out_is_reused():
    calib = make_calibration()
    out = np.full((480, 640), 3.0, np.float32)
    res = lidar_depth_image(np.zeros((0, 3), np.float32), calib, out=out)
    assert res is out and not out.any()
    res = lidar_depth_image(vlp16_like_points(2000), calib, out=out)
    assert res is out and out.any()


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((48, 64), np.float64),
        np.zeros((10, 10), np.float32),
        np.zeros((64, 48), np.float32).T,
    ],
)
def test_out_buffer_is_checked(bad):
    calib = Calibration(make_camera(64, 48, 50.0))
    with pytest.raises(InputError, match="out: expected"):
        lidar_depth_image(np.zeros((1, 3)), calib, out=bad)


def test_bad_point_shape():
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):
        lidar_depth_image(np.zeros((5, 4)), make_calibration())


def test_docstring_example_eq_1_2():
    cam = make_camera(640, 480, 500.0, cx=320.0, cy=240.0)
    uv, z = project_points(np.array([[0.1, 0.2, 2.0]]), Calibration(cam))
    assert uv.tolist() == [[345.0, 290.0]] and z.tolist() == [2.0]


def test_float64_and_float32_inputs_agree():
    calib = make_calibration()
    xyz = vlp16_like_points(5000)
    a = lidar_depth_image(xyz, calib)
    b = lidar_depth_image(xyz.astype(np.float64), calib)
    assert np.mean(a != b) < 0.01


dist_lengths = st.sampled_from([4, 5, 8, 12, 14])


@settings(max_examples=40, deadline=None)
@given(seeds, dist_lengths)
def test_distortion_matches_cv2_project_points(seed, n):
    rng = np.random.default_rng(seed)
    dist = rng.uniform(-0.1, 0.1, n)
    if n >= 8:
        dist[5:8] = rng.uniform(-0.02, 0.02, 3)
    if n == 14:
        dist[12:] = rng.uniform(-0.05, 0.05, 2)  # tilted sensor, radians
    cam = make_camera(640, 480, 500.0, 505.0, 318.0, 242.0, dist=dist)
    calib = make_calibration(cam, rpy_deg=(2, -3, 4), xyz=(0.05, -0.1, -0.02))
    xyz = _points_in_view(rng, Calibration(make_camera(640, 480, 500.0), calib.T_cam_lidar), 300)
    uv, z = project_points(xyz, calib)
    T = calib.T_cam_lidar
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    ref, _ = cv2.projectPoints(xyz.reshape(-1, 1, 3), rvec, T[:3, 3], cam.K, cam.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)


def test_distortion_does_not_fold_far_off_axis_points_into_the_image():
    # strong barrel distortion: r_d = r (1 - 0.4 r^2) turns back at r ~ 0.9, so a point at
    # x/z = 1.6 (far outside a 90-degree image) would otherwise land near the centre
    cam = make_camera(640, 480, 320.0, cx=320.0, cy=240.0, dist=[-0.4, 0.0, 0.0, 0.0])
    calib = Calibration(cam)
    xd, _ = distort_normalized(np.array([1.6]), np.array([0.0]), cam.dist)
    assert 0 < 320 + 320 * xd[0] < 640  # the naive model would put it in the image
    depth = lidar_depth_image(np.array([[1.6, 0.0, 1.0], [0.3, 0.0, 1.0]]), calib)
    assert np.count_nonzero(depth) == 1


def test_distorted_depth_image_matches_cv2_pixels():
    cam = make_camera(640, 480, 600.0, dist=[-0.2, 0.05, 0.001, -0.001, 0.0])
    calib = make_calibration(cam)
    xyz = vlp16_like_points(20000, seed=3)
    depth = lidar_depth_image(xyz, calib)
    uv, z = project_points(xyz, calib)
    front = z > 0.05
    uv, z = uv[front], z[front]
    col, row = np.floor(uv + 0.5).astype(int).T
    ok = (col >= 0) & (col < 640) & (row >= 0) & (row < 480)
    assert np.count_nonzero(depth) > 500
    hit = depth[row[ok], col[ok]]
    assert np.all(hit > 0) and np.all(hit <= z[ok] + 1e-4)
