"""The KITTI part's out-of-sample numbers: ``segment3d`` with its parameters chosen
leave-one-frame-out (:mod:`~wastedepth.eval.real.kitti_cv`), against the plain median of the 40 %
box, today's ``frustum`` and the 3D-box limit, at 16 and 64 beams, with bootstrap intervals.

The in-sample number (parameters chosen on every frame, then scored on them) is given beside
it. The grid itself (:data:`~wastedepth.eval.real.kitti_cv.GRID`, and ``RobustParams``' defaults at
its first entry) was laid out by looking at these same frames, so even the out-of-sample
number is not a fully blind one; the maintainers' unseen frames are.
"""

from __future__ import annotations

import numpy as np

from wastedepth.estimate import RobustParams
from wastedepth.eval.bootstrap import bootstrap_ci, bootstrap_ratio_ci
from wastedepth.eval.real import kitti_cv
from wastedepth.eval.results import EvalConfig, Results

METHOD = "segment3d"
RATIO_GOAL = 2.0  # issue 22: >= 2x better than the plain median
BOUND_GOAL = 1.5  # issue 22: <= 1.5x the 3D-box limit (16 beams; at 64 it is 0 by definition)


def kitti_out_of_sample(cfg: EvalConfig, res: Results, frames) -> list[kitti_cv.Case]:
    """Add the out-of-sample table (one row per object and beam count) and headlines; return
    the cases read (each frame fused once per beam count)."""
    grid_spec = {k: v[:2] for k, v in kitti_cv.GRID.items()} if cfg.quick else kitti_cv.GRID
    grid = kitti_cv.grid_params(grid_spec)
    cases = kitti_cv.prepare(frames)
    rows, ablation = [], []
    for nb in (16, 64):
        cs = [c for c in cases if c.beams == nb]
        if not cs:
            continue
        cv = kitti_cv.leave_one_frame_out(cs, METHOD, grid)
        err = {
            "plain median": kitti_cv.errors(cs, "median"),
            "frustum": kitti_cv.errors(cs, "frustum"),
            f"{METHOD} with its defaults": kitti_cv.errors(cs, METHOD),
        }
        bound = kitti_cv.bound_errors(cs)
        objects = [
            (c.frame, o, lb) for c in cs for o, lb in zip(c.objects, c.dets.labels, strict=True)
        ]
        for k, (frame, obj, label) in enumerate(objects):
            rows.append(
                {
                    "beams": nb,
                    "frame": frame,
                    "object": obj,
                    "class": label,
                    "grid_entry": cv.chosen[frame],
                    "err_out_of_sample": cv.errors[k],
                    "err_in_sample": cv.in_sample[k],
                    "err_defaults": err[f"{METHOD} with its defaults"][k],
                    "err_frustum": err["frustum"][k],
                    "err_median": err["plain median"][k],
                    "err_bound": bound[k],
                }
            )
        _headlines(res, nb, cv, err, bound, grid)
        ablation += _ablation(nb, cs)
    res.table("kitti_out_of_sample", rows)
    res.table("kitti_segment3d_ablation", ablation)
    return cases


def _ablation(nb: int, cs) -> list[dict]:
    """segment3d with each rule off, and frustum on the same regions (the parameters are the
    defaults here: an in-sample table, to say which rule the margin comes from)."""
    inf = float("inf")
    variants = (
        ("segment3d", "defaults (box shrunk 20 %, ground out, size rule)", {}),
        ("segment3d", "no ground", {"ground": False}),
        ("segment3d", "no size rule", {"params": RobustParams(seg_size_sigma=inf)}),
        ("segment3d", "40 % box", {"params": RobustParams(seg_shrink=0.4)}),
        ("segment3d", "whole box", {"shrink": 0.0}),
        ("segment3d", "whole box, no ground", {"shrink": 0.0, "ground": False}),
        ("frustum", "40 % box", {}),
        ("frustum", "box shrunk 20 %", {"shrink": 0.2}),
        ("frustum", "whole box", {"shrink": 0.0}),
    )
    rows = []
    for method, label, kw in variants:
        e = kitti_cv.errors(cs, method, **kw)
        lo, hi = bootstrap_ci(e, "median")
        rows.append(
            {
                "beams": nb,
                "method": method,
                "variant": label,
                "median_m": _med(e),
                "ci_lo": lo,
                "ci_hi": hi,
                "mean_m": float(np.nanmean(e)),
                "n": int(np.isfinite(e).sum()),
            }
        )
    return rows


def _med(e: np.ndarray) -> float:
    return float(np.nanmedian(e)) if np.isfinite(e).any() else float("nan")


def _headlines(res: Results, nb: int, cv, err: dict, bound: np.ndarray, grid) -> None:
    oos = cv.errors
    n = int(np.isfinite(oos).sum())
    chosen = sorted(set(cv.chosen.values()))
    res.headline(
        f"KITTI {nb} beams, out of sample: {METHOD} median |error| (leave-one-frame-out)",
        _med(oos),
        detail=f"each frame scored with the parameters best on the other frames (grid entries "
        f"{chosen} of {len(grid)}); n={n}",
        ci=bootstrap_ci(oos, "median"),
    )
    res.headline(
        f"KITTI {nb} beams, in sample: {METHOD} median |error|",
        _med(cv.in_sample),
        detail=f"grid entry {cv.in_sample_index}, chosen on every frame and scored on them",
        ci=bootstrap_ci(cv.in_sample, "median"),
    )
    for name, e in err.items():
        ratio = _med(e) / _med(oos) if _med(oos) > 0 else float("inf")
        goal = name == "plain median"
        res.headline(
            f"KITTI {nb} beams, out of sample: improvement of {METHOD} over {name}",
            ratio,
            unit="x",
            goal=f">= {RATIO_GOAL:g}x" if goal else "",
            met=bool(ratio >= RATIO_GOAL) if goal else None,
            detail=f"{name} median |error| {_med(e):.4f} m; the same objects resampled together",
            ci=bootstrap_ratio_ci(e, oos),
        )
    b = _med(bound)
    if nb == 64 or not b > 0:
        return  # at 64 beams the limit is the ground truth itself (0)
    ratio = _med(oos) / b
    res.headline(
        f"KITTI {nb} beams, out of sample: {METHOD} over the 3D-box limit",
        ratio,
        unit="x",
        goal=f"<= {BOUND_GOAL:g}x",
        met=bool(ratio <= BOUND_GOAL),
        detail=f"limit (16-beam points inside the labelled 3D box) {b:.4f} m",
        ci=bootstrap_ratio_ci(oos, bound),
    )
