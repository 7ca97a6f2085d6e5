"""The ``paper`` part of ``wastedepth eval``: the paper's experiments 1-3 and Table 3, simulated.

Runs the experiments of :mod:`wastedepth.eval.paper` and adds their records, tables and
figures, the overall tables (per range bin, class and sensor set), the headline numbers against
the paper's and the project's goals, and the annotated frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.eval import metrics, paper, plots
from wastedepth.eval.metrics import group_stats
from wastedepth.eval.overall import OverallRun
from wastedepth.eval.paper import OPERATING_POINTS
from wastedepth.eval.progress import Progress
from wastedepth.eval.results import (
    PAPER_AVERAGE_40,
    SIM_MEDIAN_GOAL_M,
    SIM_P99_GOAL_M,
    SIM_STD_GOAL_M,
    EvalConfig,
    Results,
)
from wastedepth.eval.runner import FUSED, estimate_sweep, fuse_frame
from wastedepth.eval.sim import load_detector, match, recall, run_detector
from wastedepth.eval.tails import confidence_table, tail_row, tail_table
from wastedepth.simulate import SimRig
from wastedepth.viz import figures


@dataclass
class PaperStart:
    """The paper part's plan (detector loaded) and its overall evaluation, already submitted to
    the worker processes by :func:`start_paper`."""

    plan: paper.SimPlan
    overall: OverallRun

    def cancel(self) -> None:
        self.overall.cancel()


def start_paper(cfg: EvalConfig, methods) -> PaperStart:
    """Load the detector and start scoring the overall scenes in worker processes, so that the
    other parts run in this process meanwhile (:func:`paper_part` collects them)."""
    plan = paper.SimPlan.quick() if cfg.quick else paper.SimPlan()
    plan.methods = methods
    plan.progress = cfg.progress
    if cfg.use_detector:
        plan.detector, plan.detector_note = load_detector(cfg.model)
        plan.model = cfg.model
    return PaperStart(plan, paper.start_overall_run(plan))


def paper_part(
    cfg: EvalConfig, res: Results, methods, default, started: PaperStart | None = None
) -> None:
    """Experiments 1-3 and the overall row, with the bundled detector unless told not to;
    ``started`` is :func:`start_paper`'s run (None = start it here)."""

    started = started if started is not None else start_paper(cfg, methods)
    plan = started.plan
    if plan.detector_note:
        res.notes.append(plan.detector_note)
    counts = paper.n_frames(plan)
    out = {}
    for name, fn in (
        ("exp1", paper.experiment1),
        ("exp2", paper.experiment2),
        ("exp3", paper.experiment3),
    ):
        with Progress(counts[name], f"simulation {name}", enabled=cfg.progress) as bar:
            out[name] = fn(plan, bar)
    _experiment_tables(res, out)
    pictures = _sim_pictures(out, default, plan)  # drawn while the workers score
    with Progress(
        counts["overall"], "simulation overall", enabled=cfg.progress, t0=started.overall.started
    ) as bar:
        ov = paper.overall(plan, bar, started.overall)
    _overall_tables(cfg, res, ov, methods, default, plan)
    for name, img in pictures:
        res.figure(name, img)


def _experiment_tables(res: Results, out: dict) -> None:
    """Experiments 1-3's records, tables and figures."""
    e1 = out["exp1"]
    res.table("exp1_records", e1["records"], keep=False)
    res.table(
        "exp1_by_setting", group_stats(e1["records"], ("boxes", "method", "region", "shrink"))
    )
    for k, img in e1["figures"].items():
        res.figure(k, img)
    for k in ("exp2", "exp3"):
        res.table(f"{k}_records", out[k]["records"], keep=False)
        res.table(f"{k}_summary", out[k]["table"])
        for n, img in out[k]["figures"].items():
            res.figure(n, img)
    if out["exp3"]["detections"]:
        res.table("exp3_detections", out["exp3"]["detections"])


