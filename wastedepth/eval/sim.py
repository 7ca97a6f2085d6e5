"""Scoring simulated frames: every estimator setting on ground-truth and detector boxes.

One simulated frame gives records for every (modality, box source, method, region) asked for.
Box sources: ``"gt"`` (ground-truth boxes, and masks for the mask region) and one per detector
operating point (``"det@0.25"``...), whose detections are matched one-to-one to the ground
truth by IoU (greedy by score, IoU >= :data:`MATCH_IOU`). A ground-truth object no detection
matched is a *missed* record (``detected=False``, ``est_m`` NaN): it counts against coverage,
not as an error, exactly like an estimator's "no depth". Detections matching no object (false
positives) are counted per frame, not scored (they have no ground-truth depth).

The ground truth of an object is the simulator's: the median camera-frame Z of its visible
surface in the noise-free render (``ObjectTruth.depth_m``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from wastedepth.boxes import box_iou, greedy_match
from wastedepth.eval.runner import Modality, estimate_sweep_full, fuse_frame
from wastedepth.types import Detections

MATCH_IOU = 0.5


@dataclass(frozen=True)
class OperatingPoint:
    """A detector setting: confidence threshold and input scale (1 = full resolution).

    ``input_scale`` < 1 feeds the detector a downscaled image (boxes scaled back): a cheaper,
    lower-recall operating point, like the paper's YOLOv5-nano against -small.
    """

    name: str
    conf: float = 0.25
    input_scale: float = 1.0


iou_matrix = box_iou  # the name this module's callers use


def match(
    gt_xyxy: np.ndarray, det_xyxy: np.ndarray, det_score: np.ndarray, min_iou: float = MATCH_IOU
) -> np.ndarray:
    """(N_gt,) index of the detection matched to each ground-truth box, -1 where none.

    Greedy: detections in order of decreasing score each take the free ground truth they
    overlap most, if that IoU reaches ``min_iou``.
    """
    out = np.full(len(gt_xyxy), -1, np.int64)
    det_of = greedy_match(box_iou(det_xyxy, gt_xyxy), min_iou, score=det_score)
    hit = np.flatnonzero(det_of >= 0)
    out[det_of[hit]] = hit
    return out


def score_frame(
    frame,
    lidar_model,
    *,
    meta: dict,
    modalities: Sequence[Modality],
    methods: Sequence[str],
    shrinks: Sequence[float],
    masks: bool = True,
    detections: dict[str, object] | None = None,
    det_methods: Sequence[str] | None = None,
    det_shrinks: Sequence[float] | None = None,
    keep_fused: Callable[[str, object], None] | None = None,
    ablation: Sequence[Modality] = (),
    ablation_methods: Sequence[str] = (),
) -> tuple[list[dict], list[dict]]:
    """Records of one simulated frame (see the module docstring).

    Args:
        frame: a ``SimFrame`` (rgb, depth_raw, depth_scale, scan, truth, calib).
        lidar_model: the simulated LiDAR's model (ring elevations) for densification.
        meta: fields copied into every record (experiment, scene, frame index ...).
        modalities: sensor sets to fuse; every one is scored with ``methods`` x ``shrinks``.
        masks: also score the ground-truth masks (region ``"mask"``).
        detections: ``{operating point name: Detections}`` for this frame, scored on the first
            modality with ``det_methods`` x ``det_shrinks`` (default: the same as GT).
        keep_fused: called with (modality name, FusedDepth) so a caller can keep pictures.
        ablation: further sensor sets, scored on ground-truth boxes with ``ablation_methods``
            at the 40 % shrink only (the sensor ablation needs no sweep).

    Returns:
        (records, detection summaries): one summary per operating point with the counts of
        ground-truth objects, matches and false positives.
    """
    truth = list(frame.truth)
    recs: list[dict] = []
    det_rows: list[dict] = []
    if not truth:
        return recs, det_rows
    gt_xyxy = np.array([t.xyxy for t in truth], float)
    gt_masks = np.stack([t.mask for t in truth]) if masks else None
    base = _base_records(truth, meta)
    gt_extra = {"boxes": "gt", "detected": True, "iou": 1.0}
    fused_cache = {}
    fuse_with = lambda mod: fuse_frame(mod, frame, lidar_model)  # noqa: E731
    for mod in modalities:
        fused = fuse_with(mod)
        fused_cache[mod.name] = fused
        if keep_fused is not None:
            keep_fused(mod.name, fused)
        sweep = estimate_sweep_full(
            fused, frame.calib, gt_xyxy, methods=methods, shrinks=shrinks, masks=gt_masks
        )
        recs += _records(base, sweep, {"modality": mod.name, **gt_extra})
    for mod in ablation:
        fused = fuse_with(mod)
        sweep = estimate_sweep_full(
            fused, frame.calib, gt_xyxy, methods=ablation_methods, shrinks=(0.4,)
        )
        recs += _records(base, sweep, {"modality": mod.name, **gt_extra})
    if detections:
        mod = modalities[0]
        for op_name, dets in detections.items():
            op_recs, det_row = _score_detections(
                fused_cache[mod.name],
                frame.calib,
                gt_xyxy,
                base,
                dets,
                extra={"modality": mod.name, "boxes": op_name},
                methods=det_methods or methods,
                shrinks=det_shrinks or shrinks,
            )
            recs += op_recs
            det_rows.append({**meta, "boxes": op_name, **det_row})
    return recs, det_rows


def _base_records(truth: list, meta: dict) -> list[dict]:
    """The fields every record of an object shares: ``meta``, its index, class and truth."""
    return [
        {
            **meta,
            "object": i,
            "class": t.class_name,
            "true_m": float(t.depth_m),
            "visible": float(getattr(t, "visible_fraction", 1.0)),
        }
        for i, t in enumerate(truth)
    ]


def _score_detections(
    fused,
    calib,
    gt_xyxy: np.ndarray,
    base: list[dict],
    dets: Detections,
    *,
    extra: dict,
    methods: Sequence[str],
    shrinks: Sequence[float],
) -> tuple[list[dict], dict]:
    """One operating point's records (an object no detection matched is a missed record) and
    its counts of ground-truth objects, matches and false positives."""
    n = len(gt_xyxy)
    idx = match(gt_xyxy, dets.xyxy, dets.score)
    hit = idx >= 0
    counts = {
        "n_truth": n,
        "n_matched": int(hit.sum()),
        "n_detections": len(dets),
        "n_false_pos": int(len(dets) - hit.sum()),
    }
    boxes = np.where(
        hit[:, None], dets.xyxy[np.clip(idx, 0, None)] if len(dets) else gt_xyxy, gt_xyxy
    )
    sweep = estimate_sweep_full(fused, calib, boxes, methods=methods, shrinks=shrinks)
    ious = iou_matrix(gt_xyxy, dets.xyxy) if len(dets) else np.zeros((n, 0))
    rs = _records(base, sweep, extra, found=hit)
    for k, r in enumerate(rs):
        i = k % n
        r["detected"] = bool(hit[i])
        r["iou"] = float(ious[i, idx[i]]) if hit[i] else 0.0
    return rs, counts


def recall(det_rows: Sequence[dict]) -> float:
    """Matched over ground-truth objects, summed over :func:`score_frame`'s detection rows."""
    return sum(d["n_matched"] for d in det_rows) / max(sum(d["n_truth"] for d in det_rows), 1)


