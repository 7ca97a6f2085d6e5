"""The ground of one LiDAR scan: a robust plane with piecewise corrections, in the LiDAR frame.

A spinning LiDAR's lower rings hit the ground in front of every object and beside it; read in
an image box, those returns sit at the object's range and chain to it in 3D. :func:`fit_ground`
models the ground of one scan so that an estimator can drop them (:mod:`.segment`):

1. *Candidates*. With ring ids, the points whose step to the next-lower ring at the same
   azimuth is flat (slope below ``max_slope_deg``): the classic ring-slope test, which keeps
   ground returns and rejects walls, posts and car sides whatever their height. Without rings
   (a ringless PointCloud2, a merged or densified cloud) the lowest point of each
   ``cell_m`` x ``cell_m`` column. Either way, candidates are thinned to one per column.
2. *Plane*. RANSAC over the candidates (``ransac_iters`` hypotheses, vectorised, a fixed seed so
   a scan always gives the same plane), normals within ``max_tilt_deg`` of the LiDAR's z axis,
   inliers within ``inlier_m``; refined by least squares on the inliers.
3. *Pieces*. Roads are crowned, pavements stand a kerb above them, grass undulates: on a grid of
   ``patch_m`` patches the ground's height above the plane is a low quantile (``patch_q``) of
   the heights within ``band_m`` of it, where a patch holds ``patch_min_points`` such points.

:class:`GroundModel` answers the height above the ground of any point, in the LiDAR frame or
(through ``T_lidar_cam``) in the camera frame. Clouds of more than ``max_points`` points are
fitted on a regular subsample of them. Pure numpy: a VLP-16 scan's camera window
(~10 k points) costs a few tenths of a millisecond.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wastedepth.errors import InputError
from wastedepth.projection import finite_rows


@dataclass(frozen=True)
class GroundParams:
    """Parameters of :func:`fit_ground` (see the module docstring); lengths in metres."""

    cell_m: float = 1.0
    max_slope_deg: float = 12.0
    max_tilt_deg: float = 15.0
    inlier_m: float = 0.15
    ransac_iters: int = 64
    band_m: float = 0.3
    patch_m: float = 4.0
    patch_q: float = 0.3
    patch_min_points: int = 6
    max_range_m: float = 80.0
    max_points: int = 4000

    def __post_init__(self) -> None:
        if not (self.cell_m > 0 and self.patch_m > 0 and self.inlier_m > 0 and self.band_m > 0):
            raise InputError(f"GroundParams: cells, patches and bands must be > 0, got {self}")
        if not 0 <= self.patch_q <= 1:
            raise InputError(f"GroundParams: patch_q must lie in [0, 1], got {self.patch_q}")
        if self.ransac_iters < 1:
            raise InputError(f"GroundParams: ransac_iters must be >= 1, got {self.ransac_iters}")


@dataclass(frozen=True, eq=False)
class GroundModel:
    """The ground of one scan, LiDAR frame (z up).

    Attributes:
        plane: (4,) ``(a, b, c, d)`` with ``(a, b, c)`` the unit normal (``c > 0``, up): a
            point's height above the plane is ``a x + b y + c z + d``.
        origin: (2,) LiDAR-frame x, y of the patch grid's corner; patch_m: its patch size.
        offsets: (gx, gy) float32 height of the ground above the plane per patch (0 where a
            patch had too few points to say).
        T_lidar_cam: (4, 4) camera frame -> LiDAR frame, for :meth:`height_cam`.
        n_inliers: candidates on the plane (how well the scan showed its ground).
    """

    plane: np.ndarray
    origin: np.ndarray
    patch_m: float
    offsets: np.ndarray
    T_lidar_cam: np.ndarray
    n_inliers: int = 0

    def height(self, xyz: np.ndarray) -> np.ndarray:
        """(n,) height (m) above the ground of (n, 3) LiDAR-frame points."""
        p = np.asarray(xyz, np.float64).reshape(-1, 3)
        h = p @ self.plane[:3] + self.plane[3]
        gx, gy = self.offsets.shape
        i = np.floor((p[:, 0] - self.origin[0]) / self.patch_m).astype(np.int64)
        j = np.floor((p[:, 1] - self.origin[1]) / self.patch_m).astype(np.int64)
        inside = (i >= 0) & (i < gx) & (j >= 0) & (j < gy)
        h[inside] -= self.offsets[i[inside], j[inside]]
        return h

    def height_cam(self, xyz_cam: np.ndarray) -> np.ndarray:
        """(n,) height (m) above the ground of (n, 3) camera-frame points."""
        p = np.asarray(xyz_cam, np.float64).reshape(-1, 3)
        T = self.T_lidar_cam
        return self.height(p @ T[:3, :3].T + T[:3, 3])


def _column_keys(xy: np.ndarray, cell: float) -> np.ndarray:
    """(n,) int64 key of each point's ``cell`` x ``cell`` column (|x|, |y| < 2^20 cells)."""
    c = np.clip(np.floor(xy / cell).astype(np.int64) + (1 << 20), 0, (1 << 21) - 1)
    return c[:, 0] * (1 << 21) + c[:, 1]


