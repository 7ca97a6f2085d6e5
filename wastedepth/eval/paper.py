"""The paper's experiments (section 3) and its Table 3 row, in simulation.

- Experiment 1 (``paper_exp1``, 8 objects): every method x box shrink 0-90 % and the masks, on
  ground-truth boxes and on the bundled detector's boxes -> Fig. 6 (error per object and shrink,
  per method) and Fig. 7 (mean error and deviation against shrink, the mask level as a line).
- Experiment 2 (``paper_exp2``, 6 objects): masks against the 40 %-shrunk detector box (average).
- Experiment 3 (``paper_exp3``, 9 objects): two operating points of the detector (the paper's
  small vs nano): depth accuracy against missed detections.
- Overall (Table 3): the three scenarios plus 200 seeded random scenes, median error +- std over
  all objects between 0.3 and 6.0 m, per range bin and class, with and without densification,
  camera-only and LiDAR-only, the robust methods beside the paper's four
  (:mod:`~wastedepth.eval.overall`).

The paper's scenarios are rendered for several frames of one fixed layout, each drawing new
sensor noise (depth noise, invalid pixels, LiDAR range noise); each random scene is seen from
viewpoints that change from frame to frame (:mod:`~wastedepth.eval.viewpoints`), so the overall
statistics average over layouts and viewpoints, not over noise draws of a few.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wastedepth import simulate
from wastedepth.eval import plots
from wastedepth.eval.metrics import group_stats, pivot
from wastedepth.eval.overall import OverallRun, finish_overall, scene_tasks, start_overall
from wastedepth.eval.runner import (
    FUSED,
    methods_available,
)
from wastedepth.eval.sim import OperatingPoint, recall, run_detector, score_frame

SHRINKS = tuple(round(0.1 * i, 1) for i in range(10))
OPERATING_POINTS = (
    OperatingPoint("conf 0.25", conf=0.25),
    OperatingPoint("conf 0.60", conf=0.60),
    OperatingPoint("half-res input", conf=0.25, input_scale=0.5),
)


@dataclass
class SimPlan:
    """How much simulation to run (``quick`` = a smoke test of every code path)."""

    frames_per_scenario: int = 6
    random_scenes: int = 200
    frames_per_random: int = 2
    first_random_seed: int = 1000
    shrinks: tuple[float, ...] = SHRINKS
    detector: object | None = None
    detector_note: str = ""
    model: Path | None = None  # the detector's file, for the worker processes (None = bundled)
    workers: int | None = None  # worker processes of the overall part (None = one per core)
    progress: bool = True
    methods: tuple[str, ...] = field(default_factory=tuple)
    overall_scenarios: tuple[str, ...] = ("paper_exp1", "paper_exp2", "paper_exp3")
    simulators: dict = field(default_factory=dict)  # rendered scenes, reused across experiments

    @classmethod
    def quick(cls) -> SimPlan:
        return cls(
            frames_per_scenario=1,
            random_scenes=2,
            frames_per_random=2,
            workers=1,
            shrinks=(0.0, 0.4, 0.8),
            overall_scenarios=("paper_exp1",),
        )


def _frames(plan: SimPlan, scene, n: int):
    """Frames 0..n-1 of ``scene`` (rendered once per plan: experiments and overall share it)."""
    key = (scene.name, scene.seed)
    if key not in plan.simulators:
        plan.simulators[key] = simulate.Simulator(scene, simulate.SimRig.default())
    sim = plan.simulators[key]
    for i in range(n):
        yield sim.frame(i), sim.rig.lidar


def _dets(plan: SimPlan, rgb, ops=OPERATING_POINTS[:1]) -> dict:
    if plan.detector is None:
        return {}
    return {op.name: run_detector(plan.detector, rgb, op) for op in ops}


def _run_scenario(
    plan: SimPlan,
    scenario: str,
    experiment: str,
    bar,
    *,
    methods: tuple[str, ...],
    shrinks: tuple[float, ...],
    masks: bool,
    ops: tuple[OperatingPoint, ...] = OPERATING_POINTS[:1],
    picture_dets: bool = False,
) -> tuple[list[dict], list[dict], dict]:
    """Score every frame of ``scenario`` on fused depth: (records, detection rows, pictures).

    ``pictures`` keeps frame 0's fused result per name (with its detections when
    ``picture_dets``) for the results page.
    """
    recs, det_rows, pictures = [], [], {}
    scene = simulate.load_scenario(scenario)
    for i, (fr, model) in enumerate(_frames(plan, scene, plan.frames_per_scenario)):
        dets = _dets(plan, fr.rgb, ops)
        extra = (dets,) if picture_dets else ()

        def keep(name, fused, fr=fr, extra=extra):
            pictures.setdefault(name, (fr, fused, *extra))

        r, d = score_frame(
            fr,
            model,
            meta={"experiment": experiment, "scene": scene.name, "frame": i},
            modalities=[FUSED],
            methods=methods,
            shrinks=shrinks,
            masks=masks,
            detections=dets,
            keep_fused=keep if i == 0 else None,
        )
        recs += r
        det_rows += d
        if bar:
            bar.update()
    return recs, det_rows, pictures


def _per_object(sel: list[dict], objs: list[tuple], key: str) -> list[float]:
    """``key`` of each object in ``objs`` over the records ``sel`` (NaN where it has none)."""
    per = {x["object"]: x for x in group_stats(sel, ("object",))}
    return [per.get(o[0], {}).get(key, np.nan) for o in objs]


def experiment1(plan: SimPlan, bar=None) -> dict:
    """Records and figures of experiment 1 (see the module docstring)."""

    methods = plan.methods
    recs, det_rows, pictures = _run_scenario(
        plan, "paper_exp1", "exp1", bar, methods=methods, shrinks=plan.shrinks, masks=True
    )
    src = "conf 0.25" if plan.detector is not None else "gt"
    figs = {}
    paper_m, robust_m, _ = methods_available()
    for boxes in dict.fromkeys((src, "gt")):
        box_recs = [r for r in recs if r["boxes"] == boxes and r["region"] == "box"]
        per_obj = group_stats(box_recs, ("method", "object", "class", "shrink"))
        panels = []
        for m in methods:
            rows = [
                dict(x, label=f"{x['object']} {x['class']}") for x in per_obj if x["method"] == m
            ]
            rk, ck, mat = pivot(rows, "label", "shrink", "mean_m")
            panels.append(plots.Panel(m, mat, rk, [f"{int(round(c * 100))}" for c in ck]))
        tag = "gt" if boxes == "gt" else "det"
        figs[f"exp1_fig6_{tag}"] = plots.heatmap_grid(
            panels,
            title=f"Exp. 1: mean |error| per object and box shrink ({_boxes_words(boxes)})",
            xlabel="box shrink (%)",
            ylabel="object",
            value_label="mm",
            cols=4,
        )
        by = group_stats(box_recs, ("method", "shrink"))
        mask = {
            x["method"]: x
            for x in group_stats(
                [r for r in recs if r["boxes"] == "gt" and r["region"] == "mask"], ("method",)
            )
        }
        for name, ms in (("paper", paper_m), ("robust", (*robust_m, "average"))):
            series = []
            for k, m in enumerate(x for x in ms if x in methods):
                rows = [x for x in by if x["method"] == m]
                off = (k - len(ms) / 2) * 0.6  # small x offsets keep error bars apart
                series.append(
                    plots.Series(
                        m,
                        [100 * x["shrink"] + off for x in rows],
                        [x["mean_m"] for x in rows],
                        [x["std_m"] for x in rows],
                    )
                )
            hl = (
                [
                    plots.HLine(
                        "mask, average (+- std)",
                        mask["average"]["mean_m"],
                        band=mask["average"]["std_m"],
                    )
                ]
                if "average" in mask
                else []
            )
            figs[f"exp1_fig7_{name}_{tag}"] = plots.line_plot(
                series,
                title=f"Exp. 1: mean |error| +- std vs box shrink ({_boxes_words(boxes)})",
                xlabel="box shrink (%)",
                ylabel="mean |error| (m)",
                hlines=hl,
                ylim=None,
            )
    return {"records": recs, "detections": det_rows, "figures": figs, "pictures": pictures}


def _boxes_words(boxes: str) -> str:
    return "ground-truth boxes" if boxes == "gt" else f"detector boxes, {boxes}"


def experiment2(plan: SimPlan, bar=None) -> dict:
    """Masks against the 40 %-box average on experiment 2's six objects."""

    recs, det_rows, pictures = _run_scenario(
        plan, "paper_exp2", "exp2", bar, methods=plan.methods, shrinks=(0.4,), masks=True
    )
    _, _, default = methods_available()
    variants = [
        ("mask (GT), average", "gt", "mask", "average"),
        ("GT box 40%, average", "gt", "box", "average"),
    ]
    if plan.detector is not None:
        variants.append(("detector box 40%, average", "conf 0.25", "box", "average"))
        variants.append((f"detector box 40%, {default}", "conf 0.25", "box", default))
    else:
        variants.append((f"GT box 40%, {default}", "gt", "box", default))
    objs = sorted({(r["object"], r["class"], round(r["true_m"], 2)) for r in recs})
    groups, rows = [], []
    for label, boxes, region, m in variants:
        sel = [
            r for r in recs if r["boxes"] == boxes and r["region"] == region and r["method"] == m
        ]
        groups.append((label, _per_object(sel, objs, "mean_m"), _per_object(sel, objs, "std_m")))
        for x in group_stats(sel, ("experiment",)):
            rows.append({"variant": label, **x})
    fig = plots.bar_chart(
        [f"{o[0]} {o[1]} {o[2]:.1f}m" for o in objs],
        groups,
        title="Exp. 2: mean |error| per object, mask vs 40%-shrunk box",
        ylabel="mean |error| (m)",
        size=(860, 420),
    )
    return {
        "records": recs,
        "detections": det_rows,
        "figures": {"exp2_fig9": fig},
        "table": rows,
        "pictures": pictures,
    }


