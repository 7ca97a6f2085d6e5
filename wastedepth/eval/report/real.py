"""The real-data sections of the results page: KITTI (LiDAR only) and the litter frame.

Each function returns the section's Markdown (empty when the run has no such table), its prose
the blocks of ``results.md.tmpl``.
"""

from __future__ import annotations

from wastedepth.eval.report.markdown import image, md_table, per_class_table, table_rows
from wastedepth.eval.report.template import PageTemplate
from wastedepth.eval.results import Results


def real_data_sections(
    t: PageTemplate, res: Results, copied: dict, methods: list[str], best: str
) -> str:
    """KITTI and the litter frame; ``best`` is the recommended method the tables single out."""
    return (
        _kitti(t, res, copied, methods, best)
        + _litter(t, res, copied, best)
        + _worst(t, res, copied)
    )


# The real data sets whose worst objects the page shows, in its order (titles in the template).
WORST_SETS = ("kitti16", "kitti64", "chessboard", "litter")

WORST_COLS = [
    ("frame", "frame"),
    ("object", "#"),
    ("class", "class"),
    ("true_m", "reference"),
    ("est_m", "estimate"),
    ("err_m", "error"),
    ("points_read", "points read"),
    ("points_kept", "kept"),
    ("occluded", "occluded"),
]


def _worst(t: PageTemplate, res: Results, copied: dict) -> str:
    """The worst objects of each real data set (``wastedepth.eval.worst``), table and picture."""
    sets = [k for k in WORST_SETS if table_rows(res, f"worst_{k}")]
    if not sets:
        return ""
    return t.fill("worst") + "".join(
        t.fill(
            "worst_set",
            title=t.phrase(f"worst_{key}"),
            table=md_table(table_rows(res, f"worst_{key}"), WORST_COLS, 2),
            figure=image(copied, f"worst_{key}", f"worst objects: {key}"),
        )
        for key in sets
    )


def _kitti(t: PageTemplate, res: Results, copied: dict, methods: list[str], best: str) -> str:
    """KITTI: per beam count and shrink, all statistics, per class, the objects ``best`` misses."""
    kb = table_rows(res, "kitti_by_setting")
    if not kb:
        return ""
    out = t.fill("kitti")
    for nb in (16, 64):
        out += t.fill("kitti_by_shrink", beams=nb, table=_kitti_by_shrink(kb, methods, nb))
    out += t.fill("kitti_all_stats", table=_kitti_all_stats(kb))
    kc = [r for r in table_rows(res, "kitti_by_class") if r["beams"] == 16]
    if kc:
        out += t.fill("kitti_by_class", table=per_class_table(kc, methods, 3))
    po = [r for r in table_rows(res, "kitti_per_object") if r["beams"] == 16]
    if po:
        out += t.fill("kitti_misses", best=best, table=_kitti_misses(t, po, methods, best))
    pictures = {
        "shrink16": "kitti_shrink_16beams",
        "shrink64": "kitti_shrink_64beams",
        "fig6": "kitti_fig6_16beams",
        "frame134": "kitti_frame_pointpillars_000134",
        "frame0": "kitti_frame_training_000000",
    }
    return out + t.fill("kitti_pictures", **{k: image(copied, n, n) for k, n in pictures.items()})


def _kitti_by_shrink(kb: list[dict], methods: list[str], beams: int) -> str:
    """Median |error| of every method per box shrink, at ``beams`` and densify x2."""
    shr = sorted({r["shrink"] for r in kb})
    tab = []
    for m in methods:
        row = {"method": m}
        for r in kb:
            if r["beams"] == beams and r["densify"] == 2 and r["method"] == m:
                row[f"s{r['shrink']}"] = r["median_m"]
        tab.append(row)
    cols = [("method", "method")] + [(f"s{s}", f"{int(round(s * 100))}%") for s in shr]
    return md_table(tab, cols, 3)


def _kitti_all_stats(kb: list[dict]) -> str:
    """Every setting's statistics at 40 % shrink."""
    keys = ("beams", "densify", "method", "median", "mean", "p90", "n", "coverage")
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
    return md_table(tab, [(k, k) for k in keys], 3)


def _kitti_misses(t: PageTemplate, po: list[dict], methods: list[str], best: str) -> str:
    """The objects ``best`` gets wrong by more than 1 m (or not at all), every method's error."""
    key = f"err_{best}"
    bad = [r for r in po if r.get(key) is None or abs(r[key]) > 1.0]
    if not bad:
        return t.phrase("kitti_no_misses")
    cols = [
        ("frame", "frame"),
        ("object", "#"),
        ("class", "class"),
        ("occluded", "occluded"),
        ("box_h_px", "box h px"),
        ("true_m", "truth"),
    ] + [(f"err_{m}", m) for m in methods if m != "centre"]
    return md_table(bad, cols, 2)


def _litter(t: PageTemplate, res: Results, copied: dict, best: str) -> str:
    """The litter frame: the best method per densification against the ground-plane reference."""
    lt = table_rows(res, "litter")
    if not lt:
        return ""
    dens = sorted({r["densify"] for r in lt})
    tab = []
    for obj in dict.fromkeys(r["label"] for r in lt):
        row = {"item": obj}
        for r in lt:
            if r["label"] == obj and r["shrink"] == 0.0 and r["method"] == best:
                row[f"d{r['densify']}"] = r["est_m"]
                row["ref"] = r["ground_ref_m"]
        tab.append(row)
    cols = [("item", "item"), ("ref", "ground-plane ref")] + [(f"d{d}", f"x{d}") for d in dens]
    return t.fill(
        "litter",
        best=best,
        table=md_table(tab, cols, 2),
        figure=image(copied, "litter_overlay", "litter overlay"),
    )
