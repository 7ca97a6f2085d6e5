"""Per-object depth from a fused depth image and a box or a mask (paper section 2.3).

The region of an object is its bounding box shrunk about its centre, or its mask. We read the
paper's "BB reduced by 40%" as *each side scaled by 1 - 0.4 = 0.6 about the box centre* (the
area falls to 36%); ``shrink=0`` is the whole box. Boxes are ``xyxy`` in pixels with exclusive
right/bottom edges (the integer box [10, 20) covers columns 10..19); the shrunk box is rounded
to whole pixels, keeps at least one pixel when the box is not empty, and is clipped to the
image. Masks are used as given (no shrink), restricted to their box.

Pixels with depth 0 carry no data and are ignored by every method. The paper's methods:

- ``average`` (eq. 3): the mean of the non-zero pixels. The equation as printed divides by the
  box area n*m, but the text says zero pixels are disregarded; we take the mean of the non-zero
  pixels only (dividing by n*m would drag every estimate towards 0 by the fraction of holes).
- ``median`` (eq. 4-5): of the sorted non-zero values, the middle one for an odd count and the
  mean of the two middle ones for an even count.
- ``nearest`` (eq. 6): the smallest non-zero value.
- ``centre`` (eq. 7): the pixel (floor((x1 + x2) / 2), floor((y1 + y2) / 2)) of the *original*
  box; if it holds 0 the object has no depth (the paper's Fig. 6d), never a silent 0.

Robust methods of this project, for what breaks those on real data (background or ground inside
the box, thin objects, a few occluding or flying pixels):

- ``centre_cluster`` (the default): the clusters of ``nearest_cluster`` (below), each pixel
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
- ``trimmed``: the mean between the ``trim_lo`` and ``trim_hi`` quantiles (10-90% by default):
  robust to a *minority* of outliers on either side, not to a background majority.

The support of each method (what ``n_points``, ``spread_m`` and ``frac_camera``/``frac_lidar``
describe) is: every non-zero pixel of the region for ``average``, ``median`` and ``nearest``;
the one pixel for ``centre``; the chosen cluster / peak window / trimmed range for the robust
methods. ``spread_m`` is the population standard deviation of the support's depths.

The 3D position back-projects the box centre (or the mask centroid) at the estimated depth
with ``K`` (undistorting the pixel first when the intrinsics carry distortion), in the camera
frame: x right, y down, z forward, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.errors import InputError
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, Detections, FusedDepth

PAPER_METHODS = ("average", "median", "nearest", "centre")
ROBUST_METHODS = ("centre_cluster", "nearest_cluster", "histogram_peak", "trimmed")
METHODS = PAPER_METHODS + ROBUST_METHODS
# Measured by the evaluation (docs/results.md: simulation and KITTI thinned to 16 beams): the
# centre-weighted cluster keeps nearest_cluster's immunity to background behind a thin object
# and median's to an occluder in front; rerun ``wastedepth eval`` before changing it.
DEFAULT_METHOD = "centre_cluster"
DEFAULT_SHRINK = 0.4
_ALIASES = {
    "center": "centre",
    "mean": "average",
    "closest": "nearest",
    "min": "nearest",
    "center_cluster": "centre_cluster",
}
_RANGE_METHODS = frozenset(ROBUST_METHODS)


class Status(IntEnum):
    """Why an object has, or has not, a depth."""

    OK = 0
    NO_DEPTH = 1  # the region holds no non-zero pixel
    CENTRE_NO_DEPTH = 2  # the centre pixel holds 0 (eq. 7)
    EMPTY_BOX = 3  # x2 <= x1 or y2 <= y1
    OUTSIDE_IMAGE = 4  # the region (or, for centre, the centre pixel) lies outside the image
    EMPTY_MASK = 5  # the mask selects no pixel inside the image


REASONS = {
    Status.OK: "ok",
    Status.NO_DEPTH: "no depth data in the region",
    Status.CENTRE_NO_DEPTH: "no depth data at the centre pixel",
    Status.EMPTY_BOX: "empty box",
    Status.OUTSIDE_IMAGE: "region outside the image",
    Status.EMPTY_MASK: "empty mask",
}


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

    def __post_init__(self) -> None:
        if not (self.gap_abs_m >= 0 and self.gap_rel >= 0 and self.hist_bin_rel > 0):
            raise InputError(f"RobustParams: gaps and bin width must be >= 0 / > 0, got {self}")
        if not 0 <= self.min_support_frac <= 1:
            raise InputError(f"RobustParams: fractions must lie in [0, 1], got {self}")
        if not self.centre_sigma > 0:
            raise InputError(f"RobustParams: centre_sigma must be > 0, got {self.centre_sigma}")
        if not 0 <= self.trim_lo < self.trim_hi <= 1:
            raise InputError(f"RobustParams: need 0 <= trim_lo < trim_hi <= 1, got {self}")


def canonical_method(method: str) -> str:
    """The canonical name of ``method`` (aliases such as ``center`` accepted); else InputError."""
    m = _ALIASES.get(method, method)
    if m not in METHODS:
        raise InputError(f"unknown depth method {method!r}: expected one of {', '.join(METHODS)}")
    return m


@dataclass(frozen=True, eq=False)
class ObjectDepths:
    """Depths of N objects of one frame by one method, as a struct of arrays.

    Attributes:
        depth_m: (N,) float64 metres along the optical axis; NaN where there is no depth.
        status: (N,) uint8 :class:`Status` codes; ``valid`` is ``status == OK``.
        xyz_m: (N, 3) float64 camera-frame position (x right, y down, z forward); NaN rows if none.
        n_points: (N,) int64 pixels in the support of the estimate.
        spread_m: (N,) float64 standard deviation of the support's depths (NaN if none).
        frac_camera, frac_lidar: (N,) float64 fraction of the support from each sensor.
        region_xyxy: (N, 4) int32 the pixel region used (shrunk and clipped box; exclusive ends).
        method: the method name; shrink: the box shrink used (0 for masks).
        used_mask: whether masks (rather than boxes) defined the regions.
    """

    depth_m: np.ndarray
    status: np.ndarray
    xyz_m: np.ndarray
    n_points: np.ndarray
    spread_m: np.ndarray
    frac_camera: np.ndarray
    frac_lidar: np.ndarray
    region_xyxy: np.ndarray
    method: str = DEFAULT_METHOD
    shrink: float = DEFAULT_SHRINK
    used_mask: bool = False

    def __post_init__(self) -> None:
        n = len(self.depth_m)
        for name in ("status", "n_points", "spread_m", "frac_camera", "frac_lidar"):
            if np.shape(getattr(self, name)) != (n,):
                raise InputError(
                    f"ObjectDepths.{name}: expected shape ({n},), "
                    f"got {np.shape(getattr(self, name))}"
                )
        if np.shape(self.xyz_m) != (n, 3) or np.shape(self.region_xyxy) != (n, 4):
            raise InputError("ObjectDepths: xyz_m must be (N, 3) and region_xyxy (N, 4)")

    def __len__(self) -> int:
        return len(self.depth_m)

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: the object has a depth."""
        return self.status == Status.OK

    @property
    def reasons(self) -> list[str]:
        """Why each object has or has not a depth, in words."""
        return [REASONS[Status(s)] for s in self.status.tolist()]

    def to_dicts(self, labels: list[str] | None = None) -> list[dict]:
        """One JSON-ready dict per object, in order; NaN becomes None."""

        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else round(float(x), 6)

        out = []
        for i in range(len(self)):
            ok = bool(self.status[i] == Status.OK)
            rec = {
                "depth_m": num(self.depth_m[i]),
                "valid": ok,
                "status": Status(int(self.status[i])).name.lower(),
                "reason": REASONS[Status(int(self.status[i]))],
                "xyz_m": [num(v) for v in self.xyz_m[i]] if ok else None,
                "n_points": int(self.n_points[i]),
                "spread_m": num(self.spread_m[i]),
                "frac_camera": num(self.frac_camera[i]),
                "frac_lidar": num(self.frac_lidar[i]),
                "method": self.method,
                "shrink": self.shrink,
                "mask": self.used_mask,
                "region_xyxy": self.region_xyxy[i].tolist(),
            }
            if labels is not None:
                rec = {"label": labels[i], **rec}
            out.append(rec)
        return out


