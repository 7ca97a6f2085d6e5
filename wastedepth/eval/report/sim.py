"""The simulation sections of the results page: the paper's experiments 1-3 and Table 3.

Each function returns the section's Markdown lines (empty when the run has no such table).
"""

from __future__ import annotations

from wastedepth.eval.report.account import tails_section
from wastedepth.eval.report.markdown import image, md_table, per_class_table, table_rows
from wastedepth.eval.results import Results


def simulation_sections(res: Results, copied: dict, methods: list[str], sb: str) -> list[str]:
    """Experiments 1-3 and the overall Table 3 row; ``sb`` is the box source of the headline
    tables (``"conf 0.25"`` with the detector, else ``"gt"``)."""
    return (
        _experiment1(res, copied, methods, sb)
        + _experiment2(res, copied)
        + _experiment3(res, copied)
        + _overall(res, copied, methods, sb)
    )


def _experiment1(res: Results, copied: dict, methods: list[str], sb: str) -> list[str]:
    """Experiment 1: methods x box shrink against the mask, and the paper's 40 % finding."""
    L: list[str] = []
    add = L.append
    e1 = table_rows(res, "exp1_by_setting")
    if e1:
        add("## Simulation: the paper's experiments\n")
        add("### Experiment 1 (8 objects): methods x box shrink, box vs mask\n")
        add(
            image(copied, "exp1_fig6_det", "Fig 6, detector boxes")
            or image(copied, "exp1_fig6_gt", "Fig 6, GT boxes")
        )
        if "exp1_fig6_det" in copied:
            add(image(copied, "exp1_fig6_gt", "Fig 6, GT boxes"))
        add(
            image(copied, "exp1_fig7_paper_det", "Fig 7 det")
            or image(copied, "exp1_fig7_paper_gt", "Fig 7")
        )
        add(
            image(copied, "exp1_fig7_robust_det", "Fig 7 robust det")
            or image(copied, "exp1_fig7_robust_gt", "Fig 7 robust")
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
    return L


def _experiment2(res: Results, copied: dict) -> list[str]:
    """Experiment 2: mask vs the 40 %-box average."""
    L: list[str] = []
    add = L.append
    e2 = table_rows(res, "exp2_summary")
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
        add(image(copied, "exp2_fig9", "Fig 9"))
    return L


def _experiment3(res: Results, copied: dict) -> list[str]:
    """Experiment 3: the detector's operating points."""
    L: list[str] = []
    add = L.append
    e3 = table_rows(res, "exp3_summary")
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
        add(image(copied, "exp3_fig11", "Fig 11"))
    return L


def _overall(res: Results, copied: dict, methods: list[str], sb: str) -> list[str]:
    """Table 3 over 0.3-6 m, per range bin, per class and per sensor set."""
    L: list[str] = []
    add = L.append
    t3 = table_rows(res, "table3")
    if t3:
        add("## Simulation: overall (the paper's Table 3 row), 0.3-6.0 m\n")
        add(
            "All objects of the three scenarios and the random scenes (seen from moving viewpoints) between 0.3 and 6.0 m. Fused depth "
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
        L += tails_section(res, sb)
        rb = [
            r
            for r in table_rows(res, "overall_by_range")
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
            add(image(copied, "overall_by_range", "by range"))
        bc = [r for r in table_rows(res, "overall_by_class") if r["boxes"] == sb]
        if bc:
            add(f"Median |error| (m) per class ({sb} boxes, 40 % box):\n")
            add(per_class_table(bc, methods, 4))
            add("")
        bm = [r for r in table_rows(res, "overall_by_modality") if r["boxes"] == "gt"]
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
            add(image(copied, "overall_by_modality", "by modality"))
        add(image(copied, "sim_fig2_sources", "Fig 2: camera, LiDAR, fused sources"))
        add(image(copied, "sim_exp1_frame", "Annotated frame"))
    return L
