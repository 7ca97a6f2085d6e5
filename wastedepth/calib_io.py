"""Calibration file loaders (and the project format's writer).

Formats read, each into the immutable :class:`wastedepth.calib.Calibration` /
:class:`wastedepth.calib.CameraIntrinsics`:

- ``project``: the project's own JSON file, intrinsics + extrinsics (see
  :func:`loads_project_calibration` and ``docs/calibration.md``); written by
  :func:`dumps_project_calibration`.
- ``opencv``: OpenCV ``FileStorage`` YAML/XML (``camera_matrix``, ``distortion_coefficients``,
  ``image_width``, ``image_height``) and ROS ``camera_info`` YAML (the same keys, matrices as
  ``{rows, cols, data}``, plus ``distortion_model`` and optionally ``projection_matrix``).
  Intrinsics only.
- ``kitti``: KITTI object ``calib/*.txt`` (``P0..P3``, ``R0_rect``, ``Tr_velo_to_cam``).
  It holds no image size: pass ``image_size=(width, height)``.
- ``json_intrinsics``: Open3D ``PinholeCameraIntrinsic`` JSON (``width``, ``height``,
  ``intrinsic_matrix`` as 9 numbers, column-major) and RealSense ``rs2_intrinsics`` JSON
  (``width``, ``height``, ``fx``, ``fy``, ``ppx``, ``ppy``, ``coeffs``, ``model``). Intrinsics only.

Every problem raises :class:`wastedepth.errors.CalibrationError` naming the file, the field and
what was expected. YAML is read by a small parser for the flat subset these files use (mappings,
scalars, ``[...]`` lists, ``- item`` lists, OpenCV ``!!opencv-matrix`` tags), so there is no
PyYAML dependency; XML goes through ``cv2.FileStorage``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from wastedepth.calib import (
    R_OPTICAL_FROM_LIDAR,
    Calibration,
    CameraIntrinsics,
    _check_rigid,
    rpy_xyz_to_T,
)
from wastedepth.errors import CalibrationError

PROJECT_FORMAT = "wastedepth.calibration/1"
KINDS = ("auto", "project", "opencv", "kitti", "json_intrinsics")

_PROJECT_KEYS = {"format", "camera", "T_cam_lidar", "lidar_axes", "comment"}
_CAMERA_KEYS = {"width", "height", "K", "fx", "fy", "cx", "cy", "dist"}
_LIDAR_AXES = ("rep103", "optical")


# --------------------------------------------------------------------------------------------
# shared validation


def _num_array(value: Any, shape: tuple[int, ...], src: str | None, fld: str) -> np.ndarray:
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


def _int(value: Any, src: str | None, fld: str) -> int:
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
    K = _num_array(K, (3, 3), source, field)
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


def _calibration(cam: CameraIntrinsics, T: np.ndarray, src: str | None, fld: str) -> Calibration:
    try:
        return Calibration(camera=cam, T_cam_lidar=T)
    except CalibrationError as e:
        raise CalibrationError(e.problem, source=src, field=fld) from None


# --------------------------------------------------------------------------------------------
# project format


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
    w = _int(cam["width"], src, "camera.width")
    h = _int(cam["height"], src, "camera.height")
    scalar = [k for k in ("fx", "fy", "cx", "cy") if k in cam]
    if "K" in cam:
        if scalar:
            raise CalibrationError(
                f"give either K or fx/fy/cx/cy, not both (got K and {scalar})",
                source=src,
                field="camera",
            )
        K = _num_array(cam["K"], (3, 3), src, "camera.K")
    else:
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in cam]
        if missing:
            raise CalibrationError(
                f"missing {missing}: give K (3x3) or all of fx, fy, cx, cy",
                source=src,
                field="camera",
            )
        v = {k: float(_num_array(cam[k], (), src, f"camera.{k}")) for k in ("fx", "fy", "cx", "cy")}
        K = np.array([[v["fx"], 0, v["cx"]], [0, v["fy"], v["cy"]], [0, 0, 1]], dtype=np.float64)
    dist = cam.get("dist", [])
    dist = (
        np.zeros(0)
        if dist is None or dist == []
        else _num_array(dist, (len(dist),), src, "camera.dist")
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
        T = _num_array(spec["matrix"], shape, src, f"{fld}.matrix")
        if shape == (3, 4):
            T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
        sub = "matrix"
    elif keys == {"rotation", "translation"}:
        T = np.eye(4)
        T[:3, :3] = _num_array(spec["rotation"], (3, 3), src, f"{fld}.rotation")
        T[:3, 3] = _num_array(spec["translation"], (3,), src, f"{fld}.translation")
        sub = "rotation"
    else:
        rpy = np.radians(_num_array(spec["rpy_deg"], (3,), src, f"{fld}.rpy_deg"))
        xyz = _num_array(spec["xyz"], (3,), src, f"{fld}.xyz")
        T = rpy_xyz_to_T(rpy[0], rpy[1], rpy[2], tuple(xyz))
        sub = "rpy_deg"
    # Validate here so the error names the sub-field (Calibration re-checks the composition).
    try:
        _check_rigid(T, f"{fld}.{sub}")
    except CalibrationError as e:
        raise CalibrationError(e.problem, source=src, field=e.field) from None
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
    return _calibration(cam, T, src, "T_cam_lidar")


# --------------------------------------------------------------------------------------------
# OpenCV / ROS YAML


def _yaml_scalar(s: str) -> Any:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
        return s[1:-1]
    low = s.lower()
    if low in ("null", "~", ""):
        return None
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    if low in (".nan", "nan"):
        return float("nan")
    if low in (".inf", "inf", "+.inf"):
        return float("inf")
    if low in ("-.inf", "-inf"):
        return float("-inf")
    return s


def _strip_comment(line: str) -> str:
    out, quote = [], None
    for ch in line:
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out).rstrip()


def parse_simple_yaml(text: str, *, source: str | None = None) -> dict[str, Any]:
    """Parse the flat YAML subset of OpenCV/ROS calibration files into nested dicts and lists.

    Supports indentation-nested mappings, scalars, flow lists ``[a, b, ...]`` (also spanning
    lines), block lists of scalars (``- a``), comments, the ``%YAML`` directive, ``---`` and
    ``!!tags`` (ignored). Anything else raises :class:`CalibrationError`.
    """
    lines: list[tuple[int, str, int]] = []
    raw = text.splitlines()
    i = 0
    while i < len(raw):
        line = _strip_comment(raw[i])
        lineno = i + 1
        i += 1
        if not line.strip() or line.lstrip().startswith("%") or line.strip() in ("---", "..."):
            continue
        # join a flow list that spans lines
        while line.count("[") > line.count("]") and i < len(raw):
            line += " " + _strip_comment(raw[i]).strip()
            i += 1
        if "\t" in line[: len(line) - len(line.lstrip())]:
            raise CalibrationError(f"line {lineno}: tabs in indentation", source=source)
        lines.append((len(line) - len(line.lstrip()), line.strip(), lineno))

    def value_of(s: str, lineno: int) -> Any:
        s = re.sub(r"^!!?[\w:.-]+\s*", "", s.strip())
        if s.startswith("["):
            if not s.endswith("]"):
                raise CalibrationError(f"line {lineno}: unterminated list", source=source)
            body = s[1:-1].strip()
            return [] if not body else [_yaml_scalar(x) for x in body.split(",") if x.strip()]
        if s.startswith("{"):
            raise CalibrationError(
                f"line {lineno}: flow mappings {{...}} are not supported", source=source
            )
        return _yaml_scalar(s)

    def block(pos: int, indent: int) -> tuple[Any, int]:
        if lines[pos][1].startswith("- ") or lines[pos][1] == "-":
            items = []
            while pos < len(lines) and lines[pos][0] == indent and lines[pos][1].startswith("-"):
                items.append(value_of(lines[pos][1][1:], lines[pos][2]))
                pos += 1
            return items, pos
        mapping: dict[str, Any] = {}
        while pos < len(lines) and lines[pos][0] == indent:
            ind, content, lineno = lines[pos]
            m = re.match(r"""^("[^"]*"|'[^']*'|[^:]+?)\s*:(\s+(.*))?$""", content)
            if not m:
                raise CalibrationError(
                    f"line {lineno}: expected 'key: value', got {content!r}", source=source
                )
            key = m.group(1).strip("\"'")
            rest = (m.group(3) or "").strip()
            pos += 1
            if re.fullmatch(r"(!!?[\w:.-]+)?", rest):  # nested block (maybe tagged)
                if pos < len(lines) and lines[pos][0] > ind:
                    mapping[key], pos = block(pos, lines[pos][0])
                elif pos < len(lines) and lines[pos][0] == ind and lines[pos][1].startswith("-"):
                    mapping[key], pos = block(pos, ind)
                else:
                    mapping[key] = None
            else:
                mapping[key] = value_of(rest, lineno)
        if pos < len(lines) and lines[pos][0] > indent:
            raise CalibrationError(f"line {lines[pos][2]}: unexpected indentation", source=source)
        return mapping, pos

    if not lines:
        raise CalibrationError("empty file", source=source)
    doc, pos = block(0, lines[0][0])
    if pos != len(lines) or not isinstance(doc, dict):
        raise CalibrationError(
            f"line {lines[min(pos, len(lines) - 1)][2]}: cannot parse", source=source
        )
    return doc