def shrink_boxes(xyxy: np.ndarray, shrink: float, width: int, height: int) -> np.ndarray:
    """Integer pixel regions of boxes shrunk about their centres and clipped to the image.

    Args:
        xyxy: (N, 4) float boxes, pixels, exclusive right/bottom edges.
        shrink: fraction in [0, 1) removed from each side length (0.4 -> sides x 0.6).
        width, height: image size.

    Returns:
        (N, 4) int32 ``[x0, y0, x1, y1]`` with exclusive ends; ``x1 <= x0`` means empty.

    >>> shrink_boxes(np.array([[10.0, 10.0, 20.0, 30.0]]), 0.4, 640, 480).tolist()
    [[12, 14, 18, 26]]
    """
    b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    scale = 1.0 - shrink
    c = np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1)
    half = np.stack([(b[:, 2] - b[:, 0]), (b[:, 3] - b[:, 1])], axis=1) * (scale / 2)
    lo = np.floor(c - half + 0.5)
    hi = np.floor(c + half + 0.5)
    # A non-empty box keeps at least its centre pixel.
    thin = (hi <= lo) & (half > 0)
    lo = np.where(thin, np.floor(c), lo)
    hi = np.where(thin, lo + 1, hi)
    lim = np.array([width, height], dtype=np.float64)
    lo = np.clip(lo, 0, lim)
    hi = np.clip(hi, 0, lim)
    return np.concatenate([lo, hi], axis=1).astype(np.int32)


