"""Training loss: task-aligned assignment (a lite TAL, as in TOOD / YOLOv8) + BCE + GIoU.

Assignment, per image and ground-truth box g:

1. candidates: cells whose centre lies inside g, or within ``radius`` strides of g's centre on
   either axis (so a 6 px wide can still gets cells at stride 8 and above);
2. alignment ``t = score^alpha * IoU^beta`` between each candidate's predicted box and class score
   for g's class; the ``topk`` best candidates become positives of g;
3. a cell claimed by several boxes keeps the one it overlaps most;
4. class targets are soft: ``t`` rescaled so that g's best cell gets g's best IoU (quality-aware
   scores, which is what ranks detections well for AP).

Loss = ``w_cls`` * BCE(logits, soft targets) + ``w_box`` * (1 - GIoU) weighted by the soft targets,
both normalised by the sum of the soft targets.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def box_iou_pairwise(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """IoU of xyxy boxes ``a`` (..., 4) and ``b`` (..., 4) with broadcasting; returns (...)."""
    lt = torch.maximum(a[..., :2], b[..., :2])
    rb = torch.minimum(a[..., 2:], b[..., 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[..., 2:] - a[..., :2]).clamp(min=0).prod(-1)
    area_b = (b[..., 2:] - b[..., :2]).clamp(min=0).prod(-1)
    return inter / (area_a + area_b - inter + eps)


def giou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Generalised IoU of xyxy boxes (N, 4) and (N, 4); returns (N,) in [-1, 1]."""
    inter = (
        (torch.minimum(a[..., 2:], b[..., 2:]) - torch.maximum(a[..., :2], b[..., :2]))
        .clamp(min=0)
        .prod(-1)
    )
    area_a = (a[..., 2:] - a[..., :2]).clamp(min=0).prod(-1)
    area_b = (b[..., 2:] - b[..., :2]).clamp(min=0).prod(-1)
    union = area_a + area_b - inter + eps
    hull = (
        (torch.maximum(a[..., 2:], b[..., 2:]) - torch.minimum(a[..., :2], b[..., :2]))
        .clamp(min=0)
        .prod(-1)
    )
    return inter / union - (hull - union) / (hull + eps)


def _centres(gt_boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, M, 1) x and y of the boxes' centres, pixels."""
    g = gt_boxes[:, :, None, :]  # (B, M, 1, 4)
    return (g[..., 0] + g[..., 2]) / 2, (g[..., 1] + g[..., 3]) / 2


def _candidates(
    points: torch.Tensor,
    stride: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_valid: torch.Tensor,
    radius: float,
) -> torch.Tensor:
    """(B, M, A) bool: cells whose centre lies inside a valid box, each box widened to at least
    ``radius`` strides either side of its centre (so a tiny object still gets cells)."""
    px, py = points[:, 0], points[:, 1]
    g = gt_boxes[:, :, None, :]  # (B, M, 1, 4)
    cx, cy = _centres(gt_boxes)
    hw = torch.maximum((g[..., 2] - g[..., 0]) / 2, radius * stride)
    hh = torch.maximum((g[..., 3] - g[..., 1]) / 2, radius * stride)
    return ((px - cx).abs() < hw) & ((py - cy).abs() < hh) & gt_valid[:, :, None]


def _nearest_cells(
    points: torch.Tensor, stride: torch.Tensor, gt_boxes: torch.Tensor, cand: torch.Tensor
) -> torch.Tensor:
    """(B, M, A) bool: each box's candidate cells nearest its centre (in strides), three per
    pyramid level: the positives of a box whose alignment is all zero."""
    px, py = points[:, 0], points[:, 1]
    cx, cy = _centres(gt_boxes)
    dist = ((px - cx) ** 2 + (py - cy) ** 2) / stride**2
    dist = dist.masked_fill(~cand, float("inf"))
    near = dist.topk(min(3 * len(torch.unique(stride)), cand.shape[-1]), dim=-1, largest=False)
    near_pos = torch.zeros_like(cand)
    near_pos.scatter_(-1, near.indices, True)
    return near_pos & cand


def _one_box_per_cell(pos: torch.Tensor, iou: torch.Tensor) -> torch.Tensor:
    """(B, M, A) ``pos`` with each cell claimed by several boxes left to the box of highest IoU."""
    multi = pos.sum(1) > 1  # (B, A)
    if not multi.any():
        return pos
    best = iou.masked_fill(~pos, -1).argmax(1)  # (B, A)
    one = F.one_hot(best, pos.shape[1]).transpose(1, 2).bool()
    return torch.where(multi[:, None, :], one & pos, pos)


