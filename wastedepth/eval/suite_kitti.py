"""The ``kitti`` part of ``wastedepth eval``: KITTI tables, figures and headline numbers.

Runs :func:`wastedepth.eval.real.kitti.evaluate` on the KITTI samples and adds to the results: the
records, the statistics per setting and per class, every object's signed error per method, the
Fig. 6-style heatmap and the shrink curves, the headline (the default method against the paper's
average at 16 beams), the out-of-sample numbers (:mod:`~wastedepth.eval.suite_kitti_cv`)
and annotated frames.
"""

from __future__ import annotations

import numpy as np

from wastedepth.eval import metrics, plots, worst
from wastedepth.eval.bootstrap import bootstrap_ci, bootstrap_ratio_ci
from wastedepth.eval.metrics import group_rows, group_stats
from wastedepth.eval.real import kitti
from wastedepth.eval.real.lidar_rings import lidar_model_from_scan, thin_rings
from wastedepth.eval.results import (
    KITTI_GOAL_RATIO,
    KITTI_MEDIAN_RATIO_GOAL,
    EvalConfig,
    Results,
)
from wastedepth.eval.runner import Modality, estimate_sweep, fuse
from wastedepth.eval.suite_kitti_cv import kitti_out_of_sample
from wastedepth.io import read_image_rgb
from wastedepth.viz import figures


def kitti_part(cfg: EvalConfig, res: Results, methods, default) -> None:
    """KITTI at 64 and 16 beams (skipped, with a note, when the samples are not there)."""

    root = cfg.data / "kitti_object_samples"
    if not root.is_dir():
        res.notes.append(f"KITTI skipped: {root} not found")
        return
    frames, notes = kitti.load_frames(root, limit=2 if cfg.quick else None)
    res.notes += notes
    shrinks = (0.0, 0.4) if cfg.quick else kitti.SHRINKS
    densify = (2,) if cfg.quick else (1, 2)
    recs, skipped = kitti.evaluate(
        frames, methods=methods, shrinks=shrinks, densify=densify, progress=cfg.progress
    )
    res.notes += [f"KITTI object without ground truth: {s}" for s in skipped]
    res.table("kitti_records", recs, keep=False)
    by = group_stats(recs, ("beams", "densify", "method", "shrink"))
    res.table("kitti_by_setting", by)
    main = lambda r: r["densify"] == 2 and r["shrink"] == 0.4  # noqa: E731
    res.table("kitti_by_class", group_stats(recs, ("beams", "method", "class"), where=main))
    res.table("kitti_per_object", _per_object_errors([r for r in recs if main(r)]))
    _fig6(res, recs, methods, beams=16)
    for nb in (16, 64):
        _shrink_curves(res, by, methods, nb)
    _kitti_headlines(res, recs, by, default)
    cases = kitti_out_of_sample(cfg, res, frames)
    _kitti_pictures(cfg, res, frames, default)
    _worst_objects(res, frames, cases, default)


def _per_object_errors(recs: list[dict]) -> list[dict]:
    """Every object's signed error (estimate - truth, m; None without one) per method, a row per
    object and beam count, from the records of one setting (densify x2, 40 % box)."""
    per_obj = []
    for nb in (16, 64):
        sel = [r for r in recs if r["beams"] == nb]
        for key, rows in group_rows(sel, ("frame", "object")).items():
            row = {
                "beams": nb,
                "frame": key[0],
                "object": key[1],
                "class": rows[0]["class"],
                "occluded": rows[0]["occluded"],
                "box_h_px": rows[0]["box_h_px"],
                "true_m": rows[0]["true_m"],
            }
            for r in rows:
                row[f"err_{r['method']}"] = (
                    r["est_m"] - r["true_m"] if np.isfinite(r["est_m"]) else None
                )
            per_obj.append(row)
    return per_obj


def _fig6(res: Results, recs: list[dict], methods, beams: int) -> None:
    """Fig. 6 on KITTI: |error| per object and shrink, a panel per method (densify x2)."""
    sel = [r for r in recs if r["beams"] == beams and r["densify"] == 2]
    panels = []
    for m in methods:
        rows = [
            dict(x, label=f"{x['frame'].split('/')[-1]}#{x['object']} {x['class'][:3]}")
            for x in group_stats(
                [r for r in sel if r["method"] == m], ("frame", "object", "class", "shrink")
            )
        ]
        rk, ck, mat = metrics.pivot(rows, "label", "shrink", "median_m")
        panels.append(plots.Panel(m, mat, rk, [f"{int(round(c * 100))}" for c in ck]))
    res.figure(
        f"kitti_fig6_{beams}beams",
        plots.heatmap_grid(
            panels,
            title=f"KITTI, {beams} beams, densify x2: |error| per object and box shrink (dm)",
            xlabel="box shrink (%)",
            ylabel="object (frame#index class)",
            value_label="dm",
            vmax=2.0,
            scale=10.0,
            fmt="{:.0f}",
            cols=4,
            cell=(26, 14),
        ),
    )


def _shrink_curves(res: Results, by: list[dict], methods, beams: int) -> None:
    """Median |error| of every method against box shrink at ``beams`` (densify x2)."""
    series = []
    for m in methods:
        rows = [x for x in by if x["beams"] == beams and x["densify"] == 2 and x["method"] == m]
        if rows:
            series.append(
                plots.Series(m, [100 * x["shrink"] for x in rows], [x["median_m"] for x in rows])
            )
    res.figure(
        f"kitti_shrink_{beams}beams",
        plots.line_plot(
            series,
            title=f"KITTI, {beams} beams (densify x2): median |error| vs box shrink",
            xlabel="box shrink (%)",
            ylabel="median |error| (m, log)",
            logy=True,
        ),
    )


