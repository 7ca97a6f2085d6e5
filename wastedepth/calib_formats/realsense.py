"""RealSense stream intrinsics (``rs2_intrinsics``) as OpenCV-convention :class:`CameraIntrinsics`.

The SDK describes a stream by ``width, height, fx, fy, ppx, ppy``, a distortion ``model`` and five
``coeffs``. ``K`` maps directly (``[[fx, 0, ppx], [0, fy, ppy], [0, 0, 1]]``, pixels, origin at the
top-left pixel's centre as in OpenCV). The distortion maps as follows:

- ``none``, or any model with all-zero coefficients (the D435's colour stream usually reports
  "Inverse Brown Conrady" with zeros): no distortion.
- ``brown_conrady``: the same polynomial as OpenCV's, coefficients in OpenCV's order
  ``k1 k2 p1 p2 k3``: copied unchanged.
- ``modified_brown_conrady``, ``inverse_brown_conrady``, ``ftheta``, ``kannala_brandt4`` (which
  OpenCV's pinhole model lacks): OpenCV's ``k1 k2 p1 p2 k3`` are fitted by linear least squares to
  the SDK's own projection (:func:`rs_distort`, the mapping ``rs2_project_point_to_pixel`` and so
  ``rs.align`` use to place depth on the colour image) over the image's field of view. The fit is
  refused with a :class:`CalibrationError` when it is off by more than ``tol_px`` anywhere in the
  image (fisheye lenses), rather than passing on a model that puts points in the wrong place.

What "Inverse Brown Conrady" means, and why it is accepted: ``rs2_distortion`` documents it as
Brown-Conrady that "undistorts image instead of distorting it", i.e. coefficients of the closed
form from distorted to undistorted coordinates (``rs2_deproject_pixel_to_point``; the SR300's
depth streams). Yet the SDK's projection, ``rs2_project_point_to_pixel``, applies those same
coefficients forward, exactly as for ``modified_brown_conrady`` (librealsense issue #6382), and
the colour streams that report non-zero inverse coefficients (D455; the L515 until 2021, whose
label librealsense PR #8523 called a mislabel of forward Brown-Conrady) are used that way by the
SDK's own alignment. wastedepth projects LiDAR points onto the colour image, so it follows the
SDK's projection: the LiDAR lands where ``rs.align`` puts the camera's own depth. The D435's
colour stream reports it with all-zero coefficients: no distortion either way.

Pure numpy: the caller reads the fields from pyrealsense2 and passes them as plain values.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.calib_formats.checks import make_camera
from wastedepth.errors import CalibrationError

#: the SDK's distortion model names (``rs.distortion.<name>``).
MODELS = (
    "none",
    "brown_conrady",
    "modified_brown_conrady",
    "inverse_brown_conrady",
    "ftheta",
    "kannala_brandt4",
)
#: largest reprojection error, pixels, accepted when fitting OpenCV's model to another one.
FIT_TOL_PX = 0.1
_GRID = 41  # fit samples per image side


def model_name(model: object) -> str:
    """The model's name in :data:`MODELS`, from ``rs.distortion.inverse_brown_conrady``, its
    ``name`` or a label such as ``"Inverse Brown Conrady"``."""
    name = getattr(model, "name", None) or str(model)
    return name.rsplit(".", 1)[-1].strip().lower().replace(" ", "_")


def rs_distort(
    model: str, coeffs: Sequence[float], x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The SDK's distortion of normalised image coordinates, as in ``rs2_project_point_to_pixel``.

    Args:
        model: one of :data:`MODELS`.
        coeffs: the stream's five coefficients.
        x, y: (N,) undistorted normalised coordinates (``X / Z``, ``Y / Z`` in the optical frame).

    Returns:
        (xd, yd), each (N,): distorted normalised coordinates; pixels are ``xd * fx + ppx``.
    """
    c = np.asarray(coeffs, dtype=np.float64).reshape(-1)
    if c.size < 5:
        c = np.pad(c, (0, 5 - c.size))
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r2 = x * x + y * y
    if model in ("none",):
        return x.copy(), y.copy()
    if model in ("brown_conrady", "modified_brown_conrady", "inverse_brown_conrady"):
        f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
        # Brown-Conrady applies the tangential terms to the undistorted x, y; the SDK's two other
        # variants to the radially distorted ones (r2 stays the undistorted radius in both).
        tx, ty = (x, y) if model == "brown_conrady" else (x * f, y * f)
        xd = x * f + 2 * c[2] * tx * ty + c[3] * (r2 + 2 * tx * tx)
        yd = y * f + 2 * c[3] * tx * ty + c[2] * (r2 + 2 * ty * ty)
        return xd, yd
    r = np.maximum(np.sqrt(r2), np.finfo(np.float32).eps)
    if model == "ftheta":
        rd = np.arctan(2 * r * np.tan(c[0] / 2)) / c[0]
    elif model == "kannala_brandt4":
        t = np.arctan(r)
        t2 = t * t
        rd = t * (1 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3]))))
    else:
        raise CalibrationError(f"unknown distortion model {model!r}, expected one of {MODELS}")
    return x * rd / r, y * rd / r


