"""KITTI object ``calib/*.txt`` (``P0..P3``, ``R0_rect``, ``Tr_velo_to_cam``) as a calibration."""

from __future__ import annotations

import numpy as np

from wastedepth.calib import Calibration
from wastedepth.calib_formats.checks import (
    check_rigid,
    make_camera,
    num_array,
    positive_int,
    with_source,
)
from wastedepth.errors import CalibrationError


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


def check_kitti_request(image_size: tuple[int, int] | None, cam: int, src: str | None) -> None:
    """Raise unless an image size is given (KITTI files hold none) and ``cam`` is 0..3."""
    if image_size is None:
        raise CalibrationError(
            "KITTI calib files hold no image size: pass image_size=(width, height) "
            "(e.g. from the image that goes with it)",
            source=src,
            field="image_size",
        )
    if cam not in (0, 1, 2, 3):
        raise CalibrationError(f"cam must be 0..3, got {cam}", source=src, field="cam")


def loads_kitti_calibration(
    text: str,
    *,
    image_size: tuple[int, int] | None = None,
    cam: int = 2,
    source: str | None = None,
) -> Calibration:
    """Calibration of KITTI camera ``cam`` (0-3, default the left colour camera 2) from calib text.

    ``K = P[:, :3]``; the camera's baseline offset ``t = inv(K) @ P[:, 3]`` goes into the
    extrinsics so that ``K @ T_cam_lidar`` reproduces ``P @ R0_rect @ Tr_velo_to_cam`` exactly:
    ``T_cam_lidar = Translate(t) @ R0_rect @ Tr_velo_to_cam`` (rectified frame of camera ``cam``).
    KITTI files hold no image size; pass ``image_size=(width, height)`` (e.g. the image's shape).
    """
    src = source
    check_kitti_request(image_size, cam, src)
    d = parse_kitti_calib(text, source=src)
    pk = f"P{cam}"
    rk = "R_rect" if "R_rect" in d and "R0_rect" not in d else "R0_rect"
    tk = "Tr_velo_cam" if "Tr_velo_cam" in d and "Tr_velo_to_cam" not in d else "Tr_velo_to_cam"
    for k in (pk, rk, tk):
        if k not in d:
            raise CalibrationError(f"missing (have {sorted(d)})", source=src, field=k)
    P = num_array(d[pk], (3, 4), src, pk)
    R0 = np.eye(4)
    R0[:3, :3] = num_array(d[rk], (3, 3), src, rk)
    Tv = np.vstack([num_array(d[tk], (3, 4), src, tk), [0.0, 0.0, 0.0, 1.0]])
    w, h = (positive_int(v, src, "image_size") for v in image_size)
    camera = make_camera(P[:, :3], w, h, (), source=src, field=pk)
    tr = np.eye(4)
    tr[:3, 3] = np.linalg.solve(camera.K, P[:, 3])
    for k, m in ((rk, R0), (tk, Tv)):
        check_rigid(m, src, k)
    return with_source(camera, tr @ R0 @ Tv, src, tk)
