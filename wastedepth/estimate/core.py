"""Per-object depth of one frame by several methods at once, sharing the pixel extraction.

:func:`estimate_methods` is a short sequence of named steps: check the request
(:func:`_request`), extract each object's pixels once
(:func:`~wastedepth.estimate.regions.object_pixels`), run each method on them
(:func:`_method_result`, :func:`_support_of`; the project's methods then correct for the
frame's other objects, :mod:`~wastedepth.estimate.occlusion`), and gather the per-object
results into one :class:`ObjectDepths` per method (:class:`_Columns`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.errors import InputError
from wastedepth.estimate.frustum import frustum_support
from wastedepth.estimate.ground import ground_model
from wastedepth.estimate.occlusion import confidence, refine
from wastedepth.estimate.paper import (
    PAPER_METHODS,
    Support,
    centre_support,
    region_stats,
    region_support,
)
from wastedepth.estimate.regions import (
    DEFAULT_SHRINK,
    Pixels,
    as_boxes,
    back_project,
    box_centres,
    object_pixels,
    shrink_boxes,
)
from wastedepth.estimate.result import ObjectDepths, Status
from wastedepth.estimate.robust import (
    DEFAULT_METHOD,
    ROBUST_METHODS,
    RobustParams,
    robust_support,
)
from wastedepth.estimate.segment import class_height, segment_support
from wastedepth.types import SOURCE_LIDAR, Detections, FusedDepth

METHODS = PAPER_METHODS + ROBUST_METHODS
_ALIASES = {
    "center": "centre",
    "mean": "average",
    "closest": "nearest",
    "min": "nearest",
    "center_cluster": "centre_cluster",
}
_RANGE_METHODS = frozenset(ROBUST_METHODS) - {"frustum", "segment3d"}
# The project's methods read a frame's objects together (see estimate.occlusion); the paper's
# four read each box alone, as the paper does, and stay the baseline they are compared with.
OCCLUSION_METHODS = frozenset(ROBUST_METHODS)


def canonical_method(method: str) -> str:
    """The canonical name of ``method`` (aliases such as ``center`` accepted); else InputError."""
    m = _ALIASES.get(method, method)
    if m not in METHODS:
        raise InputError(f"unknown depth method {method!r}: expected one of {', '.join(METHODS)}")
    return m


@dataclass(frozen=True)
class _Request:
    """A checked estimation request: method names, boxes (N, 4), masks (N, H, W) or None."""

    names: tuple[str, ...]
    camera: CameraIntrinsics
    xyxy: np.ndarray
    masks: np.ndarray | None
    shrink: float  # the shrink applied (0 with masks)
    regions: np.ndarray  # (N, 4) int32 pixel regions, exclusive ends
    params: RobustParams
    heights: tuple[float | None, ...]  # each object's expected height (m) from its class
    wide: np.ndarray  # (N, 4) the regions of the boxes shrunk by params.seg_shrink (segment3d)


def _request(fused: FusedDepth, boxes, camera, methods, masks, shrink, params) -> _Request:
    """Check the caller's arguments against the depth image; raise InputError naming the bad one."""
    names = tuple(canonical_method(m) for m in ([methods] if isinstance(methods, str) else methods))
    if not (isinstance(shrink, int | float) and 0.0 <= shrink < 1.0):
        raise InputError(f"shrink: expected a fraction in [0, 1), got {shrink!r}")
    xyxy, m = as_boxes(boxes, masks)
    H, W = fused.depth_m.shape
    if m is not None and m.shape[1:] != (H, W):
        raise InputError(
            f"masks: expected masks of {W}x{H} (the depth image), got {m.shape[2]}x{m.shape[1]}"
        )
    used = 0.0 if m is not None else float(shrink)
    regions = shrink_boxes(xyxy, used, W, H)
    labels = boxes.labels if isinstance(boxes, Detections) and boxes.names else []
    heights = tuple(class_height(lb) for lb in labels) or (None,) * len(xyxy)
    params = params or RobustParams()
    wide = shrink_boxes(xyxy, params.seg_shrink, W, H) if "segment3d" in names else regions
    return _Request(names, camera, xyxy, m, used, regions, params, heights, wide)