def _matrix_node(node: Any, src: str | None, fld: str) -> np.ndarray:
    """An OpenCV/ROS matrix node (``{rows, cols, data}`` or a bare list) as a 2-D array."""
    if isinstance(node, dict):
        for k in ("rows", "cols", "data"):
            if k not in node:
                raise CalibrationError(f"missing '{k}' in matrix", source=src, field=fld)
        rows = _int(node["rows"], src, f"{fld}.rows")
        cols = _int(node["cols"], src, f"{fld}.cols")
        return _num_array(node["data"], (rows, cols), src, f"{fld}.data")
    if isinstance(node, list):
        return _num_array(node, (len(node),), src, fld)[None, :]
    raise CalibrationError(f"expected a matrix, got {node!r}", source=src, field=fld)


def _first_key(doc: dict, names: tuple[str, ...]) -> str | None:
    return next((n for n in names if n in doc), None)


def intrinsics_from_opencv_dict(
    doc: dict, *, source: str | None = None, rectified: bool = False
) -> CameraIntrinsics:
    """Intrinsics from a parsed OpenCV ``FileStorage`` or ROS ``camera_info`` document.

    ``rectified=True`` uses the ROS ``projection_matrix`` (P[:, :3], no distortion), i.e. the
    camera of the rectified image, instead of ``camera_matrix`` + distortion.
    """
    src = source
    kw = _first_key(doc, ("image_width", "width"))
    kh = _first_key(doc, ("image_height", "height"))
    if kw is None or kh is None:
        raise CalibrationError("missing image size", source=src, field="image_width/image_height")
    w, h = _int(doc[kw], src, kw), _int(doc[kh], src, kh)
    kk = _first_key(doc, ("camera_matrix", "K"))
    if kk is None:
        raise CalibrationError("missing", source=src, field="camera_matrix")
    K = _matrix_node(doc[kk], src, kk)
    if K.shape != (3, 3):
        raise CalibrationError(f"expected 3x3, got {K.shape[0]}x{K.shape[1]}", source=src, field=kk)
    model = doc.get("distortion_model")
    if model is not None and model not in ("plumb_bob", "rational_polynomial", "none", ""):
        raise CalibrationError(
            f"unsupported {model!r}: expected plumb_bob or rational_polynomial (the OpenCV pinhole "
            "model); convert fisheye/equidistant calibrations first",
            source=src,
            field="distortion_model",
        )
    kd = _first_key(doc, ("distortion_coefficients", "D"))
    dist = np.zeros(0)
    node = doc.get(kd) if kd is not None else None
    empty = node in (None, []) or (isinstance(node, dict) and node.get("data") == [])
    if not empty:  # ROS writes "data: []" (cols 0) for rectified streams
        dist = _matrix_node(node, src, kd).reshape(-1)
    if rectified:
        if "projection_matrix" not in doc:
            raise CalibrationError(
                "missing (needed for rectified=True)", source=src, field="projection_matrix"
            )
        P = _matrix_node(doc["projection_matrix"], src, "projection_matrix")
        if P.shape != (3, 4):
            raise CalibrationError(
                f"expected 3x4, got {P.shape}", source=src, field="projection_matrix"
            )
        return make_camera(P[:, :3], w, h, (), source=src, field="projection_matrix")
    if "projection_matrix" in doc:
        P = _matrix_node(doc["projection_matrix"], src, "projection_matrix")
        if P.shape != (3, 4):
            raise CalibrationError(
                f"expected 3x4, got {P.shape}", source=src, field="projection_matrix"
            )
    return make_camera(
        K, w, h, dist, source=src, field=kk, dist_field=kd or "distortion_coefficients"
    )


