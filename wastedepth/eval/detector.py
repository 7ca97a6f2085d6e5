"""Detection quality on a labelled image set, through the runtime the services use.

``wastedepth eval --part detector --data DATA.yaml`` runs a model through
:class:`wastedepth.detect.Detector` on the images of some splits (detections down to
:data:`AP_CONF`, so that the AP sees the whole precision-recall curve) and measures them with
pycocotools (:mod:`wastedepth.eval.coco_metrics`):

- **class-agnostic** (the headline: the depth needs the box, not its class): AP50, AP50:95,
  AP by COCO object size (small < 32^2 px^2 <= medium < 96^2 <= large), and at the operating
  confidence ``conf`` the recall (also by size), precision and false boxes per image;
- **per class**, in the model's classes, once the data set's classes are renamed into them by a
  class map (``bottle=plastic,cups=carton,drink-cans=metal``; by default the data.yaml's own
  ``class_map``; data set classes it leaves out are not counted); without one, the classes both
  have by name.

:func:`measure` is pure (truths and detections in, a JSON-ready dict out); :func:`evaluate`
loads, detects and measures; the figures are :func:`pr_figure` and :func:`contact_sheet`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wastedepth.datasets import LabelledImage, LabelledSet, load_labelled
from wastedepth.detect.classmap import ClassMap
from wastedepth.errors import ConfigError
from wastedepth.eval.coco_metrics import (
    ImageDetections,
    ImageTruth,
    cocoeval_stats,
    operating_point,
    pr_curve,
)
from wastedepth.eval.progress import Progress
from wastedepth.types import Detections

QUICK_IMAGES = 6  # --quick: a smoke test of every code path
AP_CONF = 0.001  # detections kept for the AP (COCO practice), as low as the decoders go
DEFAULT_SPLITS = ("test", "val")
SIZES = {"small": (0.0, 32.0**2), "medium": (32.0**2, 96.0**2), "large": (96.0**2, np.inf)}
RECIPE = Path(__file__).resolve().parents[1] / "train" / "recipes" / "litter_trash_collection.yaml"
LITTER_FOLDER = "litter_trash_collection"
# The goals for the real-image detector on the litter set's test + valid splits.
GOALS = {
    "AP50": (">=", 0.80),
    "AP50_95": (">=", 0.45),
    "recall": (">=", 0.85),
    "false_per_image": ("<=", 0.5),
}


@dataclass(frozen=True)
class DetectorEvalConfig:
    """What one detector evaluation measures.

    Attributes:
        data: a data.yaml (YOLO layout) or COCO json (:func:`wastedepth.datasets.load_labelled`).
        model: the ONNX model (default: the bundled one).
        splits: the splits measured together.
        conf: the operating confidence of recall, precision and false boxes per image.
        class_map: data set class -> model class (``"bottle=plastic,cups=plastic"``), for the
            per-class numbers.
        names: the model's class names where its file has none (a names file or a comma list).
        model_class_map: the detector's own class map (as ``wastedepth detect --class-map``):
            a COCO model's classes renamed into waste classes, acting on the scores.
        combine: how that map combines the scores of classes mapped together, max or sum.
        limit: measure the first ``limit`` images only (a smoke test).
        sheet: frames on the overlay contact sheet.
    """

    data: Path
    model: Path | None = None
    splits: tuple[str, ...] = DEFAULT_SPLITS
    conf: float = 0.25
    class_map: str | None = None
    names: str | None = None
    model_class_map: str | None = None
    combine: str = "max"
    limit: int | None = None
    sheet: int = 12
    class_map_default: bool = False  # class_map is the data set's default: no per-class
    # numbers (rather than an error) for a model without its classes


def litter_data_yaml(shared: Path, out: Path) -> Path:
    """The litter set's data.yaml (the training recipe's splits and names) rooted at ``shared``'s
    copy, written into ``out``: the recipe's own ``path`` is relative to a checkout beside the
    shared data, which a worktree or an installed package is not."""
    lines = [
        f"path: {(shared / LITTER_FOLDER).resolve()}" if ln.startswith("path:") else ln
        for ln in RECIPE.read_text().splitlines()
    ]
    out.mkdir(parents=True, exist_ok=True)
    dst = out / f"{LITTER_FOLDER}.yaml"
    dst.write_text("\n".join(lines) + "\n")
    return dst


def load_images(cfg: DetectorEvalConfig) -> tuple[LabelledSet, tuple[LabelledImage, ...]]:
    """The data set and the images of ``cfg.splits`` (DatasetError naming the file and line)."""
    wanted = tuple("val" if s in ("valid", "validation") else s for s in cfg.splits)
    data = load_labelled(cfg.data, splits=wanted)
    items = data.split(*wanted)
    return data, items[: cfg.limit] if cfg.limit else items


def label_lookup(
    dataset_names: Sequence[str], model_names: Sequence[str], class_map: str | None
) -> np.ndarray | None:
    """(len(dataset_names),) int64 model class of each data set class (-1 = not counted), or
    None when no class is shared (no per-class numbers). ConfigError for a map naming a class
    either side lacks."""
    if class_map is None:
        lut = np.array(
            [list(model_names).index(n) if n in model_names else -1 for n in dataset_names],
            np.int64,
        )
        return lut if (lut >= 0).any() else None
    cmap = ClassMap.parse(class_map)
    try:
        cmap.check(tuple(dataset_names))
    except ConfigError as e:
        raise ConfigError(str(e).replace("the model has", "the data set has")) from None
    unknown = [t for t in cmap.names if t not in model_names]
    if unknown:
        raise ConfigError(
            f"--class-map: the model has no class {', '.join(map(repr, unknown))} "
            f"(its classes: {', '.join(model_names)})"
        )
    target = dict(cmap.pairs)
    return np.array(
        [list(model_names).index(target[n]) if n in target else -1 for n in dataset_names], np.int64
    )


def _size_of(boxes: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes, float).reshape(-1, 4)
    return (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])


def _numbers(truths, dets, num_classes: int, conf: float, agnostic: bool, category=None) -> dict:
    s = cocoeval_stats(truths, dets, num_classes, agnostic, category)
    op = operating_point(truths, dets, conf, agnostic, category)
    op["objects"] = int(op["objects"])
    return {
        "AP50": s[1],
        "AP50_95": s[0],
        "AP75": s[2],
        "AP_small": s[3],
        "AP_medium": s[4],
        "AP_large": s[5],
        "AR100": s[8],
        **op,
    }


def measure(
    truths: Sequence[ImageTruth],
    dets: Sequence[ImageDetections],
    model_names: Sequence[str],
    conf: float,
    per_class: bool = True,
) -> dict:
    """The numbers of the module docstring for detections (down to :data:`AP_CONF`) against
    truths whose labels are model class ids (-1 = a data set class the map leaves out: counted
    class-agnostic, not per class).

    Returns ``{"agnostic": {...}, "by_size": {size: {"objects", "recall"}}, "per_class":
    [{"class", ...}], "pr_curve": {"recall", "precision", "score"}}`` (NaN where nothing can be
    measured, e.g. the AP of a size without objects)."""
    nc = len(model_names)
    out: dict = {"agnostic": _numbers(truths, dets, nc, conf, True)}
    r, p, sc = pr_curve(truths, dets, nc, agnostic=True)
    out["pr_curve"] = {"recall": r.tolist(), "precision": p.tolist(), "score": sc.tolist()}
    out["by_size"] = {}
    for size, (lo, hi) in SIZES.items():
        sub = []
        for t in truths:
            a = _size_of(t.boxes)
            m = (a >= lo) & (a < hi)
            sub.append(ImageTruth(t.boxes[m], t.labels[m], t.width, t.height))
        op = operating_point(sub, dets, conf, True)
        out["by_size"][size] = {
            "objects": int(op["objects"]),
            "recall": op["recall"],
            "AP": out["agnostic"][f"AP_{size}"],
        }
    out["per_class"] = []
    if per_class:
        # Per class: the objects of left-out classes are dropped, not counted as misses.
        kept = [
            ImageTruth(t.boxes[t.labels >= 0], t.labels[t.labels >= 0], t.width, t.height)
            for t in truths
        ]
        for c, name in enumerate(model_names):
            if not any((t.labels == c).any() for t in kept):
                continue
            out["per_class"].append(
                {"class": name, **_numbers(kept, dets, nc, conf, False, category=c)}
            )
    return out


def run_detector(det, items: Sequence[LabelledImage], tick: Callable[[], None] | None = None):
    """Each image's detections (the detector at its own thresholds), and its RGB image."""
    for item in items:
        rgb = item.read_rgb()
        yield rgb, det.detect(rgb)
        if tick is not None:
            tick()


