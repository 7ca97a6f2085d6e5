"""The results page's opening account and its error-bar sections: what holds where, with intervals.

Every sentence of the account is built from the run's headline numbers and tables (so a rerun
that changes a number changes the sentence); the sections give the tail of every method with
bootstrap intervals, what the confidence says about the tail, and the real RGB-D frames.
"""

from __future__ import annotations

import math

from wastedepth.eval.bootstrap import ci_text
from wastedepth.eval.report.markdown import image, md_table, table_rows
from wastedepth.eval.results import Results


def _h(res: Results, prefix: str) -> dict | None:
    """The first headline whose name starts with ``prefix``."""
    return next((h for h in res.summary if h["name"].startswith(prefix)), None)


def _v(h: dict | None, digits: int = 4) -> str:
    if h is None or h["value"] is None or not math.isfinite(float(h["value"])):
        return "n/a"
    ci = f" {ci_text(h['ci95'], digits)}" if h.get("ci95") else ""
    return f"{float(h['value']):.{digits}f}{ci}"


def account(res: Results, default: str) -> list[str]:
    """About ten lines: what holds on real data and what does not, then simulation's place."""
    L = []
    med_h = _h(res, "KITTI 16 beams: default median")
    plain = _h(res, "KITTI 16 beams: plain median median")
    ratio = _h(res, "KITTI 16 beams: improvement over plain median")
    bound = _h(res, "KITTI 16 beams: 3D-box bound")
    over = _h(res, "KITTI 16 beams: default over the 3D-box bound")
    n_kitti = len({(r["frame"], r["object"]) for r in table_rows(res, "kitti_per_object")})
    if med_h is not None:
        L.append(
            f"- **Real LiDAR (KITTI thinned to 16 beams, {n_kitti} labelled objects)**: the default "
            f"`{default}` reads the visible surface to a median {_v(med_h)} m (95 % interval in "
            f"brackets), the plain median of the 40 % box to {_v(plain)} m."
        )
    if ratio is not None:
        lo = ratio["ci95"][0] if ratio.get("ci95") else math.nan
        L.append(
            f"- That is {_v(ratio, 2)}x better (goal 1.5x: "
            f"{'met' if ratio['met'] else 'not met'} by the point estimate"
            + (
                "; the interval includes 1, so with this few objects it is not established"
                if math.isfinite(lo) and lo <= 1.0
                else ""
            )
            + ")."
        )
    if bound is not None:
        L.append(
            f"- The limit, the median depth of the 16-beam points inside each labelled 3D box (a "
            f"perfect segmentation), is {_v(bound)} m: the default is {_v(over, 2)}x that limit."
        )
    rgbd = table_rows(res, "rgbd_real")
    if rgbd:
        agree = _h(res, "real RGB-D (no ground truth): largest disagreement")
        spread = _h(res, "real RGB-D (no ground truth): median p10-p90")
        L.append(
            f"- **Real RealSense/TUM depth ({len(rgbd)} hand-labelled objects, no ground truth)**: "
            f"the project's methods agree to within {_v(agree, 3)} m on every object; the depths "
            f"inside an object span a median {_v(spread, 3)} m (p10-p90). Agreement is not accuracy."
        )
    lit = _h(res, "litter frame")
    if lit is not None:
        n_lit = int(lit["value"])
        rest = (
            " (no LiDAR return reaches the others: their boxes hold only the ground densified "
            "between two beams, which is no depth of theirs)"
            if n_lit < 4
            else ""
        )
        L.append(
            f"- **The litter frame (VLP-16)**: {n_lit} of 4 items get a depth{rest}; its only "
            "reference is a fitted ground plane."
        )
    det = _h(res, "real images: detector class-agnostic AP50")
    if det is not None:
        L.append(
            f"- **The detector on real litter photos**: class-agnostic AP50 {det['value']:.3f} "
            f"({det.get('detail', '')}); see Real images below."
        )
    L.append(
        "- **Not measured on real data**: occlusion between detected objects (no real frame here "
        "has it labelled), the detector on real robot footage with labels, and any error of the "
        "depth camera itself."
    )
    sim = _h(res, f"simulation 0.3-6 m: {default}, 40% box, detector")
    p99 = _h(res, f"simulation 0.3-6 m: {default} p99")
    std = _h(res, f"simulation 0.3-6 m: {default} std")
    notes = [n for n in res.notes if n.startswith("simulation overall:")]
    n_sc = notes[0].split(":")[1].split("distinct")[0].strip() if notes else "?"
    if sim is not None:
        L.append(
            f"- **Simulation ({n_sc} scenes, detector boxes, fused, `{default}`)**: median "
            f"{_v(sim)} m, p99 {_v(p99)} m, std {_v(std)} m; goals <= 0.007 / 0.05 / 0.02 m: "
            + ", ".join(
                f"{k} {'met' if h and h['met'] else 'not met'}"
                for k, h in (("median", sim), ("p99", p99), ("std", std))
            )
            + "."
        )
        L.append(
            "- Simulated errors are a lower bound on real ones: primitives, datasheet noise, a "
            "perfect calibration. Read them as the estimator's limits, not the robot's."
        )
    conf = table_rows(res, "overall_confidence")
    if conf:
        lo = [r for r in conf if r["confidence"].startswith(("0.00", "0.25"))]
        hi = [r for r in conf if r["confidence"].startswith(("0.50", "0.75"))]
        if lo and hi:
            p_lo = max(r["p99_m"] for r in lo)
            p_hi = max(r["p99_m"] for r in hi)
            n_lo, n_hi = sum(r["n"] for r in lo), sum(r["n"] for r in hi)
            verdict = "separates" if p_lo > 2.0 * p_hi else "does not separate"
            L.append(
                f"- The new `confidence` field {verdict} the tail: the worst p99 |error| of its "
                f"bins is {p_lo:.3f} m below 0.5 ({n_lo} objects), {p_hi:.3f} m at or above "
                f"({n_hi}); the large errors are occluders that no detection covers."
            )
    return L


