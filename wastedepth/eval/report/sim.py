"""The simulation sections of the results page: the paper's experiments 1-3 and Table 3.

Each function returns the section's Markdown (empty when the run has no such table), its prose
the blocks of ``results.md.tmpl``; the paper's numbers come from
:data:`~wastedepth.eval.paper_reported.PAPER`.
"""

from __future__ import annotations

from wastedepth.eval.paper_reported import PAPER
from wastedepth.eval.report.account import tails_section
from wastedepth.eval.report.markdown import image, md_table, per_class_table, table_rows
from wastedepth.eval.report.template import PageTemplate
from wastedepth.eval.results import Results


def simulation_sections(
    t: PageTemplate, res: Results, copied: dict, methods: list[str], sb: str
) -> str:
    """Experiments 1-3 and the overall Table 3 row; ``sb`` is the box source of the headline
    tables (``"conf 0.25"`` with the detector, else ``"gt"``)."""
    return (
        _experiment1(t, res, copied, methods, sb)
        + _experiment2(t, res, copied)
        + _experiment3(t, res, copied)
        + _overall(t, res, copied, methods, sb)
    )


def _experiment1(t: PageTemplate, res: Results, copied: dict, methods: list[str], sb: str) -> str:
    """Experiment 1: methods x box shrink against the mask, and the paper's 40 % finding."""
    e1 = table_rows(res, "exp1_by_setting")
    if not e1:
        return ""
    fig6 = image(copied, "exp1_fig6_det", "Fig 6, detector boxes") or image(
        copied, "exp1_fig6_gt", "Fig 6, GT boxes"
    )
    if "exp1_fig6_det" in copied:
        fig6 += "\n" + image(copied, "exp1_fig6_gt", "Fig 6, GT boxes")
    out = t.fill(
        "exp1",
        fig6=fig6,
        fig7_paper=image(copied, "exp1_fig7_paper_det", "Fig 7 det")
        or image(copied, "exp1_fig7_paper_gt", "Fig 7"),
        fig7_robust=image(copied, "exp1_fig7_robust_det", "Fig 7 robust det")
        or image(copied, "exp1_fig7_robust_gt", "Fig 7 robust"),
    )
    shr = sorted({r["shrink"] for r in e1 if r["region"] == "box"})
    cols = (
        [("method", "method")]
        + [(f"s{s}", f"{int(round(s * 100))}%") for s in shr]
        + [("mask", "mask")]
    )
    for boxes in dict.fromkeys((sb, "gt")):
        rows = [_exp1_row(e1, boxes, m, shr) for m in methods]
        out += t.fill("exp1_table", boxes=boxes, table=md_table(rows, cols, 4))
    return out + _exp1_finding(t, e1)


def _exp1_row(e1: list[dict], boxes: str, method: str, shrinks: list[float]) -> dict:
    """One method's mean |error| per box shrink (``boxes``) and on the ground-truth mask."""

    def mean(boxes: str, region: str, shrink: float | None) -> float | None:
        x = [
            r
            for r in e1
            if r["boxes"] == boxes
            and r["method"] == method
            and r["region"] == region
            and (shrink is None or r["shrink"] == shrink)
        ]
        return x[0]["mean_m"] if x else None

    row = {"method": method}
    for s in shrinks:
        row[f"s{s}"] = mean(boxes, "box", s)
    row["mask"] = mean("gt", "mask", None)
    return row


def _exp1_finding(t: PageTemplate, e1: list[dict]) -> str:
    """Whether the paper's 40 % finding holds: the 40 % box's average against the mask's."""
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
    if 0.4 not in avg or not mask:
        return ""
    diff = avg[0.4] - mask[0]
    best_s = min(avg, key=avg.get)
    holds = abs(diff) <= max(0.002, 0.25 * mask[0])
    return t.fill(
        "exp1_finding",
        box40=f"{avg[0.4]:.4f}",
        mask=f"{mask[0]:.4f}",
        diff_mm=f"{diff * 1000:+.1f}",
        verdict=t.phrase("finding_holds" if holds else "finding_fails"),
        best_shrink=int(round(best_s * 100)),
        best_m=f"{avg[best_s]:.4f}",
    )


