"""Open3D ``PinholeCameraIntrinsic`` and RealSense ``rs2_intrinsics`` JSON documents."""

from __future__ import annotations

from typing import Any

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.calib_formats.checks import make_camera, num_array, positive_int
from wastedepth.calib_formats.realsense import camera_from_rs
from wastedepth.errors import CalibrationError

_O3D_KEYS = {"width", "height", "intrinsic_matrix"}
_RS2_KEYS = {"width", "height", "fx", "fy", "ppx", "ppy", "coeffs", "model"}


def intrinsics_from_json_dict(doc: Any, *, source: str | None = None) -> CameraIntrinsics:
    """Intrinsics from an Open3D ``PinholeCameraIntrinsic`` or RealSense ``rs2_intrinsics`` dict.

    Open3D writes ``intrinsic_matrix`` column-major (``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``).
    RealSense intrinsics (any ``rs2_distortion`` name: ``"Inverse Brown Conrady"``,
    ``"distortion.brown_conrady"``, ...) are converted as a live camera's are
    (:func:`~wastedepth.calib_formats.realsense.camera_from_rs`), so a file and the camera it was
    saved
    from give the same intrinsics.
    """
    src = source
    if not isinstance(doc, dict):
        raise CalibrationError(f"expected a JSON object, got {type(doc).__name__}", source=src)
    keys = set(doc)
    if "intrinsic_matrix" in keys:
        if keys - _O3D_KEYS:
            raise CalibrationError(
                f"unknown keys {sorted(keys - _O3D_KEYS)} in Open3D intrinsics", source=src
            )
        for k in ("width", "height"):
            if k not in doc:
                raise CalibrationError("missing", source=src, field=k)
        K = num_array(doc["intrinsic_matrix"], (9,), src, "intrinsic_matrix").reshape(3, 3).T
        return make_camera(
            K,
            positive_int(doc["width"], src, "width"),
            positive_int(doc["height"], src, "height"),
            source=src,
            field="intrinsic_matrix",
        )
    if {"fx", "ppx"} & keys:
        if keys - _RS2_KEYS:
            raise CalibrationError(
                f"unknown keys {sorted(keys - _RS2_KEYS)} in rs2 intrinsics", source=src
            )
        missing = sorted({"width", "height", "fx", "fy", "ppx", "ppy"} - keys)
        if missing:
            raise CalibrationError(f"missing {missing}", source=src)
        v = {k: float(num_array(doc[k], (), src, k)) for k in ("fx", "fy", "ppx", "ppy")}
        coeffs = doc.get("coeffs") or []
        return camera_from_rs(
            width=positive_int(doc["width"], src, "width"),
            height=positive_int(doc["height"], src, "height"),
            **v,
            model=str(doc.get("model", "none")),
            coeffs=num_array(coeffs, (len(coeffs),), src, "coeffs") if coeffs else np.zeros(0),
            source=src,
        )
    raise CalibrationError(
        "not a known intrinsics JSON: expected Open3D (width, height, intrinsic_matrix) "
        "or rs2 (width, height, fx, fy, ppx, ppy, coeffs, model)",
        source=src,
    )
