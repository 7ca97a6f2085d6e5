"""The project calibration format ``wastedepth.calibration/1`` (JSON): parser and writer.

See :func:`loads_project_calibration` for the layout and ``docs/calibration.md`` for the why.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, CameraIntrinsics, rpy_xyz_to_T
from wastedepth.calib_formats.checks import (
    check_rigid,
    make_camera,
    num_array,
    positive_int,
    with_source,
)
from wastedepth.errors import CalibrationError

PROJECT_FORMAT = "wastedepth.calibration/1"
_PROJECT_KEYS = {"format", "camera", "T_cam_lidar", "lidar_axes", "comment"}
_CAMERA_KEYS = {"width", "height", "K", "fx", "fy", "cx", "cy", "dist"}
_LIDAR_AXES = ("rep103", "optical")


def dumps_project_calibration(calib: Calibration, *, camera_only: bool = False) -> str:
    """The project-format JSON text of ``calib`` (K as a matrix, T_cam_lidar as a 4x4 matrix).

    Numbers are written with full precision (``repr`` of float64), so load(dumps(c)) == c
    exactly. ``camera_only=True`` writes ``"T_cam_lidar": null``.
    """
    cam = calib.camera

    def row(v) -> str:
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"

    def matrix(m, indent: str) -> str:
        return "[\n" + ",\n".join(indent + "  " + row(r) for r in m) + "\n" + indent + "]"

    lines = [
        "{",
        f'  "format": "{PROJECT_FORMAT}",',
        '  "camera": {',
        f'    "width": {cam.width},',
        f'    "height": {cam.height},',
        f'    "K": {matrix(cam.K, "    ")},',
        f'    "dist": {row(cam.dist)}',
        "  },",
    ]
    if camera_only:
        lines.append('  "T_cam_lidar": null')
    else:
        lines.append(f'  "T_cam_lidar": {{"matrix": {matrix(calib.T_cam_lidar, "  ")}}}')
    lines.append("}")
    return "\n".join(lines) + "\n"


def _project_camera(cam: Any, src: str | None) -> CameraIntrinsics:
    if not isinstance(cam, dict):
        raise CalibrationError(
            f"expected an object, got {type(cam).__name__}", source=src, field="camera"
        )
    extra = set(cam) - _CAMERA_KEYS
    if extra:
        raise CalibrationError(
            f"unknown keys {sorted(extra)}; allowed: {sorted(_CAMERA_KEYS)}",
            source=src,
            field="camera",
        )
    for k in ("width", "height"):
        if k not in cam:
            raise CalibrationError("missing", source=src, field=f"camera.{k}")
    w = positive_int(cam["width"], src, "camera.width")
    h = positive_int(cam["height"], src, "camera.height")
    scalar = [k for k in ("fx", "fy", "cx", "cy") if k in cam]
    if "K" in cam:
        if scalar:
            raise CalibrationError(
                f"give either K or fx/fy/cx/cy, not both (got K and {scalar})",
                source=src,
                field="camera",
            )
        K = num_array(cam["K"], (3, 3), src, "camera.K")
    else:
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in cam]
        if missing:
            raise CalibrationError(
                f"missing {missing}: give K (3x3) or all of fx, fy, cx, cy",
                source=src,
                field="camera",
            )
        v = {k: float(num_array(cam[k], (), src, f"camera.{k}")) for k in ("fx", "fy", "cx", "cy")}
        K = np.array([[v["fx"], 0, v["cx"]], [0, v["fy"], v["cy"]], [0, 0, 1]], dtype=np.float64)
    dist = cam.get("dist", [])
    dist = (
        np.zeros(0)
        if dist is None or dist == []
        else num_array(dist, (len(dist),), src, "camera.dist")
    )
    return make_camera(
        K,
        w,
        h,
        dist,
        source=src,
        field="camera.K" if "K" in cam else "camera",
        dist_field="camera.dist",
    )


def _project_T(spec: Any, src: str | None) -> np.ndarray:
    fld = "T_cam_lidar"
    if not isinstance(spec, dict):
        raise CalibrationError(
            f"expected an object or null, got {type(spec).__name__}", source=src, field=fld
        )
    forms = ({"matrix"}, {"rotation", "translation"}, {"rpy_deg", "xyz"})
    keys = set(spec)
    if keys not in forms:
        raise CalibrationError(
            f"expected exactly one of {{matrix}}, {{rotation, translation}}, {{rpy_deg, xyz}}; "
            f"got keys {sorted(keys)}",
            source=src,
            field=fld,
        )
    if keys == {"matrix"}:
        m = np.asarray(spec["matrix"], dtype=object)
        shape = (3, 4) if m.shape == (3, 4) else (4, 4)
        T = num_array(spec["matrix"], shape, src, f"{fld}.matrix")
        if shape == (3, 4):
            T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
        sub = "matrix"
    elif keys == {"rotation", "translation"}:
        T = np.eye(4)
        T[:3, :3] = num_array(spec["rotation"], (3, 3), src, f"{fld}.rotation")
        T[:3, 3] = num_array(spec["translation"], (3,), src, f"{fld}.translation")
        sub = "rotation"
    else:
        rpy = np.radians(num_array(spec["rpy_deg"], (3,), src, f"{fld}.rpy_deg"))
        xyz = num_array(spec["xyz"], (3,), src, f"{fld}.xyz")
        T = rpy_xyz_to_T(rpy[0], rpy[1], rpy[2], tuple(xyz))
        sub = "rpy_deg"
    # Validate here so the error names the sub-field (Calibration re-checks the composition).
    check_rigid(T, src, f"{fld}.{sub}")
    return T


def loads_project_calibration(
    text: str, *, source: str | None = None, require_extrinsics: bool = True
) -> Calibration:
    """Parse the project calibration format ``wastedepth.calibration/1`` (JSON).

    Layout (every key below is checked; unknown keys are errors)::

        {"format": "wastedepth.calibration/1",
         "camera": {"width": 640, "height": 480,
                    "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],   # or "fx", "fy", "cx", "cy"
                    "dist": [k1, k2, p1, p2, k3]},                # optional, OpenCV order
         "T_cam_lidar": {"matrix": [[...4 numbers...] x4]}         # or 3x4
                     | {"rotation": [[3x3]], "translation": [x, y, z]}
                     | {"rpy_deg": [roll, pitch, yaw], "xyz": [x, y, z]}
                     | null,                                        # camera only
         "lidar_axes": "rep103" | "optical",                       # optional, default rep103
         "comment": "free text"}                                    # optional

    ``T_cam_lidar`` maps LiDAR points (x forward, y left, z up) to the camera optical frame
    (metres); rpy uses ``R = Rz(yaw) Ry(pitch) Rx(roll)`` in degrees. The key is required:
    a missing transform is never silently the identity; ``null`` declares a camera-only file
    (loadable only with ``require_extrinsics=False``, and then T is the identity).
    ``"lidar_axes": "optical"`` says the given transform expects LiDAR points already remapped
    to camera-style axes ``p = [-y, -z, x]`` (the convention of EPVelasco's MATLAB calibration);
    the loaded ``T_cam_lidar`` then includes that remap.
    """
    src = source
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise CalibrationError(f"not valid JSON: {e}", source=src) from None
    if not isinstance(doc, dict):
        raise CalibrationError(f"expected a JSON object, got {type(doc).__name__}", source=src)
    if doc.get("format") != PROJECT_FORMAT:
        raise CalibrationError(
            f"expected {PROJECT_FORMAT!r}, got {doc.get('format')!r}", source=src, field="format"
        )
    extra = set(doc) - _PROJECT_KEYS
    if extra:
        raise CalibrationError(
            f"unknown keys {sorted(extra)}; allowed: {sorted(_PROJECT_KEYS)}", source=src
        )
    if "camera" not in doc:
        raise CalibrationError("missing", source=src, field="camera")
    cam = _project_camera(doc["camera"], src)
    if "T_cam_lidar" not in doc:
        raise CalibrationError(
            "missing: give the LiDAR-to-camera transform, or null for a camera-only file "
            "(it is never assumed to be the identity)",
            source=src,
            field="T_cam_lidar",
        )
    axes = doc.get("lidar_axes", "rep103")
    if axes not in _LIDAR_AXES:
        raise CalibrationError(
            f"expected one of {_LIDAR_AXES}, got {axes!r}", source=src, field="lidar_axes"
        )
    if doc["T_cam_lidar"] is None:
        if require_extrinsics:
            raise CalibrationError(
                "is null (camera-only file) but LiDAR extrinsics are required here",
                source=src,
                field="T_cam_lidar",
            )
        return Calibration(camera=cam, T_cam_lidar=np.eye(4))
    T = _project_T(doc["T_cam_lidar"], src)
    if axes == "optical":
        remap = np.eye(4)
        remap[:3, :3] = R_OPTICAL_FROM_LIDAR
        T = T @ remap
    return with_source(cam, T, src, "T_cam_lidar")
