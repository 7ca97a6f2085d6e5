"""LiDAR densification between adjacent beams (Velasco 2022, the method the paper uses), with
rejection of interpolated points that would bridge a depth discontinuity.

The scan becomes a *range image*: rows are the rings sorted by elevation (from the
:class:`~wastedepth.sensors.LidarModel`, any ring count), columns are azimuth bins of
``model.azimuth_step_deg``. Between every two vertically adjacent cells that both hold a
return, ``factor - 1`` points are inserted (the paper uses x2, the authors' node up to x10).

How a point between returns ``a`` (lower beam) and ``b`` (upper beam) is made, for the
fraction ``f = k / factor``:

- its direction is the normalised linear blend of the two returns' directions (so the
  elevation is interpolated between the beams' measured elevations, and the azimuth with it);
- its range is interpolated linearly in ``1 / range`` (``interpolation="inverse"``, default),
  which puts the point on the chord between ``a`` and ``b``: exact for planar surfaces such as
  the ground, where linear-in-range interpolation (``"linear"``, the authors' node) puts points
  metres off the ground at grazing angles.

Discontinuities: the authors' node blanks a beam-to-beam block whose range variance exceeds a
threshold. Here a pair ``(a, b)`` is interpolated only if both are valid and either

- the range jump is small:
  ``|r_a - r_b| <= max_range_jump_m + max_range_jump_rel * min(r_a, r_b)``, or
- the pair continues a plane: the line through the returns of the two beams below ``b``
  (``a`` and the one under it) meets ``b``'s ray within ``plane_tol_rel * r_b`` of ``r_b``, or
  the line through ``b`` and the beam above it meets ``a``'s ray within ``plane_tol_rel * r_a``.

The second test keeps the ground (large range steps, but one plane) while an object's edge
against a far background (range step, no common plane) is never bridged.

Ring ids: ``LidarScan.ring`` conventions differ (the model's laser-id order, or ROS
``velodyne_pointcloud``'s rank by elevation), so each ring id is mapped to the model row whose
elevation is nearest to the mean measured elevation of that ring's points. Without a ring field
each point's own elevation picks the nearest model ring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.calib import Calibration
from wastedepth.errors import InputError
from wastedepth.projection import image_border, unproject
from wastedepth.sensors import LidarModel
from wastedepth.types import LidarScan


@dataclass(frozen=True, eq=False)
class RangeImage:
    """A scan resampled onto the (ring, azimuth) grid of its sensor.

    Attributes:
        range_m: (R, C) float32 range of the nearest return per cell, metres; 0 = empty.
        xyz: (R, C, 3) float32 that return's point (LiDAR frame); 0 where empty.
        valid: (R, C) bool, ``range_m > 0``.
        elevations_deg: (R,) float64 model elevation of each row, bottom row first.
        azimuth_deg: (C,) float64 azimuth of each column's centre (0 = x forward, +90 = y left).
        ring_ids: (R,) model ring id of each row.
    """

    range_m: np.ndarray
    xyz: np.ndarray
    valid: np.ndarray
    elevations_deg: np.ndarray
    azimuth_deg: np.ndarray
    ring_ids: np.ndarray


def camera_azimuth_window(
    calib: Calibration, *, margin_deg: float = 2.0, near_m: float = 1.0
) -> tuple[float, float] | None:
    """LiDAR azimuth interval ``(lo, hi)`` in degrees (``lo < hi``, may exceed +-180) that can
    reach the camera image, or None if the image spans every azimuth (e.g. looking straight down).

    The image border rays are taken to the LiDAR frame; their azimuth span is widened by
    ``margin_deg`` plus the parallax of the camera-LiDAR offset for points ``near_m`` away.
    """
    cam = calib.camera
    uv = image_border(cam, 17)
    rays_cam = unproject(uv, np.ones(len(uv)), cam.K, cam.dist)
    R = calib.T_cam_lidar[:3, :3]
    rays = rays_cam @ R  # = (R.T @ ray)^T: camera rays in the LiDAR frame
    axis = R[2]  # optical axis in the LiDAR frame
    horiz = np.hypot(rays[:, 0], rays[:, 1])
    if np.any(horiz < 1e-6) or np.hypot(axis[0], axis[1]) < 1e-6:
        return None
    az = np.degrees(np.arctan2(rays[:, 1], rays[:, 0]))
    centre = np.degrees(np.arctan2(axis[1], axis[0]))
    rel = (az - centre + 180.0) % 360.0 - 180.0
    # A border that winds all the way round (the vertical axis inside the image): no crop.
    if rel.max() - rel.min() > 300.0:
        return None
    off = np.linalg.norm(calib.T_lidar_cam[:3, 3])
    parallax = np.degrees(np.arcsin(min(1.0, off / near_m)))
    lo = centre + rel.min() - margin_deg - parallax
    hi = centre + rel.max() + margin_deg + parallax
    if hi - lo >= 360.0:
        return None
    return float(lo), float(hi)


def _window_mask(x: np.ndarray, y: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Boolean (N,) of points whose azimuth lies in [lo, hi] degrees (x, y contiguous rows)."""
    a, b = np.radians(lo), np.radians(hi)
    ca, sa, cb, sb = (np.float32(v) for v in (np.cos(a), np.sin(a), np.cos(b), np.sin(b)))
    if hi - lo <= 180.0:
        # left of the lo ray and right of the hi ray (cross products), no atan2 needed
        m = ca * y - sa * x >= 0
        m &= x * sb - y * cb >= 0
        return m
    az = np.degrees(np.arctan2(y, x))
    return (az - lo) % 360.0 <= hi - lo