def evaluate(cfg: DetectorEvalConfig, progress: bool = False) -> dict:
    """Load the data and the model (the checks: before any detection), detect, measure.

    Returns :func:`measure`'s dict with the run's description (``model``, ``model_id``,
    ``data``, ``splits``, ``images``, ``conf``, ``class_map``, ...) and ``_frames``: the sheet's
    frames, ``(rgb, truth, detections)``, which is not JSON and which the caller pops."""
    from wastedepth.detect import Detector
    from wastedepth.detect.detector import default_model_path

    data, items = load_images(cfg)
    model = cfg.model or default_model_path()
    det = Detector.load(
        model,
        names=cfg.names,
        conf_threshold=AP_CONF,
        class_map=None
        if cfg.model_class_map is None
        else ClassMap.parse(cfg.model_class_map, cfg.combine),
    )
    names = det.output_names
    class_map = cfg.class_map if cfg.class_map is not None else data.class_map
    if cfg.class_map_default and class_map is not None:
        if not set(ClassMap.parse(class_map).names) <= set(names):
            class_map = None
    lut = label_lookup(data.names, names, class_map)
    truths, dets, frames = [], [], []
    pick = set(np.linspace(0, len(items) - 1, min(cfg.sheet, len(items))).round().astype(int))
    with Progress(len(items), f"detector on {len(items)} images", enabled=progress) as bar:
        for i, (rgb, d) in enumerate(run_detector(det, items, bar.update)):
            item = items[i]
            labels = lut[item.labels] if lut is not None else np.full(len(item.labels), -1)
            truths.append(ImageTruth(item.boxes, labels, item.width, item.height))
            dets.append(ImageDetections(d.xyxy, d.score, d.class_id))
            if i in pick:
                frames.append((rgb, truths[-1], d))
    res = measure(truths, dets, names, cfg.conf, per_class=lut is not None)
    n_obj = sum(len(t.boxes) for t in truths)
    res.update(
        {
            "model": str(model),
            "model_id": det.model_id,
            "family": det.family,
            "model_classes": list(names),
            "model_class_map": cfg.model_class_map,
            "combine": cfg.combine if cfg.model_class_map else None,
            "data": str(cfg.data),
            "dataset_classes": list(data.names),
            "splits": list(cfg.splits),
            "class_map": class_map,
            "images": len(items),
            "objects": n_obj,
            "conf": cfg.conf,
            "ap_conf": AP_CONF,
            "metric": "pycocotools COCOeval (bbox)",
            "_frames": frames,
        }
    )
    return res


