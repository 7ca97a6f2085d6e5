"""The results page's opening account and its error-bar sections: what holds where, with intervals.

Every sentence of the account is a block of ``results.md.tmpl`` filled with the run's headline
numbers and tables (so a rerun that changes a number changes the sentence); the sections give
the tail of every method with bootstrap intervals, what the confidence says about the tail, and
the real RGB-D frames.
"""

from __future__ import annotations

import math

from wastedepth.eval.bootstrap import ci_text
from wastedepth.eval.report.markdown import image, md_table, table_rows
from wastedepth.eval.report.template import PageTemplate
from wastedepth.eval.results import (
    KITTI_MEDIAN_RATIO_GOAL,
    SIM_MEDIAN_GOAL_M,
    SIM_P99_GOAL_M,
    SIM_STD_GOAL_M,
    Results,
)


def _h(res: Results, prefix: str) -> dict | None:
    """The first headline whose name starts with ``prefix``."""
    return next((h for h in res.summary if h["name"].startswith(prefix)), None)


def _v(h: dict | None, digits: int = 4) -> str:
    if h is None or h["value"] is None or not math.isfinite(float(h["value"])):
        return "n/a"
    ci = f" {ci_text(h['ci95'], digits)}" if h.get("ci95") else ""
    return f"{float(h['value']):.{digits}f}{ci}"


def account(t: PageTemplate, res: Results, default: str) -> str:
    """About ten lines: what holds on real data and what does not, then simulation's place."""
    return (
        _account_kitti(t, res, default)
        + _account_real_rgbd(t, res)
        + _account_litter(t, res)
        + _account_detector(t, res)
        + t.fill("account_not_measured")
        + _account_simulation(t, res, default)
        + _account_confidence(t, res)
    )


def _account_kitti(t: PageTemplate, res: Results, default: str) -> str:
    """KITTI-16: the default's median, its ratio to the plain median, the 3D-box bound."""
    out = ""
    med_h = _h(res, "KITTI 16 beams: default median")
    plain = _h(res, "KITTI 16 beams: plain median median")
    ratio = _h(res, "KITTI 16 beams: improvement over plain median")
    bound = _h(res, "KITTI 16 beams: 3D-box bound")
    over = _h(res, "KITTI 16 beams: default over the 3D-box bound")
    n_kitti = len({(r["frame"], r["object"]) for r in table_rows(res, "kitti_per_object")})
    if med_h is not None:
        out += t.fill(
            "account_kitti", n_objects=n_kitti, default=default, median=_v(med_h), plain=_v(plain)
        )
    if ratio is not None:
        lo = ratio["ci95"][0] if ratio.get("ci95") else math.nan
        unsure = math.isfinite(lo) and lo <= 1.0
        out += t.fill(
            "account_kitti_ratio",
            ratio=_v(ratio, 2),
            goal=f"{KITTI_MEDIAN_RATIO_GOAL:g}",
            met="met" if ratio["met"] else "not met",
            unsure=t.phrase("account_ratio_unsure") if unsure else "",
        )
    if bound is not None:
        out += t.fill("account_kitti_bound", bound=_v(bound), over=_v(over, 2))
    return out


def _account_real_rgbd(t: PageTemplate, res: Results) -> str:
    """The real RGB-D frames: how far the methods agree (no ground truth)."""
    rgbd = table_rows(res, "rgbd_real")
    if not rgbd:
        return ""
    agree = _h(res, "real RGB-D (no ground truth): largest disagreement")
    spread = _h(res, "real RGB-D (no ground truth): median p10-p90")
    return t.fill("account_rgbd", n_objects=len(rgbd), agree=_v(agree, 3), spread=_v(spread, 3))


def _account_litter(t: PageTemplate, res: Results) -> str:
    """The litter frame: how many of its items get a depth."""
    lit = _h(res, "litter frame")
    if lit is None:
        return ""
    n_depth = int(lit["value"])
    rest = t.phrase("account_litter_rest") if n_depth < 4 else ""
    return t.fill("account_litter", n_depth=n_depth, rest=rest)


def _account_detector(t: PageTemplate, res: Results) -> str:
    """The detector on real photos: its class-agnostic AP50."""
    det = _h(res, "real images: detector class-agnostic AP50")
    if det is None:
        return ""
    return t.fill("account_detector", ap50=f"{det['value']:.3f}", detail=det.get("detail", ""))