def experiment3(plan: SimPlan, bar=None) -> dict:
    """Two (three) detector operating points on experiment 3: accuracy against missed detections."""

    _, _, default = methods_available()
    methods = tuple(dict.fromkeys(("average", default)))
    recs, det_rows, pictures = _run_scenario(
        plan,
        "paper_exp3",
        "exp3",
        bar,
        methods=methods,
        shrinks=(0.4,),
        masks=False,
        ops=OPERATING_POINTS,
        picture_dets=True,
    )
    rows = []
    ops = ["gt"] + ([op.name for op in OPERATING_POINTS] if plan.detector is not None else [])
    for op in ops:
        dr = [d for d in det_rows if d["boxes"] == op]
        for m in methods:
            sel = [r for r in recs if r["boxes"] == op and r["method"] == m]
            st = group_stats(sel, ("boxes",))
            if not st:
                continue
            row = {
                "operating_point": op,
                "method": m,
                **{k: v for k, v in st[0].items() if k != "boxes"},
            }
            if dr:
                row["recall"] = recall(dr)
                row["false_pos_per_frame"] = sum(d["n_false_pos"] for d in dr) / len(dr)
            else:
                row["recall"], row["false_pos_per_frame"] = 1.0, 0.0
            rows.append(row)
    objs = sorted({(r["object"], r["class"], round(r["true_m"], 2)) for r in recs})
    groups = []
    for op in ops:
        sel = [r for r in recs if r["boxes"] == op and r["method"] == "average"]
        groups.append((op, _per_object(sel, objs, "mean_m"), None))
    fig = plots.bar_chart(
        [f"{o[0]} {o[2]:.1f}m" for o in objs],
        groups,
        title="Exp. 3: mean |error| per object (average, 40% box); no bar = never detected",
        ylabel="mean |error| (m)",
        size=(860, 420),
    )
    return {
        "records": recs,
        "detections": det_rows,
        "figures": {"exp3_fig11": fig},
        "table": rows,
        "pictures": pictures,
    }


