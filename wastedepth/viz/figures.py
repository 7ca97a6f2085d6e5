"""Annotated frames for the results page, in the manner of the paper's figures.

- :func:`annotate` (paper Fig. 5, 8, 10): the RGB image with each object's box, its estimated
  depth and, where a ground truth exists, the error;
  (paper Fig. 2, the depth of each sensor and the fused image by source, is
  :func:`wastedepth.eval.plots.sources_figure`);
- :func:`overlay_depth` (paper Fig. 1): projected (densified) LiDAR points over the image.

All inputs are RGB uint8 (as the library passes images); outputs are BGR uint8 for cv2.imwrite.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from wastedepth.viz.draw import colorize, label_origin

FONT = cv2.FONT_HERSHEY_SIMPLEX


def spread_points(depth_m: np.ndarray, size: int) -> np.ndarray:
    """Non-zero pixels grown to ``size`` x ``size`` squares; the nearest wins where they meet."""
    d = np.where(np.asarray(depth_m) > 0, depth_m, np.inf).astype(np.float32)
    d = cv2.erode(d, np.ones((size, size), np.uint8))  # a minimum filter
    d[~np.isfinite(d)] = 0.0
    return d


def _label(
    img: np.ndarray, text: str, x: int, y: int, color, scale: float = 0.45, placed=None, box=None
) -> None:
    """A filled label box with ``text``, bottom-left corner at (x, y), kept inside the image;
    with ``placed`` and ``box``, moved off the labels placed before (``viz.label_origin``)."""
    (w, h), base = cv2.getTextSize(text, FONT, scale, 1)
    H, W = img.shape[:2]
    if placed is not None and box is not None:
        x, y = label_origin(placed, (w + 4, h + base + 2), box, img.shape)
    x = int(np.clip(x, 0, max(W - w - 4, 0)))
    y = int(np.clip(y, h + 4, H - 1))
    cv2.rectangle(img, (x, y - h - 4), (x + w + 4, y + base - 2), color, -1)
    lum = 0.114 * color[0] + 0.587 * color[1] + 0.299 * color[2]
    cv2.putText(
        img,
        text,
        (x + 2, y - 2),
        FONT,
        scale,
        (0, 0, 0) if lum > 140 else (255, 255, 255),
        1,
        cv2.LINE_AA,
    )


def annotate(
    rgb: np.ndarray,
    boxes: np.ndarray,
    labels: Sequence[str],
    est_m: Sequence[float],
    true_m: Sequence[float] | None = None,
    *,
    regions: np.ndarray | None = None,
    title: str | None = None,
    scale: float = 0.45,
) -> np.ndarray:
    """Boxes labelled "class  z=1.23 m  err=+12 mm" (green <= 5 cm, orange <= 20 cm, red beyond).

    Args:
        rgb: (H, W, 3) uint8 RGB image.
        boxes: (N, 4) xyxy pixels.
        labels: class name per box.
        est_m: estimated depth per box (NaN = no depth, shown as "no depth").
        true_m: ground-truth depth per box, or None.
        regions: (N, 4) the pixel regions the estimator used (shrunk boxes), drawn dashed-thin.
    """
    img = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    tags = []
    for i, b in enumerate(np.asarray(boxes, float).reshape(-1, 4)):
        e = float(est_m[i])
        t = None if true_m is None else float(true_m[i])
        if not np.isfinite(e):
            color, text = (128, 128, 128), f"{labels[i]} no depth"
        else:
            text = f"{labels[i]} {e:.2f} m"
            color = (255, 200, 0)
            if t is not None and np.isfinite(t):
                err = e - t
                text += f" err {err * 1000:+.0f} mm" if abs(err) < 1 else f" err {err:+.2f} m"
                color = (
                    (60, 200, 60)
                    if abs(err) <= 0.05
                    else (0, 165, 255)
                    if abs(err) <= 0.2
                    else (40, 40, 230)
                )
        x1, y1, x2, y2 = (int(round(v)) for v in b)
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), color, 2)
        if regions is not None:
            r = regions[i]
            cv2.rectangle(img, (int(r[0]), int(r[1])), (int(r[2]) - 1, int(r[3]) - 1), color, 1)
        tags.append((text, x1, y1 - 2, color, (x1, y1, x2, y2)))
    placed: list = []
    for text, x, y, color, box in tags:  # after every box, so that no box line crosses a label
        _label(img, text, x, y, color, scale, placed, box)
    if title:
        _label(img, title, 4, 22, (255, 255, 255), 0.55)
    return img


def overlay_depth(
    rgb: np.ndarray, depth_m: np.ndarray, max_m: float, *, radius: int = 1, dim: float = 0.6
) -> np.ndarray:
    """The (dimmed) image with every non-zero depth pixel drawn in its depth colour (BGR): the
    colours of :func:`wastedepth.viz.draw.colorize` (near = red ... far = blue), as everywhere."""
    img = (cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR) * dim).astype(np.uint8)
    col = colorize(np.asarray(depth_m, np.float32), 0.0, max_m)[..., ::-1]  # the one depth map
    m = np.asarray(depth_m) > 0
    if radius > 1:  # sparse beams stay visible at page size (the nearest depth wins)
        d = spread_points(depth_m, radius)
        m = d > 0
        col = colorize(d, 0.0, max_m)[..., ::-1]
    img[m] = col[m]
    return img


def stack(images: Sequence[np.ndarray], width: int | None = None, gap: int = 4) -> np.ndarray:
    """Images one above the other, resized to a common width, white gaps between."""
    width = width or max(i.shape[1] for i in images)
    out = []
    for k, im in enumerate(images):
        h = int(round(im.shape[0] * width / im.shape[1]))
        out.append(cv2.resize(im, (width, h), interpolation=cv2.INTER_AREA))
        if k < len(images) - 1:
            out.append(np.full((gap, width, 3), 255, np.uint8))
    return np.concatenate(out, axis=0)
