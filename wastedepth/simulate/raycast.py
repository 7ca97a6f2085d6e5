"""Analytic ray casting against oriented boxes, capped cylinders and ellipsoids, in numpy.

Every primitive has a local frame (rotation ``R`` local -> world, centre ``c``) and a shape in
it: a box of half extents ``e``, a cylinder of radius ``r`` and half length ``h`` along local z,
or an ellipsoid of radii ``e``. Rays are ``o + t * d`` with ``d`` not necessarily unit length,
so that camera rays with ``d_z = 1`` in the camera frame return ``t`` = camera-frame Z directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS = 1e-6
BOX, CYLINDER, ELLIPSOID = 0, 1, 2


@dataclass(eq=False)
class Prim:
    """One primitive: ``kind``, ``R`` (3, 3) local->world, ``c`` (3,), ``e`` (3,) shape parameters
    (box half extents; cylinder ``(r, r, half_length)``; ellipsoid radii), ``owner`` (object index,
    -1 for clutter), ``material`` (a key into the scene's materials), ``params`` for the texture."""

    kind: int
    R: np.ndarray
    c: np.ndarray
    e: np.ndarray
    owner: int = -1
    material: str = "concrete"
    params: dict = field(default_factory=dict)

    @property
    def radius(self) -> float:
        """Radius of a bounding sphere about ``c``."""
        return float(np.linalg.norm(self.e))

    def corners(self) -> np.ndarray:
        """(8, 3) world corners of the local bounding box."""
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return (s * self.e) @ self.R.T + self.c


def to_local(p: Prim, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and directions, each (3,) or (N, 3), in the primitive's local frame."""
    R = p.R.astype(d.dtype)
    return (o - p.c).astype(d.dtype) @ R, d @ R


def intersect(p: Prim, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) ray parameter of the first hit in front of the origin (t > EPS), inf where none.

    ``o`` and ``d`` are (3,) or (N, 3) and broadcast: one origin and many directions (camera
    rays), or many origins and one direction (shadow rays towards the sun).
    """
    lo, ld = to_local(p, o, d)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if p.kind == BOX:
            return _box(lo, ld, p.e.astype(d.dtype))
        if p.kind == CYLINDER:
            return _cylinder(lo, ld, float(p.e[0]), float(p.e[2]))
        return _sphere(lo / p.e, ld / p.e.astype(d.dtype))


def _box(lo, ld, e):
    tn = tf = None
    for k in range(3):
        o, d = lo[..., k], ld[..., k]
        inv = 1.0 / d
        t1, t2 = (-e[k] - o) * inv, (e[k] - o) * inv
        lo_k, hi_k = np.fmin(t1, t2), np.fmax(t1, t2)  # NaN (ray in the slab's face) is ignored
        tn = lo_k if tn is None else np.fmax(tn, lo_k)
        tf = hi_k if tf is None else np.fmin(tf, hi_k)
    return np.where((tn <= tf) & (tn > EPS), tn, np.inf)


def _cylinder(lo, ld, r, h):
    ox, oy, oz = lo[..., 0], lo[..., 1], lo[..., 2]
    dx, dy, dz = ld[..., 0], ld[..., 1], ld[..., 2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
    ok = (disc >= 0) & (a > 0) & (ts > EPS) & (np.abs(oz + ts * dz) <= h)
    t = np.where(ok, ts, np.inf)
    for zc in (-h, h):
        tc = (zc - oz) / dz
        x, y = ox + tc * dx, oy + tc * dy
        okc = (tc > EPS) & (x * x + y * y <= r * r)
        t = np.where(okc & (tc < t), tc, t)
    return t


def _sphere(lo, ld):
    a = (ld * ld).sum(-1)
    b = (lo * ld).sum(-1)
    c = (lo * lo).sum(-1) - 1.0
    disc = b * b - a * c
    ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
    return np.where((disc >= 0) & (ts > EPS), ts, np.inf)


def local_normals(p: Prim, lp: np.ndarray) -> np.ndarray:
    """(N, 3) unit outward normals, local frame, at local surface points ``lp`` (N, 3)."""
    n = np.zeros_like(lp)
    if p.kind == BOX:
        q = np.abs(lp) / p.e
        ax = q.argmax(-1)
        n[np.arange(len(lp)), ax] = np.sign(lp[np.arange(len(lp)), ax])
    elif p.kind == CYLINDER:
        r, h = p.e[0], p.e[2]
        cap = np.abs(lp[:, 2]) >= h * (1 - 1e-4) - 1e-6
        rad = lp[:, :2] / np.maximum(np.linalg.norm(lp[:, :2], axis=-1, keepdims=True), 1e-12)
        n[:, :2] = np.where(cap[:, None], 0.0, rad)
        n[:, 2] = np.where(cap, np.sign(lp[:, 2]), 0.0)
        del r
    else:
        g = lp / (p.e * p.e)
        n = g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-12)
    return n


def rot_y(deg: float) -> np.ndarray:
    """Rotation about the level frame's vertical (y down): positive turns +x towards +z."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def axes_vertical() -> np.ndarray:
    """Local frame whose z axis points up (-y in the level frame): for standing cylinders."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def axes_horizontal() -> np.ndarray:
    """Local frame whose z axis points along level +x: for lying cylinders (then turned by yaw)."""
    return np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