def _support_of(
    method: str, fused: FusedDepth, req: _Request, i: int, px: Pixels, stats: list, wide=False
) -> Support | Status:
    """``method``'s depth of object ``i`` from its pixels, or the Status of why it has none.

    ``stats`` is a one-slot cache of the region's statistics, shared by the paper's methods.
    ``wide``: ``segment3d`` reads the box shrunk by at most ``params.seg_shrink`` rather than
    ``px`` (its first reading of an object; the occlusion step's rereadings keep ``px``).
    """
    if method == "centre":
        H, W = fused.depth_m.shape
        box = req.xyxy[i]
        u, v = int(np.floor((box[0] + box[2]) / 2)), int(np.floor((box[1] + box[3]) / 2))
        if not (0 <= u < W and 0 <= v < H):
            return Status.OUTSIDE_IMAGE
        sup = centre_support(fused.depth_m, fused.source, u, v)
        return Status.CENTRE_NO_DEPTH if sup is None else sup
    if len(px.vals) == 0:
        return Status.NO_DEPTH
    if method in ("frustum", "segment3d"):
        if np.count_nonzero(px.srcs == SOURCE_LIDAR) * 2 <= len(px.srcs):
            method = "centre_cluster"  # camera-dominated: see estimate.frustum
        elif method == "frustum":
            return frustum_support(px, req.xyxy[i], req.camera, req.params)
        else:
            if wide and req.masks is None and req.shrink > req.params.seg_shrink:
                px = _wide_pixels(fused, req, i, px)
            return segment_support(
                px,
                req.xyxy[i],
                req.camera,
                req.params,
                ground=ground_model(fused.ground),
                height_m=req.heights[i],
                masked=req.masks is not None,
            )
    if method in _RANGE_METHODS:
        return robust_support(
            method,
            px.vs,
            px.vals,
            px.srcs,
            req.params,
            box=req.xyxy[i],
            region=px.region,
            sel=px.sel,
            weights=px.weights(req.xyxy[i], req.params.centre_sigma)
            if method == "centre_cluster"
            else None,
        )
    if not stats:
        stats.append(region_stats(px.vals, px.srcs))
    return region_support(method, px.vals, px.vs, stats[0])


def _wide_pixels(fused: FusedDepth, req: _Request, i: int, px: Pixels) -> Pixels:
    """Object ``i``'s pixels in its box shrunk by ``params.seg_shrink`` (``px`` if none)."""
    wide = object_pixels(fused, req.xyxy[i], req.wide[i], None, False)
    return wide if isinstance(wide, Pixels) and len(wide.vals) else px


class _Columns:
    """Per-method output arrays of N objects, filled object by object."""

    def __init__(self, n: int):
        self.depth_m = np.full(n, np.nan)
        self.status = np.zeros(n, np.uint8)
        self.n_points = np.zeros(n, np.int64)
        self.spread_m = np.full(n, np.nan)
        self.frac_camera = np.full(n, np.nan)
        self.frac_lidar = np.full(n, np.nan)
        self.occluded = np.full(n, np.nan)
        self.confidence = np.full(n, np.nan)

    def put(self, i: int, result: Support | Status) -> None:
        if isinstance(result, Status):
            self.status[i] = result
            return
        self.depth_m[i], self.n_points[i], self.spread_m[i] = result[:3]
        self.frac_camera[i], self.frac_lidar[i] = result[3:5]

    def result(
        self, method: str, req: _Request, centroids: np.ndarray, camera: CameraIntrinsics
    ) -> ObjectDepths:
        ok = self.status == Status.OK
        xyz = np.full((len(ok), 3), np.nan)
        if ok.any():
            xyz[ok] = back_project(centroids[ok], self.depth_m[ok], camera)
        return ObjectDepths(
            depth_m=self.depth_m,
            status=self.status,
            xyz_m=xyz,
            n_points=self.n_points,
            spread_m=self.spread_m,
            frac_camera=self.frac_camera,
            frac_lidar=self.frac_lidar,
            region_xyxy=req.regions.copy(),
            occluded=self.occluded,
            confidence=self.confidence,
            method=method,
            shrink=req.shrink,
            used_mask=req.masks is not None,
        )


