"""``wastedepth eval``: run the evaluation parts, write the results folder, return the summary.

The results folder (``results/`` by default) holds:

- ``summary.json``: the headline numbers with their goals, the notes, the configuration;
- ``*.csv``: long-format records (one row per object and estimator setting) and the grouped
  tables derived from them (``metrics.ErrorStats`` columns);
- ``*.png``: the plots and annotated frames.

Parts: ``paper`` (experiments 1-3 and the overall Table 3 in simulation), ``kitti`` (real
LiDAR on KITTI), ``litter`` (the real VLP-16 litter frame). ``--quick`` runs every code path on a
tiny subset (for the tests); its numbers are not meant to be quoted.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wastedepth.eval import metrics
from wastedepth.eval.metrics import group_stats, write_csv, write_json
from wastedepth.eval.plots import save_png

PARTS = ("paper", "kitti", "litter")
PAPER_AVERAGE_40 = 0.0298  # the paper's Table 3: average of the 40%-shrunk box, 0.0298 +- 0.0544 m
SIM_GOAL_M = 0.02
KITTI_GOAL_RATIO = 5.0


@dataclass
class EvalConfig:
    """What to run and where to write it."""

    out: Path = Path("results")
    data: Path = Path("../shared/data")
    parts: tuple[str, ...] = PARTS
    quick: bool = False
    progress: bool = True
    use_detector: bool = True
    model: Path | None = None  # detector for the simulation (default: the bundled model)


@dataclass
class Results:
    """What a run produced; files are written as they are added."""

    out: Path
    summary: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    tables: dict[str, Path] = field(default_factory=dict)
    figures: dict[str, Path] = field(default_factory=dict)
    data: dict[str, list[dict]] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    def table(self, name: str, rows: list[dict], keep: bool = True) -> None:
        self.tables[name] = write_csv(rows, self.out / f"{name}.csv")
        if keep:
            self.data[name] = rows

    def figure(self, name: str, img: np.ndarray) -> None:
        self.figures[name] = save_png(img, self.out / f"{name}.png")

    def headline(
        self,
        name: str,
        value: float,
        *,
        unit: str = "m",
        goal: str = "",
        met: bool | None = None,
        detail: str = "",
    ) -> None:
        self.summary.append(
            {"name": name, "value": value, "unit": unit, "goal": goal, "met": met, "detail": detail}
        )


def run(cfg: EvalConfig) -> Results:
    """Run the parts of ``cfg`` and write ``cfg.out``; the summary is also in ``summary.json``."""
    from wastedepth.eval.runner import methods_available

    cfg.out.mkdir(parents=True, exist_ok=True)
    res = Results(cfg.out)
    paper_m, robust_m, default = methods_available()
    methods = paper_m + robust_m
    parts: dict[str, Callable] = {"paper": _paper, "kitti": _kitti, "litter": _litter}
    for name in cfg.parts:
        t0 = time.monotonic()
        parts[name](cfg, res, methods, default)
        res.timings_s[name] = round(time.monotonic() - t0, 1)
    write_json(
        {
            "summary": res.summary,
            "notes": res.notes,
            "default_method": default,
            "methods": list(methods),
            "quick": cfg.quick,
            "parts": list(cfg.parts),
            "timings_s": res.timings_s,
            "tables": {k: v.name for k, v in res.tables.items()},
            "figures": {k: v.name for k, v in res.figures.items()},
        },
        cfg.out / "summary.json",
    )
    return res


# ----------------------------------------------------------------------------- KITTI


def _kitti(cfg: EvalConfig, res: Results, methods, default) -> None:
    from wastedepth.eval import kitti, plots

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
    per_obj = []
    for nb in (16, 64):
        sel = [r for r in recs if main(r) and r["beams"] == nb]
        for key, rows in _groupby(sel, ("frame", "object")).items():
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
    res.table("kitti_per_object", per_obj)
    # Fig. 6 on KITTI: |error| per object and shrink, per method (16 beams, densify 2).
    for nb in (16,) if not cfg.quick else (16,):
        sel = [r for r in recs if r["beams"] == nb and r["densify"] == 2]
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
            f"kitti_fig6_{nb}beams",
            plots.heatmap_grid(
                panels,
                title=f"KITTI, {nb} beams, densify x2: |error| per object and box shrink (dm)",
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
    for nb in (16, 64):
        series = []
        for m in methods:
            rows = [x for x in by if x["beams"] == nb and x["densify"] == 2 and x["method"] == m]
            if rows:
                series.append(
                    plots.Series(
                        m, [100 * x["shrink"] for x in rows], [x["median_m"] for x in rows]
                    )
                )
        res.figure(
            f"kitti_shrink_{nb}beams",
            plots.line_plot(
                series,
                title=f"KITTI, {nb} beams (densify x2): median |error| vs box shrink",
                xlabel="box shrink (%)",
                ylabel="median |error| (m, log)",
                logy=True,
            ),
        )
    # Headline: the default method vs the paper's average of the 40%-shrunk box, 16 beams.
    st = {
        x["method"]: x for x in by if x["beams"] == 16 and x["densify"] == 2 and x["shrink"] == 0.4
    }
    if default in st and "average" in st:
        d, a = st[default]["median_m"], st["average"]["median_m"]
        ratio = a / d if d > 0 else float("inf")
        res.headline(
            "KITTI 16 beams: default median |error| (40% box)",
            d,
            detail=f"{default}; n={st[default]['n']}, coverage {st[default]['coverage']:.2f}",
        )
        res.headline(
            "KITTI 16 beams: paper average median |error| (40% box)",
            a,
            detail=f"n={st['average']['n']}",
        )
        res.headline(
            "KITTI 16 beams: improvement over paper average",
            ratio,
            unit="x",
            goal=f">= {KITTI_GOAL_RATIO:g}x",
            met=bool(ratio >= KITTI_GOAL_RATIO),
        )
    _kitti_pictures(cfg, res, frames, default)


def _groupby(rows, keys) -> dict:
    out: dict = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def _kitti_pictures(cfg: EvalConfig, res: Results, frames, default) -> None:
    from wastedepth.eval import figures, kitti
    from wastedepth.eval.runner import Modality, estimate_sweep, fuse
    from wastedepth.io import read_image_rgb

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
            scan = kitti.thin_rings(fr.scan, 64 // nb)
            model = kitti.lidar_model_from_scan(scan, f"{nb} beams")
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


# ----------------------------------------------------------------------------- litter


def _litter(cfg: EvalConfig, res: Results, methods, default) -> None:
    from wastedepth import viz
    from wastedepth.eval import litter
    from wastedepth.eval.runner import Modality, fuse

    folder = cfg.data / "vlp16_camera_epvelasco"
    if not folder.is_dir():
        res.notes.append(f"litter frame skipped: {folder} not found")
        return
    densify = (1, 4) if cfg.quick else (1, 2, 4, 8)
    recs, fused_by, rgb, calib = litter.evaluate(folder, methods=methods, densify=densify)
    res.table("litter", recs)
    f = max(densify)
    from wastedepth.eval.kitti import lidar_model_from_scan
    from wastedepth.io import read_pcd

    scan = read_pcd(folder / "1621940222454757.pcd")
    _, lid = fuse(
        Modality("lidar", camera=False, densify=f),
        calib,
        scan=scan,
        lidar_model=lidar_model_from_scan(scan, "VLP-16"),
        with_lidar_image=True,
    )
    from wastedepth.estimate import estimate_depths

    boxes = np.array([b["xyxy"] for b in litter.LITTER_BOXES], float)
    objs = estimate_depths(fused_by[f], boxes, calib.camera, method=default, shrink=0.0)
    refs = {r["object"]: r["ground_ref_m"] for r in recs}
    labels = [f"{b['label']} (ground {refs[i]:.2f} m):" for i, b in enumerate(litter.LITTER_BOXES)]
    img = viz.overlay(rgb, lid, boxes, labels, objs, vrange=(2.0, 20.0))
    res.figure("litter_overlay", img[:, :, ::-1])
    n_ok = int(np.isfinite(objs.depth_m).sum())
    res.headline(
        f"litter frame: items with a depth (densify x{f}, {default}, whole box)",
        n_ok,
        unit=f"of {len(boxes)}",
    )


# ----------------------------------------------------------------------------- simulation


def _paper(cfg: EvalConfig, res: Results, methods, default) -> None:
    from wastedepth.eval import paper
    from wastedepth.eval.progress import Progress

    plan = paper.SimPlan.quick() if cfg.quick else paper.SimPlan()
    plan.methods = methods
    plan.progress = cfg.progress
    if cfg.use_detector:
        plan.detector, plan.detector_note = paper.load_detector(cfg.model)
        if plan.detector_note:
            res.notes.append(plan.detector_note)
    counts = paper.n_frames(plan)
    out = {}
    for name, fn in (
        ("exp1", paper.experiment1),
        ("exp2", paper.experiment2),
        ("exp3", paper.experiment3),
        ("overall", paper.overall),
    ):
        with Progress(counts[name], f"simulation {name}", enabled=cfg.progress) as bar:
            out[name] = fn(plan, bar)
    e1 = out["exp1"]
    res.table("exp1_records", e1["records"], keep=False)
    res.table(
        "exp1_by_setting", group_stats(e1["records"], ("boxes", "method", "region", "shrink"))
    )
    for k, img in e1["figures"].items():
        res.figure(k, img)
    for k in ("exp2", "exp3"):
        res.table(f"{k}_records", out[k]["records"], keep=False)
        res.table(f"{k}_summary", out[k]["table"])
        for n, img in out[k]["figures"].items():
            res.figure(n, img)
    if out["exp3"]["detections"]:
        res.table("exp3_detections", out["exp3"]["detections"])
    _overall_tables(cfg, res, out["overall"], methods, default, plan)
    _sim_pictures(res, out, default, plan)


def _overall_tables(cfg, res: Results, ov: dict, methods, default, plan) -> None:
    from wastedepth.eval import plots
    from wastedepth.eval.runner import FUSED

    recs = [r for r in ov["records"] if r["in_paper_range"]]
    res.table("overall_records", ov["records"], keep=False)
    t3 = group_stats(recs, ("boxes", "modality", "method", "region", "shrink"))
    res.table("table3", t3)
    det = "conf 0.25" if plan.detector is not None else "gt"
    headline_boxes = det
    fused40 = lambda r: r["modality"] == FUSED.name and r["region"] == "box" and r["shrink"] == 0.4  # noqa: E731
    by_bin_box = group_stats(recs, ("boxes", "method", "range_bin"), where=fused40)
    by_bin_mask = group_stats(
        recs,
        ("boxes", "method", "range_bin"),
        where=lambda r: r["modality"] == FUSED.name and r["region"] == "mask",
    )
    res.table(
        "overall_by_range",
        [dict(x, region="box 40%") for x in by_bin_box]
        + [dict(x, region="mask") for x in by_bin_mask],
    )
    res.table("overall_by_class", group_stats(recs, ("boxes", "method", "class"), where=fused40))
    res.table(
        "overall_by_modality",
        group_stats(
            recs,
            ("boxes", "modality", "method"),
            where=lambda r: (
                r["region"] == "box" and r["shrink"] == 0.4 and r["method"] in ("average", default)
            ),
        ),
    )
    # Figures: per range bin (methods), per modality (default and average).
    bins = [metrics.bin_label(*b) for b in metrics.RANGE_BINS_M]
    groups = []
    for m in methods:
        rows = {
            x["range_bin"]: x
            for x in by_bin_box
            if x["boxes"] == headline_boxes and x["method"] == m
        }
        groups.append((m, [rows.get(b, {}).get("median_m", np.nan) for b in bins], None))
    res.figure(
        "overall_by_range",
        plots.bar_chart(
            bins,
            groups,
            title=(
                "Simulation: median |error| per range bin "
                f"(fused, 40% box, {_words(headline_boxes)})"
            ),
            xlabel="ground-truth depth (m)",
            ylabel="median |error| (m, log)",
            logy=True,
            size=(900, 420),
        ),
    )
    mods = list(dict.fromkeys(r["modality"] for r in recs))
    groups = []
    for m in tuple(dict.fromkeys(("average", default))):
        vals = []
        for mod in mods:
            st = metrics.records_stats(
                r
                for r in recs
                if r["modality"] == mod
                and r["boxes"] == "gt"
                and r["region"] == "box"
                and r["shrink"] == 0.4
                and r["method"] == m
            )
            vals.append(st.median_m)
        groups.append((m, vals, None))
    res.figure(
        "overall_by_modality",
        plots.bar_chart(
            mods,
            groups,
            title="Simulation: median |error| by sensor set (GT boxes, 40% shrink, 0.3-6 m)",
            ylabel="median |error| (m)",
            value_fmt="{:.3f}",
            size=(900, 400),
        ),
    )
    # Headlines.
    for boxes in dict.fromkeys((headline_boxes, "gt")):
        for m in dict.fromkeys((default, "average")):
            st = metrics.records_stats(
                r for r in recs if r["boxes"] == boxes and fused40(r) and r["method"] == m
            )
            met = bool(st.median_m <= SIM_GOAL_M) if m == default else None
            res.headline(
                f"simulation 0.3-6 m: {m}, 40% box, {_words(boxes)}",
                st.median_m,
                goal=f"<= {SIM_GOAL_M} m" if m == default else f"paper {PAPER_AVERAGE_40} m",
                met=met,
                detail=f"{st.paper_form()} m, n={st.n}, coverage {st.coverage:.2f}",
            )
    dr = [d for d in ov["detections"] if d["boxes"] == det]
    if dr:
        rec = sum(d["n_matched"] for d in dr) / max(sum(d["n_truth"] for d in dr), 1)
        res.headline("simulation: detector recall at IoU 0.5 (conf 0.25)", rec, unit="")


def _words(boxes: str) -> str:
    return "GT boxes" if boxes == "gt" else f"detector boxes ({boxes})"


def _sim_pictures(res: Results, out: dict, default, plan) -> None:
    from wastedepth.eval import figures
    from wastedepth.eval.runner import FUSED, estimate_sweep, fuse

    pics = out["exp1"]["pictures"]
    if FUSED.name not in pics:
        return
    fr, fused = pics[FUSED.name]
    from wastedepth.simulate import SimRig

    model = SimRig.default().lidar
    _, lid = fuse(
        FUSED,
        fr.calib,
        depth_raw=fr.depth_raw,
        depth_scale=fr.depth_scale,
        scan=fr.scan,
        lidar_model=model,
        with_lidar_image=True,
    )
    res.figure("sim_fig2_sources", figures.sources_panel(fr.depth_m, lid, fused, max_m=8.0))
    gt = np.array([t.xyxy for t in fr.truth], float)
    truth = [t.depth_m for t in fr.truth]
    labels = [t.class_name for t in fr.truth]
    tiles = []
    for m in ("average", default):
        est = estimate_sweep(fused, fr.calib, gt, methods=(m,), shrinks=(0.4,))[(m, 0.4)]
        tiles.append(
            figures.annotate(
                fr.rgb, gt, labels, est, truth, title=f"Exp. 1, GT boxes, {m}, 40% box"
            )
        )
    if plan.detector is not None:
        from wastedepth.eval.paper import OPERATING_POINTS
        from wastedepth.eval.sim import run_detector

        dets = run_detector(plan.detector, fr.rgb, OPERATING_POINTS[0])
        est = estimate_sweep(fused, fr.calib, dets.xyxy, methods=(default,), shrinks=(0.4,))[
            (default, 0.4)
        ]
        from wastedepth.eval.sim import match

        idx = match(gt, dets.xyxy, dets.score)
        true_d = np.full(len(dets), np.nan)
        for g, d in enumerate(idx):
            if d >= 0:
                true_d[d] = truth[g]
        tile = figures.annotate(
            fr.rgb,
            dets.xyxy,
            dets.labels,
            est,
            true_d,
            title=f"Exp. 1, bundled detector, {default}, 40% box",
        )
        tiles.append(tile)
        res.figure("sim_exp1_detector", tile)
    res.figure("sim_exp1_frame", figures.stack(tiles, width=640))