def _account_simulation(t: PageTemplate, res: Results, default: str) -> str:
    """Simulation: the default's median, p99 and std against issue 13's goals."""
    sim = _h(res, f"simulation 0.3-6 m: {default}, 40% box, detector")
    if sim is None:
        return ""
    p99 = _h(res, f"simulation 0.3-6 m: {default} p99")
    std = _h(res, f"simulation 0.3-6 m: {default} std")
    notes = [n for n in res.notes if n.startswith("simulation overall:")]
    n_sc = notes[0].split(":")[1].split("distinct")[0].strip() if notes else "?"
    verdicts = ", ".join(
        f"{k} {'met' if h and h['met'] else 'not met'}"
        for k, h in (("median", sim), ("p99", p99), ("std", std))
    )
    return t.fill(
        "account_simulation",
        n_scenes=n_sc,
        default=default,
        median=_v(sim),
        p99=_v(p99),
        std=_v(std),
        goal_median=SIM_MEDIAN_GOAL_M,
        goal_p99=SIM_P99_GOAL_M,
        goal_std=SIM_STD_GOAL_M,
        verdicts=verdicts,
    )


def _account_confidence(t: PageTemplate, res: Results) -> str:
    """Whether the reported confidence separates the tail (p99 below and above 0.5)."""
    conf = table_rows(res, "overall_confidence")
    lo = [r for r in conf if r["confidence"].startswith(("0.00", "0.25"))]
    hi = [r for r in conf if r["confidence"].startswith(("0.50", "0.75"))]
    if not (lo and hi):
        return ""
    p_lo = max(r["p99_m"] for r in lo)
    p_hi = max(r["p99_m"] for r in hi)
    return t.fill(
        "account_confidence",
        verdict="separates" if p_lo > 2.0 * p_hi else "does not separate",
        p99_low=f"{p_lo:.3f}",
        n_low=sum(r["n"] for r in lo),
        p99_high=f"{p_hi:.3f}",
        n_high=sum(r["n"] for r in hi),
    )


def tails_section(t: PageTemplate, res: Results, sb: str) -> str:
    """The tail of every method in simulation (fused, 40 % box), with intervals."""
    rows = [r for r in table_rows(res, "overall_tails") if r["boxes"] == sb]
    if not rows:
        return ""
    for r in rows:
        for k in ("median", "p95", "p99", "std"):
            r[f"{k}_ci"] = ci_text((r[f"{k}_lo"], r[f"{k}_hi"]))
    cols = [
        ("method", "method"),
        ("n", "n"),
        ("coverage", "coverage"),
        ("median_m", "p50"),
        ("median_ci", "p50 95% CI"),
        ("p90_m", "p90"),
        ("p95_m", "p95"),
        ("p95_ci", "p95 95% CI"),
        ("p99_m", "p99"),
        ("p99_ci", "p99 95% CI"),
        ("std_m", "std"),
        ("std_ci", "std 95% CI"),
    ]
    out = t.fill("tails", boxes=sb, table=md_table(rows, cols, 4))
    conf = table_rows(res, "overall_confidence")
    if conf:
        for r in conf:
            r["p99_ci"] = ci_text((r["p99_lo"], r["p99_hi"]))
        cols = [
            ("confidence", "confidence"),
            ("n", "n"),
            ("median_m", "p50"),
            ("p95_m", "p95"),
            ("p99_m", "p99"),
            ("p99_ci", "p99 95% CI"),
        ]
        out += t.fill("tails_confidence", table=md_table(conf, cols, 4))
    return out


def rgbd_section(t: PageTemplate, res: Results, copied: dict, default: str) -> str:
    """The real RGB-D frames: spread inside each object and agreement between methods."""
    rows = table_rows(res, "rgbd_real")
    if not rows:
        return ""
    cols = [
        ("frame", "frame"),
        ("label", "object"),
        ("fill", "fill"),
        ("region_p10_m", "p10"),
        ("region_p90_m", "p90"),
        ("default_m", default),
        ("default_spread_m", "spread"),
        ("median_m", "median"),
        ("average_m", "average"),
        ("project_range_m", "range"),
        ("default_minus_median_m", f"{default} - median"),
        ("confidence", "confidence"),
    ]
    return t.fill(
        "rgbd",
        default=default,
        table=md_table(rows, cols, 3),
        realsense=image(
            copied, "rgbd_rgbd_realsense_6dposeannotator", "rgbd_rgbd_realsense_6dposeannotator"
        ),
        tum=image(copied, "rgbd_rgbd_open3d_testdata", "rgbd_rgbd_open3d_testdata"),
    )