def _median_sorted(v: np.ndarray) -> float:
    """Eq. 4 on ascending values: the middle one (odd n) or the mean of the two middle (even n)."""
    n = len(v)
    h = n // 2
    if n % 2:
        return float(v[h])
    return (float(v[h - 1]) + float(v[h])) / 2.0


def _std(v: np.ndarray, mean: float | None = None) -> float:
    """Population standard deviation of a float32 array (a dot product: fast on small crops)."""
    if mean is None:
        mean = np.add.reduce(v, dtype=np.float64) / len(v)
    dv = v - np.float32(mean)
    return math.sqrt(max(float(np.dot(dv, dv)) / len(v), 0.0))


def _nearest_cluster(v: np.ndarray, p: RobustParams) -> tuple[int, int]:
    n = len(v)
    if n < 2:
        return 0, n
    tol = np.maximum(np.float32(p.gap_abs_m), np.float32(p.gap_rel) * v[:-1])
    cuts = np.flatnonzero(np.diff(v) > tol) + 1
    if not len(cuts):
        return 0, n
    starts = np.concatenate(([0], cuts))
    ends = np.concatenate((cuts, [n]))
    sizes = ends - starts
    need = min(n, max(p.min_support_points, math.ceil(p.min_support_frac * n)))
    ok = np.flatnonzero(sizes >= need)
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
    need = min(n, max(p.min_support_points, math.ceil(p.min_support_frac * n)))
    ok = np.flatnonzero(mass >= need)
    kp = int(peaks[ok[0]]) if len(ok) else int(peaks[np.argmax(mass)])
    i0 = int(np.searchsorted(b, kp - 2, side="left"))
    i1 = int(np.searchsorted(b, kp + 2, side="right"))
    return i0, max(i1, i0 + 1)


def _trimmed(v: np.ndarray, p: RobustParams) -> tuple[int, int]:
    n = len(v)
    i0 = min(n - 1, int(math.floor(p.trim_lo * n)))
    i1 = max(i0 + 1, int(math.ceil(p.trim_hi * n)))
    return i0, i1


def _clusters(v: np.ndarray, p: RobustParams) -> np.ndarray:
    """Start indices (K,) of the gap clusters of ascending ``v`` (the nearest_cluster rule)."""
    tol = np.maximum(np.float32(p.gap_abs_m), np.float32(p.gap_rel) * v[:-1])
    return np.concatenate(([0], np.flatnonzero(np.diff(v) > tol) + 1))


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


def _centre_weights(box: np.ndarray, region, sigma: float) -> np.ndarray:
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


