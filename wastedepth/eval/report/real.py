"""The real-data sections of the results page: KITTI (LiDAR only) and the litter frame.

Each function returns the section's Markdown lines (empty when the run has no such table).
"""

from __future__ import annotations

from wastedepth.eval.report.markdown import image, md_table, per_class_table, table_rows
from wastedepth.eval.results import Results


def real_data_sections(res: Results, copied: dict, methods: list[str], best: str) -> list[str]:
    """KITTI and the litter frame; ``best`` is the recommended method the tables single out."""
    return _kitti(res, copied, methods, best) + _litter(res, copied, best) + _worst(res, copied)


WORST_SETS = (
    (
        "kitti16",
        "KITTI thinned to 16 beams (densify x2, 40 % box; reference: 64-beam points in the 3D box)",
    ),
    ("kitti64", "KITTI at 64 beams (densify x2, 40 % box; same reference)"),
    (
        "chessboard",
        "ACFR chessboards, VLP-16 (densify x2, 40 % box; reference: the board's own LiDAR points)",
    ),
    (
        "litter",
        "the litter frame, VLP-16 (densify x8, whole box; reference: the fitted ground plane, not a truth)",
    ),
)


def _worst(res: Results, copied: dict) -> list[str]:
    """The worst objects of each real data set (``wastedepth.eval.worst``), table and picture."""
    sets = [(k, t) for k, t in WORST_SETS if table_rows(res, f"worst_{k}")]
    if not sets:
        return []
    L = ["## Real data: the worst objects of each data set\n"]
    L.append(
        "The objects with the largest |error| of the default (at most five per data set; an object without a "
        "depth first), each pictured: the image around its box (white), the depth pixels of the region the "
        "default's first reading read, **green where it kept them and red where it dropped them** (the ground "
        "below the margin, the other 3D clusters: clutter, the wall or object behind), the other depth pixels of "
        "the crop grey. A ground or wall depth shows as green dots on the ground or the wall instead of the "
        "object (`wastedepth/eval/worst.py`; the kept points are `wastedepth.estimate.kept_points`).\n"
    )
    cols = [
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
    for key, title in sets:
        L.append(f"### {title}\n")
        L.append(md_table(table_rows(res, f"worst_{key}"), cols, 2))
        L.append("")
        L.append(image(copied, f"worst_{key}", f"worst objects: {key}"))
    return L


def _kitti(res: Results, copied: dict, methods: list[str], best: str) -> list[str]:
    """KITTI: per beam count and shrink, per class, the objects the best method misses."""
    L: list[str] = []
    add = L.append
    kb = table_rows(res, "kitti_by_setting")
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
        kc = [r for r in table_rows(res, "kitti_by_class") if r["beams"] == 16]
        if kc:
            add("Median |error| (m) per class, 16 beams, densify x2, 40 % box:\n")
            add(per_class_table(kc, methods, 3))
            add("")
        po = [r for r in table_rows(res, "kitti_per_object") if r["beams"] == 16]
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
            add(image(copied, n, n))
    return L


def _litter(res: Results, copied: dict, best: str) -> list[str]:
    """The litter frame: the best method per densification against the ground-plane reference."""
    L: list[str] = []
    add = L.append
    lt = table_rows(res, "litter")
    if lt:
        add("## Real data: the litter frame (VLP-16, the paper's robot)\n")
        add(
            "Boxes placed by hand on the four items in `frame0.jpg` (`wastedepth/eval/real/litter.py`). No ground truth "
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
            "\nThe can (9x11 px) and the white carton get no LiDAR return: the beams pass above and below them. "
            "Densification fills the gap with the ground's chord between the returns on either side, which is "
            "no sign of anything on the ground (across the can's 11 rows it runs from 9.8 to 10.6 m: the ground "
            "seen past a can's height, not the can), so "
            f"`{best}` gives them no depth (`ground_only`: only the ground interpolated between two beams in the "
            "region) rather than the ground's (issue 22; the can read 10.14 m at every densification before). "
            "The juice and brown cartons keep the depth of the measured returns in their boxes, which is not "
            "proof that those returns are on them: the brown carton's rest on ring 5, whose range runs through "
            "its box without a step (9.96 to 9.74 m from column 272 to 389) at 1-2 cm above the fitted ground "
            "(the ground's own spread: 90 % of the scan's near-ground returns lie within 1.8 cm of it), most "
            "likely the ground in front of it seen through a misalignment of image and scan (the can's only "
            "candidate return, a 0.4 m step in ring 6 in exactly its columns, projects 12 px above its box). "
            "A height rule cannot tell such returns from those of a flat item lying on the ground.\n"
        )
        add(image(copied, "litter_overlay", "litter overlay"))
    return L
