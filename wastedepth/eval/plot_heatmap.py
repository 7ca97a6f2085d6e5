"""Heatmap grids (the paper's Fig. 6): panels of per-object values on one shared colour scale."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from wastedepth.eval.plot_draw import AXIS, BLACK, FONT, WHITE, nice_ticks, put_text, put_vtext

# "Blues" end points (BGR): light = worse, dark = better, as the paper's Fig. 6.
_BLUES = np.array(
    [
        [255, 251, 247],
        [247, 235, 222],
        [225, 219, 198],
        [225, 202, 158],
        [214, 174, 107],
        [198, 146, 66],
        [181, 113, 33],
        [156, 81, 8],
        [107, 48, 8],
    ],
    dtype=np.float64,
)


def blues(t: np.ndarray) -> np.ndarray:
    """Map t in [0, 1] (0 = best) to BGR (..., 3) uint8: dark blue for 0, near white for 1."""
    t = np.clip(np.asarray(t, float), 0.0, 1.0)
    pos = (1.0 - t) * (len(_BLUES) - 1)
    i = np.clip(np.floor(pos).astype(int), 0, len(_BLUES) - 2)
    f = (pos - i)[..., None]
    return ((1 - f) * _BLUES[i] + f * _BLUES[i + 1]).astype(np.uint8)


@dataclass
class Panel:
    """One heatmap of a grid: rows x columns of values (NaN = no data, drawn grey)."""

    title: str
    values: np.ndarray
    row_labels: Sequence[str]
    col_labels: Sequence[str]


def heatmap_grid(
    panels: Sequence[Panel],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    value_label: str,
    vmax: float | None = None,
    cols: int = 2,
    cell: tuple[int, int] = (44, 22),
    scale: float = 1000.0,
    fmt: str = "{:.0f}",
) -> np.ndarray:
    """Heatmaps side by side on one shared colour scale (darker = smaller = better).

    Each cell is annotated with ``fmt.format(value * scale)`` (by default metres shown as mm).
    The colour scale runs from 0 to ``vmax`` (default: the 95th percentile of all values, so one
    outlier does not wash out the rest; larger values saturate to the lightest colour).
    """
    allv = np.concatenate([np.asarray(p.values, float).ravel() for p in panels])
    fin = allv[np.isfinite(allv)]
    if vmax is None:
        vmax = float(np.percentile(fin, 95)) if fin.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    cw, ch = cell
    nr = max(len(p.row_labels) for p in panels)
    nc = max(len(p.col_labels) for p in panels)
    lab_w = max(cv2.getTextSize(s, FONT, 0.4, 1)[0][0] for p in panels for s in p.row_labels) + 10
    pw, ph = lab_w + nc * cw + 16, nc and (nr * ch + 64)
    rows = math.ceil(len(panels) / cols)
    cb_w = 90
    W, H = 30 + cols * pw + cb_w, 40 + rows * ph + 34
    img = np.full((H, W, 3), 255, np.uint8)
    put_text(img, title, (W // 2, 10), scale=0.6, anchor="ct")
    for k, p in enumerate(panels):
        ox, oy = 30 + (k % cols) * pw, 40 + (k // cols) * ph
        v = np.asarray(p.values, float)
        put_text(img, p.title, (ox + lab_w + nc * cw // 2, oy), scale=0.5, anchor="ct")
        gy = oy + 22
        for i, rl in enumerate(p.row_labels):
            put_text(img, rl, (ox + lab_w - 6, gy + i * ch + ch // 2), scale=0.4, anchor="rm")
            for j in range(len(p.col_labels)):
                x, y = ox + lab_w + j * cw, gy + i * ch
                val = v[i, j] if i < v.shape[0] and j < v.shape[1] else np.nan
                if np.isfinite(val):
                    color = tuple(int(c) for c in blues(np.array(val / vmax)))
                    cv2.rectangle(img, (x, y), (x + cw - 1, y + ch - 1), color, -1)
                    dark = val / vmax < 0.55
                    put_text(
                        img,
                        fmt.format(val * scale),
                        (x + cw // 2, y + ch // 2),
                        scale=0.36,
                        color=WHITE if dark else BLACK,
                        anchor="cm",
                    )
                else:
                    cv2.rectangle(img, (x, y), (x + cw - 1, y + ch - 1), (200, 200, 200), -1)
                    put_text(img, "-", (x + cw // 2, y + ch // 2), scale=0.36, anchor="cm")
        by = gy + len(p.row_labels) * ch
        for j, cl in enumerate(p.col_labels):
            put_text(img, cl, (ox + lab_w + j * cw + cw // 2, by + 4), scale=0.38, anchor="ct")
        put_text(img, xlabel, (ox + lab_w + nc * cw // 2, by + 22), scale=0.42, anchor="ct")
    put_vtext(img, ylabel, (12, 40 + rows * ph // 2), scale=0.45)
    # colour bar
    bx, by0, by1 = W - cb_w + 14, 60, min(H - 50, 60 + 220)
    for y in range(by0, by1):
        t = (y - by0) / max(by1 - by0 - 1, 1)
        cv2.line(img, (bx, y), (bx + 16, y), tuple(int(c) for c in blues(np.array(1 - t))), 1)
    cv2.rectangle(img, (bx, by0), (bx + 16, by1), AXIS, 1)
    for t in nice_ticks(0, vmax, 4):
        if t <= vmax + 1e-12:
            y = int(by1 - t / vmax * (by1 - by0))
            cv2.line(img, (bx + 16, y), (bx + 20, y), AXIS, 1)
            put_text(img, fmt.format(t * scale), (bx + 23, y), scale=0.38, anchor="lm")
    put_text(img, value_label, (bx - 8, by0 - 10), scale=0.4, anchor="lb")
    return img
