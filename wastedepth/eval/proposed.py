"""An estimator proposed by the evaluation for :mod:`wastedepth.estimate`: ``centre_cluster``.

What the measurements show (``docs/results.md``): the box-only methods fail in two opposite
ways. A thin object in front of a far background (KITTI pedestrians, a bottle against a wall)
puts a *far majority* in the box: ``average``, ``trimmed`` and (at small shrink) ``median`` land
on the background, while ``nearest_cluster`` is right. An occluder in front of the object (a
parked car before a pedestrian, one bottle before another) puts a *near minority* in the box:
``nearest_cluster`` and ``nearest`` land on the occluder, while ``median`` is right. From the
depth values alone the two cases look alike (a near minority and a far majority).

Where the pixels lie tells them apart: the object is what the detector centred its box on,
while background surrounds it and occluders enter from a side. ``centre_cluster`` splits the
region's depths into clusters at gaps (the same rule as ``nearest_cluster``:
``max(gap_abs_m, gap_rel * depth)``), weights every pixel by a Gaussian of its distance from the
box centre (``sigma`` in units of the box half-size, so a pixel on the edge of a 40 %-shrunk
box weighs ``exp(-0.6^2 / (2 sigma^2))``), and takes the median of the cluster with the largest
total weight.

This module is evaluation code (a candidate measured beside the others); adopting it means
moving :func:`centre_cluster` into ``wastedepth/estimate.py``.
"""

from __future__ import annotations

import numpy as np

from wastedepth.types import FusedDepth

PROPOSED_METHODS = ("centre_cluster",)


def centre_cluster(
    fused: FusedDepth,
    boxes: np.ndarray,
    shrink: float,
    *,
    gap_abs_m: float = 0.10,
    gap_rel: float = 0.04,
    sigma: float = 0.35,
) -> np.ndarray:
    """(N,) depth (m) of each box by the centre-weighted cluster rule; NaN where the region has no data.

    Args:
        fused: the fused depth image.
        boxes: (N, 4) xyxy pixels (exclusive right/bottom edges).
        shrink: box shrink as in :func:`wastedepth.estimate.shrink_boxes`.
        gap_abs_m, gap_rel: cluster split rule (as ``nearest_cluster``).
        sigma: width of the centre weight, in box half-sizes.
    """
    from wastedepth.estimate import shrink_boxes

    depth = fused.depth_m
    H, W = depth.shape
    b = np.asarray(boxes, float).reshape(-1, 4)
    regions = shrink_boxes(b, shrink, W, H)
    out = np.full(len(b), np.nan)
    for i, (x0, y0, x1, y1) in enumerate(regions.tolist()):
        if x1 <= x0 or y1 <= y0:
            continue
        d = depth[y0:y1, x0:x1]
        ys, xs = np.nonzero(d > 0)
        if len(ys) == 0:
            continue
        v = d[ys, xs].astype(np.float64)
        cx, cy = (b[i, 0] + b[i, 2]) / 2, (b[i, 1] + b[i, 3]) / 2
        hw, hh = max((b[i, 2] - b[i, 0]) / 2, 0.5), max((b[i, 3] - b[i, 1]) / 2, 0.5)
        r2 = ((xs + x0 + 0.5 - cx) / hw) ** 2 + ((ys + y0 + 0.5 - cy) / hh) ** 2
        w = np.exp(-r2 / (2 * sigma**2))
        order = np.argsort(v, kind="stable")
        v, w = v[order], w[order]
        cuts = np.flatnonzero(np.diff(v) > np.maximum(gap_abs_m, gap_rel * v[:-1])) + 1
        starts = np.concatenate(([0], cuts))
        ends = np.concatenate((cuts, [len(v)]))
        score = np.add.reduceat(w, starts)
        k = int(np.argmax(score))
        c = v[starts[k] : ends[k]]
        n = len(c)
        out[i] = c[n // 2] if n % 2 else (c[n // 2 - 1] + c[n // 2]) / 2
    return out
