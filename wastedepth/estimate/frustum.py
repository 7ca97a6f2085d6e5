"""``frustum``: an object's depth from the 3D points in its box, clustered in 3D (sparse LiDAR).

The depth pixels of the region are the LiDAR (and camera) points that project into the box: a
frustum of the scene. Back-projected with ``K`` they are camera-frame points (x right, y down,
z forward, metres); when most of them are LiDAR returns they are clustered in 3D, each point
joined to those in its own and the 26 neighbouring cubic cells of side
``max(frustum_cell_abs_m, frustum_cell_rel * z)`` (``z`` the region's median depth, so a cell
spans about the same angle at every range). Depth alone
cannot tell an object from the ground it stands on or from a wall beside it at the same range;
in 3D the ground beyond and in front of the object and the things beside it fall into their own
clusters. The object's cluster is the one with the largest total centre weight (the
``centre_cluster`` weights, see :mod:`~wastedepth.estimate.robust`), and its depth the median
``z`` of its points. Regions with more than ``frustum_max_points`` points (dense camera depth)
are clustered on a regular subsample; every point then takes its cell's cluster. A region whose
depth is mostly the camera's (dense, with clean depth steps between surfaces) is read by
``centre_cluster`` instead: there the depth clusters already separate the surfaces, and the 3D
cells would only cost time (measured: the two agree to 0.1 mm at every percentile in
simulation, where the camera dominates).

A region without points has no depth (``Status.NO_DEPTH``), never 0.
"""

from __future__ import annotations

import math

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate.paper import Support, median_sorted, source_fractions, std
from wastedepth.estimate.regions import Pixels
from wastedepth.estimate.robust import RobustParams

# The 13 "forward" offsets of the 26-neighbourhood: each pair of neighbouring cells once.
_OFFSETS = np.array(
    [
        (dx, dy, dz)
        for dx in (-1, 0, 1)
        for dy in (-1, 0, 1)
        for dz in (-1, 0, 1)
        if (dx, dy, dz) > (0, 0, 0)
    ],
    np.int64,
)
_SPAN = np.int64(1 << 20)  # cell coordinates are offset into [0, 2^20) per axis for one key


def back_project_pixels(
    xs: np.ndarray, ys: np.ndarray, z: np.ndarray, camera: CameraIntrinsics
) -> np.ndarray:
    """(n, 3) camera-frame points of pixels (columns ``xs``, rows ``ys``, integer pixel indices)
    at depths ``z`` (n,) metres, through the pinhole ``K`` (pixel centres at index + 0.5 - 0.5)."""
    K = camera.K
    y = (ys - K[1, 2]) / K[1, 1] * z
    x = (xs - K[0, 2] - K[0, 1] * (ys - K[1, 2]) / K[1, 1]) / K[0, 0] * z
    return np.stack([x, y, z], axis=1)


def cell_clusters(points: np.ndarray, cell_m: float) -> np.ndarray:
    """(n,) cluster labels (0..k-1) of (n, 3) points: connected components of occupied cubic
    cells of side ``cell_m``, two cells connected when they touch (26-neighbourhood).

    >>> p = np.array([[0, 0, 1.0], [0.05, 0, 1.0], [2.0, 0, 1.0]])
    >>> cell_clusters(p, 0.1).tolist()
    [0, 0, 1]
    """
    if len(points) == 0:
        return np.zeros(0, np.int64)
    c = np.floor(points / cell_m).astype(np.int64)
    c -= c.min(axis=0) - 1
    keys = (c[:, 0] * _SPAN + c[:, 1]) * _SPAN + c[:, 2]
    cells, inv = np.unique(keys, return_inverse=True)
    cc = np.stack([cells // (_SPAN * _SPAN), (cells // _SPAN) % _SPAN, cells % _SPAN], axis=1)
    # Every cell's 13 forward neighbours looked up at once in the sorted cell keys.
    nb = (cc[:, None, :] + _OFFSETS[None, :, :]).reshape(-1, 3)
    nk = (nb[:, 0] * _SPAN + nb[:, 1]) * _SPAN + nb[:, 2]
    pos = np.minimum(np.searchsorted(cells, nk), len(cells) - 1)
    hit = cells[pos] == nk
    a = np.repeat(np.arange(len(cells)), len(_OFFSETS))[hit]
    b = pos[hit]
    label = np.arange(len(cells))
    while len(a):  # hook each edge's larger root under its smaller, then compress to roots
        la, lb = label[a], label[b]
        if np.array_equal(la, lb):
            break
        m = np.minimum(la, lb)
        np.minimum.at(label, la, m)
        np.minimum.at(label, lb, m)
        while True:
            nxt = label[label]
            if np.array_equal(nxt, label):
                break
            label = nxt
    _, dense = np.unique(label, return_inverse=True)
    return dense[inv]


def frustum_support(
    px: Pixels, box: np.ndarray, camera: CameraIntrinsics, p: RobustParams
) -> Support:
    """The ``frustum`` depth of a region with at least one depth pixel (see the module)."""
    n = len(px.vals)
    xs, ys = px.coords()
    z = px.vals.astype(np.float64)
    w = px.weights(box, p.centre_sigma)
    z_ref = float(np.median(z))
    cell = max(p.frustum_cell_abs_m, p.frustum_cell_rel * z_ref)
    step = max(1, math.ceil(n / p.frustum_max_points))
    pts = back_project_pixels(xs.astype(np.float64), ys.astype(np.float64), z, camera)
    if step == 1:
        labels = cell_clusters(pts, cell)
    else:
        labels = _labels_by_cell(pts, cell, step)
    score = np.bincount(labels, weights=w)
    k = int(np.argmax(score))
    chosen = labels == k
    sup = np.sort(px.vals[chosen])
    fc, fl = source_fractions(px.srcs[chosen])
    return Support(median_sorted(sup), len(sup), std(sup), fc, fl, float(sup[0]), float(sup[-1]))


def _labels_by_cell(pts: np.ndarray, cell: float, step: int) -> np.ndarray:
    """Cluster labels of every point from a clustering of every ``step``-th point: a point
    takes the label of a subsampled point in its own cell, else its own new cluster."""
    sub = pts[::step]
    lab_sub = cell_clusters(sub, cell)
    c_all = np.floor(pts / cell).astype(np.int64)
    c_sub = c_all[::step]
    lo = c_all.min(axis=0)
    key = lambda c: ((c[:, 0] - lo[0]) * _SPAN + (c[:, 1] - lo[1])) * _SPAN + (c[:, 2] - lo[2])  # noqa: E731
    ks = key(c_sub)
    order = np.argsort(ks, kind="stable")
    ks_sorted = ks[order]
    ka = key(c_all)
    pos = np.minimum(np.searchsorted(ks_sorted, ka), len(ks_sorted) - 1)
    found = ks_sorted[pos] == ka
    out = np.empty(len(pts), np.int64)
    out[found] = lab_sub[order[pos[found]]]
    # Points alone in a cell no subsampled point reached: clusters of their own.
    n_lab = int(lab_sub.max()) + 1 if len(lab_sub) else 0
    out[~found] = n_lab + np.arange(int((~found).sum()))
    return out
