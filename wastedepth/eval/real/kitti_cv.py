"""Out-of-sample numbers on the KITTI samples: parameters chosen leave-one-frame-out.

The KITTI objects here are the only real LiDAR labels, so a method tuned on them and scored on
them reports an optimistic number. :func:`leave_one_frame_out` scores each frame's objects with
the parameters that did best (lowest median |error|, ties to the earlier grid entry) on the
*other* frames only; the in-sample number (parameters chosen on every frame) is reported next
to it. Both at 16 beams (every 4th ring) and the full 64, LiDAR only, densify x2, the 40 % box,
the labelled 2D boxes as detections (with their class names, for the size rule).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from wastedepth.estimate import RobustParams, estimate_methods
from wastedepth.eval.real.kitti_files import KittiFrame
from wastedepth.eval.real.kitti_truth import box_bound_depth, detections_of, ground_truth
from wastedepth.eval.real.lidar_rings import lidar_model_from_scan, thin_rings
from wastedepth.eval.runner import Modality, fuse
from wastedepth.types import Detections, FusedDepth

SHRINK = 0.4
# The grid searched for segment3d (RobustParams fields); the first entry is the default's.
GRID: dict[str, tuple[float, ...]] = {
    "seg_shrink": (0.2, 0.1, 0.3, 0.4),
    "seg_ground_m": (0.1, 0.05, 0.2),
    "seg_cell_rel": (0.02, 0.01, 0.03),
    "seg_size_sigma": (0.7, 0.35, float("inf")),
}


@dataclass(frozen=True, eq=False)
class Case:
    """One frame at one beam count, fused once: what every parameter setting is scored on."""

    frame: str
    beams: int
    fused: FusedDepth
    camera: object
    dets: Detections
    objects: tuple[int, ...]
    true_m: np.ndarray
    bound_m: np.ndarray


def prepare(frames: Sequence[KittiFrame], beams: Sequence[int] = (16, 64)) -> list[Case]:
    """The :class:`Case` of every frame with ground truth, per beam count."""
    out = []
    for fr in frames:
        gts, _ = ground_truth(fr)
        if not gts:
            continue
        dets = detections_of(gts, fr.calib.camera.width, fr.calib.camera.height)
        for nb in beams:
            every = max(1, round(64 / nb))
            scan = fr.scan if every == 1 else thin_rings(fr.scan, every)
            model = fr.lidar_model if every == 1 else lidar_model_from_scan(scan, f"/{every}")
            fused = fuse(
                Modality("lidar", camera=False, densify=2), fr.calib, scan=scan, lidar_model=model
            )
            bounds = np.array([box_bound_depth(fr, scan, g.obj) for g in gts])
            out.append(
                Case(
                    fr.name,
                    nb,
                    fused,
                    fr.calib.camera,
                    dets,
                    tuple(g.index for g in gts),
                    np.array([g.depth_m for g in gts]),
                    bounds,
                )
            )
    return out


def errors(
    cases: Sequence[Case],
    method: str,
    params: RobustParams | None = None,
    *,
    shrink: float = SHRINK,
    ground: bool = True,
) -> np.ndarray:
    """(n,) |estimate - truth| of every object of ``cases`` in order (NaN = no depth);
    ``ground=False`` reads the fused depth without its ground (the rule switched off)."""
    out = []
    for c in cases:
        fused = c.fused if ground else replace(c.fused, ground=None)
        r = estimate_methods(
            fused, c.dets, c.camera, methods=(method,), shrink=shrink, params=params
        )[method]
        est = np.where(r.valid, r.depth_m, np.nan)
        out.append(np.abs(est - c.true_m))
    return np.concatenate(out) if out else np.zeros(0)


def bound_errors(cases: Sequence[Case]) -> np.ndarray:
    """(n,) |3D-box bound - truth| of every object (the limit of a perfect segmentation)."""
    return np.concatenate([np.abs(c.bound_m - c.true_m) for c in cases]) if cases else np.zeros(0)


def grid_params(grid: dict[str, tuple[float, ...]] = GRID) -> list[RobustParams]:
    """Every combination of ``grid`` as RobustParams, the defaults' combination first."""
    combos: list[dict] = [{}]
    for k, vals in grid.items():
        combos = [dict(c, **{k: v}) for c in combos for v in vals]
    base = RobustParams()
    return [replace(base, **c) for c in combos]


def _med(e: np.ndarray) -> float:
    """Median of the finite errors; an object without a depth counts as 10 m (choose coverage)."""
    return float(np.median(np.where(np.isfinite(e), e, 10.0))) if len(e) else float("inf")


@dataclass(frozen=True)
class CrossValidation:
    """Leave-one-frame-out result for one method at one beam count.

    Attributes:
        errors: (n,) out-of-sample |error| per object, in the order of the cases.
        frames: (n,) the frame of each object.
        chosen: {frame: index into the grid of the parameters it was scored with}.
        in_sample: (n,) |error| with the parameters best on all frames; in_sample_index: those.
    """

    errors: np.ndarray
    frames: np.ndarray
    chosen: dict[str, int]
    in_sample: np.ndarray
    in_sample_index: int


def error_table(cases: Sequence[Case], method: str, grid: Sequence[RobustParams]) -> list:
    """``table[i][g]``: the (n_i,) |errors| of case ``i``'s objects with grid entry ``g``."""
    return [[errors([c], method, p) for p in grid] for c in cases]


def choose_out_of_frame(table: list, names: Sequence[str]) -> dict[str, int]:
    """{frame: the grid entry with the lowest median |error| over the cases of every *other*
    frame} (ties to the earlier entry); ``names[i]`` is case ``i``'s frame. A frame alone
    (nothing to train on) takes entry 0, the defaults."""
    n_grid = len(table[0]) if table else 0
    chosen = {}
    for f in dict.fromkeys(names):
        train = [i for i, n in enumerate(names) if n != f]
        if not train:
            chosen[f] = 0
            continue
        scores = [_med(np.concatenate([table[i][g] for i in train])) for g in range(n_grid)]
        chosen[f] = int(np.argmin(scores))
    return chosen


def leave_one_frame_out(
    cases: Sequence[Case], method: str, grid: Sequence[RobustParams]
) -> CrossValidation:
    """Each frame scored with the grid entry best on the other frames (see the module)."""
    table = error_table(cases, method, grid)
    names = [c.frame for c in cases]
    chosen = choose_out_of_frame(table, names)
    out = np.concatenate([table[i][chosen[n]] for i, n in enumerate(names)])
    frames = np.concatenate([[n] * len(table[i][0]) for i, n in enumerate(names)])
    scores = [_med(np.concatenate([row[g] for row in table])) for g in range(len(grid))]
    gi = int(np.argmin(scores))
    return CrossValidation(out, frames, chosen, np.concatenate([row[gi] for row in table]), gi)
