"""Ring ids and a LiDAR model from a scan that carries neither (KITTI ``.bin``, some PCDs).

KITTI ``.bin`` files have no ring field. The points are stored laser by laser, each laser's
sweep with increasing azimuth, so a new ring starts wherever the azimuth jumps back
(:func:`infer_rings`). Each ring's elevation is the median elevation of its points, which gives
the :class:`~wastedepth.sensors.LidarModel` the densifier needs for that very scan
(:func:`lidar_model_from_scan`); :func:`thin_rings` keeps every n-th ring, to mimic a sensor
with fewer beams.
"""

from __future__ import annotations

import math

import numpy as np

from wastedepth.sensors import LidarModel
from wastedepth.types import LidarScan


def _elevation_deg(xyz: np.ndarray) -> np.ndarray:
    """(N,) elevation of float64 (N, 3) LiDAR-frame points above the x-y plane, degrees."""
    return np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))


def infer_rings(xyz: np.ndarray, *, min_jump_deg: float = 20.0) -> np.ndarray:
    """(N,) ring ids of a KITTI scan from the order of its points, 0 = top laser.

    A laser's points come in order of increasing azimuth; a new laser starts where the
    azimuth drops by more than ``min_jump_deg``. Segments are then renumbered by their median
    elevation, top to bottom, so ring 0 is the highest beam in every file.
    """
    xyz = np.asarray(xyz, float)
    if len(xyz) == 0:
        return np.zeros(0, np.uint16)
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    start = np.zeros(len(xyz), np.int64)
    start[1:] = np.diff(az) < -min_jump_deg
    seg = np.cumsum(start)
    el = _elevation_deg(xyz)
    med = np.array([np.median(el[seg == s]) for s in range(seg.max() + 1)])
    rank = np.empty_like(seg[: len(med)])
    rank[np.argsort(-med, kind="stable")] = np.arange(len(med))
    return rank[seg].astype(np.uint16)


def lidar_model_from_scan(scan: LidarScan, name: str) -> LidarModel:
    """A LidarModel whose ring ``r`` has the median elevation of the scan's ring-``r`` points."""
    xyz = scan.xyz.astype(np.float64)
    el = _elevation_deg(xyz)
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    n = int(scan.ring.max()) + 1 if len(scan) else 1
    elev = []
    steps = []
    for r in range(n):
        sel = scan.ring == r
        elev.append(float(np.median(el[sel])) if sel.any() else math.nan)
        d = np.diff(az[sel])
        d = d[(d > 0) & (d < 1.0)]
        if d.size:
            steps.append(float(np.median(d)))
    elev = np.array(elev)
    if np.isnan(elev).any():  # an empty ring: interpolate its elevation from the neighbours
        idx = np.arange(n)
        ok = ~np.isnan(elev)
        elev[~ok] = np.interp(idx[~ok], idx[ok], elev[ok])
    step = float(np.median(steps)) if steps else 0.17
    return LidarModel(
        name=name,
        elevations_deg=tuple(elev.tolist()),
        azimuth_step_deg=step,
        min_range_m=1.0,
        max_range_m=120.0,
        range_noise_m=0.02,
    )


def thin_rings(scan: LidarScan, every: int = 4) -> LidarScan:
    """Keep rings 0, every, 2*every, ... renumbered 0, 1, 2, ... (64 beams -> 16 for every=4)."""
    keep = scan.ring % every == 0
    out = scan.select(keep)
    return LidarScan(
        out.xyz, out.intensity, (out.ring // every).astype(np.uint16), out.time_s, out.stamp_ns
    )
