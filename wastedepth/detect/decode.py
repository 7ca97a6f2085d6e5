"""Post-processing of raw detector outputs, per model family: pure, vectorised numpy.

Every decoder takes one image's raw output arrays (batch dimension removed) and returns
:class:`Candidates`: boxes in network-input pixels (x1, y1, x2, y2), scores already above the
confidence threshold, class ids and, for segmentation models, mask coefficients. Then
:func:`select` runs class-aware NMS and keeps the best ``max_det``; :func:`to_detections`
maps them to original-image pixels (and builds masks from prototypes where there are any).

Layouts (C = number of classes, N = number of anchors / grid cells):

- YOLOv5 (Ultralytics): (N, 5 + C [+ nm]) = cx, cy, w, h (input pixels), objectness, class
  scores (sigmoid applied), [mask coefficients]; score = obj * cls.
- YOLOv8 / YOLO11 (Ultralytics): (4 + C [+ nm], N) = cx, cy, w, h, class scores; no objectness.
- YOLOv8-seg: the above with nm = 32 mask coefficients, plus prototypes (nm, H/4, W/4);
  mask = sigmoid(coeffs @ protos), cropped to its box, > 0.5.
- YOLOX: (N, 5 + C) = tx, ty, tw, th (grid offsets, not decoded), obj, class scores (sigmoid
  applied); cells row-major per stride 8, 16, 32.
- NanoDet-m: per stride s, class scores (N_s, C) (sigmoid applied) and distances (N_s, 4 * (R + 1))
  as logits over R + 1 bins per side (l, t, r, b).

Given a :class:`~wastedepth.detect.classmap.ScoreMap` (``score_map``), every decoder first turns
the C class scores into the map's K classes' scores, so the top class, the threshold and then
NMS are taken over the mapped classes and the class ids it returns are the map's; an NMS-free
(end-to-end) model's boxes have one class each, which is renamed (unmapped ones dropped).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.detect.classmap import ScoreMap
from wastedepth.detect.preprocess import Transform
from wastedepth.types import Detections

STRIDES = (8, 16, 32)
MAX_NMS = 30000  # candidates kept (by score) before NMS, as Ultralytics does
# Boxes whose pairwise IoUs NMS takes at once (64 KB of float32): larger blocks cost more in
# IoUs never needed than they save in Python (128 against 64 and 256, measured; see nms).
NMS_BLOCK = 128


@dataclass(frozen=True, eq=False)
class Candidates:
    """Scored boxes of one image before NMS, in network-input pixels.

    Attributes:
        xyxy: (N, 4) float32 input pixels.
        score: (N,) float32.
        class_id: (N,) int64.
        coeffs: (N, nm) float32 mask coefficients, or None.
    """

    xyxy: np.ndarray
    score: np.ndarray
    class_id: np.ndarray
    coeffs: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.score)

    def take(self, idx: np.ndarray) -> Candidates:
        return Candidates(
            self.xyxy[idx],
            self.score[idx],
            self.class_id[idx],
            None if self.coeffs is None else self.coeffs[idx],
        )


def xywh_to_xyxy(b: np.ndarray) -> np.ndarray:
    """(N, 4) centre x, centre y, width, height -> (N, 4) x1, y1, x2, y2 (float32)."""
    b = b.astype(np.float32, copy=False)
    half = b[:, 2:4] * 0.5
    return np.concatenate([b[:, 0:2] - half, b[:, 0:2] + half], axis=1)


def grid_cells(input_hw: tuple[int, int], strides=STRIDES) -> tuple[np.ndarray, np.ndarray]:
    """Grid cells of all strides, row-major per stride, strides in order.

    Returns ((N, 2) float32 cell indices (gx, gy), (N,) float32 stride of each cell).
    """
    cells, svec = [], []
    h, w = input_hw
    for s in strides:
        gh, gw = -(-h // s), -(-w // s)  # ceil, as a conv stack with padding gives
        gy, gx = np.mgrid[0:gh, 0:gw]
        cells.append(np.stack([gx.ravel(), gy.ravel()], 1))
        svec.append(np.full(gh * gw, s))
    return np.concatenate(cells).astype(np.float32), np.concatenate(svec).astype(np.float32)


def n_cells(input_hw: tuple[int, int], strides=STRIDES) -> int:
    """Number of grid cells over ``strides`` for an input of ``input_hw`` (8400 for 640x640)."""
    h, w = input_hw
    return sum(-(-h // s) * -(-w // s) for s in strides)


def _mapped(scores: np.ndarray, score_map: ScoreMap | None, axis: int = 1) -> np.ndarray:
    """Class scores (C along ``axis``) -> the score map's K classes' (unchanged without one)."""
    return scores if score_map is None else score_map.reduce(scores, axis)


def _best_class(
    scores: np.ndarray, conf_threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best class per row of (N, C) scores; returns (kept row indices, their score, their class)."""
    if scores.shape[1] == 1:
        cls = np.zeros(len(scores), np.int64)
        best = scores[:, 0]
    else:
        cls = scores.argmax(1)
        best = scores[np.arange(len(scores)), cls]
    keep = np.flatnonzero(best > conf_threshold)
    return keep, best[keep].astype(np.float32), cls[keep]


