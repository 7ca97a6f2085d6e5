"""Plots drawn with OpenCV and numpy: line plots with error bars, heatmap grids, bar charts.

matplotlib is deliberately not a dependency; these few figure types are all the results page
needs. Every function returns a BGR uint8 image (write it with :func:`save_png`). Axes get
"nice" ticks (1, 2, 2.5, 5 x 10^k), labels, a title and a legend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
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


def _fmt_tick(v: float, step: float) -> str:
    if step >= 1 and abs(v - round(v)) < 1e-9:
        return f"{int(round(v))}"
    digits = max(0, -int(math.floor(math.log10(step) + 1e-9)))
    if abs(step * 10**digits - round(step * 10**digits)) > 1e-6:
        digits += 1
    return f"{v:.{digits}f}"


def _text(img, s: str, org, scale=0.45, color=BLACK, thick=1, anchor="lb") -> None:
    """Draw ``s`` with its anchor point at ``org``: anchor = (l|c|r)(t|m|b)."""
    (w, h), base = cv2.getTextSize(s, FONT, scale, thick)
    x, y = org
    x -= {"l": 0, "c": w // 2, "r": w}[anchor[0]]
    y += {"t": h, "m": h // 2, "b": 0}[anchor[1]]
    cv2.putText(img, s, (int(x), int(y)), FONT, scale, color, thick, cv2.LINE_AA)


def _vtext(img, s: str, center, scale=0.5, color=BLACK) -> None:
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


@dataclass
class Series:
    """One line of a line plot: y against x, optional symmetric error bars (same units as y)."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    yerr: Sequence[float] | None = None
    color: tuple[int, int, int] | None = None
    dashed: bool = False


@dataclass
class HLine:
    """A horizontal reference line across the plot (e.g. the mask-level error)."""

    label: str
    y: float
    color: tuple[int, int, int] = (40, 39, 214)
    band: float | None = None  # half-height of a shaded band (e.g. +- std), or None


