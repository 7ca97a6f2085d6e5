"""Validation shared by the calibration formats: every error names the file and the field."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wastedepth.calib import Calibration, CameraIntrinsics, _check_rigid
from wastedepth.errors import CalibrationError


def num_array(value: Any, shape: tuple[int, ...], src: str | None, fld: str) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (a flat list of that size is accepted)."""
    if isinstance(value, bool) or value is None:
        raise CalibrationError(f"expected numbers, got {value!r}", source=src, field=fld)
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"expected numbers, got {value!r}", source=src, field=fld) from None
    n = math.prod(shape)
    if a.shape != shape:
        if a.size == n and a.ndim == 1:
            a = a.reshape(shape)
        else:
            want = "x".join(map(str, shape))
            raise CalibrationError(
                f"expected {want} numbers (shape {shape}), got shape {a.shape}",
                source=src,
                field=fld,
            )
    if not np.all(np.isfinite(a)):
        raise CalibrationError("contains NaN or infinity", source=src, field=fld)
    return a


def positive_int(value: Any, src: str | None, fld: str) -> int:
    """``value`` as a positive int (a whole float such as ``640.0`` is accepted; bools are not)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
        raise CalibrationError(f"expected a whole number, got {value!r}", source=src, field=fld)
    if value <= 0:
        raise CalibrationError(f"must be positive, got {value!r}", source=src, field=fld)
    return int(value)


def make_camera(
    K: Any,
    width: int,
    height: int,
    dist: Any = (),
    *,
    source: str | None = None,
    field: str = "K",
    dist_field: str = "dist",
) -> CameraIntrinsics:
    """Validated intrinsics, with errors naming ``source``; also checks K against the image size.

    Besides :class:`CameraIntrinsics`' own checks (3x3, finite, positive focal lengths), the
    principal point must lie inside the image (``0 <= cx <= width``, ``0 <= cy <= height``): a
    K written for another resolution is the commonest calibration mix-up.
    """
    K = num_array(K, (3, 3), source, field)
    try:
        cam = CameraIntrinsics(K=K, width=width, height=height, dist=np.asarray(dist, np.float64))
    except CalibrationError as e:
        fld = {"K": field, "dist": dist_field}.get(e.field, e.field)
        raise CalibrationError(e.problem, source=source, field=fld) from None
    if not (0.0 <= cam.cx <= cam.width and 0.0 <= cam.cy <= cam.height):
        raise CalibrationError(
            f"principal point (cx={cam.cx:g}, cy={cam.cy:g}) lies outside the "
            f"{cam.width}x{cam.height} image: K does not belong to this image size",
            source=source,
            field=field,
        )
    return cam


def with_source(cam: CameraIntrinsics, T: np.ndarray, src: str | None, fld: str) -> Calibration:
    """``Calibration(cam, T)``, a rejected ``T`` re-raised naming ``src`` and ``fld``."""
    try:
        return Calibration(camera=cam, T_cam_lidar=T)
    except CalibrationError as e:
        raise CalibrationError(e.problem, source=src, field=fld) from None


def check_rigid(T: np.ndarray, src: str | None, fld: str) -> None:
    """Raise unless ``T`` is a rigid 4x4 transform, the error naming ``src`` and ``fld``."""
    try:
        _check_rigid(T, fld)
    except CalibrationError as e:
        raise CalibrationError(e.problem, source=src, field=e.field) from None