def _overall_tables(cfg, res: Results, ov: dict, methods, default, plan) -> None:
    """The overall run's tables (Table 3, per range bin, class and sensor set, the tail, the
    confidence), its two figures and the simulation's headline numbers."""
    recs = [r for r in ov["records"] if r["in_paper_range"]]
    res.table("overall_records", ov["records"], keep=False)
    t3 = group_stats(recs, ("boxes", "modality", "method", "region", "shrink"))
    res.table("table3", t3)
    det = "conf 0.25" if plan.detector is not None else "gt"
    headline_boxes = det
    fused40 = lambda r: r["modality"] == FUSED.name and r["region"] == "box" and r["shrink"] == 0.4  # noqa: E731
    by_bin_box = group_stats(recs, ("boxes", "method", "range_bin"), where=fused40)
    by_bin_mask = group_stats(
        recs,
        ("boxes", "method", "range_bin"),
        where=lambda r: r["modality"] == FUSED.name and r["region"] == "mask",
    )
    res.table(
        "overall_by_range",
        [dict(x, region="box 40%") for x in by_bin_box]
        + [dict(x, region="mask") for x in by_bin_mask],
    )
    res.table("overall_by_class", group_stats(recs, ("boxes", "method", "class"), where=fused40))
    res.table(
        "overall_by_modality",
        group_stats(
            recs,
            ("boxes", "modality", "method"),
            where=lambda r: (
                r["region"] == "box" and r["shrink"] == 0.4 and r["method"] in ("average", default)
            ),
        ),
    )
    _range_figure(res, by_bin_box, methods, headline_boxes)
    _modality_figure(res, recs, default)
    # The tail per method, with error bars, and what the confidence says about it.
    res.table(
        "overall_tails",
        tail_table(recs, ("boxes", "method"), where=fused40),
    )
    res.table(
        "overall_confidence",
        confidence_table(
            [r for r in recs if r["boxes"] == det and fused40(r) and r["method"] == default]
        ),
    )
    _headlines(res, recs, ov, default, det, fused40)


def _range_figure(res: Results, by_bin_box: list[dict], methods, boxes: str) -> None:
    """Median |error| of every method per range bin (fused, 40 % box, ``boxes``)."""
    bins = [metrics.bin_label(*b) for b in metrics.RANGE_BINS_M]
    groups = []
    for m in methods:
        rows = {x["range_bin"]: x for x in by_bin_box if x["boxes"] == boxes and x["method"] == m}
        groups.append((m, [rows.get(b, {}).get("median_m", np.nan) for b in bins], None))
    res.figure(
        "overall_by_range",
        plots.bar_chart(
            bins,
            groups,
            title=f"Simulation: median |error| per range bin (fused, 40% box, {_words(boxes)})",
            xlabel="ground-truth depth (m)",
            ylabel="median |error| (m, log)",
            logy=True,
            size=(900, 420),
        ),
    )


def _modality_figure(res: Results, recs: list[dict], default: str) -> None:
    """Median |error| of the default and ``average`` per sensor set (GT boxes, 40 % box)."""
    mods = list(dict.fromkeys(r["modality"] for r in recs))
    groups = []
    for m in tuple(dict.fromkeys(("average", default))):
        vals = []
        for mod in mods:
            st = metrics.records_stats(
                r
                for r in recs
                if r["modality"] == mod
                and r["boxes"] == "gt"
                and r["region"] == "box"
                and r["shrink"] == 0.4
                and r["method"] == m
            )
            vals.append(st.median_m)
        groups.append((m, vals, None))
    res.figure(
        "overall_by_modality",
        plots.bar_chart(
            mods,
            groups,
            title="Simulation: median |error| by sensor set (GT boxes, 40% shrink, 0.3-6 m)",
            ylabel="median |error| (m)",
            value_fmt="{:.3f}",
            size=(900, 400),
        ),
    )


