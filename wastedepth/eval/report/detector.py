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
from wastedepth.eval.report.template import PageTemplate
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


def detector_section(t: PageTemplate, res: Results, copied: dict) -> str:
    """The section's Markdown (none when the run has no ``detector.json``)."""
    path = res.out / JSON
    if not path.is_file():
        return ""
    d = json.loads(path.read_text())
    a = d["agnostic"]
    row = {k: a[k] for k, _ in AGNOSTIC_COLS}
    goals = {k: _met(k, a[k]) for k in GOALS}
    sizes = [
        {"size": f"{s} ({lo:g}-{hi:g})" if math.isfinite(hi) else f"{s} (>= {lo:g})", **v}
        for s, (lo, hi) in SIZES.items()
        for v in [d["by_size"][s]]
    ]
    size_cols = [("size", "size"), ("objects", "objects"), ("AP", "AP50:95"), ("recall", "recall")]
    per_class = ""
    if d["per_class"]:
        cols = [("class", "class"), ("objects", "objects")] + AGNOSTIC_COLS
        per_class = t.fill(
            "detector_per_class", class_map=d["class_map"], table=md_table(d["per_class"], cols)
        )
    return t.fill(
        "detector",
        model_id=d["model_id"],
        family=d["family"],
        classes=", ".join(d["model_classes"]),
        splits=" + ".join(d["splits"]),
        data=Path(d["data"]).name,
        images=d["images"],
        objects=d["objects"],
        metric=d["metric"],
        ap_conf=f"{d['ap_conf']:g}",
        conf=f"{d['conf']:g}",
        agnostic_table=md_table([row, goals], AGNOSTIC_COLS, 3),
        size_table=md_table(sizes, size_cols, 3),
        per_class=per_class,
        pr_curve=image(copied, "detector_pr", "precision-recall of the detector on real photos"),
        sheet=image(copied, "detector_sheet", "detector overlays on real litter photos"),
        rgbd_frames=image(copied, "detector_rgbd", "detector on the RealSense and TUM frames"),
    )
