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
what was expected. YAML is read with PyYAML's safe loader (:mod:`wastedepth.yaml_text`, which
also takes OpenCV's ``%YAML:1.0`` header and ``!!opencv-matrix`` tags); XML goes through
``cv2.FileStorage``.

This module does the file reading and format detection; the parsers themselves, which take text
or parsed documents, live in :mod:`wastedepth.calib_formats` (one module per format) and are
re-exported here.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from wastedepth.calib import Calibration, CameraIntrinsics
from wastedepth.calib_formats.checks import make_camera
from wastedepth.calib_formats.json_intrinsics import intrinsics_from_json_dict
from wastedepth.calib_formats.kitti import (
    check_kitti_request,
    loads_kitti_calibration,
    parse_kitti_calib,
)
from wastedepth.calib_formats.opencv import intrinsics_from_opencv_dict, parse_opencv_yaml
from wastedepth.calib_formats.project import (
    PROJECT_FORMAT,
    dumps_project_calibration,
    loads_project_calibration,
)
from wastedepth.errors import CalibrationError

__all__ = [
    "KINDS",
    "PROJECT_FORMAT",
    "detect_kind",
    "dumps_project_calibration",
    "intrinsics_from_json_dict",
    "intrinsics_from_opencv_dict",
    "load_calibration",
    "load_intrinsics",
    "load_kitti_calibration",
    "load_opencv_intrinsics",
    "load_project_calibration",
    "loads_kitti_calibration",
    "loads_project_calibration",
    "make_camera",
    "parse_kitti_calib",
    "parse_opencv_yaml",
    "save_project_calibration",
]

KINDS = ("auto", "project", "opencv", "kitti", "json_intrinsics")


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError("file not found", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(f"cannot read: {e}", source=str(path)) from None


def _read_opencv_xml(path: Path) -> dict:
    import cv2  # only for this format: loading a calibration (``up`` does) loads no OpenCV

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
        doc = parse_opencv_yaml(_read_text(path), source=src)
    return intrinsics_from_opencv_dict(doc, source=src, rectified=rectified)


def load_kitti_calibration(
    path: str | Path, *, image_size: tuple[int, int] | None = None, cam: int = 2
) -> Calibration:
    """Calibration of KITTI camera ``cam`` from a calib txt file (see
    :func:`~wastedepth.calib_formats.kitti.loads_kitti_calibration`); ``image_size`` is required.
    """
    src = str(path)
    check_kitti_request(image_size, cam, src)  # before touching the file, as the error says why
    return loads_kitti_calibration(
        _read_text(Path(path)), image_size=image_size, cam=cam, source=src
    )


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