def estimate_methods(
    fused: FusedDepth,
    boxes,
    camera: CameraIntrinsics,
    *,
    methods=(DEFAULT_METHOD,),
    masks: np.ndarray | None = None,
    shrink: float = DEFAULT_SHRINK,
    params: RobustParams | None = None,
) -> dict[str, ObjectDepths]:
    """Depths of every object by several methods at once, sharing the pixel extraction.

    Args:
        fused: the fused depth image (H, W) of the frame.
        boxes: (N, 4) xyxy pixels or :class:`Detections`; may be None when ``masks`` is given.
        camera: intrinsics of the image (for the 3D positions).
        methods: names from :data:`METHODS` (aliases ``center``, ``mean``, ``closest`` accepted).
        masks: optional (N, H, W) bool masks; when given they define the regions (no shrink).
        shrink: fraction removed from each box side, in [0, 1).
        params: parameters of the robust methods.

    Returns:
        ``{method: ObjectDepths}`` keyed by canonical method name, objects in input order.
    """
    req = _request(fused, boxes, camera, methods, masks, shrink, params)
    n = len(req.xyxy)
    need_sort = any(nm == "median" or nm in ROBUST_METHODS for nm in req.names)
    pixels = [
        object_pixels(
            fused,
            req.xyxy[i],
            req.regions[i],
            None if req.masks is None else req.masks[i],
            need_sort,
        )
        for i in range(n)
    ]
    centroids = box_centres(req.xyxy)
    for i, px in enumerate(pixels):
        if isinstance(px, Pixels):
            centroids[i] = px.centroid
    stats: list[list] = [[] for _ in range(n)]  # per object, shared by the paper's methods
    out = {}
    for nm in req.names:
        cols = _method_result(nm, fused, req, pixels, stats)
        out[nm] = cols.result(nm, req, centroids, camera)
    return out


def _method_result(
    method: str,
    fused: FusedDepth,
    req: _Request,
    pixels: list[Pixels | Status],
    stats: list[list],
) -> _Columns:
    """One method's estimates of every object; the project's methods then read the objects
    together (:func:`~wastedepth.estimate.occlusion.refine`) and say how far to trust each.
    ``stats`` holds each object's region statistics once computed (one slot per object), so
    the paper's methods of one call share them."""
    n = len(pixels)
    first = [
        px if isinstance(px, Status) else _support_of(method, fused, req, i, px, stats[i], True)
        for i, px in enumerate(pixels)
    ]
    cols = _Columns(n)
    if method not in OCCLUSION_METHODS:
        for i, est in enumerate(first):
            cols.put(i, est)
        return cols
    final, cols.occluded[:] = refine(
        req.xyxy,
        pixels,
        first,
        lambda i, px: _support_of(method, fused, req, i, px, []),
        req.params,
        fused.depth_m,
    )
    for i, est in enumerate(final):
        cols.put(i, est)
        px = pixels[i]
        if isinstance(px, Pixels):
            cols.confidence[i] = confidence(est, cols.occluded[i], len(px.vals), req.params)
    return cols


def estimate_depths(
    fused: FusedDepth,
    boxes,
    camera: CameraIntrinsics,
    *,
    method: str = DEFAULT_METHOD,
    masks: np.ndarray | None = None,
    shrink: float = DEFAULT_SHRINK,
    params: RobustParams | None = None,
) -> ObjectDepths:
    """Depths of every object by one method; see :func:`estimate_methods` for the arguments."""
    name = canonical_method(method)
    return estimate_methods(
        fused, boxes, camera, methods=(name,), masks=masks, shrink=shrink, params=params
    )[name]
