"""The results page (``docs/results.md``): write it, with its pictures, from a run's tables.

The page is generated from a run's tables, so every number on it is one the suite measured.
The prose around them is the blocks of ``results.md.tmpl`` (see
:mod:`~wastedepth.eval.report.template`): the definitions and the conclusions; the conclusions
that depend on numbers (which method is best where, whether the paper's 40 % finding holds, the
recommended default) are computed here from those numbers rather than typed in. This module
fills the frame of the page (summary, recommendation, definitions, limits);
:mod:`~wastedepth.eval.report.sim` and :mod:`~wastedepth.eval.report.real` the sections of the
simulated and the real data, :mod:`~wastedepth.eval.report.detector` the detector's on real
images.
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
from wastedepth.eval.report.template import PageTemplate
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
    """How many labelled KITTI objects the tables rest on ("n (16 beams) / m (64 beams)" if they
    differ)."""
    rows = res.data.get("kitti_per_object", [])
    n = {b: sum(r["beams"] == b for r in rows) for b in (16, 64)}
    return str(n[16]) if n[16] == n[64] else f"{n[16]} (16 beams) / {n[64]} (64 beams)"


def recommend(res: Results, default: str, methods: list[str]) -> tuple[str, list[dict]]:
    """The method with the best combined rank over simulation and KITTI-16 (median, mean and p90
    of |error|).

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
    """The Markdown of the results page (see the module docstring): the template's blocks
    (:mod:`~wastedepth.eval.report.template`) filled with the run's tables, section by section."""
    t = PageTemplate.load()
    meta = json.loads((res.out / "summary.json").read_text())
    default, methods = meta["default_method"], meta["methods"]
    best, ranking = recommend(res, default, methods)
    sb = _sim_boxes(res)
    return (
        t.fill(
            "page_head",
            parts=", ".join(meta["parts"]),
            quick=t.phrase("quick_mode") if meta["quick"] else "",
            run_time=_run_time(meta),
            account=account(t, res, default),
            summary_table=_summary_table(res),
            default=default,
            ranking_table=_ranking_table(ranking),
            best=best,
            which_default=_which_default(t, best, default, ranking),
        )
        + simulation_sections(t, res, copied, methods, sb)
        + real_data_sections(t, res, copied, methods, best)
        + rgbd_section(t, res, copied, default)
        + detector_section(t, res, copied)
        + t.fill("limits", kitti_objects=_kitti_objects(res))
        + "".join(t.fill("note", note=n) for n in res.notes)
    )


def _summary_table(res: Results) -> str:
    """The headline numbers with their goals and intervals."""
    for h in res.summary:
        h["ci"] = ci_text(h["ci95"]) if h.get("ci95") else ""
    cols = [
        ("name", "result"),
        ("value", "value"),
        ("unit", "unit"),
        ("goal", "goal"),
        ("met", "met"),
        ("ci", "95% CI"),
        ("detail", "detail"),
    ]
    return md_table(res.summary, cols, 4)


def _ranking_table(ranking: list[dict]) -> str:
    """The methods' statistics in simulation and on KITTI-16 with their combined score."""
    cols = [
        ("method", "method"),
        ("sim_median_m", "sim median"),
        ("sim_mean_m", "sim mean"),
        ("sim_p90_m", "sim p90"),
        ("kitti_median_m", "KITTI-16 median"),
        ("kitti_mean_m", "KITTI-16 mean"),
        ("kitti_p90_m", "KITTI-16 p90"),
        ("kitti_coverage", "KITTI coverage"),
        ("score", "score"),
    ]
    return md_table(ranking, cols, 4)


def _which_default(t: PageTemplate, best: str, default: str, ranking: list[dict]) -> str:
    """What the recommendation is against the current default and the library's methods."""
    if best in LIB_METHODS:
        return t.phrase("rec_current" if best == default else "rec_not_current")
    lib = [r for r in ranking if r["method"] in LIB_METHODS]
    if lib:
        return t.phrase("rec_not_in_library", library_best=lib[0]["method"])
    return "."
