"""The results page's "Real images" section: the detector on real labelled photos.

Every number comes from the detector part's ``detector.json`` in the results folder (written by
:mod:`~wastedepth.eval.suite_detector`), so the section follows whichever model was measured:
the bundled one (:func:`wastedepth.detect.detector.default_model_path`) unless ``--model``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from wastedepth.eval.detector import GOALS, SIZES
from wastedepth.eval.report.markdown import image, md_table
from wastedepth.eval.results import Results
from wastedepth.eval.suite_detector import JSON

AGNOSTIC_COLS = [
    ("AP50", "AP50"),
    ("AP50_95", "AP50:95"),
    ("AP75", "AP75"),
    ("recall", "recall"),
    ("precision", "precision"),
    ("false_per_image", "false boxes / image"),
]


def _met(key: str, v) -> str:
    op, goal = GOALS[key]
    if v is None or not math.isfinite(float(v)):
        return f"{op} {goal:g}: -"
    ok = float(v) >= goal if op == ">=" else float(v) <= goal
    return f"{op} {goal:g}: {'met' if ok else 'not met'}"


def detector_section(res: Results, copied: dict) -> list[str]:
    """The section's Markdown lines (none when the run has no ``detector.json``)."""
    path = res.out / JSON
    if not path.is_file():
        return []
    d = json.loads(path.read_text())
    a = d["agnostic"]
    conf = d["conf"]
    L: list[str] = []
    add = L.append
    add("## Real images: the detector on real litter photos\n")
    add(
        f"`{d['model_id']}` ({d['family']}, classes {', '.join(d['model_classes'])}) through the "
        f"runtime the services use, on the {' + '.join(d['splits'])} splits of "
        f"`{Path(d['data']).name}` "
        f"({d['images']} images, {d['objects']} objects). {d['metric']}: detections down to conf "
        f"{d['ap_conf']:g} for the AP; recall, precision and false boxes per image (detections "
        f"matching no object at IoU 0.5) at the operating conf {conf:g}. Class-agnostic is the "
        "headline (the depth needs the box, not its class).\n"
    )
    row = {k: a[k] for k, _ in AGNOSTIC_COLS}
    goals = {k: _met(k, a[k]) for k in GOALS}
    add(md_table([row, goals], AGNOSTIC_COLS, 3))
    add("\n(second row: the goals of issue 19.) By COCO object size (area in px²):\n")
    sizes = [
        {"size": f"{s} ({lo:g}-{hi:g})" if math.isfinite(hi) else f"{s} (>= {lo:g})", **v}
        for s, (lo, hi) in SIZES.items()
        for v in [d["by_size"][s]]
    ]
    add(
        md_table(
            sizes,
            [("size", "size"), ("objects", "objects"), ("AP", "AP50:95"), ("recall", "recall")],
            3,
        )
    )
    if d["per_class"]:
        add(f"\nPer class, the data set's classes renamed by `{d['class_map']}`:\n")
        add(md_table(d["per_class"], [("class", "class"), ("objects", "objects")] + AGNOSTIC_COLS))
    add("")
    add(image(copied, "detector_pr", "precision-recall of the detector on real photos"))
    add(
        "Frames of the measured splits, spread evenly: objects in green, detections at conf "
        f"{conf:g} in orange.\n"
    )
    add(image(copied, "detector_sheet", "detector overlays on real litter photos"))
    add(
        "The same detector on the real RGB-D frames (RealSense D400, TUM; the hand-labelled "
        "boxes of `tests/data/real_rgbd_boxes.json` in green):\n"
    )
    add(image(copied, "detector_rgbd", "detector on the RealSense and TUM frames"))
    return L
