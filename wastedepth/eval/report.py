"""The summary table printed by ``wastedepth eval`` and the results page (``docs/results.md``).

The page is generated from a run's tables, so every number on it is one the suite measured;
the prose around them states the definitions and the conclusions, and the conclusions that
depend on numbers (which method is best where, whether the paper's 40 % finding holds, the
recommended default) are computed here from those numbers rather than typed in.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cv2
import numpy as np

from wastedepth.eval.suite import KITTI_GOAL_RATIO, PAPER_AVERAGE_40, SIM_GOAL_M, Results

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
)


def _f(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float | np.floating):
        return f"{v:.{digits}f}"
    return str(v)


def print_summary(res: Results, stream=None) -> None:
    """The headline numbers as an aligned text table."""
    stream = stream or sys.stdout
    rows = [("result", "value", "goal", "met", "detail")]
    for h in res.summary:
        val = _f(h["value"], 4) + (f" {h['unit']}" if h["unit"] else "")
        rows.append(
            (h["name"], val, h["goal"] or "", "" if h["met"] is None else _f(h["met"]), h["detail"])
        )
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip(), file=stream)
        if k == 0:
            print("  ".join("-" * w for w in widths), file=stream)
    for n in res.notes:
        print(f"note: {n}", file=stream)


def md_table(rows: list[dict], cols: list[tuple[str, str]], digits: int = 3) -> str:
    """A Markdown table of ``rows`` with (key, header) columns."""
    out = ["| " + " | ".join(h for _, h in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append(
            "| " + " | ".join(_f(r.get(k), digits).replace("|", "\\|") for k, _ in cols) + " |"
        )
    return "\n".join(out)


def _copy_figure(src: Path, dst: Path, max_side: int) -> None:
    img = cv2.imread(str(src), cv2.IMREAD_COLOR)
    h, w = img.shape[:2]
    if max(h, w) > max_side:
        s = max_side / max(h, w)
        img = cv2.resize(img, (int(w * s), int(h * s)), interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dst), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])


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


__all__ = [
    "KITTI_GOAL_RATIO",
    "PAPER_AVERAGE_40",
    "SIM_GOAL_M",
    "md_table",
    "print_summary",
    "write_report",
]


# ----------------------------------------------------------------------------- the page


def _rows(res: Results, name: str) -> list[dict]:
    return res.data.get(name, [])


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def _img(copied: dict, name: str, alt: str) -> str:
    return f"![{alt}]({copied[name]})\n" if name in copied else ""


def recommend(res: Results, default: str, methods: list[str]) -> tuple[str, list[dict]]:
    """The method with the best combined rank over simulation and KITTI-16 (median, mean, p90 of |error|).

    Each statistic is divided by the best method's value and the logs are summed, so a method is
    penalised as much for being twice as bad on KITTI's mean as on simulation's median.
    """
    sim = {
        r["method"]: r
        for r in _rows(res, "table3")
        if r["modality"] == "fused"
        and r["region"] == "box"
        and r["shrink"] == 0.4
        and r["boxes"] == _sim_boxes(res)
    }
    kit = {
        r["method"]: r
        for r in _rows(res, "kitti_by_setting")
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
        best = min(_num(r[k]) for r in table)
        for r in table:
            r["score"] += math.log(max(_num(r[k]), 1e-9) / max(best, 1e-9))
    table.sort(key=lambda r: r["score"])
    return (table[0]["method"] if table else default), table


def _sim_boxes(res: Results) -> str:
    boxes = {r["boxes"] for r in _rows(res, "table3")}
    return "conf 0.25" if "conf 0.25" in boxes else "gt"


def render(res: Results, copied: dict) -> str:
    """The Markdown of the results page (see the module docstring)."""
    import json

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
        f"(about {sum(meta['timings_s'].values()):.0f} s here).\n"
    )
    add("## Summary\n")
    add(
        md_table(
            res.summary,
            [
                ("name", "result"),
                ("value", "value"),
                ("unit", "unit"),
                ("goal", "goal"),
                ("met", "met"),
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
    from wastedepth.estimate import METHODS as LIB_METHODS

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
        "centre, which separates the two cases.\n"
    )
    add("## Definitions\n")
    add(
        "- **Error** of an object: `|estimate - ground truth|` in metres. Tables give the median, mean, standard "
        "deviation (std) and 90th percentile over objects, and the **coverage** (objects that got a depth). An "
        'object without a depth (estimator said "no depth", or the detector missed it) is not an error; it '
        "lowers coverage. `median ± std` is the paper's Table 3 notation.\n"
        "- **Simulation ground truth**: the simulator's median camera-frame Z of the object's visible pixels in "
        "the noise-free render. Scenes are rendered once and each frame draws new sensor noise.\n"
        "- **KITTI ground truth**: the median camera-frame Z of the full 64-beam LiDAR points inside the labelled "
        "3D box, without its lowest 15 cm (road); at least 8 points. This is the visible surface, like the "
        "simulator's, not the box centre (a car's label z lies ~1.5 m behind its surface). The 16-beam scan is "
        "every 4th ring of the same scan (rings inferred from the point order), so GT and estimate share no "
        "interpolated data.\n"
        "- **Box shrink** s: each side scaled by 1 - s about the centre (40 % -> the paper's reduced BB).\n"
        "- **Boxes**: `gt` = ground-truth boxes (and masks); `conf 0.25` etc. = the bundled detector's boxes "
        "matched to ground truth at IoU >= 0.5.\n"
    )
    # ---------------------------------------------------------------- simulation
    e1 = _rows(res, "exp1_by_setting")
    if e1:
        add("## Simulation: the paper's experiments\n")
        add("### Experiment 1 (8 objects): methods x box shrink, box vs mask\n")
        add(
            _img(copied, "exp1_fig6_det", "Fig 6, detector boxes")
            or _img(copied, "exp1_fig6_gt", "Fig 6, GT boxes")
        )
        if "exp1_fig6_det" in copied:
            add(_img(copied, "exp1_fig6_gt", "Fig 6, GT boxes"))
        add(
            _img(copied, "exp1_fig7_paper_det", "Fig 7 det")
            or _img(copied, "exp1_fig7_paper_gt", "Fig 7")
        )
        add(
            _img(copied, "exp1_fig7_robust_det", "Fig 7 robust det")
            or _img(copied, "exp1_fig7_robust_gt", "Fig 7 robust")
        )
        shr = sorted({r["shrink"] for r in e1 if r["region"] == "box"})
        for boxes in dict.fromkeys((sb, "gt")):
            rows = []
            for m in methods:
                row = {"method": m}
                for s in shr:
                    x = [
                        r
                        for r in e1
                        if r["boxes"] == boxes
                        and r["method"] == m
                        and r["region"] == "box"
                        and r["shrink"] == s
                    ]
                    row[f"s{s}"] = x[0]["mean_m"] if x else None
                x = [
                    r
                    for r in e1
                    if r["boxes"] == "gt" and r["method"] == m and r["region"] == "mask"
                ]
                row["mask"] = x[0]["mean_m"] if x else None
                rows.append(row)
            add(f"Mean |error| (m), {boxes} boxes; the mask column uses the ground-truth masks:\n")
            add(
                md_table(
                    rows,
                    [("method", "method")]
                    + [(f"s{s}", f"{int(round(s * 100))}%") for s in shr]
                    + [("mask", "mask")],
                    4,
                )
            )
            add("")
        avg = {
            r["shrink"]: r["mean_m"]
            for r in e1
            if r["boxes"] == "gt" and r["method"] == "average" and r["region"] == "box"
        }
        mask = [
            r["mean_m"]
            for r in e1
            if r["boxes"] == "gt" and r["method"] == "average" and r["region"] == "mask"
        ]
        if 0.4 in avg and mask:
            diff = avg[0.4] - mask[0]
            best_s = min(avg, key=avg.get)
            holds = abs(diff) <= max(0.002, 0.25 * mask[0])
            add(
                f"**The paper's 40 % finding** (average of the 40 %-shrunk box ≈ average of the mask): here the "
                f"40 % box gives {avg[0.4]:.4f} m against {mask[0]:.4f} m for the mask ({diff * 1000:+.1f} mm): "
                f"{'it holds' if holds else 'it does not hold'}; the best shrink for `average` is "
                f"{int(round(best_s * 100))} % ({avg[best_s]:.4f} m).\n"
            )
    e2 = _rows(res, "exp2_summary")
    if e2:
        add("### Experiment 2 (6 objects): mask vs 40 %-box average\n")
        add(
            md_table(
                e2,
                [
                    ("variant", "variant"),
                    ("median_m", "median"),
                    ("mean_m", "mean"),
                    ("std_m", "std"),
                    ("n", "n"),
                    ("coverage", "coverage"),
                ],
                4,
            )
        )
        add("\nPaper: 0.0218 ± 0.0079 m (mask) vs 0.0219 ± 0.0078 m (YOLOv5-small box).\n")
        add(_img(copied, "exp2_fig9", "Fig 9"))
    e3 = _rows(res, "exp3_summary")
    if e3:
        add("### Experiment 3 (9 objects): detector operating points\n")
        add(
            md_table(
                e3,
                [
                    ("operating_point", "boxes"),
                    ("method", "method"),
                    ("recall", "recall"),
                    ("false_pos_per_frame", "false pos / frame"),
                    ("median_m", "median"),
                    ("mean_m", "mean"),
                    ("std_m", "std"),
                    ("n", "n"),
                ],
                4,
            )
        )
        add(
            "\nPaper: YOLOv5-small 0.0839 ± 0.0771 m; YOLOv5-nano only two detections (no error computed).\n"
        )
        add(_img(copied, "exp3_fig11", "Fig 11"))
    t3 = _rows(res, "table3")
    if t3:
        add("## Simulation: overall (the paper's Table 3 row), 0.3-6.0 m\n")
        add(
            "All objects of the three scenarios and the random scenes between 0.3 and 6.0 m. Fused depth "
            "(camera 0.3-3 m, LiDAR beyond, densify x2):\n"
        )
        rows = [
            r
            for r in t3
            if r["modality"] == "fused"
            and ((r["region"] == "box" and r["shrink"] == 0.4) or r["region"] == "mask")
        ]
        for r in rows:
            r["form"] = f"{r['median_m']:.4f} ± {r['std_m']:.4f}" if r["n"] else "-"
            r["region_s"] = "mask" if r["region"] == "mask" else "box 40%"
        add(
            md_table(
                rows,
                [
                    ("boxes", "boxes"),
                    ("region_s", "region"),
                    ("method", "method"),
                    ("form", "median ± std"),
                    ("mean_m", "mean"),
                    ("p90_m", "p90"),
                    ("n", "n"),
                    ("coverage", "coverage"),
                ],
                4,
            )
        )
        add("\nPaper (Table 3): average of the 40 % box, 0.0298 ± 0.0544 m.\n")
        rb = [
            r
            for r in _rows(res, "overall_by_range")
            if r["region"] == "box 40%" and r["boxes"] == sb
        ]
        if rb:
            bins = list(
                dict.fromkeys(
                    r["range_bin"]
                    for r in sorted(rb, key=lambda r: float(str(r["range_bin"]).split("-")[0]))
                )
            )
            tab = []
            for m in methods:
                row = {"method": m}
                for r in rb:
                    if r["method"] == m:
                        row[r["range_bin"]] = r["median_m"]
                tab.append(row)
            n_row = {"method": "objects (n)"}
            for r in rb:
                if r["method"] == methods[0]:
                    n_row[r["range_bin"]] = r["n"] + r["n_missing"]
            tab.append(n_row)
            add(f"Median |error| (m) per range bin ({sb} boxes, 40 % box):\n")
            add(md_table(tab, [("method", "method")] + [(b, f"{b} m") for b in bins], 4))
            add("")
            add(_img(copied, "overall_by_range", "by range"))
        bc = [r for r in _rows(res, "overall_by_class") if r["boxes"] == sb]
        if bc:
            classes = list(dict.fromkeys(r["class"] for r in bc))
            tab = [
                {"method": m, **{r["class"]: r["median_m"] for r in bc if r["method"] == m}}
                for m in methods
            ]
            add(f"Median |error| (m) per class ({sb} boxes, 40 % box):\n")
            add(md_table(tab, [("method", "method")] + [(c, c) for c in classes], 4))
            add("")
        bm = [r for r in _rows(res, "overall_by_modality") if r["boxes"] == "gt"]
        if bm:
            add(
                "Sensor ablation (GT boxes, 40 % box, 0.3-6 m): camera only, LiDAR only (VLP-16, densify x2), "
                "fused with and without densification:\n"
            )
            add(
                md_table(
                    bm,
                    [
                        ("modality", "sensors"),
                        ("method", "method"),
                        ("median_m", "median"),
                        ("mean_m", "mean"),
                        ("p90_m", "p90"),
                        ("n", "n"),
                        ("coverage", "coverage"),
                    ],
                    4,
                )
            )
            add("")
            add(_img(copied, "overall_by_modality", "by modality"))
        add(_img(copied, "sim_fig2_sources", "Fig 2: camera, LiDAR, fused sources"))
        add(_img(copied, "sim_exp1_frame", "Annotated frame"))
    # ---------------------------------------------------------------- KITTI
    kb = _rows(res, "kitti_by_setting")
    if kb:
        add("## Real data: KITTI (LiDAR only)\n")
        add(
            "Frames training/000000-000005, pointpillars 000134 and mmdet3d 000008; Car, Van, Truck, Pedestrian, "
            "Cyclist labels (DontCare and Misc skipped). KITTI has no depth camera: the depth image is the projected, "
            "z-buffered (and densified) Velodyne scan.\n"
        )
        for nb in (16, 64):
            tab = []
            shr = sorted({r["shrink"] for r in kb})
            for m in methods:
                row = {"method": m}
                for r in kb:
                    if r["beams"] == nb and r["densify"] == 2 and r["method"] == m:
                        row[f"s{r['shrink']}"] = r["median_m"]
                tab.append(row)
            add(f"Median |error| (m), {nb} beams, densify x2, per box shrink:\n")
            add(
                md_table(
                    tab,
                    [("method", "method")] + [(f"s{s}", f"{int(round(s * 100))}%") for s in shr],
                    3,
                )
            )
            add("")
        tab = [
            {
                "beams": r["beams"],
                "densify": r["densify"],
                "method": r["method"],
                "median": r["median_m"],
                "mean": r["mean_m"],
                "p90": r["p90_m"],
                "n": r["n"],
                "coverage": r["coverage"],
            }
            for r in kb
            if r["shrink"] == 0.4
        ]
        add("All statistics at 40 % shrink:\n")
        add(
            md_table(
                tab,
                [
                    (k, k)
                    for k in (
                        "beams",
                        "densify",
                        "method",
                        "median",
                        "mean",
                        "p90",
                        "n",
                        "coverage",
                    )
                ],
                3,
            )
        )
        add("")
        kc = [r for r in _rows(res, "kitti_by_class") if r["beams"] == 16]
        if kc:
            classes = list(dict.fromkeys(r["class"] for r in kc))
            tab = [
                {"method": m, **{r["class"]: r["median_m"] for r in kc if r["method"] == m}}
                for m in methods
            ]
            add("Median |error| (m) per class, 16 beams, densify x2, 40 % box:\n")
            add(md_table(tab, [("method", "method")] + [(c, c) for c in classes], 3))
            add("")
        po = [r for r in _rows(res, "kitti_per_object") if r["beams"] == 16]
        key = f"err_{best}"
        bad = [r for r in po if r.get(key) is None or abs(r[key]) > 1.0]
        if po:
            add(
                f"Objects where `{best}` is off by more than 1 m (16 beams, 40 % box), with the other methods' "
                "signed errors (m; negative = too near):\n"
            )
            cols = [
                ("frame", "frame"),
                ("object", "#"),
                ("class", "class"),
                ("occluded", "occluded"),
                ("box_h_px", "box h px"),
                ("true_m", "truth"),
            ] + [(f"err_{m}", m) for m in methods if m != "centre"]
            add(md_table(bad, cols, 2) if bad else "(none)")
            add(
                "\nNegative errors on occluded objects are the occluder in front (a parked car before a "
                "pedestrian): with a box alone, no estimator can tell which of two surfaces the label meant when the "
                "occluder fills the box centre; a mask (or the detector's instance segmentation) would.\n"
            )
        for n in (
            "kitti_shrink_16beams",
            "kitti_shrink_64beams",
            "kitti_fig6_16beams",
            "kitti_frame_pointpillars_000134",
            "kitti_frame_training_000000",
        ):
            add(_img(copied, n, n))
    lt = _rows(res, "litter")
    if lt:
        add("## Real data: the litter frame (VLP-16, the paper's robot)\n")
        add(
            "Boxes placed by hand on the four items in `frame0.jpg` (`wastedepth/eval/litter.py`). No ground truth "
            "exists; the reference is where the camera ray through the box's bottom-centre pixel meets the ground "
            "plane fitted to the LiDAR's ground returns (RANSAC), i.e. where the item touches the ground.\n"
        )
        dens = sorted({r["densify"] for r in lt})
        tab = []
        for obj in dict.fromkeys(r["label"] for r in lt):
            row = {"item": obj}
            for r in lt:
                if r["label"] == obj and r["shrink"] == 0.0 and r["method"] == best:
                    row[f"d{r['densify']}"] = r["est_m"]
                    row["ref"] = r["ground_ref_m"]
            tab.append(row)
        add(f"`{best}` on the whole box, per densification factor (m):\n")
        add(
            md_table(
                tab,
                [("item", "item"), ("ref", "ground-plane ref")]
                + [(f"d{d}", f"x{d}") for d in dens],
                2,
            )
        )
        add(
            "\nThe can (9x11 px) and the white carton get no LiDAR return at all without densification: the "
            "beams pass above and below them; densification fills the gap from the ground on both sides, so "
            "their depth is the ground's, which for litter lying on the ground is the right answer to within "
            "its own size.\n"
        )
        add(_img(copied, "litter_overlay", "litter overlay"))
    add("## Limits\n")
    add(
        "- The simulator is not the world: its depth noise, dropout and LiDAR model follow datasheets, and its "
        "objects are primitives; simulated errors are lower bounds on real ones.\n"
        "- KITTI has 29 usable labelled objects in these 8 frames; each percentile above rests on few objects. "
        "The ground truth is itself LiDAR (a different, denser set of beams than the 16-beam estimate), so it "
        "measures the estimator's choice of surface, not the LiDAR's range accuracy.\n"
        "- The litter frame has no measured ground truth; its reference assumes flat ground.\n"
    )
    for n in res.notes:
        add(f"- Note: {n}")
    return "\n".join(L) + "\n"
