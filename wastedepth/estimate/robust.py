"""The project's robust depth estimators, for what breaks the paper's on real data.

Background or ground inside the box, thin objects, a few occluding or flying pixels:

- ``centre_cluster``: the clusters of ``nearest_cluster`` (below), each pixel
  weighted by ``exp(-r^2 / (2 centre_sigma^2))`` with ``r`` its distance from the box centre in
  box half-sizes; the median of the cluster with the largest total weight. The detector centres
  its box on the object, while background surrounds it and occluders enter from a side, so this
  tells "thin object before a far background" (a near minority that is the object) from "an
  occluder before the object" (a near minority that is not), which depth values alone cannot.
  Proposed and measured by the evaluation (docs/results.md).
- ``nearest_cluster``: sort the values and split them where two neighbours differ by more than
  ``max(gap_abs_m, gap_rel * depth)``; take the nearest cluster holding at least
  ``min_support_frac`` of the values (and ``min_support_points``), and report its median. A thin
  bottle in front of a wall stays apart from the wall however few pixels it has, while a few
  occluding pixels in front are skipped. If no cluster is large enough, the largest is used.
- ``histogram_peak``: a histogram of log-depth (bins ``hist_bin_rel`` wide, i.e. relative to
  depth, so the noise that grows with range fits in a bin), lightly smoothed; the nearest local
  peak whose +-2-bin window holds at least ``min_support_frac`` of the values (and
  ``min_support_points``), else the heaviest; the median of the values in that window. Density
  based, so a spray of mixed pixels between object and background cannot chain them together
  the way a gap rule can.
- ``frustum``: the region's points clustered in 3D rather than along depth alone; see
  :mod:`~wastedepth.estimate.frustum` (it lives there, its parameters here).
- ``segment3d``: ``frustum`` with the scan's ground taken out first and the cluster chosen by
  its centre weight and its depth against the class's expected size; see
  :mod:`~wastedepth.estimate.segment`.
- ``trimmed``: the mean between the ``trim_lo`` and ``trim_hi`` quantiles (10-90% by default):
  robust to a *minority* of outliers on either side, not to a background majority.

The support of each (what ``n_points``, ``spread_m`` and ``frac_camera``/``frac_lidar``
describe) is the chosen cluster / peak window / trimmed range, ties included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wastedepth.errors import InputError
from wastedepth.estimate.paper import Support, median_sorted, source_fractions, std

ROBUST_METHODS = (
    "centre_cluster",
    "nearest_cluster",
    "histogram_peak",
    "trimmed",
    "frustum",
    "segment3d",
)
# Measured by the evaluation: segment3d is frustum with the scan's ground taken out first and
# the class's size in the choice. Out of sample on KITTI (parameters chosen leave-one-frame-out,
# wastedepth.eval.real.kitti_cv; 29 objects, 8 frames) its median |error| is 0.035 m at 16 beams
# (frustum 0.059, plain median 0.096, the 3D-box limit 0.036) and 0.026 m at 64 (frustum
# 0.049, plain median 0.070); in simulation (camera-dominated) it reads every box as frustum
# does. Rerun ``wastedepth eval`` before changing it.
DEFAULT_METHOD = "segment3d"


@dataclass(frozen=True)
class RobustParams:
    """Parameters of the robust methods (see the module docstring)."""

    gap_abs_m: float = 0.10
    gap_rel: float = 0.04
    min_support_frac: float = 0.15
    min_support_points: int = 3
    hist_bin_rel: float = 0.02
    trim_lo: float = 0.10
    trim_hi: float = 0.90
    centre_sigma: float = 0.35
    frustum_cell_abs_m: float = 0.10
    frustum_cell_rel: float = 0.02
    frustum_max_points: int = 4000
    seg_shrink: float = 0.2
    seg_ground_m: float = 0.1
    seg_ground_rel: float = 0.25
    seg_cell_rel: float = 0.02
    seg_size_sigma: float = 0.7
    # True reads interpolated points near the ground as an object's when nothing stands above
    # it (the rule of estimate.segment's step 1 switched off: the ground's depth, issue 22)
    seg_keep_interp_ground: bool = False

    def __post_init__(self) -> None:
        if not (self.gap_abs_m >= 0 and self.gap_rel >= 0 and self.hist_bin_rel > 0):
            raise InputError(f"RobustParams: gaps and bin width must be >= 0 / > 0, got {self}")
        if not 0 <= self.min_support_frac <= 1:
            raise InputError(f"RobustParams: fractions must lie in [0, 1], got {self}")
        if not (self.frustum_cell_abs_m > 0 and self.frustum_cell_rel >= 0):
            raise InputError(f"RobustParams: frustum cells must be > 0 m, got {self}")
        if self.frustum_max_points < 1:
            raise InputError(f"RobustParams: frustum_max_points must be >= 1, got {self}")
        if not (self.seg_ground_m >= 0 and self.seg_ground_rel >= 0 and self.seg_cell_rel >= 0):
            raise InputError(f"RobustParams: segment3d margins and cells must be >= 0, got {self}")
        if not 0 <= self.seg_shrink < 1:
            raise InputError(f"RobustParams: seg_shrink must lie in [0, 1), got {self.seg_shrink}")
        if not self.seg_size_sigma > 0:
            raise InputError(f"RobustParams: seg_size_sigma must be > 0, got {self.seg_size_sigma}")
        if not self.centre_sigma > 0:
            raise InputError(f"RobustParams: centre_sigma must be > 0, got {self.centre_sigma}")
        if not 0 <= self.trim_lo < self.trim_hi <= 1:
            raise InputError(f"RobustParams: need 0 <= trim_lo < trim_hi <= 1, got {self}")


def _min_support(n: int, p: RobustParams) -> int:
    """How many of ``n`` values a cluster or peak window must hold to count as the object."""
    return min(n, max(p.min_support_points, math.ceil(p.min_support_frac * n)))


def _clusters(v: np.ndarray, p: RobustParams) -> np.ndarray:
    """Start indices (K,) of the gap clusters of ascending ``v`` (the nearest_cluster rule)."""
    tol = np.maximum(np.float32(p.gap_abs_m), np.float32(p.gap_rel) * v[:-1])
    return np.concatenate(([0], np.flatnonzero(np.diff(v) > tol) + 1))


def _nearest_cluster(v: np.ndarray, p: RobustParams) -> tuple[int, int]:
    n = len(v)
    if n < 2:
        return 0, n
    starts = _clusters(v, p)
    if len(starts) == 1:
        return 0, n
    ends = np.concatenate((starts[1:], [n]))
    sizes = ends - starts
    ok = np.flatnonzero(sizes >= _min_support(n, p))
    k = int(ok[0]) if len(ok) else int(np.argmax(sizes))
    return int(starts[k]), int(ends[k])


def _histogram_peak(v: np.ndarray, p: RobustParams) -> tuple[int, int]:
    n = len(v)
    if n < 3:
        return 0, n
    lv = np.log(v.astype(np.float64))
    b = ((lv - lv[0]) * (1.0 / math.log1p(p.hist_bin_rel))).astype(np.int64)
    counts = np.bincount(b)
    sm = counts.astype(np.float64)
    sm[1:] += 0.5 * counts[:-1]
    sm[:-1] += 0.5 * counts[1:]
    left = np.concatenate(([-1.0], sm[:-1]))
    right = np.concatenate((sm[1:], [-1.0]))
    peaks = np.flatnonzero((sm >= left) & (sm > right))
    # Mass of the +-2-bin window around each peak, from the cumulative counts.
    cs = np.concatenate(([0], np.cumsum(counts)))
    nb = len(counts)
    mass = cs[np.minimum(peaks + 3, nb)] - cs[np.maximum(peaks - 2, 0)]
    ok = np.flatnonzero(mass >= _min_support(n, p))
    kp = int(peaks[ok[0]]) if len(ok) else int(peaks[np.argmax(mass)])
    i0 = int(np.searchsorted(b, kp - 2, side="left"))
    i1 = int(np.searchsorted(b, kp + 2, side="right"))
    return i0, max(i1, i0 + 1)


def _trimmed(v: np.ndarray, p: RobustParams) -> tuple[int, int]:
    n = len(v)
    i0 = min(n - 1, int(math.floor(p.trim_lo * n)))
    i1 = max(i0 + 1, int(math.ceil(p.trim_hi * n)))
    return i0, i1


def _centre_cluster(
    v: np.ndarray, vals: np.ndarray, w: np.ndarray, p: RobustParams
) -> tuple[int, int]:
    """The cluster of ascending ``v`` with the largest total centre weight; ``vals``/``w`` (n,)
    are the same values unsorted with each pixel's weight."""
    n = len(v)
    starts = _clusters(v, p) if n > 1 else np.zeros(1, np.intp)
    if len(starts) == 1:
        return 0, n
    ids = np.searchsorted(v[starts], vals, side="right") - 1
    score = np.bincount(ids, weights=w, minlength=len(starts))
    k = int(np.argmax(score))
    return int(starts[k]), int(starts[k + 1]) if k + 1 < len(starts) else n