# -- figures ---------------------------------------------------------------------------------


def pr_figure(curves: Sequence[tuple[str, dict]], conf: float) -> np.ndarray:
    """Class-agnostic precision against recall at IoU 0.5 (pycocotools' interpolated curve) of
    each ``(label, measure()'s dict)``, the operating point at ``conf`` marked; BGR uint8."""
    from wastedepth.eval.plots.draw import PALETTE, new_figure, rgb, to_bgr

    _, fig = new_figure((760, 500))
    ax = fig.add_subplot()
    for i, (label, m) in enumerate(curves):
        c = rgb(PALETTE[i % len(PALETTE)])
        pr = m["pr_curve"]
        a = m["agnostic"]
        ax.plot(
            pr["recall"], pr["precision"], color=c, lw=1.8, label=f"{label}: AP50 {a['AP50']:.3f}"
        )
        ax.plot([a["recall"]], [a["precision"]], "o", color=c, ms=7)
    ax.set(
        xlim=(0, 1),
        ylim=(0, 1.02),
        xlabel="recall",
        ylabel="precision",
        title=f"Precision-recall, IoU 0.5, class-agnostic (dots: conf {conf:g})",
    )
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(loc="upper right", framealpha=0.9)
    fig.tight_layout()
    return to_bgr(fig)


