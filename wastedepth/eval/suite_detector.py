"""The ``detector`` part of ``wastedepth eval``: detection quality on real labelled images.

Runs :func:`wastedepth.eval.detector.evaluate` (by default the bundled model on the litter set's
test + valid splits, :data:`~wastedepth.eval.detector.RECIPE`'s splits and names) and writes
``detector.json`` (every number; the results page reads its "Real images" section from it),
``detector_per_class.csv``, the precision-recall plot, the overlay contact sheet and the
detector's boxes on the real RGB-D frames (RealSense, TUM), with the headline numbers against
the issue's goals.
"""

from __future__ import annotations

import numpy as np

from wastedepth.eval import detector as deteval
from wastedepth.eval.metrics import write_json
from wastedepth.eval.results import EvalConfig, Results
from wastedepth.viz.figures import stack

JSON = "detector.json"


def detector_config(cfg: EvalConfig) -> deteval.DetectorEvalConfig | None:
    """The evaluation ``cfg`` asks for: its own, else the litter set under ``cfg.data`` (None
    when that is not there)."""
    if cfg.detector is not None:
        return cfg.detector
    if not (cfg.data / deteval.LITTER_FOLDER).is_dir():
        return None
    data = deteval.litter_data_yaml(cfg.data, cfg.out)
    return deteval.DetectorEvalConfig(
        data=data,
        model=cfg.model,
        class_map=None,  # the data.yaml's own
        class_map_default=True,
        limit=deteval.QUICK_IMAGES if cfg.quick else None,
    )


def detector_part(cfg: EvalConfig, res: Results, methods, default) -> None:
    """The detector on real labelled images (skipped, with a note, without them)."""
    dcfg = detector_config(cfg)
    if dcfg is None:
        res.notes.append(f"detector part skipped: {cfg.data / deteval.LITTER_FOLDER} not found")
        return
    out = deteval.evaluate(dcfg, progress=cfg.progress)
    frames = out.pop("_frames")
    write_json(out, cfg.out / JSON)
    res.data["detector"] = [out]
    res.table("detector_per_class", out["per_class"])
    res.figure("detector_pr", deteval.pr_figure([(out["model_id"], out)], dcfg.conf))
    width = 200 if cfg.quick else 320  # --quick: the code path, small pictures
    res.figure("detector_sheet", deteval.contact_sheet(frames, dcfg.conf, width=width))
    real = rgbd_overlays(cfg, dcfg, 2 * width)
    if real is not None:
        res.figure("detector_rgbd", real)
    a = out["agnostic"]
    where = f"{'+'.join(dcfg.splits)}, {out['images']} images, {out['objects']} objects"
    for key, label in (
        ("AP50", "AP50"),
        ("AP50_95", "AP50:95"),
        ("recall", "recall"),
        ("false_per_image", "false boxes per image"),
    ):
        op, goal = deteval.GOALS[key]
        v = float(a[key])
        met = bool(v >= goal if op == ">=" else v <= goal) if np.isfinite(v) else None
        at = f" at conf {dcfg.conf:g}" if key in ("recall", "false_per_image") else ""
        res.headline(
            f"real images: detector class-agnostic {label}{at}",
            v,
            unit="",
            goal=f"{op} {goal:g}",
            met=met,
            detail=f"{out['model_id']}; {where}",
        )


def rgbd_overlays(
    cfg: EvalConfig, dcfg: deteval.DetectorEvalConfig, width: int = 640
) -> np.ndarray | None:
    """The detector's boxes at ``dcfg.conf`` on the real RGB-D frames, the hand-labelled boxes
    of ``tests/data/real_rgbd_boxes.json`` in green (None without the frames)."""
    from wastedepth.detect import Detector
    from wastedepth.detect.classmap import ClassMap
    from wastedepth.detect.detector import default_model_path
    from wastedepth.eval.real.rgbd import BOXES_FILE, load_boxes
    from wastedepth.io import read_image_rgb

    files = {"rgbd_realsense_6dposeannotator": "rgb.png", "rgbd_open3d_testdata": "TUM_color.png"}
    paths = {n: cfg.data / n / f for n, f in files.items() if (cfg.data / n / f).is_file()}
    if not paths:
        return None
    cmap = (
        None if dcfg.model_class_map is None else ClassMap.parse(dcfg.model_class_map, dcfg.combine)
    )
    det = Detector.load(
        dcfg.model or default_model_path(),
        names=dcfg.names,
        conf_threshold=dcfg.conf,
        class_map=cmap,
    )
    boxes = load_boxes(BOXES_FILE) if BOXES_FILE.is_file() else {}
    imgs = []
    for name, path in paths.items():
        rgb = read_image_rgb(path)
        truth = np.array([b["xyxy"] for b in boxes.get(name, [])], float).reshape(-1, 4)
        imgs.append(deteval.overlay(rgb, truth, det.detect(rgb), dcfg.conf, width))
    return stack(imgs)