def opencv_distort(dist: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's ``k1 k2 p1 p2 k3`` distortion of (N,) normalised coordinates (cv2.projectPoints)."""
    k1, k2, p1, p2, k3 = np.pad(np.asarray(dist, dtype=np.float64), (0, 5))[:5]
    r2 = x * x + y * y
    f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    return (
        x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
        y * f + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
    )


def fit_opencv_distortion(
    model: str,
    coeffs: Sequence[float],
    *,
    fx: float,
    fy: float,
    ppx: float,
    ppy: float,
    width: int,
    height: int,
) -> tuple[np.ndarray, float]:
    """OpenCV ``k1 k2 p1 p2 k3`` that best reproduce the SDK's ``model`` over the image.

    Samples a grid over the image (``_GRID`` x ``_GRID`` pixels, corners included) taken as
    undistorted coordinates, distorts them with :func:`rs_distort`, and solves the linear least
    squares problem in pixels (OpenCV's model is linear in its coefficients).

    Returns:
        (dist (5,), max_err_px): the coefficients and the largest remaining error in pixels.
    """
    u, v = np.meshgrid(np.linspace(0, width, _GRID), np.linspace(0, height, _GRID))
    x = (u.ravel() - ppx) / fx
    y = (v.ravel() - ppy) / fy
    xd, yd = rs_distort(model, coeffs, x, y)
    r2 = x * x + y * y
    # Columns: k1, k2, p1, p2, k3; rows in pixels so that fx and fy weigh the two axes.
    ax = np.stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3], axis=1) * fx
    ay = np.stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3], axis=1) * fy
    a = np.vstack([ax, ay])
    b = np.concatenate([(xd - x) * fx, (yd - y) * fy])
    dist = np.linalg.lstsq(a, b, rcond=None)[0]
    cx, cy = opencv_distort(dist, x, y)
    err = float(np.max(np.hypot((cx - xd) * fx, (cy - yd) * fy)))
    return dist, err


def camera_from_rs(
    *,
    width: int,
    height: int,
    fx: float,
    fy: float,
    ppx: float,
    ppy: float,
    model: object,
    coeffs: Sequence[float],
    source: str | None = None,
    tol_px: float = FIT_TOL_PX,
) -> CameraIntrinsics:
    """OpenCV-convention intrinsics of a RealSense stream (see the module docstring): the one
    conversion of a live camera's, a recording's and an ``rs2_intrinsics`` JSON file's.

    Args:
        width, height, fx, fy, ppx, ppy: the ``rs2_intrinsics`` fields (pixels).
        model: the distortion model (an ``rs.distortion`` member or its name).
        coeffs: its five coefficients.
        source: what to name in errors (a serial number or a recording's path).
        tol_px: the largest error accepted when OpenCV's model is fitted to another model.

    Raises:
        CalibrationError: an unknown model, one OpenCV's model cannot follow within ``tol_px``,
            or intrinsics :func:`~wastedepth.calib_formats.checks.make_camera` refuses (a
            principal point outside the image).
    """
    name = model_name(model)
    if name not in MODELS:
        raise CalibrationError(
            f"unknown distortion model {name!r}, expected one of {MODELS}",
            source=source,
            field="model",
        )
    K = np.array([[fx, 0.0, ppx], [0.0, fy, ppy], [0.0, 0.0, 1.0]])
    c = np.asarray(coeffs, dtype=np.float64).reshape(-1)
    if name == "none" or not np.any(c):
        dist = np.zeros(0)
    elif name == "brown_conrady":
        dist = c[:5]
    else:
        dist, err = fit_opencv_distortion(
            name, c, fx=fx, fy=fy, ppx=ppx, ppy=ppy, width=width, height=height
        )
        if err > tol_px:
            raise CalibrationError(
                f"distortion model {name} {c.tolist()} cannot be represented by OpenCV's "
                f"k1 k2 p1 p2 k3 within {tol_px} px over the {width}x{height} image "
                f"(best fit off by {err:.3g} px)",
                source=source,
                field="model",
            )
    return make_camera(K, width, height, dist, source=source, field="fx/fy/ppx/ppy")