TRUTH_BGR = (60, 200, 60)
DET_BGR = (0, 140, 255)


def overlay(
    rgb: np.ndarray, truth_boxes: np.ndarray, dets: Detections, conf: float, width: int = 480
) -> np.ndarray:
    """The frame (BGR, ``width`` px wide) with its objects (green) and the detections at
    ``conf`` or above (orange, "class score")."""
    from wastedepth.viz.figures import FONT

    s = width / rgb.shape[1]
    img = cv2.resize(
        cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
        (width, int(round(rgb.shape[0] * s))),
        interpolation=cv2.INTER_AREA,
    )
    for b in np.asarray(truth_boxes, float).reshape(-1, 4) * s:
        x1, y1, x2, y2 = (int(round(v)) for v in b)
        cv2.rectangle(img, (x1, y1), (x2, y2), TRUTH_BGR, 2)
    keep = dets.score >= conf
    for b, sc, c in zip(dets.xyxy[keep] * s, dets.score[keep], dets.class_id[keep], strict=True):
        x1, y1, x2, y2 = (int(round(v)) for v in b)
        cv2.rectangle(img, (x1, y1), (x2, y2), DET_BGR, 2)
        text = f"{dets.names[int(c)] if len(dets.names) > 1 else ''} {sc:.2f}".strip()
        cv2.putText(img, text, (x1 + 2, max(y1 - 4, 12)), FONT, 0.45, DET_BGR, 1, cv2.LINE_AA)
    return img


def grid(images: Sequence[np.ndarray], cols: int = 4, gap: int = 4) -> np.ndarray:
    """Images (BGR, one width) in rows of ``cols``, each row as tall as its tallest, white
    gaps; an empty list gives a 1 x 1 white image."""
    if not images:
        return np.full((1, 1, 3), 255, np.uint8)
    w = images[0].shape[1]
    rows = []
    for r in range(0, len(images), cols):
        row = list(images[r : r + cols])
        h = max(im.shape[0] for im in row)
        cells = [
            np.pad(im, ((0, h - im.shape[0]), (0, 0), (0, 0)), constant_values=255) for im in row
        ] + [np.full((h, w, 3), 255, np.uint8)] * (cols - len(row))
        line = cells[0]
        for c in cells[1:]:
            line = np.concatenate([line, np.full((h, gap, 3), 255, np.uint8), c], 1)
        rows.append(line)
    out = rows[0]
    for r in rows[1:]:
        out = np.concatenate([out, np.full((gap, out.shape[1], 3), 255, np.uint8), r], 0)
    return out


def contact_sheet(frames, conf: float, cols: int = 4, width: int = 360) -> np.ndarray:
    """:func:`overlay` of each ``(rgb, ImageTruth, Detections)`` in a :func:`grid`."""
    return grid([overlay(rgb, t.boxes, d, conf, width) for rgb, t, d in frames], cols)
