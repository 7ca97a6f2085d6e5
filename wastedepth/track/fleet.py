"""A fleet's waste maps merged into one: the entries of several robots' ``WasteMap`` messages
that are the same piece of waste (same class, positions within their uncertainty) become one.

Robots' maps merge only when they share a frame: each robot's odometry frame starts where that
robot started, so two robots' ``world`` maps agree only when their poses are given in one common
frame (a shared ``map`` frame: ``--odom-frame map`` on each robot's ingest, where its
localisation publishes ``map`` -> ``base_link``). Maps in a robot's camera frame (no pose) never
merge and are left out, named.

Greedy, most-observed first: an entry joins the merged entry of its class nearest within the
gate (squared distance below ``gate_chi2`` times the sum of both variances plus ``floor_m``
squared), else starts one; a merged entry's position is the inverse-variance mean of its
members. Pure: messages in, plain records out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FleetEntry:
    """One piece of waste seen by one robot or more: position (m) in the shared frame with its
    1-sigma, the robots and their own entry ids, observations summed, first and last seen."""

    class_id: int
    class_name: str
    xyz_m: np.ndarray
    sigma_m: float
    observations: int
    first_seen_ns: int
    last_seen_ns: int
    members: list[tuple[str, int]] = field(default_factory=list)  # (robot, entry id)

    @property
    def robots(self) -> list[str]:
        return sorted({r for r, _ in self.members})


def merge_maps(
    maps, gate_chi2: float = 16.3, floor_m: float = 0.05
) -> tuple[list[FleetEntry], list[str]]:
    """(merged entries, one line per map left out) of WasteMap messages ``maps``."""
    left_out = [f"robot {m.robot}: its map is in its camera frame (no pose): left out"
                for m in maps if m.frame != "world"]  # fmt: skip
    rows = [(m.robot, e) for m in maps if m.frame == "world" for e in m.entries]
    rows.sort(key=lambda r: (-r[1].observations, r[0], r[1].id))
    merged: list[FleetEntry] = []
    for robot, e in rows:
        x, var = np.asarray(e.xyz_m, np.float64), max(e.sigma_m, 1e-6) ** 2
        best, best_d2 = None, np.inf
        for f in merged:
            if f.class_id != e.class_id or robot in f.robots:  # one robot's two are two
                continue
            d2 = float(np.sum((f.xyz_m - x) ** 2))
            if d2 <= gate_chi2 * (f.sigma_m**2 + var + floor_m**2) and d2 < best_d2:
                best, best_d2 = f, d2
        if best is None:
            merged.append(FleetEntry(e.class_id, e.class_name, x, np.sqrt(var), e.observations,
                                     e.first_seen_ns, e.last_seen_ns, [(robot, e.id)]))  # fmt: skip
            continue
        w0, w1 = 1 / best.sigma_m**2, 1 / var
        best.xyz_m = (w0 * best.xyz_m + w1 * x) / (w0 + w1)
        best.sigma_m = float(np.sqrt(1 / (w0 + w1)))
        best.observations += e.observations
        best.first_seen_ns = min(best.first_seen_ns, e.first_seen_ns)
        best.last_seen_ns = max(best.last_seen_ns, e.last_seen_ns)
        best.members.append((robot, e.id))
    return merged, left_out
