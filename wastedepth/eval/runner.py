"""The one place where the evaluation calls the depth pipeline: fuse a frame, estimate a sweep.

Every experiment goes through these two functions, so the numbers measure exactly the code the
services run (projection with z-buffer, densification, fusion rules, estimators), and a change of
the pipeline's interface touches only this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wastedepth import estimate as est
from wastedepth.calib import Calibration
from wastedepth.estimate import ObjectDepths, canonical_method, estimate_methods
from wastedepth.fusion import fusion_config
from wastedepth.pipeline import DepthPipeline
from wastedepth.sensors import LidarModel
from wastedepth.types import FusedDepth, LidarScan


@dataclass(frozen=True)
class Modality:
    """Which sensors feed the fused depth image, and how the LiDAR is prepared.

    Attributes:
        name: label used in the tables ("fused", "camera", "lidar", ...).
        camera: use the depth camera.
        lidar: use the LiDAR.
        densify: LiDAR densification factor (1 = raw projected beams; paper: 2).
    """

    name: str
    camera: bool = True
    lidar: bool = True
    densify: int = 2


FUSED = Modality("fused")
FUSED_RAW = Modality("fused, no densify", densify=1)
CAMERA_ONLY = Modality("camera only", lidar=False)
LIDAR_ONLY = Modality("lidar only", camera=False)


def pipeline(modality: Modality, calib: Calibration, lidar_model: LidarModel | None):
    """The project's :class:`~wastedepth.pipeline.DepthPipeline` configured for ``modality``."""

    return DepthPipeline(calib, lidar_model, fusion_config(densify=max(int(modality.densify), 1)))


def fuse(
    modality: Modality,
    calib: Calibration,
    *,
    depth_raw: np.ndarray | None = None,
    depth_scale: float = 0.001,
    scan: LidarScan | None = None,
    lidar_model: LidarModel | None = None,
    with_lidar_image: bool = False,
):
    """The fused depth image of one frame with the sensors ``modality`` selects (an owned copy).

    With ``with_lidar_image`` returns ``(fused, lidar_depth_m)``, the projected (densified)
    LiDAR image as well (zeros when the LiDAR is not used), for pictures.
    """
    pipe = pipeline(modality, calib, lidar_model)
    cam = depth_raw if modality.camera else None
    lid_scan = scan if modality.lidar else None
    if cam is None and lid_scan is None:
        fused = FusedDepth(np.zeros((calib.camera.height, calib.camera.width), np.float32))
    else:
        fused = pipe.fuse(cam, depth_scale, lid_scan).copy()
    if with_lidar_image:
        lid = pipe.last_lidar_depth.copy() if lid_scan is not None else np.zeros_like(fused.depth_m)
        return fused, lid
    return fused


def fuse_frame(modality: Modality, frame, lidar_model: LidarModel | None, **kw):
    """:func:`fuse` of a simulator frame (a :class:`~wastedepth.simulate.SimFrame`: its
    calibration, raw depth, depth scale and scan); ``kw`` as for :func:`fuse`."""
    return fuse(
        modality,
        frame.calib,
        depth_raw=frame.depth_raw,
        depth_scale=frame.depth_scale,
        scan=frame.scan,
        lidar_model=lidar_model,
        **kw,
    )


def estimate_sweep_full(
    fused: FusedDepth,
    calib: Calibration,
    boxes: np.ndarray,
    *,
    methods: Sequence[str],
    shrinks: Sequence[float],
    masks: np.ndarray | None = None,
) -> dict[tuple[str, float | None], ObjectDepths]:
    """Every object's :class:`~wastedepth.estimate.ObjectDepths` for every (method, shrink),
    plus (method, None) for the masks when ``masks`` is given; methods by canonical name."""
    out: dict[tuple[str, float | None], ObjectDepths] = {}
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    methods = tuple(methods)
    if not methods:
        return out
    for s in shrinks:
        res = estimate_methods(fused, boxes, calib.camera, methods=methods, shrink=float(s))
        for m in methods:
            out[(m, float(s))] = res[canonical_method(m)]
    if masks is not None and len(boxes):
        res = estimate_methods(fused, boxes, calib.camera, methods=methods, masks=masks)
        for m in methods:
            out[(m, None)] = res[canonical_method(m)]
    return out


def estimate_sweep(
    fused: FusedDepth,
    calib: Calibration,
    boxes: np.ndarray,
    *,
    methods: Sequence[str],
    shrinks: Sequence[float],
    masks: np.ndarray | None = None,
) -> dict[tuple[str, float | None], np.ndarray]:
    """Depth (N,) of every object for every (method, shrink), plus (method, None) for the masks.

    Returns ``{(method, shrink): depth_m}``, NaN where an object got no depth; the key
    ``(method, None)`` holds the mask-region estimates when ``masks`` is given.
    """
    full = estimate_sweep_full(fused, calib, boxes, methods=methods, shrinks=shrinks, masks=masks)
    return {k: np.where(r.valid, r.depth_m, np.nan) for k, r in full.items()}


def methods_available() -> tuple[tuple[str, ...], tuple[str, ...], str]:
    """(paper methods, robust methods, default method) as the estimator module declares them."""

    return tuple(est.PAPER_METHODS), tuple(est.ROBUST_METHODS), est.DEFAULT_METHOD