def _records(
    base: list[dict], sweep: dict, extra: dict, found: np.ndarray | None = None
) -> list[dict]:
    """One record per (object, sweep setting); ``found`` (N,) False marks objects no detection
    matched (no estimate). ``occluded`` and ``confidence`` are the estimator's (NaN for the
    paper's methods)."""
    out = []
    for (m, s), r in sweep.items():
        region = "mask" if s is None else "box"
        est = np.where(r.valid, r.depth_m, np.nan)
        if found is not None:
            est = np.where(found, est, np.nan)
        for b, e, oc, cf in zip(base, est, r.occluded, r.confidence, strict=True):
            out.append(
                {
                    **b,
                    **extra,
                    "method": m,
                    "region": region,
                    "shrink": s,
                    "est_m": float(e),
                    "occluded": float(oc),
                    "confidence": float(cf),
                }
            )
    return out


def run_detector(detector, rgb: np.ndarray, op: OperatingPoint):
    """Detections of ``rgb`` at operating point ``op`` (threshold and input scale applied here)."""

    img = rgb
    if op.input_scale != 1.0:
        h, w = rgb.shape[:2]
        img = cv2.resize(
            rgb,
            (max(1, int(round(w * op.input_scale))), max(1, int(round(h * op.input_scale)))),
            interpolation=cv2.INTER_AREA,
        )
    dets = detector.detect(img)
    keep = dets.score >= op.conf
    dets = dets[keep]
    if op.input_scale != 1.0 and len(dets):
        dets = Detections(dets.xyxy / op.input_scale, dets.score, dets.class_id, dets.names)
    return dets


def load_detector(path=None, conf: float = 0.05):
    """The detector at ``path`` (default: the bundled one) with a low threshold (each operating
    point filters its own), or (None, reason)."""
    try:
        from wastedepth.detect import Detector, default_model_path

        return Detector.load(
            path or default_model_path(), conf_threshold=conf, intra_op_threads=1
        ), ""
    except Exception as e:  # noqa: BLE001 - any failure means "evaluate without the detector"
        return (
            None,
            f"bundled detector unavailable ({type(e).__name__}: {e}); ground-truth boxes only",
        )
