"""The calibration containers: validation, immutability, inverses, conventions."""

from __future__ import annotations

import numpy as np
import pytest
from factories import lidar_to_camera, make_camera

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, CameraIntrinsics, rpy_xyz_to_T
from wastedepth.errors import CalibrationError, InputError

K = [[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]]


def test_intrinsics_properties_and_readonly():
    cam = CameraIntrinsics(K=K, width=640, height=480, dist=[0.1, 0.0, 0.0, 0.0, 0.0])
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.size) == (600.0, 610.0, 320.0, 240.0, (640, 480))
    assert cam.has_distortion and cam.dist.shape == (5,)
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0  # read-only
    assert "640x480" in repr(cam)


def test_all_zero_distortion_becomes_empty():
    cam = CameraIntrinsics(K=K, width=640, height=480, dist=np.zeros(5))
    assert not cam.has_distortion and cam.dist.size == 0


@pytest.mark.parametrize(
    "kwargs, field, words",
    [
        (dict(K=np.eye(2)), "K", "3x3"),
        (dict(K=[[600, 0, 320], [0, np.nan, 240], [0, 0, 1]]), "K", "NaN"),
        (dict(K=[[-600, 0, 320], [0, 600, 240], [0, 0, 1]]), "K", "positive"),
        (dict(K=[[600, 0, 320], [0, 600, 240], [0, 0, 2]]), "K", "upper-triangular"),
        (dict(width=0), "width/height", "positive"),
        (dict(dist=[0.1, 0.2, 0.3]), "dist", "got 3"),
        (dict(dist=[0.1, np.inf, 0, 0]), "dist", "NaN"),
    ],
)
def test_intrinsics_rejects(kwargs, field, words):
    args = dict(K=K, width=640, height=480) | kwargs
    with pytest.raises(CalibrationError) as e:
        CameraIntrinsics(**args)
    assert e.value.field == field and words in str(e.value)
    assert isinstance(e.value, InputError)


def test_scaled_keeps_the_field_of_view():
    cam = make_camera(640, 480, 600.0, cx=320.0, cy=240.0)
    half = cam.scaled(320, 240)
    assert (half.fx, half.cx, half.size) == (300.0, 160.0, (320, 240))


def test_calibration_inverse_and_3x4():
    T = lidar_to_camera(rpy_deg=(3, -2, 5), xyz=(0.1, -0.2, 0.05))
    c = Calibration(make_camera(), T[:3])
    assert c.T_cam_lidar.shape == (4, 4)
    np.testing.assert_allclose(c.T_lidar_cam @ c.T_cam_lidar, np.eye(4), atol=1e-12)


@pytest.mark.parametrize(
    "T, words",
    [
        (np.eye(3), "4x4"),
        (np.diag([1.0, 1.0, 1.1, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
        (np.full((4, 4), np.nan), "NaN"),
    ],
)
def test_calibration_rejects_non_rigid(T, words):
    with pytest.raises(CalibrationError, match=words) as e:
        Calibration(make_camera(), T)
    assert e.value.field == "T_cam_lidar"


def test_calibration_needs_intrinsics():
    with pytest.raises(CalibrationError):
        Calibration(camera=np.eye(3), T_cam_lidar=np.eye(4))  # type: ignore[arg-type]


def test_rpy_convention():
    # yaw 90 deg turns x into y; pitch 90 deg turns x into -z; roll 90 deg turns y into z
    Rz = rpy_xyz_to_T(0, 0, np.pi / 2, (0, 0, 0))[:3, :3]
    Ry = rpy_xyz_to_T(0, np.pi / 2, 0, (0, 0, 0))[:3, :3]
    Rx = rpy_xyz_to_T(np.pi / 2, 0, 0, (0, 0, 0))[:3, :3]
    np.testing.assert_allclose(Rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(Ry @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(Rx @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    T = rpy_xyz_to_T(0.1, 0.2, 0.3, (1, 2, 3))
    r, p, y = 0.1, 0.2, 0.3
    Rzyx = (
        rpy_xyz_to_T(0, 0, y, (0, 0, 0))
        @ rpy_xyz_to_T(0, p, 0, (0, 0, 0))
        @ rpy_xyz_to_T(r, 0, 0, (0, 0, 0))
    )
    np.testing.assert_allclose(T[:3, :3], Rzyx[:3, :3], atol=1e-12)
    assert T[:3, 3].tolist() == [1, 2, 3]


def test_optical_from_lidar_axes():
    # LiDAR forward (x) is camera forward (z); LiDAR left (y) is camera -x; LiDAR up is camera -y
    np.testing.assert_array_equal(R_OPTICAL_FROM_LIDAR @ [1, 0, 0], [0, 0, 1])
    np.testing.assert_array_equal(R_OPTICAL_FROM_LIDAR @ [0, 1, 0], [-1, 0, 0])
    np.testing.assert_array_equal(R_OPTICAL_FROM_LIDAR @ [0, 0, 1], [0, -1, 0])
