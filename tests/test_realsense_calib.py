"""RealSense intrinsics -> OpenCV intrinsics, checked against the SDK's own projection
(``rs2_project_point_to_pixel``) and OpenCV's (``cv2.projectPoints``)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from wastedepth.calib_formats.realsense import (
    MODELS,
    camera_from_rs,
    fit_opencv_distortion,
    model_name,
    rs_distort,
)
from wastedepth.errors import CalibrationError

W, H = 640, 480
FX, FY, PPX, PPY = 615.3, 615.9, 321.2, 239.4
# Coefficients of the size a D4xx colour stream reports; a T265-like fisheye for the refusal.
COEFFS = {
    "none": [0.0] * 5,
    "brown_conrady": [-0.0557, 0.0659, -0.0005, 0.0009, -0.0208],
    "modified_brown_conrady": [0.12, -0.25, 0.002, -0.001, 0.1],
    "inverse_brown_conrady": [-0.0557, 0.0659, -0.0005, 0.0009, -0.0208],
    "ftheta": [0.92, 0.0, 0.0, 0.0, 0.0],
    "kannala_brandt4": [-0.0047, 0.0408, -0.0385, 0.0068, 0.0],
}


def image_points() -> np.ndarray:
    """(N, 3) points at Z = 1 whose undistorted projections cover the 640x480 image."""
    u, v = np.meshgrid(np.linspace(0, W, 17), np.linspace(0, H, 13))
    x, y = (u.ravel() - PPX) / FX, (v.ravel() - PPY) / FY
    return np.stack([x, y, np.ones_like(x)], axis=1)


def sdk_pixels(model: str, coeffs, pts: np.ndarray) -> np.ndarray:
    rs = pytest.importorskip("pyrealsense2")
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, FX, FY, PPX, PPY
    i.model, i.coeffs = getattr(rs.distortion, model), list(coeffs)
    return np.array([rs.rs2_project_point_to_pixel(i, list(map(float, p))) for p in pts])


def cv_pixels(cam, pts: np.ndarray) -> np.ndarray:
    dist = cam.dist if cam.has_distortion else None
    px, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, dist)
    return px.reshape(-1, 2)


def camera(model: str, coeffs=None, **kw):
    c = COEFFS[model] if coeffs is None else coeffs
    return camera_from_rs(
        width=W, height=H, fx=FX, fy=FY, ppx=PPX, ppy=PPY, model=model, coeffs=c, **kw
    )


@pytest.mark.parametrize("model", MODELS)
def test_rs_distort_is_the_sdks_projection(model):
    pts = image_points()
    xd, yd = rs_distort(model, COEFFS[model], pts[:, 0], pts[:, 1])
    mine = np.stack([xd * FX + PPX, yd * FY + PPY], axis=1)
    # The SDK computes in float32: 1e-3 px is its rounding, not a model difference.
    np.testing.assert_allclose(mine, sdk_pixels(model, COEFFS[model], pts), atol=1e-3)


def test_brown_conrady_is_copied_and_projects_as_the_sdk():
    cam = camera("brown_conrady")
    np.testing.assert_array_equal(cam.dist, COEFFS["brown_conrady"])
    np.testing.assert_array_equal(cam.K, [[FX, 0, PPX], [0, FY, PPY], [0, 0, 1]])
    assert cam.size == (W, H)
    pts = image_points()
    np.testing.assert_allclose(
        cv_pixels(cam, pts), sdk_pixels("brown_conrady", COEFFS["brown_conrady"], pts), atol=1e-3
    )


@pytest.mark.parametrize("model", ["modified_brown_conrady", "inverse_brown_conrady"])
def test_models_opencv_lacks_are_fitted_within_a_tenth_of_a_pixel(model):
    cam = camera(model)
    assert cam.has_distortion and cam.dist.size == 5
    pts = image_points()
    err = np.abs(cv_pixels(cam, pts) - sdk_pixels(model, COEFFS[model], pts)).max()
    assert err < 0.1, err
    # Not a copy: the SDK's tangential term differs from OpenCV's, the fit absorbs it.
    _, fit_err = fit_opencv_distortion(
        model, COEFFS[model], fx=FX, fy=FY, ppx=PPX, ppy=PPY, width=W, height=H
    )
    copied = camera("brown_conrady", COEFFS[model])
    assert np.abs(cv_pixels(copied, pts) - sdk_pixels(model, COEFFS[model], pts)).max() > fit_err


@pytest.mark.parametrize("model", MODELS)
def test_zero_coefficients_are_no_distortion_in_every_model(model):
    cam = camera(model, [0.0] * 5)
    assert not cam.has_distortion and cam.dist.size == 0


def test_a_fisheye_that_opencvs_pinhole_model_cannot_follow_is_refused():
    with pytest.raises(CalibrationError) as e:
        camera_from_rs(
            width=848,
            height=800,
            fx=285.7,
            fy=285.8,
            ppx=425.1,
            ppy=400.3,
            model="kannala_brandt4",
            coeffs=COEFFS["kannala_brandt4"],
            source="realsense:123",
        )
    msg = str(e.value)
    assert msg.startswith("realsense:123: model: distortion model kannala_brandt4")
    assert "within 0.1 px over the 848x800 image (best fit off by" in msg


def test_unknown_model_is_refused_and_names_parse():
    with pytest.raises(CalibrationError, match="unknown distortion model 'rational'"):
        camera_from_rs(
            width=W, height=H, fx=FX, fy=FY, ppx=PPX, ppy=PPY, model="rational", coeffs=[0.1]
        )
    rs = pytest.importorskip("pyrealsense2")
    assert model_name(rs.distortion.inverse_brown_conrady) == "inverse_brown_conrady"
    assert model_name("Inverse Brown Conrady") == "inverse_brown_conrady"
    assert model_name("distortion.kannala_brandt4") == "kannala_brandt4"