def _read_opencv_xml(path: Path) -> dict:
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CalibrationError("cannot be read by cv2.FileStorage", source=str(path))
        doc: dict[str, Any] = {}
        for name in fs.root().keys():
            node = fs.getNode(name)
            if node.isInt() or node.isReal():
                doc[name] = node.real()
            elif node.isString():
                doc[name] = node.string()
            else:
                m = node.mat()
                if m is not None:
                    doc[name] = {
                        "rows": m.shape[0],
                        "cols": m.shape[1] if m.ndim > 1 else 1,
                        "data": np.asarray(m, np.float64).reshape(-1).tolist(),
                    }
        return doc
    finally:
        fs.release()


def load_opencv_intrinsics(path: str | Path, *, rectified: bool = False) -> CameraIntrinsics:
    """Intrinsics from an OpenCV ``FileStorage`` YAML/XML or a ROS ``camera_info`` YAML file."""
    path = Path(path)
    src = str(path)
    if path.suffix.lower() == ".xml":
        doc = _read_opencv_xml(path)
    else:
        doc = parse_simple_yaml(_read_text(path), source=src)
    return intrinsics_from_opencv_dict(doc, source=src, rectified=rectified)


# --------------------------------------------------------------------------------------------
# KITTI


def parse_kitti_calib(text: str, *, source: str | None = None) -> dict[str, np.ndarray]:
    """KITTI calib text (``KEY: v1 v2 ...`` per line) as a dict of flat float64 arrays."""
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise CalibrationError(
                f"line {lineno}: expected 'KEY: numbers', got {line[:40]!r}", source=source
            )
        try:
            vals = np.array([float(x) for x in rest.split()], dtype=np.float64)
        except ValueError:
            raise CalibrationError(
                f"line {lineno}: not numbers", source=source, field=key.strip()
            ) from None
        out[key.strip()] = vals
    return out