@torch.no_grad()
def assign(
    scores: torch.Tensor,
    boxes: torch.Tensor,
    points: torch.Tensor,
    stride: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_labels: torch.Tensor,
    gt_valid: torch.Tensor,
    topk: int = 10,
    alpha: float = 0.5,
    beta: float = 6.0,
    radius: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Task-aligned assignment.

    Args:
        scores: (B, A, C) predicted class probabilities (detached).
        boxes: (B, A, 4) predicted xyxy, pixels (detached).
        points: (A, 2) cell centres, pixels; stride: (A,) their strides.
        gt_boxes: (B, M, 4) xyxy pixels; gt_labels: (B, M) long; gt_valid: (B, M) bool.

    Returns:
        fg: (B, A) bool positive cells; target_boxes (B, A, 4); target_scores (B, A, C).
    """
    b, a, c = scores.shape
    m = gt_boxes.shape[1]
    if m == 0:
        return (
            torch.zeros(b, a, dtype=torch.bool),
            torch.zeros(b, a, 4),
            torch.zeros(b, a, c),
        )
    cand = _candidates(points, stride, gt_boxes, gt_valid, radius)  # (B, M, A)

    iou = box_iou_pairwise(gt_boxes[:, :, None, :], boxes[:, None, :, :]).clamp(min=0)  # (B, M, A)
    lab = gt_labels.clamp(min=0)[:, :, None].expand(b, m, a)
    cls_score = scores.transpose(1, 2).gather(1, lab)  # (B, M, A)
    align = cls_score.pow(alpha) * iou.pow(beta) * cand
    k = min(topk, a)
    top = align.topk(k, dim=-1).indices  # (B, M, k)
    pos = torch.zeros_like(cand)
    pos.scatter_(-1, top, True)
    pos &= cand
    # A candidate with zero alignment (early training) still counts if it is among the top-k
    # by alignment *or* (tie-break) nearest cells: topk over all-zero picks arbitrary cells, so
    # fall back to the cells nearest the box centre for boxes whose alignment is all zero.
    dead = (align.amax(-1) <= 0) & gt_valid  # (B, M)
    if dead.any():
        pos = torch.where(dead[..., None], _nearest_cells(points, stride, gt_boxes, cand), pos)
    pos = _one_box_per_cell(pos, iou)
    fg = pos.any(1)  # (B, A)
    gt_idx = pos.float().argmax(1)  # (B, A)
    target_boxes = gt_boxes.gather(1, gt_idx[..., None].expand(b, a, 4))
    target_labels = gt_labels.gather(1, gt_idx).clamp(min=0)

    align = align * pos
    max_align = align.amax(-1, keepdim=True)  # (B, M, 1)
    max_iou = (iou * pos).amax(-1, keepdim=True)
    norm = (align * max_iou / (max_align + 1e-9)).amax(1)  # (B, A)
    # cells assigned through the nearest-cell fallback get their IoU as the target
    fallback = (pos & dead[..., None]).any(1)
    norm = torch.where(fallback, (iou * pos).amax(1), norm)
    target_scores = F.one_hot(target_labels, c).float() * (norm * fg)[..., None]
    return fg, target_boxes, target_scores


class DetectionLoss:
    """Callable computing the training loss from ``flatten``-ed outputs and padded targets."""

    def __init__(self, w_cls: float = 1.0, w_box: float = 5.0, topk: int = 10):
        self.w_cls, self.w_box, self.topk = w_cls, w_box, topk

    def __call__(
        self,
        cls_logits: torch.Tensor,
        boxes: torch.Tensor,
        points: torch.Tensor,
        stride: torch.Tensor,
        gt_boxes: torch.Tensor,
        gt_labels: torch.Tensor,
        gt_valid: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """cls_logits (B, A, C), boxes (B, A, 4) decoded xyxy pixels; returns (loss, parts)."""
        fg, t_boxes, t_scores = assign(
            cls_logits.detach().sigmoid(),
            boxes.detach(),
            points,
            stride,
            gt_boxes,
            gt_labels,
            gt_valid,
            topk=self.topk,
        )
        norm = t_scores.sum().clamp(min=1.0)
        l_cls = F.binary_cross_entropy_with_logits(cls_logits, t_scores, reduction="sum") / norm
        if fg.any():
            w = t_scores.sum(-1)[fg]
            l_box = ((1.0 - giou(boxes[fg], t_boxes[fg])) * w).sum() / norm
        else:
            l_box = boxes.sum() * 0.0
        loss = self.w_cls * l_cls + self.w_box * l_box
        return loss, {
            "cls": float(l_cls.detach()),
            "box": float(l_box.detach()),
            "pos": int(fg.sum()),
        }
