"""The worst objects of each real data set, each with a picture of what its depth rests on.

Issue 22 asks that no real frame gets a depth from the ground in front of an object or a wall
behind it. A median error cannot show that; the worst objects can. For each real data set
(KITTI at 16 and 64 beams, the ACFR chessboards, the litter frame) the part that reads it
hands :func:`worst_part` its objects; the :data:`WORST` with the largest |error| (an object
without a depth first) become one table and one figure: per object a crop of the image around
its box, the depth pixels of the region the default's first reading read, green where the
estimate kept them and red where it dropped them (the ground, the clutter, the wall behind:
:func:`~wastedepth.estimate.kept_points`), the other depth pixels of the crop grey.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate import estimate_depths, kept_points
from wastedepth.estimate.regions import Pixels
from wastedepth.eval.results import Results
from wastedepth.types import FusedDepth

WORST = 5
MARGIN = 0.4  # of the box's size, shown around it
TILE_H = 240  # pixels of a crop on the page
MAX_W = 480
KEPT, DROPPED, OTHER = (60, 210, 60), (40, 40, 230), (150, 150, 150)  # BGR
FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Frame:
    """One real frame's objects, as a part read them: what :func:`worst_part` ranks and draws.

    Attributes:
        name: the frame; rgb: (H, W, 3) uint8 its image (None: drawn on black).
        fused: its fused depth (with the scan's ground); camera: the image's intrinsics.
        boxes: the objects as the part's estimator read them: :class:`Detections` (whose
            class names the size rule reads) or (N, 4) xyxy; labels: (N,) names for the page.
        true_m: (N,) the reference depth of each object.
    """

    name: str
    rgb: np.ndarray | None
    fused: FusedDepth
    camera: CameraIntrinsics
    boxes: object
    labels: Sequence[str]
    true_m: np.ndarray
    objects: Sequence[int] | None = None  # the objects' ids in their data set (None: 0..N-1)


def worst_part(
    res: Results, dataset: str, frames: Sequence[Frame], method: str, *, shrink: float = 0.4
) -> None:
    """Add the ``worst_<dataset>`` table and figure: the :data:`WORST` objects of ``frames``
    with the largest |``method`` - reference| (``shrink`` the box shrink read)."""
    cands = []
    for fr in frames:
        est = estimate_depths(fr.fused, fr.boxes, fr.camera, method=method, shrink=shrink)
        for k in range(len(fr.true_m)):
            z = float(est.depth_m[k]) if est.valid[k] else float("nan")
            err = z - float(fr.true_m[k])
            cands.append((math.inf if not np.isfinite(err) else abs(err), fr, k, z, est))
    cands.sort(key=lambda c: -c[0])
    rows, tiles = [], []
    for _, fr, k, z, est in cands[:WORST]:
        kept = kept_points(fr.fused, fr.boxes, fr.camera, method=method, shrink=shrink)[k]
        n_kept = int(kept[1].sum()) if kept else 0
        n_read = len(kept[1]) if kept else 0
        obj = k if fr.objects is None else fr.objects[k]
        rows.append(
            {
                "dataset": dataset,
                "frame": fr.name,
                "object": obj,
                "class": fr.labels[k],
                "true_m": float(fr.true_m[k]),
                "est_m": z,
                "err_m": z - float(fr.true_m[k]),
                "occluded": float(est.occluded[k]),
                "points_read": n_read,
                "points_kept": n_kept,
            }
        )
        err = z - float(fr.true_m[k])
        text = f"{fr.name} #{obj} {fr.labels[k]}: ref {fr.true_m[k]:.2f} m, " + (
            f"est {z:.2f} m ({err:+.2f})" if np.isfinite(z) else "no depth"
        )
        xyxy = np.asarray(getattr(fr.boxes, "xyxy", fr.boxes), np.float64).reshape(-1, 4)[k]
        tiles.append(object_tile(fr.rgb, fr.fused.depth_m, xyxy, kept, text))
    res.table(f"worst_{dataset}", rows)
    if tiles:
        res.figure(f"worst_{dataset}", grid(tiles))


def object_tile(
    rgb: np.ndarray | None,
    depth_m: np.ndarray,
    box: np.ndarray,
    kept: tuple[Pixels, np.ndarray] | None,
    caption: str,
) -> np.ndarray:
    """(h, w, 3) BGR: the image around ``box`` (4,) xyxy, its depth pixels drawn as dots (the
    region's kept green, dropped red, the rest grey), the box white, ``caption`` above."""
    H, W = depth_m.shape
    x0, y0, x1, y1 = (float(v) for v in box)
    mx, my = max(MARGIN * (x1 - x0), 12.0), max(MARGIN * (y1 - y0), 12.0)
    cx0, cy0 = (
        int(np.clip(math.floor(x0 - mx), 0, W - 1)),
        int(np.clip(math.floor(y0 - my), 0, H - 1)),
    )
    cx1, cy1 = (
        int(np.clip(math.ceil(x1 + mx), cx0 + 1, W)),
        int(np.clip(math.ceil(y1 + my), cy0 + 1, H)),
    )
    if rgb is None:
        crop = np.zeros((cy1 - cy0, cx1 - cx0, 3), np.uint8)
    else:
        crop = (cv2.cvtColor(rgb[cy0:cy1, cx0:cx1], cv2.COLOR_RGB2BGR) * 0.75).astype(np.uint8)
    s = min(TILE_H / crop.shape[0], MAX_W / crop.shape[1])
    img = cv2.resize(crop, (max(1, round(crop.shape[1] * s)), max(1, round(crop.shape[0] * s))))
    r = max(1, round(min(s, 6.0) * 0.5))
    at = lambda x, y: (int((x - cx0 + 0.5) * s), int((y - cy0 + 0.5) * s))  # noqa: E731
    ys, xs = np.nonzero(depth_m[cy0:cy1, cx0:cx1] > 0)
    read = np.zeros((cy1 - cy0, cx1 - cx0), bool)
    if kept is not None:
        pxs, pys = kept[0].coords()
        inside = (pxs >= cx0) & (pxs < cx1) & (pys >= cy0) & (pys < cy1)
        read[pys[inside] - cy0, pxs[inside] - cx0] = True
    for x, y in zip(xs + cx0, ys + cy0, strict=True):
        if not read[y - cy0, x - cx0]:
            cv2.circle(img, at(x, y), r, OTHER, -1)
    if kept is not None:
        pxs, pys = kept[0].coords()
        for x, y, k in zip(pxs, pys, kept[1], strict=True):
            if cx0 <= x < cx1 and cy0 <= y < cy1:
                cv2.circle(img, at(x, y), r, KEPT if k else DROPPED, -1)
    cv2.rectangle(img, at(x0 - 0.5, y0 - 0.5), at(x1 - 0.5, y1 - 0.5), (255, 255, 255), 1)
    return _captioned(img, caption)


def _captioned(img: np.ndarray, text: str, scale: float = 0.42) -> np.ndarray:
    """``img`` under a white strip holding ``text`` (wrapped to the image's width)."""
    words, lines = text.split(), [""]
    for w in words:
        trial = f"{lines[-1]} {w}".strip()
        if lines[-1] and cv2.getTextSize(trial, FONT, scale, 1)[0][0] > img.shape[1] - 6:
            lines.append(w)
        else:
            lines[-1] = trial
    lh = cv2.getTextSize("Ag", FONT, scale, 1)[0][1] + 6
    bar = np.full((lh * len(lines) + 4, img.shape[1], 3), 255, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(bar, line, (3, lh * (k + 1) - 2), FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, img], axis=0)


def grid(tiles: Sequence[np.ndarray], gap: int = 6) -> np.ndarray:
    """Tiles side by side, top-aligned on a white sheet, ``gap`` pixels apart."""
    h = max(t.shape[0] for t in tiles)
    cols = []
    for k, t in enumerate(tiles):
        pad = np.full((h - t.shape[0], t.shape[1], 3), 255, np.uint8)
        cols.append(np.concatenate([t, pad], axis=0))
        if k < len(tiles) - 1:
            cols.append(np.full((h, gap, 3), 255, np.uint8))
    return np.concatenate(cols, axis=1)