def _headlines(res: Results, recs: list[dict], ov: dict, default: str, det: str, fused40) -> None:
    """The simulation's headline numbers, each with its bootstrap 95 % interval (by scene)."""
    for boxes in dict.fromkeys((det, "gt")):
        for m in dict.fromkeys((default, "average")):
            sel = [r for r in recs if r["boxes"] == boxes and fused40(r) and r["method"] == m]
            st = metrics.records_stats(sel)
            row = tail_row(sel, ("median",))
            is_goal = m == default and boxes == det
            res.headline(
                f"simulation 0.3-6 m: {m}, 40% box, {_words(boxes)}",
                st.median_m,
                goal=f"<= {SIM_MEDIAN_GOAL_M} m"
                if is_goal
                else ("" if m == default else f"paper {PAPER_AVERAGE_40} m"),
                met=bool(st.median_m <= SIM_MEDIAN_GOAL_M) if is_goal else None,
                detail=f"{st.paper_form()} m, n={st.n}, coverage {st.coverage:.2f}",
                ci=(row["median_lo"], row["median_hi"]),
            )
            if m != default:
                continue
            tails = tail_row(sel, ("p95", "p99", "std"))
            for stat, goal in (("p95", None), ("p99", SIM_P99_GOAL_M), ("std", SIM_STD_GOAL_M)):
                res.headline(
                    f"simulation 0.3-6 m: {m} {stat} |error|, 40% box, {_words(boxes)}",
                    tails[f"{stat}_m"],
                    goal=f"<= {goal} m" if goal is not None and is_goal else "",
                    met=bool(tails[f"{stat}_m"] <= goal) if goal is not None and is_goal else None,
                    detail=f"n={tails['n']}",
                    ci=(tails[f"{stat}_lo"], tails[f"{stat}_hi"]),
                )
    dr = [d for d in ov["detections"] if d["boxes"] == det]
    if dr:
        res.headline("simulation: detector recall at IoU 0.5 (conf 0.25)", recall(dr), unit="")
    n_scenes = len({r["scene"] for r in recs})
    res.notes.append(
        f"simulation overall: {n_scenes} distinct scenes, {len(ov['detections'])} detector frames; "
        "95 % intervals resample whole scenes (1000 bootstrap draws)"
    )


def _words(boxes: str) -> str:
    return "GT boxes" if boxes == "gt" else f"detector boxes ({boxes})"


def _sim_pictures(out: dict, default, plan) -> list[tuple[str, np.ndarray]]:
    """Experiment 1's pictures, (figure name, BGR image) in the order the results list them:
    the sources of Fig. 2, the frame with the detector's boxes, the annotated frames."""
    pics = out["exp1"]["pictures"]
    figs: list[tuple[str, np.ndarray]] = []
    if FUSED.name not in pics:
        return figs
    fr, fused = pics[FUSED.name]
    model = SimRig.default().lidar
    _, lid = fuse_frame(FUSED, fr, model, with_lidar_image=True)
    figs.append(("sim_fig2_sources", plots.sources_figure(fr.depth_m, lid, fused, max_m=8.0)))
    gt = np.array([t.xyxy for t in fr.truth], float)
    truth = [t.depth_m for t in fr.truth]
    labels = [t.class_name for t in fr.truth]
    tiles = []
    for m in ("average", default):
        est = estimate_sweep(fused, fr.calib, gt, methods=(m,), shrinks=(0.4,))[(m, 0.4)]
        tiles.append(
            figures.annotate(
                fr.rgb, gt, labels, est, truth, title=f"Exp. 1, GT boxes, {m}, 40% box"
            )
        )
    if plan.detector is not None:
        dets = run_detector(plan.detector, fr.rgb, OPERATING_POINTS[0])
        est = estimate_sweep(fused, fr.calib, dets.xyxy, methods=(default,), shrinks=(0.4,))[
            (default, 0.4)
        ]
        idx = match(gt, dets.xyxy, dets.score)
        true_d = np.full(len(dets), np.nan)
        for g, d in enumerate(idx):
            if d >= 0:
                true_d[d] = truth[g]
        tile = figures.annotate(
            fr.rgb,
            dets.xyxy,
            dets.labels,
            est,
            true_d,
            title=f"Exp. 1, bundled detector, {default}, 40% box",
        )
        tiles.append(tile)
        figs.append(("sim_exp1_detector", tile))
    figs.append(("sim_exp1_frame", figures.stack(tiles, width=640)))
    return figs
