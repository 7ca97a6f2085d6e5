"""Drawing primitives of the evaluation's plots, on OpenCV and numpy.

Colours, text (anchored and rotated), lines (solid or dashed), a boxed legend, "nice" ticks
(1, 2, 2.5, 5 x 10^k) and the axes of a plotting frame; :func:`save_png` writes the result.
The figure kinds built on them are in :mod:`~wastedepth.eval.plots`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
GRID = (225, 225, 225)
AXIS = (60, 60, 60)
# Tableau-10 in BGR: distinguishable, colour-blind friendlier than pure RGB.
PALETTE = [
    (180, 119, 31),
    (14, 127, 255),
    (44, 160, 44),
    (40, 39, 214),
    (189, 103, 148),
    (75, 86, 140),
    (194, 119, 227),
    (127, 127, 127),
    (34, 189, 188),
    (207, 190, 23),
]


def save_png(img: np.ndarray, path: str | Path) -> Path:
    """Write ``img`` (BGR) as a compressed PNG, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {path}")
    return path


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """About ``n`` round tick values covering [lo, hi] (steps of 1, 2, 2.5 or 5 x 10^k).

    >>> nice_ticks(0.0, 0.9).tolist()
    [0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
    """
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw)
    start = math.floor(lo / step + 1e-9) * step
    stop = math.ceil(hi / step - 1e-9) * step
    return start + step * np.arange(int(round((stop - start) / step)) + 1)


def fmt_tick(v: float, step: float) -> str:
    """Tick label of ``v`` with as many decimals as the tick ``step`` needs (``0.25`` -> 2)."""
    if step >= 1 and abs(v - round(v)) < 1e-9:
        return f"{int(round(v))}"
    digits = max(0, -int(math.floor(math.log10(step) + 1e-9)))
    if abs(step * 10**digits - round(step * 10**digits)) > 1e-6:
        digits += 1
    return f"{v:.{digits}f}"


