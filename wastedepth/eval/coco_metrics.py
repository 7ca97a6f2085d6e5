"""Detection quality with the COCO metric, computed by pycocotools (the reference
implementation), plus the operating-point numbers a robot cares about.

- ``AP50``, ``AP50_95``, ``AP_small`` / ``AP_medium`` / ``AP_large`` (COCO's 32^2 and 96^2 px^2
  area bins) from ``COCOeval`` over detections down to whatever score they were made at;
- at the operating threshold ``conf``: ``recall`` (objects matched at IoU >= 0.5, greedy by score,
  one detection per object) and ``false_per_image`` (detections at ``conf`` matching no object).

Class-agnostic (every box one class: "waste", the headline, since the depth needs the box, not the
class) or per class (a detection must have the object's class). Inputs are plain arrays, so the
same function measures any model and a test can check it against pycocotools called directly.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wastedepth.boxes import box_iou, greedy_match


@dataclass(frozen=True)
class ImageTruth:
    """One image's objects: ``boxes`` (N, 4) xyxy pixels, ``labels`` (N,) class ids."""

    boxes: np.ndarray
    labels: np.ndarray
    width: int
    height: int


@dataclass(frozen=True)
class ImageDetections:
    """One image's detections: ``boxes`` (N, 4) xyxy pixels, ``scores`` (N,), ``labels`` (N,)."""

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


def _coco_dicts(truths, dets, agnostic: bool):
    images, anns, results = [], [], []
    for i, (t, d) in enumerate(zip(truths, dets, strict=True)):
        images.append({"id": i + 1, "width": int(t.width), "height": int(t.height)})
        for b, c in zip(np.asarray(t.boxes, float).reshape(-1, 4), t.labels, strict=True):
            w, h = float(b[2] - b[0]), float(b[3] - b[1])
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "iscrowd": 0, "area": w * h,
                         "bbox": [float(b[0]), float(b[1]), w, h],
                         "category_id": 1 if agnostic else int(c) + 1})  # fmt: skip
        for b, s, c in zip(np.asarray(d.boxes, float).reshape(-1, 4), d.scores, d.labels,
                           strict=True):  # fmt: skip
            results.append({"image_id": i + 1, "score": float(s),
                            "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]),
                                     float(b[3] - b[1])],
                            "category_id": 1 if agnostic else int(c) + 1})  # fmt: skip
    return images, anns, results


def cocoeval_stats(
    truths: Sequence[ImageTruth],
    dets: Sequence[ImageDetections],
    num_classes: int,
    agnostic: bool = True,
    category: int | None = None,
    max_dets: int = 100,
) -> np.ndarray:
    """pycocotools' 12 summary numbers (AP, AP50, AP75, AP small/medium/large, AR@1/10/100, AR
    small/medium/large), class-agnostic, over every class, or for one ``category`` id alone.
    NaN where there is no object to measure (pycocotools' -1)."""
    ev = _cocoeval(truths, dets, num_classes, agnostic, category, max_dets)
    stats = np.asarray(ev.stats, float)
    stats[stats < 0] = np.nan
    return stats


def pr_curve(
    truths: Sequence[ImageTruth],
    dets: Sequence[ImageDetections],
    num_classes: int,
    agnostic: bool = True,
    category: int | None = None,
    iou: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pycocotools' interpolated precision at its 101 recall points, at IoU ``iou`` (one of
    0.50, 0.55, ..., 0.95), all areas, 100 detections an image, averaged over the classes as its
    AP is: ``(recall (101,), precision (101,), score (101,))``, precision NaN past the highest
    recall reached and ``score`` the detection score at which each recall is reached (NaN there
    too). The mean of ``precision`` (NaN as 0) is the AP at that IoU."""
    ev = _cocoeval(truths, dets, num_classes, agnostic, category, 100)
    t = int(np.argmin(np.abs(ev.params.iouThrs - iou)))
    prec = ev.eval["precision"][t, :, :, 0, -1]  # (R, K): all areas, the largest maxDets
    score = ev.eval["scores"][t, :, :, 0, -1]
    valid = prec > -1
    with np.errstate(invalid="ignore"):
        p = np.where(valid, prec, 0).sum(1) / np.maximum(valid.sum(1), 1)
        s = np.where(valid, score, 0).sum(1) / np.maximum(valid.sum(1), 1)
    # pycocotools fills precision past the highest recall with 0; it is "not reached" here
    reached = (prec > 0).any(1)
    p[~reached], s[~reached] = np.nan, np.nan
    return np.asarray(ev.params.recThrs, float), p, s


def _cocoeval(truths, dets, num_classes: int, agnostic: bool, category: int | None, max_dets):
    """A COCOeval run over the images (evaluated, accumulated and summarised, quietly)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, anns, results = _coco_dicts(truths, dets, agnostic)
    cats = [{"id": 1, "name": "object"}] if agnostic else [
        {"id": c + 1, "name": str(c)} for c in range(num_classes)
    ]  # fmt: skip
    gt = COCO()
    gt.dataset = {"images": images, "annotations": anns, "categories": cats}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        dt = gt.loadRes(results) if results else COCO()
        if not results:
            dt.dataset = {"images": images, "annotations": [], "categories": cats}
            dt.createIndex()
        ev = COCOeval(gt, dt, "bbox")
        ev.params.maxDets = [1, 10, max_dets]
        if category is not None:
            ev.params.catIds = [category + 1]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev


def operating_point(
    truths: Sequence[ImageTruth],
    dets: Sequence[ImageDetections],
    conf: float,
    agnostic: bool = True,
    category: int | None = None,
    iou: float = 0.5,
) -> dict[str, float]:
    """Recall, precision and false boxes per image of the detections scored >= ``conf``."""
    n_gt = n_tp = n_fp = 0
    for t, d in zip(truths, dets, strict=True):
        keep = np.asarray(d.scores) >= conf
        db, ds = np.asarray(d.boxes).reshape(-1, 4)[keep], np.asarray(d.scores)[keep]
        dl, tl = np.asarray(d.labels)[keep], np.asarray(t.labels)
        if agnostic:
            groups = [(np.ones(len(tl), bool), np.ones(len(dl), bool))]
        else:
            classes = [category] if category is not None else sorted(set(tl) | set(dl))
            groups = [(tl == c, dl == c) for c in classes]
        for gm, dm in groups:
            gt_of = greedy_match(box_iou(db[dm], np.asarray(t.boxes)[gm]), iou, score=ds[dm])
            n_gt += int(gm.sum())
            n_tp += int((gt_of >= 0).sum())
            n_fp += int((gt_of < 0).sum())
    images = max(1, len(truths))
    return {
        "recall": n_tp / n_gt if n_gt else float("nan"),
        "precision": n_tp / (n_tp + n_fp) if n_tp + n_fp else float("nan"),
        "false_per_image": n_fp / images,
        "objects": float(n_gt),
    }


def detection_metrics(
    truths: Sequence[ImageTruth],
    dets: Sequence[ImageDetections],
    num_classes: int,
    conf: float = 0.25,
    agnostic: bool = True,
) -> dict[str, float]:
    """The headline numbers: AP50, AP50_95, AP by size, recall, precision and false boxes per
    image at ``conf``."""
    s = cocoeval_stats(truths, dets, num_classes, agnostic)
    op = operating_point(truths, dets, conf, agnostic)
    return {"AP50": s[1], "AP50_95": s[0], "AP75": s[2], "AP_small": s[3], "AP_medium": s[4],
            "AP_large": s[5], "AR100": s[8], **op}  # fmt: skip