def _worst_objects(res: Results, frames, cases, default: str) -> None:
    """The worst objects of the default at 16 and 64 beams, from the out-of-sample cases."""
    images = {fr.name: fr.image_path for fr in frames}
    for nb in (16, 64):
        worst.worst_part(
            res,
            f"kitti{nb}",
            [
                worst.Frame(
                    c.frame,
                    read_image_rgb(images[c.frame]),
                    c.fused,
                    c.camera,
                    c.dets,
                    c.dets.labels,
                    c.true_m,
                    c.objects,
                )
                for c in cases
                if c.beams == nb
            ],
            default,
        )


def _errors(recs: list[dict], method: str, beams: int, key: str = "est_m") -> dict:
    """{(frame, object): |key - true|} at ``beams``, densify x2, 40 % box, for ``method``."""
    return {
        (r["frame"], r["object"]): abs(metrics.as_float(r[key]) - r["true_m"])
        for r in recs
        if r["beams"] == beams
        and r["densify"] == 2
        and r["shrink"] == 0.4
        and r["method"] == method
    }


def _kitti_headlines(res: Results, recs: list[dict], by: list[dict], default: str) -> None:
    """The default against the plain median and the paper's average of the 40 % box at 16
    beams, and against the 3D-box bound, each with its bootstrap 95 % interval (objects)."""
    st = {
        x["method"]: x for x in by if x["beams"] == 16 and x["densify"] == 2 and x["shrink"] == 0.4
    }
    if default not in st:
        return
    keys = sorted(_errors(recs, default, 16))
    err = {m: _errors(recs, m, 16) for m in dict.fromkeys((default, "median", "average"))}
    err["bound"] = _errors(recs, default, 16, key="box_bound_m")
    arr = {m: np.array([e.get(k, np.nan) for k in keys]) for m, e in err.items()}
    d = st[default]
    res.headline(
        "KITTI 16 beams: default median |error| (40% box)",
        d["median_m"],
        detail=f"{default}; n={d['n']}, coverage {d['coverage']:.2f}",
        ci=bootstrap_ci(arr[default], "median"),
    )
    for m, label in (("median", "plain median"), ("average", "paper average")):
        if m not in st or m == default:
            continue
        res.headline(
            f"KITTI 16 beams: {label} median |error| (40% box)",
            st[m]["median_m"],
            detail=f"n={st[m]['n']}",
            ci=bootstrap_ci(arr[m], "median"),
        )
        goal = KITTI_MEDIAN_RATIO_GOAL if m == "median" else KITTI_GOAL_RATIO
        ratio = st[m]["median_m"] / d["median_m"] if d["median_m"] > 0 else float("inf")
        res.headline(
            f"KITTI 16 beams: improvement over {label}",
            ratio,
            unit="x",
            goal=f">= {goal:g}x",
            met=bool(ratio >= goal),
            detail="ratio of median |error|, the same objects resampled together",
            ci=bootstrap_ratio_ci(arr[m], arr[default]),
        )
    bound = arr["bound"]
    b_med = float(np.nanmedian(bound)) if np.isfinite(bound).any() else float("nan")
    res.headline(
        "KITTI 16 beams: 3D-box bound median |error| (16-beam points inside the 3D box)",
        b_med,
        detail=f"the limit of a perfect segmentation; n={int(np.isfinite(bound).sum())}",
        ci=bootstrap_ci(bound, "median"),
    )
    res.headline(
        "KITTI 16 beams: default over the 3D-box bound",
        d["median_m"] / b_med if b_med > 0 else float("nan"),
        unit="x",
        detail="how far from the limit (1 = at it)",
        ci=bootstrap_ratio_ci(arr[default], bound),
    )


def _kitti_pictures(cfg: EvalConfig, res: Results, frames, default) -> None:
    wanted = (
        ("pointpillars/000134", "training/000000", "mmdet3d/000008")
        if not cfg.quick
        else ("training/000000",)
    )
    for fr in frames:
        if fr.name not in wanted:
            continue
        gts, _ = kitti.ground_truth(fr)
        dets = kitti.detections_of(gts, fr.calib.camera.width, fr.calib.camera.height)
        rgb = read_image_rgb(fr.image_path)
        tiles = []
        for nb, method in ((16, "average"), (16, default)):
            scan = thin_rings(fr.scan, 64 // nb)
            model = lidar_model_from_scan(scan, f"{nb} beams")
            fused, lid = fuse(
                Modality("lidar", camera=False, densify=2),
                fr.calib,
                scan=scan,
                lidar_model=model,
                with_lidar_image=True,
            )
            est = estimate_sweep(fused, fr.calib, dets.xyxy, methods=(method,), shrinks=(0.4,))[
                (method, 0.4)
            ]
            vmax = float(np.percentile(lid[lid > 0], 95)) if (lid > 0).any() else 50.0
            base = figures.overlay_depth(rgb, lid, vmax, radius=3)
            img = figures.annotate(
                base[:, :, ::-1],
                dets.xyxy,
                [g.obj.kind[:3] for g in gts],
                est,
                [g.depth_m for g in gts],
                title=f"{fr.name}: {nb} beams x2, {method}, 40% box",
            )
            tiles.append(img)
        res.figure("kitti_frame_" + fr.name.replace("/", "_"), figures.stack(tiles, width=1242))