def load_kitti_calibration(
    path: str | Path, *, image_size: tuple[int, int] | None = None, cam: int = 2
) -> Calibration:
    """Calibration of KITTI camera ``cam`` (0-3, default the left colour camera 2) from calib txt.

    ``K = P[:, :3]``; the camera's baseline offset ``t = inv(K) @ P[:, 3]`` goes into the
    extrinsics so that ``K @ T_cam_lidar`` reproduces ``P @ R0_rect @ Tr_velo_to_cam`` exactly:
    ``T_cam_lidar = Translate(t) @ R0_rect @ Tr_velo_to_cam`` (rectified frame of camera ``cam``).
    KITTI files hold no image size; pass ``image_size=(width, height)`` (e.g. the image's shape).
    """
    src = str(path)
    if image_size is None:
        raise CalibrationError(
            "KITTI calib files hold no image size: pass image_size=(width, height) "
            "(e.g. from the image that goes with it)",
            source=src,
            field="image_size",
        )
    if cam not in (0, 1, 2, 3):
        raise CalibrationError(f"cam must be 0..3, got {cam}", source=src, field="cam")
    d = parse_kitti_calib(_read_text(Path(path)), source=src)
    pk = f"P{cam}"
    rk = "R_rect" if "R_rect" in d and "R0_rect" not in d else "R0_rect"
    tk = "Tr_velo_cam" if "Tr_velo_cam" in d and "Tr_velo_to_cam" not in d else "Tr_velo_to_cam"
    for k in (pk, rk, tk):
        if k not in d:
            raise CalibrationError(f"missing (have {sorted(d)})", source=src, field=k)
    P = _num_array(d[pk], (3, 4), src, pk)
    R0 = np.eye(4)
    R0[:3, :3] = _num_array(d[rk], (3, 3), src, rk)
    Tv = np.vstack([_num_array(d[tk], (3, 4), src, tk), [0.0, 0.0, 0.0, 1.0]])
    w, h = (_int(v, src, "image_size") for v in image_size)
    camera = make_camera(P[:, :3], w, h, (), source=src, field=pk)
    tr = np.eye(4)
    tr[:3, 3] = np.linalg.solve(camera.K, P[:, 3])
    for k, m in ((rk, R0), (tk, Tv)):
        try:
            _check_rigid(m, k)
        except CalibrationError as e:
            raise CalibrationError(e.problem, source=src, field=k) from None
    return _calibration(camera, tr @ R0 @ Tv, src, tk)


