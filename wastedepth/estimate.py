"""Per-object depth from a fused depth image and a box or a mask (paper section 2.3).

This is the public face of the estimators: :func:`estimate_depths` and :func:`estimate_methods`,
the method names and the defaults. The pieces live beside it, one job each:

- :mod:`wastedepth.estimate_regions`: the region of an object (its box shrunk about its centre,
  or its mask; exclusive right/bottom edges) and its 3D position (the box centre or mask
  centroid back-projected at the estimated depth, camera frame, metres);
- :mod:`wastedepth.estimate_paper`: the paper's ``average``, ``median``, ``nearest``, ``centre``
  (eq. 3-7), zero pixels ignored;
- :mod:`wastedepth.estimate_robust`: the project's ``centre_cluster`` (the default),
  ``nearest_cluster``, ``histogram_peak`` and ``trimmed``, and their :class:`RobustParams`;
- :mod:`wastedepth.estimate_result`: :class:`ObjectDepths` and the :class:`Status` codes.

Every method reports its *support* (``n_points``, ``spread_m``, the population standard
deviation of the support's depths, and ``frac_camera``/``frac_lidar``): the pixels it rests on.
"""

from __future__ import annotations

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.errors import InputError
from wastedepth.estimate_paper import PAPER_METHODS, centre_support, region_stats, region_support
from wastedepth.estimate_regions import DEFAULT_SHRINK, as_boxes, back_project, shrink_boxes
from wastedepth.estimate_result import REASONS, ObjectDepths, Status
from wastedepth.estimate_robust import (
    DEFAULT_METHOD,
    ROBUST_METHODS,
    RobustParams,
    robust_support,
)
from wastedepth.types import FusedDepth

METHODS = PAPER_METHODS + ROBUST_METHODS
_ALIASES = {
    "center": "centre",
    "mean": "average",
    "closest": "nearest",
    "min": "nearest",
    "center_cluster": "centre_cluster",
}
_RANGE_METHODS = frozenset(ROBUST_METHODS)

__all__ = [
    "DEFAULT_METHOD",
    "DEFAULT_SHRINK",
    "METHODS",
    "PAPER_METHODS",
    "REASONS",
    "ROBUST_METHODS",
    "ObjectDepths",
    "RobustParams",
    "Status",
    "canonical_method",
    "estimate_depths",
    "estimate_methods",
    "shrink_boxes",
]


def canonical_method(method: str) -> str:
    """The canonical name of ``method`` (aliases such as ``center`` accepted); else InputError."""
    m = _ALIASES.get(method, method)
    if m not in METHODS:
        raise InputError(f"unknown depth method {method!r}: expected one of {', '.join(METHODS)}")
    return m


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
    names = [canonical_method(m) for m in ([methods] if isinstance(methods, str) else methods)]
    if not (isinstance(shrink, int | float) and 0.0 <= shrink < 1.0):
        raise InputError(f"shrink: expected a fraction in [0, 1), got {shrink!r}")
    p = params or RobustParams()
    xyxy, m = as_boxes(boxes, masks)
    depth, source = fused.depth_m, fused.source
    H, W = depth.shape
    if m is not None and m.shape[1:] != (H, W):
        raise InputError(
            f"masks: expected masks of {W}x{H} (the depth image), got {m.shape[2]}x{m.shape[1]}"
        )
    n = len(xyxy)
    use_shrink = 0.0 if m is not None else float(shrink)
    regions = shrink_boxes(xyxy, use_shrink, W, H)
    empty_box = (xyxy[:, 2] <= xyxy[:, 0]) | (xyxy[:, 3] <= xyxy[:, 1])
    cu = np.floor((xyxy[:, 0] + xyxy[:, 2]) / 2).astype(np.int64)
    cv = np.floor((xyxy[:, 1] + xyxy[:, 3]) / 2).astype(np.int64)
    # Where each object's 3D position is taken: box centre in pixel-centre coordinates.
    uv = np.stack(
        [(xyxy[:, 0] + xyxy[:, 2]) / 2 - 0.5, (xyxy[:, 1] + xyxy[:, 3]) / 2 - 0.5], axis=1
    )

    k = len(names)
    d_out = np.full((k, n), np.nan)
    st_out = np.zeros((k, n), np.uint8)
    np_out = np.zeros((k, n), np.int64)
    sp_out = np.full((k, n), np.nan)
    fc_out = np.full((k, n), np.nan)
    fl_out = np.full((k, n), np.nan)
    need_sort = any(nm == "median" or nm in _RANGE_METHODS for nm in names)
    for i in range(n):
        x0, y0, x1, y1 = regions[i].tolist()
        if empty_box[i]:
            empty_mask = m is not None and not m[i].any()
            st_out[:, i] = Status.EMPTY_MASK if empty_mask else Status.EMPTY_BOX
            continue
        if x1 <= x0 or y1 <= y0:
            st_out[:, i] = Status.OUTSIDE_IMAGE
            continue
        dc = depth[y0:y1, x0:x1]
        sel = dc > 0
        if m is not None:
            mc = m[i, y0:y1, x0:x1]
            if not mc.any():
                st_out[:, i] = Status.EMPTY_MASK
                continue
            sel &= mc
            ys, xs = np.nonzero(mc)
            uv[i] = (xs.mean() + x0, ys.mean() + y0)
        vals = dc[sel]
        nv = len(vals)
        srcs = source[y0:y1, x0:x1][sel] if nv else None
        vs = np.sort(vals) if nv and need_sort else None
        stats = None  # of all the region's values, computed once for the paper's methods
        for j, nm in enumerate(names):
            if nm == "centre":
                u, v = int(cu[i]), int(cv[i])
                if not (0 <= u < W and 0 <= v < H):
                    st_out[j, i] = Status.OUTSIDE_IMAGE
                    continue
                sup = centre_support(depth, source, u, v)
                if sup is None:
                    st_out[j, i] = Status.CENTRE_NO_DEPTH
                    continue
            elif nv == 0:
                st_out[j, i] = Status.NO_DEPTH
                continue
            elif nm in _RANGE_METHODS:
                sup = robust_support(
                    nm, vs, vals, srcs, p, box=xyxy[i], region=(x0, y0, x1, y1), sel=sel
                )
            else:
                if stats is None:
                    stats = region_stats(vals, srcs)
                sup = region_support(nm, vals, vs, stats)
            d_out[j, i], np_out[j, i], sp_out[j, i], fc_out[j, i], fl_out[j, i] = sup
    out = {}
    for j, nm in enumerate(names):
        ok = st_out[j] == Status.OK
        xyz = np.full((n, 3), np.nan)
        if ok.any():
            xyz[ok] = back_project(uv[ok], d_out[j, ok], camera)
        out[nm] = ObjectDepths(
            depth_m=d_out[j],
            status=st_out[j],
            xyz_m=xyz,
            n_points=np_out[j],
            spread_m=sp_out[j],
            frac_camera=fc_out[j],
            frac_lidar=fl_out[j],
            region_xyxy=regions.copy(),
            method=nm,
            shrink=use_shrink,
            used_mask=m is not None,
        )
    return out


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
