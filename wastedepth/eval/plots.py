"""Plots drawn with OpenCV and numpy: line plots with error bars, heatmap grids, bar charts.

matplotlib is deliberately not a dependency; these few figure types are all the results page
needs. Every function returns a BGR uint8 image (write it with :func:`save_png`). Axes get
"nice" ticks (1, 2, 2.5, 5 x 10^k), labels, a title and a legend. Line plots and bar charts are
here, heatmap grids in :mod:`~wastedepth.eval.plot_heatmap`, the drawing primitives in
:mod:`~wastedepth.eval.plot_draw`; every figure kind is importable from here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from wastedepth.eval.plot_draw import (
    AXIS,
    FONT,
    PALETTE,
    PlotFrame,
    draw_axes,
    draw_legend,
    draw_line,
    nice_ticks,
    put_text,
    save_png,
    y_axis,
)
from wastedepth.eval.plot_heatmap import Panel, blues, heatmap_grid

__all__ = [
    "HLine",
    "Panel",
    "Series",
    "bar_chart",
    "blues",
    "heatmap_grid",
    "line_plot",
    "nice_ticks",
    "save_png",
]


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
    ylim, yt = y_axis(ylim, logy, pos, pos if logy else vals, headroom=1.08)
    xfin = xs[np.isfinite(xs)]
    xt = nice_ticks(float(xfin.min()), float(xfin.max()), 8) if xfin.size else np.array([0.0, 1.0])
    xlim = (float(xt[0]), float(xt[-1]))
    if xticklabels is not None:
        lo, hi = min(v for v, _ in xticklabels), max(v for v, _ in xticklabels)
        pad = 0.5 if hi > lo else 1.0
        xlim = (lo - pad * 0.6, hi + pad * 0.6)
    fr = PlotFrame(78, 40, w - 18, h - 52, xlim, ylim, logy, xt, yt)
    draw_axes(img, fr, title, xlabel, ylabel, xticklabels)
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
        draw_line(img, (fr.x0, fr.py(hl.y)), (fr.x1, fr.py(hl.y)), hl.color, 2, dashed=True)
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
                draw_line(img, p, q, color, 2, s.dashed)
        for p in pts:
            if p is not None:
                cv2.circle(img, p, 4, color, -1, cv2.LINE_AA)
        items.append((s.label, color, s.dashed))
    if legend_at == "top-left":
        wmax = max((cv2.getTextSize(s, FONT, 0.42, 1)[0][0] for s, _, _ in items), default=0)
        draw_legend(img, items, fr.x0 + wmax + 52, fr.y0 + 6)
    else:
        draw_legend(img, items, fr.x1 - 6, fr.y0 + 6)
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
    ylim, yt = y_axis(ylim, logy, pos, fin, headroom=1.12)
    n = len(categories)
    fr = PlotFrame(78, 40, w - 18, h - 56, (-0.5, n - 0.5), ylim, logy, np.zeros(0), yt)
    draw_axes(img, fr, title, xlabel, ylabel, [(i, c) for i, c in enumerate(categories)])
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
                put_text(img, value_fmt.format(v), (int(cx), top - 3), scale=0.32, anchor="cb")
        items.append((label, color, False))
    draw_legend(img, items, fr.x1 - 6, fr.y0 + 6)
    return img
