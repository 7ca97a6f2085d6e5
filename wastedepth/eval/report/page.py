"""The results page (``docs/results.md``): write it, with its pictures, from a run's tables.

The page is generated from a run's tables, so every number on it is one the suite measured;
the prose around them states the definitions and the conclusions, and the conclusions that
depend on numbers (which method is best where, whether the paper's 40 % finding holds, the
recommended default) are computed here from those numbers rather than typed in. This module
writes the frame of the page (summary, recommendation, definitions, limits);
:mod:`~wastedepth.eval.report.sim` and :mod:`~wastedepth.eval.report.real` write the sections
of the simulated and the real data, :mod:`~wastedepth.eval.report.detector` the detector's on
real images.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2

from wastedepth.estimate import METHODS as LIB_METHODS
from wastedepth.eval.bootstrap import ci_text
from wastedepth.eval.metrics import as_float
from wastedepth.eval.plots.draw import PNG_COMPRESSION
from wastedepth.eval.report.account import account, rgbd_section
from wastedepth.eval.report.detector import detector_section
from wastedepth.eval.report.markdown import md_table, table_rows
from wastedepth.eval.report.real import real_data_sections
from wastedepth.eval.report.sim import simulation_sections
from wastedepth.eval.results import Results

# Pictures copied next to the page, with the longest side capped so the page stays small.
PAGE_FIGURES = (
    ("exp1_fig6_det", 1000),
    ("exp1_fig6_gt", 1000),
    ("exp1_fig7_paper_det", 760),
    ("exp1_fig7_robust_det", 760),
    ("exp1_fig7_paper_gt", 760),
    ("exp1_fig7_robust_gt", 760),
    ("exp2_fig9", 860),
    ("exp3_fig11", 860),
    ("overall_by_range", 900),
    ("overall_by_modality", 900),
    ("sim_fig2_sources", 900),
    ("sim_exp1_frame", 480),
    ("sim_exp1_detector", 640),
    ("kitti_fig6_16beams", 900),
    ("kitti_shrink_16beams", 760),
    ("kitti_shrink_64beams", 760),
    ("kitti_frame_pointpillars_000134", 700),
    ("kitti_frame_training_000000", 700),
    ("litter_overlay", 700),
    ("worst_kitti16", 1600),
    ("worst_kitti64", 1600),
    ("worst_chessboard", 900),
    ("worst_litter", 1600),
    ("rgbd_rgbd_realsense_6dposeannotator", 640),
    ("rgbd_rgbd_open3d_testdata", 640),
    ("detector_pr", 760),
    ("detector_sheet", 1000),
    ("detector_rgbd", 640),
)


def _copy_figure(src: Path, dst: Path, max_side: int) -> None:
    img = cv2.imread(str(src), cv2.IMREAD_COLOR)
    h, w = img.shape[:2]
    if max(h, w) > max_side:
        s = max_side / max(h, w)
        img = cv2.resize(img, (int(w * s), int(h * s)), interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dst), img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])


def write_report(res: Results, page: Path) -> Path:
    """Write the results page to ``page`` and its pictures to ``page.parent / "img"``."""
    img_dir = page.parent / "img"
    copied = {}
    for name, side in PAGE_FIGURES:
        if name in res.figures:
            _copy_figure(res.figures[name], img_dir / f"eval_{name}.png", side)
            copied[name] = f"img/eval_{name}.png"
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text(render(res, copied))
    return page


def _kitti_objects(res: Results) -> str:
    """How many labelled KITTI objects the tables rest on ("n at 16 beams / m at 64" if they differ)."""
    rows = res.data.get("kitti_per_object", [])
    n = {b: sum(r["beams"] == b for r in rows) for b in (16, 64)}
    return str(n[16]) if n[16] == n[64] else f"{n[16]} (16 beams) / {n[64]} (64 beams)"


def recommend(res: Results, default: str, methods: list[str]) -> tuple[str, list[dict]]:
    """The method with the best combined rank over simulation and KITTI-16 (median, mean, p90 of |error|).

    Each statistic is divided by the best method's value and the logs are summed, so a method is
    penalised as much for being twice as bad on KITTI's mean as on simulation's median.
    """
    sim = {
        r["method"]: r
        for r in table_rows(res, "table3")
        if r["modality"] == "fused"
        and r["region"] == "box"
        and r["shrink"] == 0.4
        and r["boxes"] == _sim_boxes(res)
    }
    kit = {
        r["method"]: r
        for r in table_rows(res, "kitti_by_setting")
        if r["beams"] == 16 and r["densify"] == 2 and r["shrink"] == 0.4
    }
    table = []
    for m in methods:
        if m == "centre" or (sim and m not in sim) or (kit and m not in kit) or not (sim or kit):
            continue
        row = {"method": m}
        for pre, src in (("sim", sim), ("kitti", kit)):
            if src:
                row.update(
                    {f"{pre}_{k}": src[m][k] for k in ("median_m", "mean_m", "p90_m", "coverage")}
                )
        table.append(row)
    keys = [
        f"{p}_{k}"
        for p, src in (("sim", sim), ("kitti", kit))
        if src
        for k in ("median_m", "mean_m", "p90_m")
    ]
    for r in table:
        r["score"] = 0.0
    for k in keys:
        best = min(as_float(r[k]) for r in table)
        for r in table:
            r["score"] += math.log(max(as_float(r[k]), 1e-9) / max(best, 1e-9))
    table.sort(key=lambda r: r["score"])
    return (table[0]["method"] if table else default), table


def _sim_boxes(res: Results) -> str:
    boxes = {r["boxes"] for r in table_rows(res, "table3")}
    return "conf 0.25" if "conf 0.25" in boxes else "gt"


def _run_time(meta: dict) -> str:
    """ "about 170 s wall, 300 s CPU" from ``summary.json`` (the sum of the parts' timings when
    it was written before the run's wall and CPU time were recorded)."""
    if meta.get("wall_s") is None:
        return f"about {sum(meta['timings_s'].values()):.0f} s"
    return f"about {meta['wall_s']:.0f} s wall, {meta['cpu_s']:.0f} s CPU on both cores"


def render(res: Results, copied: dict) -> str:
    """The Markdown of the results page (see the module docstring)."""
    meta = json.loads((res.out / "summary.json").read_text())
    default, methods = meta["default_method"], meta["methods"]
    best, ranking = recommend(res, default, methods)
    sb = _sim_boxes(res)
    L: list[str] = []
    add = L.append
    add("# Results: depth accuracy of wastedepth\n")
    add(
        "Generated by `wastedepth eval --report docs/results.md` from the tables it measured "
        f"(parts: {', '.join(meta['parts'])}{'; **quick mode: smoke-test numbers, not results**' if meta['quick'] else ''}). "
        "Every table is also in the results folder as CSV; rerun with `wastedepth eval` "
        f"({_run_time(meta)} here).\n"
    )
    add("## What holds on real data, and what does not\n")
    L += account(res, default)
    add("")
    add("## Summary\n")
    for h in res.summary:
        h["ci"] = ci_text(h["ci95"]) if h.get("ci95") else ""
    add(
        md_table(
            res.summary,
            [
                ("name", "result"),
                ("value", "value"),
                ("unit", "unit"),
                ("goal", "goal"),
                ("met", "met"),
                ("ci", "95% CI"),
                ("detail", "detail"),
            ],
            4,
        )
    )
    add("")
    add("## Which method should be the default\n")
    add(
        f"The library's current `DEFAULT_METHOD` is **`{default}`**. Ranking every method by its median, mean "
        "and 90th-percentile |error| in simulation (fused depth, 40 % box) and on KITTI thinned to 16 beams "
        "(LiDAR only, densify x2, 40 % box), each statistic relative to the best method (score = sum of log "
        "ratios; 0 = best everywhere):\n"
    )
    add(
        md_table(
            ranking,
            [
                ("method", "method"),
                ("sim_median_m", "sim median"),
                ("sim_mean_m", "sim mean"),
                ("sim_p90_m", "sim p90"),
                ("kitti_median_m", "KITTI-16 median"),
                ("kitti_mean_m", "KITTI-16 mean"),
                ("kitti_p90_m", "KITTI-16 p90"),
                ("kitti_coverage", "KITTI coverage"),
                ("score", "score"),
            ],
            4,
        )
    )
    add("")

    lib = [r for r in ranking if r["method"] in LIB_METHODS]
    in_lib = best in LIB_METHODS
    add(
        f'**Recommendation: `DEFAULT_METHOD = "{best}"`**'
        + (
            f" ({'the current default' if best == default else 'not the current default'})."
            if in_lib
            else " (not a method of `wastedepth.estimate`); among the "
            f"methods the library has today the best is `{lib[0]['method']}`."
            if lib
            else "."
        )
        + " Why the paper's own methods lose on real data: `average` and `trimmed` are pulled to the background "
        "behind thin objects, `nearest` takes the nearest speck (ground, occluder, flying pixel), `centre` has no "
        "data on sparse LiDAR; `nearest_cluster` fixes the background but takes occluders in front (KITTI "
        "pedestrians and cyclists behind parked cars); `median` is right on occluders but needs the box shrunk so "
        "that the object is the majority. `centre_cluster` weights the depth clusters by closeness to the box "
        "centre, which separates the two cases; `frustum` keeps that weighting but clusters the box's points in "
        "3D (cells of 2 % of the range), so on sparse LiDAR the ground rings in front of an object and the clutter "
        "beside it, which a cluster along depth alone chains to the object, fall apart. In simulation, where the "
        "depth camera dominates, the two agree to a tenth of a millimetre at every percentile, which is why "
        "`frustum` can be the default everywhere rather than only where LiDAR dominates. `segment3d` (issue 22) "
        "takes the scan's ground out first (a robust plane with patches, fitted per scan in the LiDAR frame), "
        "reads the box shrunk by at most 20 %, and scores each 3D cluster by its centre weight and by its depth "
        "against the class's expected size; its parameters are chosen leave-one-frame-out on the KITTI frames "
        "(the out-of-sample rows of the summary; in-sample beside them), while `frustum`'s cell size was chosen "
        "on the same KITTI objects it is scored on, so its KITTI margin is an optimistic estimate.\n"
        "\nEvery project method (not the paper's four, which read each box alone) reads a frame's objects "
        "together: the pixels of a nearer overlapping detection's own depth cluster leave a farther object's "
        "region (`wastedepth/estimate/occlusion.py`), and each object reports the fraction left out (`occluded`) "
        "and a `confidence`.\n"
    )
    add("## Definitions\n")
    add(
        "- **Error** of an object: `|estimate - ground truth|` in metres. Tables give the median, mean, standard "
        "deviation (std) and 90th percentile over objects, and the **coverage** (objects that got a depth). An "
        'object without a depth (estimator said "no depth", or the detector missed it) is not an error; it '
        "lowers coverage. `median ± std` is the paper's Table 3 notation.\n"
        "- **Simulation ground truth**: the simulator's median camera-frame Z of the object's visible pixels in "
        "the noise-free render. The paper's three scenarios are fixed layouts rendered once, each frame drawing new "
        "sensor noise; each random scene is seen from two viewpoints (the robot moved by up to 0.25 m sideways, 0.4 m "
        "forward or back and 8 degrees of turn, the camera bobbing), so its frames differ in layout on the image, "
        "ranges and overlaps.\n"
        "- **Intervals**: `[lo, hi]` is a percentile bootstrap 95 % interval (1000 draws); simulation resamples "
        "whole scenes, KITTI objects, and a ratio of two methods resamples the objects of both together.\n"
        "- **KITTI ground truth**: the median camera-frame Z of the full 64-beam LiDAR points inside the labelled "
        "3D box, without its lowest 15 cm (road); at least 8 points. This is the visible surface, like the "
        "simulator's, not the box centre (a car's label z lies ~1.5 m behind its surface). The 16-beam scan is "
        "every 4th ring of the same scan (rings inferred from the point order), so GT and estimate share no "
        "interpolated data.\n"
        "- **Box shrink** s: each side scaled by 1 - s about the centre (40 % -> the paper's reduced BB).\n"
        "- **Boxes**: `gt` = ground-truth boxes (and masks); `conf 0.25` etc. = the bundled detector's boxes "
        "matched to ground truth at IoU >= 0.5.\n"
    )
    L += simulation_sections(res, copied, methods, sb)
    L += real_data_sections(res, copied, methods, best)
    L += rgbd_section(res, copied, default)
    L += detector_section(res, copied)
    add("## Limits\n")
    add(
        "- The simulator is not the world: its depth noise, dropout and LiDAR model follow datasheets, and its "
        "objects are primitives; simulated errors are lower bounds on real ones.\n"
        f"- KITTI has {_kitti_objects(res)} usable labelled objects in these frames; each percentile above rests on few objects. "
        "The ground truth is itself LiDAR (a different, denser set of beams than the 16-beam estimate), so it "
        "measures the estimator's choice of surface, not the LiDAR's range accuracy.\n"
        "- The litter frame has no measured ground truth; its reference assumes flat ground.\n"
    )
    for n in res.notes:
        add(f"- Note: {n}")
    return "\n".join(L) + "\n"