def decode_yolov5(
    out: np.ndarray, num_classes: int, conf_threshold: float, score_map: ScoreMap | None = None
) -> Candidates:
    """YOLOv5 (N, 5 + C [+ nm]) -> candidates; columns after the classes are mask coefficients."""
    rows = np.flatnonzero(out[:, 4] > conf_threshold)  # obj * cls <= obj: a cheap pre-filter
    return _yolov5_rows(out, rows, num_classes, conf_threshold, score_map)


def decode_yolov5_batch(
    out: np.ndarray, num_classes: int, conf_threshold: float, score_map: ScoreMap | None = None
):
    """YOLOv5 (B, N, 5 + C [+ nm]) -> B candidates: the objectness pre-filter over the whole
    batch in one pass, then :func:`decode_yolov5`'s selection per image (the same values)."""
    above = out[:, :, 4] > conf_threshold  # (B, N)
    return [
        _yolov5_rows(out[b], np.flatnonzero(above[b]), num_classes, conf_threshold, score_map)
        for b in range(len(out))
    ]


def _yolov5_rows(
    out: np.ndarray,
    rows: np.ndarray,
    num_classes: int,
    conf_threshold: float,
    score_map: ScoreMap | None = None,
) -> Candidates:
    """Candidates from the rows ``rows`` of one image's (N, 5 + C [+ nm]) YOLOv5 output."""
    sub = out[rows]
    scores = _mapped(sub[:, 5 : 5 + num_classes], score_map) * sub[:, 4:5]  # mapped <= 1: obj
    keep, score, cls = _best_class(scores, conf_threshold)
    sub = sub[keep]
    coeffs = sub[:, 5 + num_classes :] if out.shape[1] > 5 + num_classes else None
    return Candidates(
        xywh_to_xyxy(sub[:, :4]), score, cls, None if coeffs is None else coeffs.astype(np.float32)
    )


def decode_yolov8(
    out: np.ndarray, num_classes: int, conf_threshold: float, score_map: ScoreMap | None = None
) -> Candidates:
    """YOLOv8 / YOLO11 (4 + C [+ nm], N) -> candidates; rows after the classes are mask coeffs."""
    best = _mapped(out[4 : 4 + num_classes], score_map, axis=0).max(0)
    cols = np.flatnonzero(best > conf_threshold)
    return _yolov8_columns(out, cols, num_classes, conf_threshold, score_map)


def decode_yolov8_batch(
    out: np.ndarray, num_classes: int, conf_threshold: float, score_map: ScoreMap | None = None
):
    """YOLOv8 (B, 4 + C [+ nm], N) -> B candidates: the best-class pre-filter over the whole
    batch in one pass, then :func:`decode_yolov8`'s selection per image (the same values)."""
    best = _mapped(out[:, 4 : 4 + num_classes], score_map, axis=1).max(1)  # (B, N)
    above = best > conf_threshold
    return [
        _yolov8_columns(out[b], np.flatnonzero(above[b]), num_classes, conf_threshold, score_map)
        for b in range(len(out))
    ]