def put_text(img, s: str, org, scale=0.45, color=BLACK, thick=1, anchor="lb") -> None:
    """Draw ``s`` with its anchor point at ``org``: anchor = (l|c|r)(t|m|b)."""
    (w, h), base = cv2.getTextSize(s, FONT, scale, thick)
    x, y = org
    x -= {"l": 0, "c": w // 2, "r": w}[anchor[0]]
    y += {"t": h, "m": h // 2, "b": 0}[anchor[1]]
    cv2.putText(img, s, (int(x), int(y)), FONT, scale, color, thick, cv2.LINE_AA)


def put_vtext(img, s: str, center, scale=0.5, color=BLACK) -> None:
    """Draw ``s`` rotated 90 degrees counter-clockwise centred on ``center``."""
    (w, h), base = cv2.getTextSize(s, FONT, scale, 1)
    tile = np.full((h + base + 4, w + 4, 3), 255, np.uint8)
    cv2.putText(tile, s, (2, h + 2), FONT, scale, color, 1, cv2.LINE_AA)
    tile = cv2.rotate(tile, cv2.ROTATE_90_COUNTERCLOCKWISE)
    th, tw = tile.shape[:2]
    x0, y0 = int(center[0] - tw / 2), int(center[1] - th / 2)
    x0, y0 = max(x0, 0), max(y0, 0)
    region = img[y0 : y0 + th, x0 : x0 + tw]
    np.minimum(region, tile[: region.shape[0], : region.shape[1]], out=region)


def y_axis(
    ylim: tuple[float, float] | None,
    logy: bool,
    pos: np.ndarray,
    top: np.ndarray,
    *,
    headroom: float,
) -> tuple[tuple[float, float], np.ndarray]:
    """(ylim, y ticks) of a plot: ``ylim`` if given, else fitted to the data.

    A log axis spans whole decades from the smallest positive value ``pos`` to the largest
    ``top``; a linear one runs from 0 to ``top.max() * headroom`` and is then widened to its
    nice ticks.
    """
    if ylim is None:
        if logy:
            lo = 10 ** math.floor(math.log10(pos.min())) if pos.size else 1e-3
            hi = 10 ** math.ceil(math.log10(top.max())) if top.size else 1.0
            ylim = (lo, hi if hi > lo else lo * 10)
        else:
            ylim = (0.0, float(top.max()) * headroom if top.size and top.max() > 0 else 1.0)
    if logy:
        yt = 10.0 ** np.arange(round(math.log10(ylim[0])), round(math.log10(ylim[1])) + 1)
    else:
        yt = nice_ticks(*ylim)
        ylim = (float(yt[0]), float(yt[-1]))
    return ylim, yt


@dataclass
class PlotFrame:
    """Pixel box of the plotting area and the data limits it shows."""

    x0: int
    y0: int
    x1: int
    y1: int
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    logy: bool = False
    xt: np.ndarray = field(default_factory=lambda: np.zeros(0))
    yt: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def px(self, x: float) -> int:
        a, b = self.xlim
        return int(round(self.x0 + (x - a) / (b - a) * (self.x1 - self.x0)))

    def py(self, y: float) -> int:
        a, b = self.ylim
        if self.logy:
            y, a, b = (math.log10(max(v, 1e-12)) for v in (y, a, b))
        return int(round(self.y1 - (y - a) / (b - a) * (self.y1 - self.y0)))


def draw_axes(img, fr: PlotFrame, title: str, xlabel: str, ylabel: str, xticklabels=None) -> None:
    """Grid, frame, ticks and labels of ``fr`` and the title; ``xticklabels`` = (x, label) pairs
    replace the numeric x ticks (category axes)."""
    h, w = img.shape[:2]
    for v in fr.yt:
        cv2.line(img, (fr.x0, fr.py(v)), (fr.x1, fr.py(v)), GRID, 1, cv2.LINE_AA)
    cv2.rectangle(img, (fr.x0, fr.y0), (fr.x1, fr.y1), AXIS, 1)
    ystep = (fr.yt[1] - fr.yt[0]) if len(fr.yt) > 1 else 1.0
    for v in fr.yt:
        y = fr.py(v)
        cv2.line(img, (fr.x0 - 4, y), (fr.x0, y), AXIS, 1)
        label = f"{v:g}" if fr.logy else fmt_tick(v, ystep)
        put_text(img, label, (fr.x0 - 7, y), anchor="rm")
    if xticklabels is not None:
        for v, s in xticklabels:
            x = fr.px(v)
            cv2.line(img, (x, fr.y1), (x, fr.y1 + 4), AXIS, 1)
            put_text(img, s, (x, fr.y1 + 8), anchor="ct")
    else:
        xstep = (fr.xt[1] - fr.xt[0]) if len(fr.xt) > 1 else 1.0
        for v in fr.xt:
            x = fr.px(v)
            cv2.line(img, (x, fr.y1), (x, fr.y1 + 4), AXIS, 1)
            put_text(img, fmt_tick(v, xstep), (x, fr.y1 + 8), anchor="ct")
    put_text(img, title, (w // 2, 12), scale=0.6, thick=1, anchor="ct")
    put_text(img, xlabel, ((fr.x0 + fr.x1) // 2, h - 10), scale=0.5, anchor="cb")
    put_vtext(img, ylabel, (14, (fr.y0 + fr.y1) // 2))


def draw_legend(img, items: list[tuple[str, tuple, bool]], x1: int, y0: int) -> None:
    """A boxed legend with its top-right corner at (x1, y0); items = (label, colour, dashed)."""
    if not items:
        return
    wmax = max(cv2.getTextSize(s, FONT, 0.42, 1)[0][0] for s, _, _ in items)
    bw, bh = wmax + 44, 18 * len(items) + 8
    x0 = x1 - bw
    cv2.rectangle(img, (x0, y0), (x1, y0 + bh), WHITE, -1)
    cv2.rectangle(img, (x0, y0), (x1, y0 + bh), (180, 180, 180), 1)
    for i, (s, color, dashed) in enumerate(items):
        y = y0 + 13 + 18 * i
        draw_line(img, (x0 + 6, y), (x0 + 30, y), color, 2, dashed)
        put_text(img, s, (x0 + 36, y), scale=0.42, anchor="lm")


def draw_line(img, p, q, color, thick=2, dashed=False) -> None:
    """An anti-aliased line from pixel ``p`` to ``q``, dashed in 6 px steps if asked."""
    if not dashed:
        cv2.line(img, p, q, color, thick, cv2.LINE_AA)
        return
    p, q = np.array(p, float), np.array(q, float)
    n = max(int(np.linalg.norm(q - p) / 6), 1)
    for i in range(0, n, 2):
        a = p + (q - p) * i / n
        b = p + (q - p) * min(i + 1, n) / n
        cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), color, thick, cv2.LINE_AA)