def start_overall_run(plan: SimPlan) -> OverallRun:
    """Submit the overall evaluation's scenes to worker processes (one per core) and return at
    once: the caller runs the other experiments while they score, then :func:`overall`."""
    tasks = scene_tasks(
        plan.overall_scenarios,
        plan.frames_per_scenario,
        plan.random_scenes,
        plan.first_random_seed,
        plan.frames_per_random,
    )
    return start_overall(
        tasks, plan.methods, detector=plan.detector, model=plan.model, n_workers=plan.workers
    )


def overall(plan: SimPlan, bar=None, started: OverallRun | None = None) -> dict:
    """Table 3 in simulation: paper scenarios and random scenes seen from moving viewpoints,
    all sensor sets and methods, scored over the machine's cores (:mod:`~.overall`); collects
    ``started`` (from :func:`start_overall_run`) or starts and collects a run."""
    run = started if started is not None else start_overall_run(plan)
    return finish_overall(run, on_frames=bar.update if bar else None)


def n_frames(plan: SimPlan) -> dict[str, int]:
    """Frames each part renders (for progress bars)."""
    s = plan.frames_per_scenario
    return {
        "exp1": s,
        "exp2": s,
        "exp3": s,
        "overall": len(plan.overall_scenarios) * s + plan.random_scenes * plan.frames_per_random,
    }