# --------------------------------------------------------------------------------------------
# Open3D / RealSense JSON intrinsics

_O3D_KEYS = {"width", "height", "intrinsic_matrix"}
_RS2_KEYS = {"width", "height", "fx", "fy", "ppx", "ppy", "coeffs", "model"}
_RS2_FORWARD_MODELS = ("brown_conrady", "modified_brown_conrady", "none")


def intrinsics_from_json_dict(doc: Any, *, source: str | None = None) -> CameraIntrinsics:
    """Intrinsics from an Open3D ``PinholeCameraIntrinsic`` or RealSense ``rs2_intrinsics`` dict.

    Open3D writes ``intrinsic_matrix`` column-major (``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``).
    RealSense ``model`` must be a forward model (Brown-Conrady, taken as OpenCV k1 k2 p1 p2 k3;
    RealSense's "modified" variant differs slightly in the tangential term) or carry all-zero
    coefficients (the D400 colour stream's "Inverse Brown Conrady" usually does).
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
        K = _num_array(doc["intrinsic_matrix"], (9,), src, "intrinsic_matrix").reshape(3, 3).T
        return make_camera(
            K,
            _int(doc["width"], src, "width"),
            _int(doc["height"], src, "height"),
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
        v = {k: float(_num_array(doc[k], (), src, k)) for k in ("fx", "fy", "ppx", "ppy")}
        K = np.array([[v["fx"], 0, v["ppx"]], [0, v["fy"], v["ppy"]], [0, 0, 1]])
        coeffs = doc.get("coeffs") or []
        dist = _num_array(coeffs, (len(coeffs),), src, "coeffs") if coeffs else np.zeros(0)
        model = str(doc.get("model", "none")).lower().replace(" ", "_").replace("distortion.", "")
        if np.any(dist) and model not in _RS2_FORWARD_MODELS:
            raise CalibrationError(
                f"distortion model {doc.get('model')!r} with non-zero coefficients is not "
                "supported "
                f"(expected one of {_RS2_FORWARD_MODELS})",
                source=src,
                field="model",
            )
        if not np.any(dist):
            dist = np.zeros(0)
        return make_camera(
            K,
            _int(doc["width"], src, "width"),
            _int(doc["height"], src, "height"),
            dist,
            source=src,
            field="fx/fy/ppx/ppy",
        )
    raise CalibrationError(
        "not a known intrinsics JSON: expected Open3D (width, height, intrinsic_matrix) "
        "or rs2 (width, height, fx, fy, ppx, ppy, coeffs, model)",
        source=src,
    )


# --------------------------------------------------------------------------------------------
# entry points


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError("file not found", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(f"cannot read: {e}", source=str(path)) from None


def detect_kind(path: str | Path, text: str | None = None) -> str:
    """Guess the calibration format of ``path`` from its extension and first bytes."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".xml":
        return "opencv"
    text = _read_text(path) if text is None else text
    head = text.lstrip()[:4096]
    if ext == ".json" or head.startswith("{"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibrationError(f"not valid JSON: {e}", source=str(path)) from None
        return "project" if isinstance(doc, dict) and "format" in doc else "json_intrinsics"
    if re.search(r"^\s*(P2|P0|Tr_velo_to_cam|R0_rect)\s*:", head, re.M):
        return "kitti"
    if ext in (".yaml", ".yml") or head.startswith("%YAML") or "camera_matrix" in head:
        return "opencv"
    raise CalibrationError(
        "unknown calibration format: expected project JSON, OpenCV/ROS YAML or XML, "
        "KITTI calib txt, or Open3D/RealSense intrinsics JSON",
        source=str(path),
    )


def load_calibration(
    path: str | Path,
    *,
    image_size: tuple[int, int] | None = None,
    kind: str = "auto",
    require_extrinsics: bool = True,
    kitti_cam: int = 2,
) -> Calibration:
    """Load a calibration file of any supported format (``kind`` in :data:`KINDS`).

    Intrinsics-only formats (OpenCV/ROS YAML, Open3D/RealSense JSON, a project file with
    ``"T_cam_lidar": null``) hold no LiDAR extrinsics: they raise unless
    ``require_extrinsics=False``, which gives an identity ``T_cam_lidar`` for camera-only use.
    ``image_size`` (width, height) is required for KITTI files and, where given for other
    formats, must match the file's size.
    """
    path = Path(path)
    src = str(path)
    if kind not in KINDS:
        raise CalibrationError(
            f"unknown kind {kind!r}, expected one of {KINDS}", source=src, field="kind"
        )
    text = None if path.suffix.lower() == ".xml" else _read_text(path)
    if kind == "auto":
        kind = detect_kind(path, text)
    if kind == "kitti":
        return load_kitti_calibration(path, image_size=image_size, cam=kitti_cam)
    if kind == "project":
        calib = loads_project_calibration(text, source=src, require_extrinsics=require_extrinsics)
    else:
        cam = load_intrinsics(path, kind=kind)
        if require_extrinsics:
            raise CalibrationError(
                f"{kind} file holds camera intrinsics only, no LiDAR-to-camera transform; "
                "use a project calibration file (see docs/calibration.md) to project LiDAR",
                source=src,
                field="T_cam_lidar",
            )
        calib = Calibration(camera=cam, T_cam_lidar=np.eye(4))
    _check_size(calib.camera, image_size, src)
    return calib


def _check_size(cam: CameraIntrinsics, image_size: tuple[int, int] | None, src: str) -> None:
    if image_size is not None and tuple(int(v) for v in image_size) != cam.size:
        raise CalibrationError(
            f"calibration is for {cam.width}x{cam.height} but the image is "
            f"{int(image_size[0])}x{int(image_size[1])}",
            source=src,
            field="image size",
        )


def load_intrinsics(
    path: str | Path, *, kind: str = "auto", image_size: tuple[int, int] | None = None
) -> CameraIntrinsics:
    """Camera intrinsics from any supported file (the camera part of a full calibration too)."""
    path = Path(path)
    src = str(path)
    text = None if path.suffix.lower() == ".xml" else _read_text(path)
    if kind == "auto":
        kind = detect_kind(path, text)
    if kind == "opencv":
        cam = load_opencv_intrinsics(path)
    elif kind == "json_intrinsics":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibrationError(f"not valid JSON: {e}", source=src) from None
        cam = intrinsics_from_json_dict(doc, source=src)
    elif kind == "project":
        cam = loads_project_calibration(text, source=src, require_extrinsics=False).camera
    elif kind == "kitti":
        cam = load_kitti_calibration(path, image_size=image_size).camera
    else:
        raise CalibrationError(
            f"unknown kind {kind!r}, expected one of {KINDS}", source=src, field="kind"
        )
    _check_size(cam, image_size, src)
    return cam


def load_project_calibration(path: str | Path, *, require_extrinsics: bool = True) -> Calibration:
    """Read a project-format file (see :func:`loads_project_calibration`)."""
    return loads_project_calibration(
        _read_text(Path(path)), source=str(path), require_extrinsics=require_extrinsics
    )


def save_project_calibration(
    path: str | Path, calib: Calibration, *, camera_only: bool = False
) -> None:
    """Write ``calib`` to ``path`` in the project format."""
    Path(path).write_text(
        dumps_project_calibration(calib, camera_only=camera_only), encoding="utf-8"
    )