def _y_axis(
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
class _Frame:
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


def _axes(img, fr: _Frame, title: str, xlabel: str, ylabel: str, xticklabels=None) -> None:
    h, w = img.shape[:2]
    for v in fr.yt:
        cv2.line(img, (fr.x0, fr.py(v)), (fr.x1, fr.py(v)), GRID, 1, cv2.LINE_AA)
    cv2.rectangle(img, (fr.x0, fr.y0), (fr.x1, fr.y1), AXIS, 1)
    ystep = (fr.yt[1] - fr.yt[0]) if len(fr.yt) > 1 else 1.0
    for v in fr.yt:
        y = fr.py(v)
        cv2.line(img, (fr.x0 - 4, y), (fr.x0, y), AXIS, 1)
        label = f"{v:g}" if fr.logy else _fmt_tick(v, ystep)
        _text(img, label, (fr.x0 - 7, y), anchor="rm")
    if xticklabels is not None:
        for v, s in xticklabels:
            x = fr.px(v)
            cv2.line(img, (x, fr.y1), (x, fr.y1 + 4), AXIS, 1)
            _text(img, s, (x, fr.y1 + 8), anchor="ct")
    else:
        xstep = (fr.xt[1] - fr.xt[0]) if len(fr.xt) > 1 else 1.0
        for v in fr.xt:
            x = fr.px(v)
            cv2.line(img, (x, fr.y1), (x, fr.y1 + 4), AXIS, 1)
            _text(img, _fmt_tick(v, xstep), (x, fr.y1 + 8), anchor="ct")
    _text(img, title, (w // 2, 12), scale=0.6, thick=1, anchor="ct")
    _text(img, xlabel, ((fr.x0 + fr.x1) // 2, h - 10), scale=0.5, anchor="cb")
    _vtext(img, ylabel, (14, (fr.y0 + fr.y1) // 2))


def _legend(img, items: list[tuple[str, tuple, bool]], x1: int, y0: int) -> None:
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
        _line(img, (x0 + 6, y), (x0 + 30, y), color, 2, dashed)
        _text(img, s, (x0 + 36, y), scale=0.42, anchor="lm")


def _line(img, p, q, color, thick=2, dashed=False) -> None:
    if not dashed:
        cv2.line(img, p, q, color, thick, cv2.LINE_AA)
        return
    p, q = np.array(p, float), np.array(q, float)
    n = max(int(np.linalg.norm(q - p) / 6), 1)
    for i in range(0, n, 2):
        a = p + (q - p) * i / n
        b = p + (q - p) * min(i + 1, n) / n
        cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), color, thick, cv2.LINE_AA)


def line_plot(
    series: Sequence[Series],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    hlines: Sequence[HLine] = (),
    size: tuple[int, int] = (760, 460),
    ylim: tuple[float, float] | None = None,
    logy: bool = False,
    xticklabels: Sequence[tuple[float, str]] | None = None,
    legend_at: str = "top-right",
) -> np.ndarray:
    """A line plot with markers, optional error bars and horizontal reference lines.

    Args:
        series: the lines; NaN points are skipped (the line breaks there).
        hlines: horizontal reference lines, each with an optional shaded band.
        size: (width, height) in pixels.
        ylim: y limits; default from the data (with error bars) and 0 as floor for linear axes.
        logy: logarithmic y axis (decades as ticks).
        xticklabels: explicit (x, label) ticks, e.g. category names.
    Returns:
        (height, width, 3) uint8 BGR image.
    """
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    xs = np.concatenate([np.asarray(s.x, float) for s in series]) if series else np.zeros(1)
    ys = [np.asarray(s.y, float) for s in series]
    lo_hi = []
    for s, y in zip(series, ys, strict=True):
        e = np.zeros_like(y) if s.yerr is None else np.asarray(s.yerr, float)
        lo_hi += [y - e, y + e]
    for hl in hlines:
        b = hl.band or 0.0
        lo_hi += [np.array([hl.y - b, hl.y + b])]
    vals = np.concatenate(lo_hi) if lo_hi else np.array([0.0, 1.0])
    vals = vals[np.isfinite(vals)]
    pos = vals[vals > 0]
    ylim, yt = _y_axis(ylim, logy, pos, pos if logy else vals, headroom=1.08)
    xfin = xs[np.isfinite(xs)]
    xt = nice_ticks(float(xfin.min()), float(xfin.max()), 8) if xfin.size else np.array([0.0, 1.0])
    xlim = (float(xt[0]), float(xt[-1]))
    if xticklabels is not None:
        lo, hi = min(v for v, _ in xticklabels), max(v for v, _ in xticklabels)
        pad = 0.5 if hi > lo else 1.0
        xlim = (lo - pad * 0.6, hi + pad * 0.6)
    fr = _Frame(78, 40, w - 18, h - 52, xlim, ylim, logy, xt, yt)
    _axes(img, fr, title, xlabel, ylabel, xticklabels)
    items = []
    for hl in hlines:
        if hl.band:
            over = img.copy()
            cv2.rectangle(
                over,
                (fr.x0, fr.py(hl.y + hl.band)),
                (fr.x1, fr.py(max(hl.y - hl.band, ylim[0]))),
                hl.color,
                -1,
            )
            img[:] = cv2.addWeighted(over, 0.12, img, 0.88, 0)
        _line(img, (fr.x0, fr.py(hl.y)), (fr.x1, fr.py(hl.y)), hl.color, 2, dashed=True)
        items.append((hl.label, hl.color, True))
    for i, (s, y) in enumerate(zip(series, ys, strict=True)):
        color = s.color or PALETTE[i % len(PALETTE)]
        x = np.asarray(s.x, float)
        if s.yerr is not None:
            e = np.asarray(s.yerr, float)
            for xi, yi, ei in zip(x, y, e, strict=True):
                if np.isfinite(yi) and np.isfinite(ei) and ei > 0:
                    top, bot = fr.py(min(yi + ei, ylim[1])), fr.py(max(yi - ei, ylim[0]))
                    cx = fr.px(xi)
                    cv2.line(img, (cx, top), (cx, bot), color, 1, cv2.LINE_AA)
                    cv2.line(img, (cx - 4, top), (cx + 4, top), color, 1, cv2.LINE_AA)
                    cv2.line(img, (cx - 4, bot), (cx + 4, bot), color, 1, cv2.LINE_AA)
        pts = [
            (fr.px(a), fr.py(min(max(b, ylim[0]), ylim[1]))) if np.isfinite(b) else None
            for a, b in zip(x, y, strict=True)
        ]
        for p, q in zip(pts, pts[1:], strict=False):
            if p is not None and q is not None:
                _line(img, p, q, color, 2, s.dashed)
        for p in pts:
            if p is not None:
                cv2.circle(img, p, 4, color, -1, cv2.LINE_AA)
        items.append((s.label, color, s.dashed))
    if legend_at == "top-left":
        wmax = max((cv2.getTextSize(s, FONT, 0.42, 1)[0][0] for s, _, _ in items), default=0)
        _legend(img, items, fr.x0 + wmax + 52, fr.y0 + 6)
    else:
        _legend(img, items, fr.x1 - 6, fr.y0 + 6)
    return img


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
    _text(img, title, (W // 2, 10), scale=0.6, anchor="ct")
    for k, p in enumerate(panels):
        ox, oy = 30 + (k % cols) * pw, 40 + (k // cols) * ph
        v = np.asarray(p.values, float)
        _text(img, p.title, (ox + lab_w + nc * cw // 2, oy), scale=0.5, anchor="ct")
        gy = oy + 22
        for i, rl in enumerate(p.row_labels):
            _text(img, rl, (ox + lab_w - 6, gy + i * ch + ch // 2), scale=0.4, anchor="rm")
            for j in range(len(p.col_labels)):
                x, y = ox + lab_w + j * cw, gy + i * ch
                val = v[i, j] if i < v.shape[0] and j < v.shape[1] else np.nan
                if np.isfinite(val):
                    color = tuple(int(c) for c in blues(np.array(val / vmax)))
                    cv2.rectangle(img, (x, y), (x + cw - 1, y + ch - 1), color, -1)
                    dark = val / vmax < 0.55
                    _text(
                        img,
                        fmt.format(val * scale),
                        (x + cw // 2, y + ch // 2),
                        scale=0.36,
                        color=WHITE if dark else BLACK,
                        anchor="cm",
                    )
                else:
                    cv2.rectangle(img, (x, y), (x + cw - 1, y + ch - 1), (200, 200, 200), -1)
                    _text(img, "-", (x + cw // 2, y + ch // 2), scale=0.36, anchor="cm")
        by = gy + len(p.row_labels) * ch
        for j, cl in enumerate(p.col_labels):
            _text(img, cl, (ox + lab_w + j * cw + cw // 2, by + 4), scale=0.38, anchor="ct")
        _text(img, xlabel, (ox + lab_w + nc * cw // 2, by + 22), scale=0.42, anchor="ct")
    _vtext(img, ylabel, (12, 40 + rows * ph // 2), scale=0.45)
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
            _text(img, fmt.format(t * scale), (bx + 23, y), scale=0.38, anchor="lm")
    _text(img, value_label, (bx - 8, by0 - 10), scale=0.4, anchor="lb")
    return img


def bar_chart(
    categories: Sequence[str],
    groups: Sequence[tuple[str, Sequence[float], Sequence[float] | None]],
    *,
    title: str,
    ylabel: str,
    xlabel: str = "",
    size: tuple[int, int] = (760, 420),
    logy: bool = False,
    ylim: tuple[float, float] | None = None,
    value_fmt: str | None = None,
) -> np.ndarray:
    """Grouped bars: one cluster per category, one bar per group, optional error bars.

    Args:
        groups: (label, values per category, errors per category or None); NaN = no bar.
        value_fmt: if given (e.g. ``"{:.3f}"``), each bar is labelled with its value.
    """
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    vals = np.array([v for _, vs, es in groups for v in vs], float)
    tops = np.array(
        [
            v + (e if es is not None and np.isfinite(e) else 0)
            for _, vs, es in groups
            for v, e in zip(vs, es if es is not None else [0] * len(vs), strict=True)
        ],
        float,
    )
    fin = tops[np.isfinite(tops)]
    pos = vals[np.isfinite(vals) & (vals > 0)]
    ylim, yt = _y_axis(ylim, logy, pos, fin, headroom=1.12)
    n = len(categories)
    fr = _Frame(78, 40, w - 18, h - 56, (-0.5, n - 0.5), ylim, logy, np.zeros(0), yt)
    _axes(img, fr, title, xlabel, ylabel, [(i, c) for i, c in enumerate(categories)])
    g = len(groups)
    slot = (fr.x1 - fr.x0) / max(n, 1)
    bw = slot * 0.8 / max(g, 1)
    base = fr.py(ylim[0])
    items = []
    for k, (label, vs, es) in enumerate(groups):
        color = PALETTE[k % len(PALETTE)]
        for i, v in enumerate(vs):
            if not np.isfinite(v):
                continue
            cx = fr.x0 + slot * (i + 0.1) + bw * (k + 0.5)
            x0, x1 = int(cx - bw / 2 + 1), int(cx + bw / 2 - 1)
            top = fr.py(min(max(v, ylim[0]), ylim[1]))
            cv2.rectangle(img, (x0, top), (x1, base), color, -1)
            if es is not None and np.isfinite(es[i]) and es[i] > 0:
                t2 = fr.py(min(v + es[i], ylim[1]))
                cv2.line(img, (int(cx), top), (int(cx), t2), AXIS, 1, cv2.LINE_AA)
                cv2.line(img, (int(cx) - 3, t2), (int(cx) + 3, t2), AXIS, 1, cv2.LINE_AA)
            if value_fmt:
                _text(img, value_fmt.format(v), (int(cx), top - 3), scale=0.32, anchor="cb")
        items.append((label, color, False))
    _legend(img, items, fr.x1 - 6, fr.y0 + 6)
    return img