def tails_section(res: Results, sb: str) -> list[str]:
    """The tail of every method in simulation (fused, 40 % box), with intervals."""
    rows = [r for r in table_rows(res, "overall_tails") if r["boxes"] == sb]
    if not rows:
        return []
    for r in rows:
        for k in ("median", "p95", "p99", "std"):
            r[f"{k}_ci"] = ci_text((r[f"{k}_lo"], r[f"{k}_hi"]))
    L = [
        "### The tail, with error bars\n",
        f"|error| percentiles per method ({sb} boxes, fused, 40 % box, 0.3-6 m), each with its "
        "bootstrap 95 % interval (1000 draws of whole scenes, so the frames of one scene count "
        "once):\n",
        md_table(
            rows,
            [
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
            ],
            4,
        ),
        "",
    ]
    conf = table_rows(res, "overall_confidence")
    if conf:
        for r in conf:
            r["p99_ci"] = ci_text((r["p99_lo"], r["p99_hi"]))
        L += [
            "The default method's |error| by its reported `confidence` (same objects):\n",
            md_table(
                conf,
                [
                    ("confidence", "confidence"),
                    ("n", "n"),
                    ("median_m", "p50"),
                    ("p95_m", "p95"),
                    ("p99_m", "p99"),
                    ("p99_ci", "p99 95% CI"),
                ],
                4,
            ),
            "",
        ]
    return L


def rgbd_section(res: Results, copied: dict, default: str) -> list[str]:
    """The real RGB-D frames: spread inside each object and agreement between methods."""
    rows = table_rows(res, "rgbd_real")
    if not rows:
        return []
    L = [
        "## Real data: RealSense and TUM depth (camera only, no ground truth)\n",
        "Boxes labelled by hand on the real D435-class frame (`rgbd_realsense_6dposeannotator`) and "
        "the TUM frame (`rgbd_open3d_testdata`); how they were made is in "
        "`tests/data/real_rgbd_boxes.md`. **Neither frame has ground-truth depth**, so nothing here "
        "is an error: `fill` is the share of the 40 % box with depth, p10/p90 the spread of the "
        "depths inside it, `range` the largest difference between the project's methods, and "
        f"`{default} - median` the default against the paper's median.\n",
        md_table(
            rows,
            [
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
            ],
            3,
        ),
        "",
    ]
    for name in ("rgbd_rgbd_realsense_6dposeannotator", "rgbd_rgbd_open3d_testdata"):
        L.append(image(copied, name, name))
    return L
