"""The ``rgbd`` part of ``wastedepth eval``: camera-only depth on the real RealSense and TUM frames.

Runs :func:`wastedepth.eval.real.rgbd.evaluate` on each frame found under the data folder for
the hand-labelled boxes, and adds the table, an annotated picture per frame (the default
method's depths; no ground truth to colour them by) and two headline numbers that need no
ground truth: the spread of the depths inside the objects and how far the methods disagree.
"""

from __future__ import annotations

import numpy as np

from wastedepth.eval.real import rgbd as rgbd_real
from wastedepth.eval.results import EvalConfig, Results
from wastedepth.viz import figures

FRAMES = ("rgbd_realsense_6dposeannotator", "rgbd_open3d_testdata")


def rgbd_part(cfg: EvalConfig, res: Results, methods, default) -> None:
    """Both frames (each skipped, with a note, when its folder or the boxes are missing)."""
    if not rgbd_real.BOXES_FILE.is_file():
        res.notes.append(f"real RGB-D frames skipped: {rgbd_real.BOXES_FILE} not found")
        return
    boxes = rgbd_real.load_boxes()
    rows: list[dict] = []
    for name in FRAMES:
        if not (cfg.data / name).is_dir() or name not in boxes:
            res.notes.append(f"real RGB-D frame skipped: {cfg.data / name} not found")
            continue
        fr = rgbd_real.load_frame(cfg.data, name)
        got = rgbd_real.evaluate(fr, boxes[name], tuple(methods), default)
        rows += got
        xyxy = np.array([b["xyxy"] for b in boxes[name]], float)
        res.figure(
            f"rgbd_{name}",
            figures.annotate(
                fr.rgb,
                xyxy,
                [b["label"].split(" (")[0] for b in boxes[name]],
                [r["default_m"] for r in got],
                None,
                title=f"{name}: camera only, {default}, 40% box (no ground truth)",
            ),
        )
    if not rows:
        return
    res.table("rgbd_real", rows)
    spread = np.array([r["region_p90_m"] - r["region_p10_m"] for r in rows])
    agree = np.array([r["project_range_m"] for r in rows])
    res.headline(
        "real RGB-D (no ground truth): median p10-p90 depth range inside the objects",
        float(np.nanmedian(spread)),
        detail=f"{len(rows)} hand-labelled objects, 40% box, camera only",
    )
    res.headline(
        "real RGB-D (no ground truth): largest disagreement among the project's methods",
        float(np.nanmax(agree)),
        detail=f"median {np.nanmedian(agree):.4f} m over {len(rows)} objects",
    )