def _as_boxes(boxes, masks) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(boxes, Detections):
        xyxy = boxes.xyxy
    elif boxes is None:
        if masks is None:
            raise InputError("estimate: need boxes, masks, or both")
        xyxy = None
    else:
        xyxy = np.asarray(boxes, dtype=np.float64)
        if xyxy.size == 0:
            xyxy = xyxy.reshape(0, 4)
        if xyxy.ndim == 1 and xyxy.shape[0] == 4:
            xyxy = xyxy[None]
        if xyxy.ndim != 2 or xyxy.shape[1] != 4:
            raise InputError(f"boxes: expected shape (N, 4) xyxy, got {np.shape(boxes)}")
    m = None
    if masks is not None:
        m = np.asarray(masks)
        if m.ndim == 2:
            m = m[None]
        if m.ndim != 3:
            raise InputError(f"masks: expected shape (N, H, W), got {m.shape}")
        m = m.astype(bool, copy=False)
        if xyxy is None:
            rows, cols = m.any(axis=2), m.any(axis=1)
            xyxy = np.zeros((len(m), 4))
            for i in range(len(m)):
                r, c = np.flatnonzero(rows[i]), np.flatnonzero(cols[i])
                if len(r):
                    xyxy[i] = (c[0], r[0], c[-1] + 1, r[-1] + 1)
        elif len(m) != len(xyxy):
            raise InputError(f"masks: expected {len(xyxy)} masks (one per box), got {len(m)}")
    xyxy = np.asarray(xyxy, dtype=np.float64)
    bad = ~np.isfinite(xyxy).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"boxes: box {i} has non-finite coordinates {xyxy[i].tolist()}")
    return xyxy, m


def _back_project(uv: np.ndarray, z: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """(N, 2) pixels (centres at integers) at depths (N,) -> (N, 3) camera-frame points."""
    if camera.has_distortion and len(uv):
        import cv2

        xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    else:
        K = camera.K
        yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xn = np.stack([(uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0], yn], axis=1)
    return np.concatenate([xn * z[:, None], z[:, None]], axis=1)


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
    xyxy, m = _as_boxes(boxes, masks)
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
        full = None  # (mean, std, frac_camera, frac_lidar) of all values, computed once
        for j, nm in enumerate(names):
            if nm == "centre":
                u, v = int(cu[i]), int(cv[i])
                if not (0 <= u < W and 0 <= v < H):
                    st_out[j, i] = Status.OUTSIDE_IMAGE
                    continue
                z = float(depth[v, u])
                if z <= 0:
                    st_out[j, i] = Status.CENTRE_NO_DEPTH
                    continue
                s = int(source[v, u])
                d_out[j, i], np_out[j, i], sp_out[j, i] = z, 1, 0.0
                fc_out[j, i], fl_out[j, i] = float(s == SOURCE_CAMERA), float(s == SOURCE_LIDAR)
                continue
            if nv == 0:
                st_out[j, i] = Status.NO_DEPTH
                continue
            if nm in _RANGE_METHODS:
                if nm == "centre_cluster":
                    wts = _centre_weights(xyxy[i], (x0, y0, x1, y1), p.centre_sigma)[sel]
                    a, b = _centre_cluster(vs, vals, wts, p)
                else:
                    a, b = _RANGE_FUNCS[nm](vs, p)
                # The support is every value in [vs[a], vs[b - 1]] (ties included).
                lo, hi = vs[a], vs[b - 1]
                a = int(np.searchsorted(vs, lo, side="left"))
                b = int(np.searchsorted(vs, hi, side="right"))
                sup = vs[a:b]
                cnt = b - a
                z = (
                    np.add.reduce(sup, dtype=np.float64) / cnt
                    if nm == "trimmed"
                    else _median_sorted(sup)
                )
                inr = (vals >= lo) & (vals <= hi)
                ssup = srcs[inr]
                d_out[j, i], np_out[j, i] = float(z), cnt
                sp_out[j, i] = _std(sup)
                fc_out[j, i] = np.count_nonzero(ssup == SOURCE_CAMERA) / cnt
                fl_out[j, i] = np.count_nonzero(ssup == SOURCE_LIDAR) / cnt
                continue
            if full is None:
                mean = np.add.reduce(vals, dtype=np.float64) / nv
                full = (
                    mean,
                    _std(vals, mean),
                    np.count_nonzero(srcs == SOURCE_CAMERA) / nv,
                    np.count_nonzero(srcs == SOURCE_LIDAR) / nv,
                )
            if nm == "average":
                z = full[0]
            elif nm == "nearest":
                z = float(vs[0]) if vs is not None else float(np.minimum.reduce(vals))
            else:  # median
                z = _median_sorted(vs)
            d_out[j, i], np_out[j, i] = float(z), nv
            sp_out[j, i], fc_out[j, i], fl_out[j, i] = full[1], full[2], full[3]
    out = {}
    for j, nm in enumerate(names):
        ok = st_out[j] == Status.OK
        xyz = np.full((n, 3), np.nan)
        if ok.any():
            xyz[ok] = _back_project(uv[ok], d_out[j, ok], camera)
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