def _yolov8_columns(
    out: np.ndarray,
    cols: np.ndarray,
    num_classes: int,
    conf_threshold: float,
    score_map: ScoreMap | None = None,
) -> Candidates:
    """Candidates from the columns ``cols`` of one image's (4 + C [+ nm], N) YOLOv8 output."""
    sub = out[:, cols].T  # (M, 4 + C [+ nm])
    keep, score, cls = _best_class(_mapped(sub[:, 4 : 4 + num_classes], score_map), conf_threshold)
    sub = sub[keep]
    coeffs = sub[:, 4 + num_classes :] if out.shape[0] > 4 + num_classes else None
    return Candidates(
        xywh_to_xyxy(sub[:, :4]), score, cls, None if coeffs is None else coeffs.astype(np.float32)
    )


def decode_yolox(
    out: np.ndarray,
    num_classes: int,
    conf_threshold: float,
    input_hw: tuple[int, int],
    strides=STRIDES,
    score_map: ScoreMap | None = None,
) -> Candidates:
    """YOLOX raw (N, 5 + C): cx = (tx + gx) * s, w = exp(tw) * s; score = obj * cls."""
    obj = out[:, 4]
    rows = np.flatnonzero(obj > conf_threshold)
    sub = out[rows]
    scores = _mapped(sub[:, 5 : 5 + num_classes], score_map) * sub[:, 4:5]
    keep, score, cls = _best_class(scores, conf_threshold)
    rows, sub = rows[keep], sub[keep]
    cells, svec = grid_cells(input_hw, strides)
    s = svec[rows, None]
    xy = (sub[:, 0:2] + cells[rows]) * s
    wh = np.exp(np.minimum(sub[:, 2:4], 20.0)) * s  # clamp: exp overflow on garbage logits
    return Candidates(xywh_to_xyxy(np.concatenate([xy, wh], 1)), score, cls)


def decode_nanodet(
    cls_preds: list[np.ndarray],
    dis_preds: list[np.ndarray],
    conf_threshold: float,
    input_hw: tuple[int, int],
    strides=STRIDES,
    score_map: ScoreMap | None = None,
) -> Candidates:
    """NanoDet per-stride (N_s, C) scores and (N_s, 4 * (R + 1)) distance logits -> candidates.

    Distance per side = stride * E[bin] under a softmax over the R + 1 bins; anchor centres at
    ``(gx * s + (s - 1) / 2, gy * s + (s - 1) / 2)``.
    """
    h, w = input_hw
    boxes, scores, classes = [], [], []
    for s, cls_p, dis_p in zip(strides, cls_preds, dis_preds, strict=True):
        keep, score, cls = _best_class(_mapped(cls_p, score_map), conf_threshold)
        if not len(keep):
            continue
        gw = -(-w // s)
        gy, gx = np.divmod(keep, gw)
        centre = np.stack([gx * s + 0.5 * (s - 1), gy * s + 0.5 * (s - 1)], 1).astype(np.float32)
        logits = dis_p[keep].reshape(len(keep), 4, -1).astype(np.float32)
        logits = logits - logits.max(2, keepdims=True)
        p = np.exp(logits)
        dist = (p @ np.arange(p.shape[2], dtype=np.float32)) / p.sum(2) * s  # (M, 4) l, t, r, b
        boxes.append(np.concatenate([centre - dist[:, :2], centre + dist[:, 2:]], 1))
        scores.append(score)
        classes.append(cls)
    if not boxes:
        return Candidates(
            np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)
        )
    return Candidates(np.concatenate(boxes), np.concatenate(scores), np.concatenate(classes))


def decode_end2end(
    out: np.ndarray, num_classes: int, conf_threshold: float, score_map: ScoreMap | None = None
) -> Candidates:
    """NMS-free (K, 6) x1, y1, x2, y2 (input pixels), score, class -> candidates above threshold.

    Rows whose class is not in [0, num_classes) (padding of some exports) are dropped. Such a
    model chose each box's one class itself, so a ``score_map`` can only rename it (boxes of
    unmapped classes dropped).
    """
    cls = out[:, 5].round()
    keep = np.flatnonzero((out[:, 4] > conf_threshold) & (cls >= 0) & (cls < num_classes))
    sub = out[keep].astype(np.float32, copy=False)
    ids = cls[keep].astype(np.int64)
    if score_map is not None:
        mapped = score_map.classes(ids).astype(np.int64)
        sub, ids = sub[mapped >= 0], mapped[mapped >= 0]
    return Candidates(sub[:, :4].copy(), sub[:, 4].copy(), ids)