def _experiment2(t: PageTemplate, res: Results, copied: dict) -> str:
    """Experiment 2: mask vs the 40 %-box average."""
    e2 = table_rows(res, "exp2_summary")
    if not e2:
        return ""
    cols = [
        ("variant", "variant"),
        ("median_m", "median"),
        ("mean_m", "mean"),
        ("std_m", "std"),
        ("n", "n"),
        ("coverage", "coverage"),
    ]
    return t.fill(
        "exp2",
        table=md_table(e2, cols, 4),
        paper_mask=PAPER["exp2_mask"].text(),
        paper_box=PAPER["exp2_box"].text(),
        fig9=image(copied, "exp2_fig9", "Fig 9"),
    )


def _experiment3(t: PageTemplate, res: Results, copied: dict) -> str:
    """Experiment 3: the detector's operating points."""
    e3 = table_rows(res, "exp3_summary")
    if not e3:
        return ""
    cols = [
        ("operating_point", "boxes"),
        ("method", "method"),
        ("recall", "recall"),
        ("false_pos_per_frame", "false pos / frame"),
        ("median_m", "median"),
        ("mean_m", "mean"),
        ("std_m", "std"),
        ("n", "n"),
    ]
    return t.fill(
        "exp3",
        table=md_table(e3, cols, 4),
        paper_small=PAPER["exp3_small"].text(),
        fig11=image(copied, "exp3_fig11", "Fig 11"),
    )


def _overall(t: PageTemplate, res: Results, copied: dict, methods: list[str], sb: str) -> str:
    """Table 3 over 0.3-6 m, its tail, per range bin, per class and per sensor set."""
    t3 = table_rows(res, "table3")
    if not t3:
        return ""
    return (
        t.fill(
            "overall",
            table=_table3(t3),
            paper_table3=PAPER["table3"].text(),
        )
        + tails_section(t, res, sb)
        + _by_range(t, res, copied, methods, sb)
        + _by_class(t, res, methods, sb)
        + _by_modality(t, res, copied)
        + t.fill(
            "overall_pictures",
            sources=image(copied, "sim_fig2_sources", "Fig 2: camera, LiDAR, fused sources"),
            frame=image(copied, "sim_exp1_frame", "Annotated frame"),
        )
    )


def _table3(t3: list[dict]) -> str:
    """The paper's Table 3 row for every method: fused depth, 40 % box and mask."""
    rows = [
        r
        for r in t3
        if r["modality"] == "fused"
        and ((r["region"] == "box" and r["shrink"] == 0.4) or r["region"] == "mask")
    ]
    for r in rows:
        r["form"] = f"{r['median_m']:.4f} ± {r['std_m']:.4f}" if r["n"] else "-"
        r["region_s"] = "mask" if r["region"] == "mask" else "box 40%"
    cols = [
        ("boxes", "boxes"),
        ("region_s", "region"),
        ("method", "method"),
        ("form", "median ± std"),
        ("mean_m", "mean"),
        ("p90_m", "p90"),
        ("n", "n"),
        ("coverage", "coverage"),
    ]
    return md_table(rows, cols, 4)


def _by_range(t: PageTemplate, res: Results, copied: dict, methods: list[str], sb: str) -> str:
    """Median |error| of every method per range bin, with the bin's number of objects."""
    rb = [
        r
        for r in table_rows(res, "overall_by_range")
        if r["region"] == "box 40%" and r["boxes"] == sb
    ]
    if not rb:
        return ""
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
    return t.fill(
        "overall_by_range",
        boxes=sb,
        table=md_table(tab, [("method", "method")] + [(b, f"{b} m") for b in bins], 4),
        figure=image(copied, "overall_by_range", "by range"),
    )


def _by_class(t: PageTemplate, res: Results, methods: list[str], sb: str) -> str:
    """Median |error| of every method per class."""
    bc = [r for r in table_rows(res, "overall_by_class") if r["boxes"] == sb]
    if not bc:
        return ""
    return t.fill("overall_by_class", boxes=sb, table=per_class_table(bc, methods, 4))


def _by_modality(t: PageTemplate, res: Results, copied: dict) -> str:
    """The sensor ablation: camera only, LiDAR only, fused with and without densification."""
    bm = [r for r in table_rows(res, "overall_by_modality") if r["boxes"] == "gt"]
    if not bm:
        return ""
    cols = [
        ("modality", "sensors"),
        ("method", "method"),
        ("median_m", "median"),
        ("mean_m", "mean"),
        ("p90_m", "p90"),
        ("n", "n"),
        ("coverage", "coverage"),
    ]
    return t.fill(
        "overall_by_modality",
        table=md_table(bm, cols, 4),
        figure=image(copied, "overall_by_modality", "by modality"),
    )