def _ring_rows(ring: np.ndarray | None, sin_el: np.ndarray, model: LidarModel) -> np.ndarray:
    """Row (index into the elevation-sorted model table) of each point."""
    el_sorted = np.asarray(model.elevations_deg, np.float64)[model.ring_order]
    mids = np.sin(np.radians((el_sorted[1:] + el_sorted[:-1]) / 2.0)).astype(np.float32)
    if ring is None:
        return np.searchsorted(mids, sin_el).astype(np.intp)
    ring = ring.astype(np.intp, copy=False)
    n_ids = int(ring.max()) + 1
    step = max(1, len(ring) // 2048)  # a subsample is plenty for a per-ring mean
    sub_r, sub_s = ring[::step], sin_el[::step]
    counts = np.bincount(sub_r, minlength=n_ids)
    sums = np.bincount(sub_r, weights=sub_s, minlength=n_ids)
    mean = np.divide(sums, counts, out=np.zeros(n_ids), where=counts > 0)
    row_of_id = np.searchsorted(mids, mean.astype(np.float32)).astype(np.intp)
    row_of_id[counts == 0] = -1
    rows = np.take(row_of_id, ring)
    bad = np.flatnonzero(rows < 0)  # rings too rare for the subsample: by each point's elevation
    if len(bad):
        rows[bad] = np.searchsorted(mids, sin_el[bad])
    return rows


def _check_window(azimuth_range_deg, step: float) -> tuple[float, float]:
    """The window, widened to the model's column grid (columns start at -180 + k * step), so a
    cropped range image has exactly the columns of the full one."""
    if azimuth_range_deg is None:
        return -180.0, 180.0
    lo, hi = (float(v) for v in azimuth_range_deg)
    if not hi > lo:
        raise InputError(f"azimuth_range_deg: expected (lo, hi), lo < hi; got {azimuth_range_deg}")
    if hi - lo >= 360.0:
        return -180.0, 180.0
    width = hi - lo
    lo = (lo + 180.0) % 360.0 - 180.0  # in [-180, 180): az - lo then needs one wrap at most
    hi = -180.0 + np.ceil((lo + width + 180.0) / step - 1e-9) * step
    lo = -180.0 + np.floor((lo + 180.0) / step + 1e-9) * step
    return float(lo), float(min(hi, lo + 360.0))


def _select(scan: LidarScan, lo: float, hi: float):
    """Planes (3, N) float32 of every finite point in the azimuth window, their ranges and rings.

    The model's range interval is not applied here: :func:`_grid` applies it where points
    become range-image cells, so :func:`densify` still outputs the out-of-range points as they
    are (real points, just not returns to interpolate between).
    """
    xt = np.ascontiguousarray(scan.xyz.T)
    ring = scan.ring
    if hi - lo < 360.0:
        # crop first (NaN x or y fails the test), then the rest only on the window's points
        idx = np.flatnonzero(_window_mask(xt[0], xt[1], lo, hi))
        if len(idx) < xt.shape[1]:
            xt = np.take(xt, idx, axis=1)
            ring = None if ring is None else np.take(ring, idx)
    x, y, z = xt
    r2 = x * x
    r2 += y * y
    r2 += z * z
    finite = np.isfinite(r2)  # NaN/inf in any coordinate
    if not finite.all():
        idx = np.flatnonzero(finite)
        xt = np.take(xt, idx, axis=1)
        r2 = np.take(r2, idx)
        ring = None if ring is None else np.take(ring, idx)
    return xt, np.sqrt(r2), ring


def range_image(
    scan: LidarScan | np.ndarray,
    model: LidarModel,
    *,
    azimuth_range_deg: tuple[float, float] | None = None,
) -> RangeImage:
    """Resample ``scan`` onto its sensor's (ring, azimuth) grid, nearest return per cell.

    Args:
        scan: the scan (or bare (N, 3) points, rings then inferred from elevation).
        model: the sensor (elevation table, azimuth step, valid range interval).
        azimuth_range_deg: ``(lo, hi)`` degrees: only these columns (see
            :func:`camera_azimuth_window`); None = the full revolution starting at -180.

    Non-finite points and ranges outside ``[model.min_range_m, model.max_range_m]`` are not returns.
    """
    if not isinstance(scan, LidarScan):
        scan = LidarScan(xyz=scan)
    lo, hi = _check_window(azimuth_range_deg, model.azimuth_step_deg)
    xt, r, ring = _select(scan, lo, hi)
    rng, cell_point = _grid(xt, r, ring, model, lo, hi)
    n_rows, n_cols = rng.shape
    planes = np.zeros((3, n_rows * n_cols), np.float32)
    filled = np.flatnonzero(cell_point >= 0)
    planes[:, filled] = np.take(xt, cell_point[filled], axis=1)
    return RangeImage(
        range_m=rng,
        xyz=np.moveaxis(planes.reshape(3, n_rows, n_cols), 0, -1),
        valid=rng > 0,
        elevations_deg=np.asarray(model.elevations_deg, np.float64)[model.ring_order],
        azimuth_deg=lo + (np.arange(n_cols) + 0.5) * model.azimuth_step_deg,
        ring_ids=np.asarray(model.ring_order),
    )


def _grid(xt, r, ring, model: LidarModel, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The range image as (R, C) float32 range (0 = empty) and (R*C,) intp index of each cell's
    point into the columns of ``xt`` (-1 = empty)."""
    step = model.azimuth_step_deg
    n_cols = max(1, int(np.ceil((hi - lo) / step - 1e-9)))
    n_rows = model.n_rings
    rng = np.zeros((n_rows, n_cols), np.float32)
    cell_point = np.full(n_rows * n_cols, -1, np.intp)
    ok = (r >= model.min_range_m) & (r <= model.max_range_m)
    idx = None if ok.all() else np.flatnonzero(ok)
    if idx is not None:
        xt, r = np.take(xt, idx, axis=1), np.take(r, idx)
        ring = None if ring is None else np.take(ring, idx)
    if len(r) == 0:
        return rng, cell_point
    x, y, z = xt
    rows = _ring_rows(ring, z / r, model)
    az = np.arctan2(y, x)
    az *= np.float32(180.0 / np.pi)
    az -= np.float32(lo)
    az[az < 0] += np.float32(360.0)  # the points are cropped: one wrap at most
    az *= np.float32(1.0 / step)
    cols = az.astype(np.intp)
    inside = np.flatnonzero(cols < n_cols)
    key = np.take(rows, inside) * n_cols + np.take(cols, inside)
    rr = np.take(r, inside)
    flat = rng.reshape(-1)
    flat[key] = np.inf
    np.minimum.at(flat, key, rr)  # nearest return per cell, independent of point order
    nearest = flat[key]
    flat.fill(0.0)
    flat[key] = nearest
    win = np.flatnonzero(nearest == rr)
    src = np.take(inside, win)
    cell_point[np.take(key, win)] = src if idx is None else np.take(idx, src)
    return rng, cell_point


def _plane_predicts(h, z, r, i0, i1, iq, tol: float) -> np.ndarray:
    """True where the line through cells i0, i1 meets the ray of cell iq within tol * r_q.

    Works in the column's vertical plane, coordinates (horizontal distance ``h``, height
    ``z``), range ``r``, all per point; ``i0, i1, iq`` index points.
    """
    h0, z0 = np.take(h, i0), np.take(z, i0)
    dh, dz = np.take(h, i1) - h0, np.take(z, i1) - z0
    hq, zq, rq = np.take(h, iq), np.take(z, iq), np.take(r, iq)
    with np.errstate(divide="ignore", invalid="ignore"):
        # ray q: s * (hq, zq) / rq; line: (h0, z0) + t (dh, dz)  ->  s = cross(p0, d) / cross(u, d)
        s = (h0 * dz - z0 * dh) * rq / (hq * dz - zq * dh)
        return np.abs(s - rq) <= tol * rq


def _accepted_pairs(
    rng, xt, cell_point, max_range_jump_m, max_range_jump_rel, plane_tol_rel
) -> np.ndarray:
    """Flat indices ``a`` (lower cell; the upper is ``a + C``) of the pairs to interpolate."""
    n_rows, n_cols = rng.shape
    ra, rb = rng[:-1], rng[1:]
    pair = (ra > 0) & (rb > 0)
    ok = np.abs(ra - rb) <= max_range_jump_m + max_range_jump_rel * np.minimum(ra, rb)
    ok &= pair
    cand = np.flatnonzero(pair ^ ok)  # failed the jump test: does a plane continue?
    if len(cand) and n_rows >= 3:
        rflat = rng.reshape(-1)
        C = n_cols
        size = n_rows * C
        # below: cells a - C, a predict a + C; above: a + 2C, a + C predict a (index -1 = empty)
        i_lo = np.where(cand >= C, cand - C, -1)
        i_hi = np.where(cand + 2 * C < size, cand + 2 * C, -1)
        valid_lo = (i_lo >= 0) & (np.take(rflat, i_lo) > 0)
        valid_hi = (i_hi >= 0) & (np.take(rflat, i_hi) > 0)
        # cells -> points (an empty cell maps to point -1: masked by valid_lo/hi below)
        i0 = np.take(cell_point, np.concatenate([i_lo, i_hi]))
        i1 = np.take(cell_point, np.concatenate([cand, cand + C]))
        iq = np.take(cell_point, np.concatenate([cand + C, cand]))
        x, y, z = xt
        h = np.hypot(x, y)
        r = np.sqrt(h * h + z * z)
        hit = _plane_predicts(h, z, r, i0, i1, iq, plane_tol_rel)
        hit &= np.concatenate([valid_lo, valid_hi])
        n = len(cand)
        ok.reshape(-1)[cand[hit[:n] | hit[n:]]] = True
    return np.flatnonzero(ok)


def _interpolate(rng, xt, cell_point, a, factor: int, interpolation: str, out: np.ndarray) -> None:
    """Write the ``(factor - 1) * len(a)`` interpolated points into ``out`` (n, 3)."""
    C = rng.shape[1]
    rflat = rng.reshape(-1)
    b = a + C
    ra, rb = np.take(rflat, a), np.take(rflat, b)
    pa = np.take(xt, np.take(cell_point, a), axis=1)
    d = np.take(xt, np.take(cell_point, b), axis=1)
    d -= pa
    m = len(a)
    for k in range(1, factor):
        f = np.float32(k / factor)
        # on the chord p_a + g (p_b - p_a), at the ray whose 1/range is interpolated linearly
        g = f * ra / ((1 - f) * rb + f * ra)
        p = pa + g * d
        if interpolation == "linear":
            p *= ((1 - f) * ra + f * rb) / np.sqrt((p * p).sum(axis=0))
        out[(k - 1) * m : k * m] = p.T


def _check_args(factor, interpolation) -> None:
    if isinstance(factor, bool) or not isinstance(factor, int | np.integer) or factor < 1:
        raise InputError(f"factor: expected an integer >= 1, got {factor!r}")
    if interpolation not in ("inverse", "linear"):
        raise InputError(f"interpolation: expected 'inverse' or 'linear', got {interpolation!r}")


def interpolate_beams(
    rimg: RangeImage,
    factor: int = 2,
    *,
    max_range_jump_m: float = 0.3,
    max_range_jump_rel: float = 0.1,
    plane_tol_rel: float = 0.1,
    interpolation: str = "inverse",
) -> np.ndarray:
    """The interpolated points only, (M, 3) float32 LiDAR frame: ``factor - 1`` per accepted pair.

    See the module docstring for the acceptance rule and the two interpolation modes.
    """
    _check_args(factor, interpolation)
    n_rows, n_cols = rimg.range_m.shape
    if factor == 1 or n_rows < 2:
        return np.zeros((0, 3), np.float32)
    xt = np.ascontiguousarray(np.moveaxis(rimg.xyz, -1, 0).reshape(3, -1), np.float32)
    rng = np.ascontiguousarray(rimg.range_m, np.float32)
    cell_point = np.where(rng.reshape(-1) > 0, np.arange(rng.size), -1)  # cell i = point i
    a = _accepted_pairs(rng, xt, cell_point, max_range_jump_m, max_range_jump_rel, plane_tol_rel)
    out = np.empty(((factor - 1) * len(a), 3), np.float32)
    _interpolate(rng, xt, cell_point, a, factor, interpolation, out)
    return out


def densify(
    scan: LidarScan | np.ndarray,
    model: LidarModel,
    factor: int = 2,
    *,
    max_range_jump_m: float = 0.3,
    max_range_jump_rel: float = 0.1,
    plane_tol_rel: float = 0.1,
    interpolation: str = "inverse",
    azimuth_range_deg: tuple[float, float] | None = None,
) -> np.ndarray:
    """Original plus interpolated points, (M, 3) float32, LiDAR frame, metres.

    Args:
        scan: the scan (or bare (N, 3) points). Non-finite points are dropped from the output.
        model: the sensor model (elevations, azimuth step, range interval).
        factor: vertical upsampling factor (1 = no interpolation; paper 2; authors' node <= 10).
        max_range_jump_m, max_range_jump_rel, plane_tol_rel: discontinuity rejection (module doc).
        interpolation: ``"inverse"`` (on the chord, default) or ``"linear"`` in range.
        azimuth_range_deg: only points with azimuth in ``(lo, hi)`` degrees are used and
            returned (:func:`camera_azimuth_window` gives the camera's); None = all.

    The original points come first (all finite ones within the window, as measured, in input
    order), then the interpolated ones (:func:`densify_counted` also says how many are
    original). An empty scan gives an empty (0, 3) array.
    """
    return densify_counted(
        scan,
        model,
        factor,
        max_range_jump_m=max_range_jump_m,
        max_range_jump_rel=max_range_jump_rel,
        plane_tol_rel=plane_tol_rel,
        interpolation=interpolation,
        azimuth_range_deg=azimuth_range_deg,
    )[0]


def densify_counted(
    scan: LidarScan | np.ndarray,
    model: LidarModel,
    factor: int = 2,
    *,
    max_range_jump_m: float = 0.3,
    max_range_jump_rel: float = 0.1,
    plane_tol_rel: float = 0.1,
    interpolation: str = "inverse",
    azimuth_range_deg: tuple[float, float] | None = None,
) -> tuple[np.ndarray, int]:
    """:func:`densify`'s points and how many of them, first, are the scan's own returns (the
    rest are interpolated: a pipeline marks the pixels they win, ``FusedDepth.interpolated``).
    Arguments as :func:`densify`.
    """
    _check_args(factor, interpolation)
    if not isinstance(scan, LidarScan):
        scan = LidarScan(xyz=scan)
    lo, hi = _check_window(azimuth_range_deg, model.azimuth_step_deg)
    xt, r, ring = _select(scan, lo, hi)
    n0 = xt.shape[1]
    if factor == 1 or n0 == 0:
        return np.ascontiguousarray(xt.T), n0
    rng, cell_point = _grid(xt, r, ring, model, lo, hi)
    a = _accepted_pairs(rng, xt, cell_point, max_range_jump_m, max_range_jump_rel, plane_tol_rel)
    out = np.empty((n0 + (factor - 1) * len(a), 3), np.float32)
    out[:n0] = xt.T
    _interpolate(rng, xt, cell_point, a, factor, interpolation, out[n0:])
    return out, n0