def nms(
    xyxy: np.ndarray, score: np.ndarray, iou_threshold: float, max_det: int | None = None
) -> np.ndarray:
    """Greedy NMS: indices of kept boxes, best score first; a box is dropped when its IoU with a
    kept, higher-scoring box is above ``iou_threshold``. Stops after ``max_det`` kept boxes.

    The boxes, sorted by score, are taken in blocks of :data:`NMS_BLOCK`: a block's boxes
    that a box kept from an earlier block overlaps are dropped in one (kept x block) IoU
    array, then the block's own (block x block) IoUs settle the rest in a loop over its boxes
    that only reads and masks rows. The same boxes as one vectorised IoU pass per kept box
    (the IoUs are the same float32 operations), 2-10x faster: for the 58 candidates of the TUM
    frame (12 kept) 58 against 141-172 us CPU, and from 8 to 2000 random boxes 34-440
    against 80-3000 us, measured on this machine at load 20-30. (A blocked Cluster-NMS variant
    was measured slower on real YOLOX / NanoDet outputs at thresholds 0.25 to 0.001.)
    """
    order = np.argsort(-score, kind="stable")
    boxes = np.empty((len(order), 5), np.float32)  # x1, y1, x2, y2, area, best score first
    boxes[:, :4] = xyxy[order]
    boxes[:, 4] = np.maximum(boxes[:, 2] - boxes[:, 0], 0) * np.maximum(
        boxes[:, 3] - boxes[:, 1], 0
    )
    limit = len(order) if max_det is None else max_det
    keep: list[int] = []  # positions in ``boxes``
    for start in range(0, len(order), NMS_BLOCK):
        block = boxes[start : start + NMS_BLOCK]
        if keep:
            alive = (_iou(boxes[keep], block) <= iou_threshold).all(0)
        else:
            alive = np.ones(len(block), bool)
        spares = _iou(block, block) <= iou_threshold  # a NaN IoU drops, as it did
        for i in np.flatnonzero(alive).tolist():
            if alive[i]:
                keep.append(start + i)
                if len(keep) >= limit:
                    return order[keep]
                alive[i + 1 :] &= spares[i, i + 1 :]
    return order[keep] if keep else np.zeros(0, np.int64)


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) IoU of (A, 5) and (B, 5) boxes given as x1, y1, x2, y2, area (float32)."""
    # np.maximum(., 0), not np.clip: the same values, without clip's Python layers
    iw = np.maximum(np.minimum(a[:, None, 2], b[:, 2]) - np.maximum(a[:, None, 0], b[:, 0]), 0)
    ih = np.maximum(np.minimum(a[:, None, 3], b[:, 3]) - np.maximum(a[:, None, 1], b[:, 1]), 0)
    inter = iw * ih
    return inter / np.maximum(a[:, None, 4] + b[:, 4] - inter, 1e-9)


def batched_nms(
    xyxy: np.ndarray,
    score: np.ndarray,
    class_id: np.ndarray,
    iou_threshold: float,
    max_det: int | None = None,
) -> np.ndarray:
    """Class-aware NMS: boxes of different classes never suppress each other.

    Uses the offset trick: each class's boxes are shifted by ``class_id * (max coordinate + 1)``
    so that boxes of different classes cannot overlap, then one NMS runs over all of them.
    """
    if len(score) == 0:
        return np.zeros(0, np.int64)
    offset = class_id.astype(np.float32)[:, None] * (float(np.abs(xyxy).max()) + 1.0)
    return nms(xyxy + offset, score, iou_threshold, max_det)


def select(
    c: Candidates,
    iou_threshold: float,
    max_det: int,
    max_nms: int = MAX_NMS,
    nms: bool = True,
    agnostic: bool = False,
) -> Candidates:
    """Class-aware NMS over candidates (unless ``nms`` is false), keeping the best ``max_det``.

    ``agnostic``: boxes of different classes suppress each other too, so that one object seen
    as two classes (a bottle scored both plastic and glass) is one detection, as a robot that
    picks objects up needs."""
    if not nms:
        return c.take(np.argsort(-c.score, kind="stable")[:max_det])
    if len(c) > max_nms:
        c = c.take(np.argsort(-c.score, kind="stable")[:max_nms])
    cls = np.zeros_like(c.class_id) if agnostic else c.class_id
    return c.take(batched_nms(c.xyxy, c.score, cls, iou_threshold, max_det))


def masks_from_protos(
    coeffs: np.ndarray, protos: np.ndarray, xyxy_input: np.ndarray, tf: Transform
) -> np.ndarray:
    """Instance masks in original-image pixels from YOLOv8-seg prototypes.

    Args:
        coeffs: (N, nm) mask coefficients.
        protos: (nm, mh, mw) prototypes over the network input (mh = input_h / 4 for Ultralytics).
        xyxy_input: (N, 4) boxes in network-input pixels (to crop each mask to its box).
        tf: the pre-processing transform (to cut the padding and scale to the original size).

    Returns:
        (N, H, W) bool: ``sigmoid(coeffs @ protos) > 0.5`` upsampled bilinearly to the original
        image and cropped to the box.
    """
    h0, w0 = tf.orig_hw
    n = len(coeffs)
    if n == 0:
        return np.zeros((0, h0, w0), bool)
    nm, mh, mw = protos.shape
    logits = (coeffs.astype(np.float32) @ protos.reshape(nm, -1).astype(np.float32)).reshape(
        n, mh, mw
    )
    # The image's region in proto pixels, then resize that region to the original size.
    ih, iw = tf.input_hw
    fx, fy = mw / iw, mh / ih
    cx1, cy1, cx2, cy2 = tf.content_box()
    # Keep logits (not probabilities) through the resize: sigmoid(x) > 0.5 <=> x > 0.
    src = logits.transpose(1, 2, 0)  # (mh, mw, n): cv2 resizes up to 512 channels at once
    m = np.concatenate(
        [
            _warp_region(src[:, :, i : i + 512], (cx1 * fx, cy1 * fy, cx2 * fx, cy2 * fy), (h0, w0))
            for i in range(0, n, 512)
        ],
        axis=2,
    )
    masks = (m > 0).transpose(2, 0, 1)
    # Crop to the box, in original pixels: keep pixels whose centre lies inside it.
    box = tf.boxes_to_original(xyxy_input)
    lo = np.ceil(box[:, :2] - 0.5).astype(np.int64)
    hi = np.ceil(box[:, 2:] - 0.5).astype(np.int64)
    out = np.zeros(masks.shape, bool)
    for i in range(n):
        (x1, y1), (x2, y2) = lo[i], hi[i]
        out[i, y1:y2, x1:x2] = masks[i, y1:y2, x1:x2]
    return out


def _warp_region(src: np.ndarray, region, out_hw: tuple[int, int]) -> np.ndarray:
    """Resample sub-pixel ``region`` (x1, y1, x2, y2) of (h, w, k) ``src`` to (H, W, k), bilinear.

    Pixel centres map onto pixel centres, as a resize of the cropped region would.
    """
    x1, y1, x2, y2 = region
    h0, w0 = out_hw
    ax, ay = (x2 - x1) / w0, (y2 - y1) / h0
    M = np.array([[ax, 0, x1 + 0.5 * ax - 0.5], [0, ay, y1 + 0.5 * ay - 0.5]], np.float32)
    import cv2  # here, not at the top: see the package's docstring

    out = cv2.warpAffine(
        np.ascontiguousarray(src),
        M,
        (w0, h0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(h0, w0, -1)


def to_detections(
    c: Candidates, tf: Transform, names: tuple[str, ...], protos: np.ndarray | None = None
) -> Detections:
    """Kept candidates -> :class:`Detections` in original pixels (clipped; empty boxes dropped)."""
    xyxy = tf.boxes_to_original(c.xyxy)
    ok = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
    masks = None
    if protos is not None and c.coeffs is not None:
        masks = masks_from_protos(c.coeffs[ok], protos, c.xyxy[ok], tf)
    return Detections(xyxy[ok], c.score[ok], c.class_id[ok], names, masks)