def _sorted_by_key_then(key: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Order sorting by ``key`` (int64 >= 0, < 2^42), then by ``v`` (metres, |v| < 500) at
    millimetres: one int64 argsort, a few times faster than ``np.lexsort``."""
    vq = np.clip(np.rint((v + 500.0) * 1000.0), 0, (1 << 20) - 1).astype(np.int64)
    return np.argsort(key * (1 << 20) + vq, kind="stable")


def _lowest_per_column(xyz: np.ndarray, cell: float) -> np.ndarray:
    """Indices of the lowest point of each occupied ``cell`` x ``cell`` column."""
    key = _column_keys(xyz[:, :2], cell)
    order = _sorted_by_key_then(key, xyz[:, 2])
    ks = key[order]
    first = np.ones(len(ks), bool)
    first[1:] = ks[1:] != ks[:-1]
    return order[first]


def ring_flat(xyz: np.ndarray, ring: np.ndarray, max_slope_deg: float, az_bins: int = 900):
    """(n,) bool: points whose step to the next-lower ring at the same azimuth is flat.

    Azimuth is binned (``az_bins`` bins); each (ring, bin) keeps its nearest point. Rings are
    ordered by their median elevation, so any ring numbering works (VLP-16 interleaves). A
    point is flat when the slope from the next-lower ring's point in its bin is under
    ``max_slope_deg`` (the lowest ring is compared with the one above it).
    """
    n = len(xyz)
    out = np.zeros(n, bool)
    if n == 0:
        return out
    r_h = np.hypot(xyz[:, 0], xyz[:, 1])
    el = np.arctan2(xyz[:, 2], np.maximum(r_h, 1e-6))
    ids, rinv = np.unique(ring, return_inverse=True)
    nr = len(ids)
    if nr < 2:
        return out
    med = np.array([np.median(el[rinv == k]) for k in range(nr)])
    rank = np.empty(nr, np.int64)
    rank[np.argsort(med)] = np.arange(nr)  # 0 = lowest ring
    rr = rank[rinv]
    ab = ((np.arctan2(xyz[:, 1], xyz[:, 0]) + math.pi) / (2 * math.pi) * az_bins).astype(np.int64)
    ab = np.minimum(ab, az_bins - 1)
    slot = rr * az_bins + ab
    order = np.lexsort((r_h, slot))
    first = np.ones(n, bool)
    first[1:] = slot[order][1:] != slot[order][:-1]
    pick = order[first]
    grid_r = np.full(nr * az_bins, np.nan)
    grid_z = np.full(nr * az_bins, np.nan)
    grid_r[slot[pick]] = r_h[pick]
    grid_z[slot[pick]] = xyz[pick, 2]
    gr, gz = grid_r.reshape(nr, az_bins), grid_z.reshape(nr, az_bins)
    # slope from ring k-1 (below) to ring k; ring 0 takes ring 1's
    dr = np.abs(gr[1:] - gr[:-1])
    dz = np.abs(gz[1:] - gz[:-1])
    with np.errstate(invalid="ignore"):
        flat = dz <= np.tan(np.radians(max_slope_deg)) * dr
    flat_k = np.concatenate([flat[:1], flat], axis=0).reshape(-1)
    out[pick] = flat_k[slot[pick]]
    return out


def _ransac_plane(p: np.ndarray, prm: GroundParams) -> tuple[np.ndarray, np.ndarray]:
    """(4,) plane (unit up normal) and (m,) inlier mask of candidates ``p`` (m, 3)."""
    rng = np.random.default_rng(0)
    m = len(p)
    tri = rng.integers(0, m, size=(prm.ransac_iters, 3))
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    nrm[ok] /= ln[ok, None]
    nrm[nrm[:, 2] < 0] *= -1
    ok &= nrm[:, 2] >= math.cos(math.radians(prm.max_tilt_deg))
    if not ok.any():  # no tilted-enough triple: the horizontal plane through the median
        nrm = np.array([[0.0, 0.0, 1.0]])
        d = np.array([-np.median(p[:, 2])])
    else:
        nrm = nrm[ok]
        d = -np.einsum("ij,ij->i", nrm, a[ok])
    dist = np.abs(p @ nrm.T + d)  # (m, k)
    score = np.count_nonzero(dist < prm.inlier_m, axis=0)
    k = int(np.argmax(score))
    inl = dist[:, k] < prm.inlier_m
    if np.count_nonzero(inl) >= 3:  # least squares z = u x + v y + w on the inliers
        q = p[inl]
        A = np.column_stack([q[:, 0], q[:, 1], np.ones(len(q))])
        (u, v, w), *_ = np.linalg.lstsq(A, q[:, 2], rcond=None)
        n = np.array([-u, -v, 1.0])
        s = np.linalg.norm(n)
        plane = np.array([n[0] / s, n[1] / s, n[2] / s, -w / s])
        if plane[2] >= math.cos(math.radians(prm.max_tilt_deg)):
            inl = np.abs(p @ plane[:3] + plane[3]) < prm.inlier_m
            return plane, inl
    return np.array([*nrm[k], d[k]]), inl


def fit_ground(
    xyz: np.ndarray,
    ring: np.ndarray | None = None,
    *,
    T_cam_lidar: np.ndarray | None = None,
    params: GroundParams | None = None,
) -> GroundModel | None:
    """The :class:`GroundModel` of one scan, or None when it shows too little ground.

    Args:
        xyz: (n, 3) LiDAR-frame points, metres (non-finite ones are ignored).
        ring: (n,) ring ids, or None (a ringless cloud: lowest point per column).
        T_cam_lidar: (4, 4) LiDAR -> camera transform (identity if None), for ``height_cam``.
        params: the fit's parameters.
    """
    prm = params or GroundParams()
    p = np.asarray(xyz).reshape(-1, 3)
    step = max(1, -(-len(p) // prm.max_points))
    if step > 1:  # a regular subsample: the ground is a few parameters, not every point
        p = p[::step]
        ring = None if ring is None else np.asarray(ring)[::step]
    p = p.astype(np.float64)
    ok = finite_rows(p)
    r_h = np.hypot(p[:, 0], p[:, 1])
    ok &= (r_h > 0.3) & (r_h < prm.max_range_m)
    if ring is not None:
        ring = np.asarray(ring)[ok]
    p = p[ok]
    if len(p) < 10:
        return None
    cand = p
    if ring is not None and len(ring) == len(p):
        flat = ring_flat(p, ring, prm.max_slope_deg)
        if np.count_nonzero(flat) >= 10:
            cand = p[flat]
    cand = cand[_lowest_per_column(cand, prm.cell_m)]
    if len(cand) < 3:
        return None
    plane, inl = _ransac_plane(cand, prm)
    T = np.eye(4) if T_cam_lidar is None else np.asarray(T_cam_lidar, np.float64)
    T_lidar_cam = np.linalg.inv(T)
    # Pieces: per patch, a low quantile of the heights within band_m of the plane.
    h = p @ plane[:3] + plane[3]
    near = np.abs(h) < prm.band_m
    lo = (
        np.floor(p[near, :2].min(axis=0) / prm.patch_m) * prm.patch_m if near.any() else np.zeros(2)
    )
    offsets = np.zeros((1, 1), np.float32)
    if near.any():
        ij = np.floor((p[near, :2] - lo) / prm.patch_m).astype(np.int64)
        gx, gy = ij.max(axis=0) + 1
        key = ij[:, 0] * gy + ij[:, 1]
        hn = h[near]
        order = _sorted_by_key_then(key, hn)
        ks, hs = key[order], hn[order]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        counts = np.diff(np.r_[starts, len(ks)])
        offsets = np.zeros(gx * gy, np.float32)
        good = counts >= prm.patch_min_points
        q_idx = starts + np.floor(prm.patch_q * (counts - 1)).astype(np.int64)
        offsets[ks[starts[good]]] = hs[q_idx[good]]
        offsets = offsets.reshape(gx, gy)
    return GroundModel(plane, lo, prm.patch_m, offsets, T_lidar_cam, int(np.count_nonzero(inl)))


class LazyGround:
    """The ground of one scan, fitted on first use and kept: most frames never need it (the
    method is not ``segment3d``, or every box is read from the camera's depth), and a frame's
    boxes that do share one fit. ``xyz`` is kept, not copied: pass an array nothing rewrites.

    >>> LazyGround(np.zeros((0, 3)), np.eye(4)).get() is None
    True
    """

    __slots__ = ("_xyz", "_T", "_params", "_model", "_done")

    def __init__(
        self, xyz: np.ndarray, T_cam_lidar: np.ndarray, params: GroundParams | None = None
    ):
        self._xyz, self._T, self._params = xyz, T_cam_lidar, params
        self._model: GroundModel | None = None
        self._done = False

    def get(self) -> GroundModel | None:
        """The :class:`GroundModel` (:func:`fit_ground`), or None when the scan shows too
        little ground."""
        if not self._done:
            self._model = fit_ground(self._xyz, T_cam_lidar=self._T, params=self._params)
            self._done = True
        return self._model


def ground_model(ground) -> GroundModel | None:
    """A fused depth's ``ground`` (None, a :class:`GroundModel` or a :class:`LazyGround`) as
    the model itself."""
    return ground.get() if isinstance(ground, LazyGround) else ground