def centre_weights(box: np.ndarray, region, sigma: float) -> np.ndarray:
    """(h, w) weights of the region's pixels: a Gaussian of the distance from the box centre in
    units of the box half-size, separable in x and y."""
    x0, y0, x1, y1 = region
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    hw, hh = max((box[2] - box[0]) / 2, 0.5), max((box[3] - box[1]) / 2, 0.5)
    k = -1.0 / (2.0 * sigma * sigma)
    wx = np.exp(k * ((np.arange(x0, x1) + 0.5 - cx) / hw) ** 2)
    wy = np.exp(k * ((np.arange(y0, y1) + 0.5 - cy) / hh) ** 2)
    return np.outer(wy, wx)


_RANGE_FUNCS = {
    "nearest_cluster": _nearest_cluster,
    "histogram_peak": _histogram_peak,
    "trimmed": _trimmed,
}


def robust_support(
    method: str,
    vs: np.ndarray,
    vals: np.ndarray,
    srcs: np.ndarray,
    p: RobustParams,
    *,
    box: np.ndarray,
    region: tuple[int, int, int, int],
    sel: np.ndarray,
    weights: np.ndarray | None = None,
) -> Support:
    """One robust ``method``'s depth of a region.

    Args:
        vs: (n,) the region's non-zero depths sorted ascending (n > 0); ``vals`` unsorted and
            ``srcs`` their source codes, in pixel order.
        box: (4,) the object's xyxy box; region: the pixel region (x0, y0, x1, y1) read;
            sel: (h, w) bool, which of the region's pixels ``vals`` holds (for the weights).
        weights: (n,) the centre weights of ``vals`` when the caller has them
            (``Pixels.weights``), else computed from ``box``, ``region`` and ``sel``.
    """
    if method == "centre_cluster":
        wts = centre_weights(box, region, p.centre_sigma)[sel] if weights is None else weights
        a, b = _centre_cluster(vs, vals, wts, p)
    else:
        a, b = _RANGE_FUNCS[method](vs, p)
    # The support is every value in [vs[a], vs[b - 1]] (ties included).
    lo, hi = vs[a], vs[b - 1]
    a = int(np.searchsorted(vs, lo, side="left"))
    b = int(np.searchsorted(vs, hi, side="right"))
    sup = vs[a:b]
    cnt = b - a
    z = np.add.reduce(sup, dtype=np.float64) / cnt if method == "trimmed" else median_sorted(sup)
    fc, fl = source_fractions(srcs[(vals >= lo) & (vals <= hi)])
    return Support(float(z), cnt, std(sup), fc, fl, float(lo), float(hi))
