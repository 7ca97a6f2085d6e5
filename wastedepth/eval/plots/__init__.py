"""The results page's plots, drawn with matplotlib (Agg): line plots, grouped bars, heatmaps, and
the paper's Fig. 2 (depth by sensor).

Every function returns a BGR uint8 image of the requested pixel size (write it with
:func:`save_png`). matplotlib is the optional ``eval`` extra, imported on the first figure
(:func:`~wastedepth.eval.plots.draw.pyplot`). Heatmap grids are in
:mod:`~wastedepth.eval.plots.heatmap`, the shared pieces in :mod:`~wastedepth.eval.plots.draw`;
every figure kind is importable from here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wastedepth.eval.plots.draw import (
    PALETTE,
    data_ylim,
    new_figure,
    nice_ticks,
    plain_log_labels,
    rgb,
    save_png,
    to_bgr,
)
from wastedepth.eval.plots.heatmap import Panel, blues, heatmap_grid
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, FusedDepth
from wastedepth.viz.draw import colorize, draw_sources, splat, turbo_rgb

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
    "sources_figure",
]


@dataclass
class Series:
    """One line of a line plot: y against x, optional symmetric error bars (same units as y)."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    yerr: Sequence[float] | None = None
    color: tuple[int, int, int] | None = None  # BGR 0-255
    dashed: bool = False


@dataclass
class HLine:
    """A horizontal reference line across the plot (e.g. the mask-level error)."""

    label: str
    y: float
    color: tuple[int, int, int] = (40, 39, 214)  # BGR 0-255
    band: float | None = None  # half-height of a shaded band (e.g. +- std), or None


_LEGEND_AT = {"top-right": "upper right", "top-left": "upper left"}


def _y_values(series: Sequence[Series], hlines: Sequence[HLine]) -> np.ndarray:
    """Every y a line plot must show: values -/+ their error bars, reference lines -/+ bands."""
    parts = [np.zeros(0)]
    for s in series:
        y = np.asarray(s.y, float)
        e = np.zeros_like(y) if s.yerr is None else np.nan_to_num(np.asarray(s.yerr, float))
        parts += [y - e, y + e]
    for hl in hlines:
        b = hl.band or 0.0
        parts.append(np.array([hl.y - b, hl.y + b]))
    return np.concatenate(parts)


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
        logy: logarithmic y axis.
        xticklabels: explicit (x, label) ticks, e.g. category names.
        legend_at: ``"top-right"`` or ``"top-left"``.
    Returns:
        (height, width, 3) uint8 BGR image.
    """
    _, fig = new_figure(size)
    ax = fig.add_subplot()
    for hl in hlines:
        c = rgb(hl.color)
        if hl.band:
            ax.axhspan(hl.y - hl.band, hl.y + hl.band, color=c, alpha=0.12, lw=0)
        ax.axhline(hl.y, color=c, ls="--", lw=1.5, label=hl.label)
    for i, s in enumerate(series):
        c = rgb(s.color or PALETTE[i % len(PALETTE)])
        y = np.asarray(s.y, float)
        yerr = None if s.yerr is None else np.asarray(s.yerr, float)
        ax.errorbar(
            np.asarray(s.x, float),
            y,
            yerr=yerr,
            color=c,
            ls="--" if s.dashed else "-",
            lw=1.6,
            marker="o",
            ms=4,
            capsize=3,
            elinewidth=0.9,
            label=s.label,
        )
    if logy:
        ax.set_yscale("log")
        plain_log_labels(ax)
    ax.set_ylim(*data_ylim(ylim, logy, _y_values(series, hlines), headroom=1.08))
    if xticklabels is not None:
        ax.set_xticks([v for v, _ in xticklabels], [t for _, t in xticklabels])
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    if series or hlines:
        ax.legend(loc=_LEGEND_AT.get(legend_at, "upper right"), framealpha=0.9)
    fig.tight_layout()
    return to_bgr(fig)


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
    Returns:
        (height, width, 3) uint8 BGR image of ``size`` = (width, height) pixels.
    """
    _, fig = new_figure(size)
    ax = fig.add_subplot()
    n, g = len(categories), max(len(groups), 1)
    width = 0.8 / g
    tops = [np.zeros(0)]
    for k, (label, vs, es) in enumerate(groups):
        v = np.asarray(vs, float)
        e = (
            None
            if es is None
            else np.where(np.isfinite(v), np.nan_to_num(np.asarray(es, float)), 0)
        )
        x = np.arange(n) - 0.4 + width * (k + 0.5)
        bars = ax.bar(
            x,
            np.where(np.isfinite(v), v, 0.0),
            width * 0.95,
            yerr=e,
            color=rgb(PALETTE[k % len(PALETTE)]),
            ecolor="#3c3c3c",
            capsize=2,
            label=label,
        )
        for bar, ok in zip(bars, np.isfinite(v), strict=True):
            bar.set_visible(bool(ok))
        if value_fmt:
            texts = [value_fmt.format(val) if np.isfinite(val) else "" for val in v]
            ax.bar_label(bars, texts, padding=1, fontsize=7)
        tops += [v, v + (0 if e is None else e)]
    if logy:
        ax.set_yscale("log")
        plain_log_labels(ax)
    ax.set_ylim(*data_ylim(ylim, logy, np.concatenate(tops), headroom=1.12))
    ax.set_xticks(np.arange(n), list(categories))
    ax.grid(axis="x", visible=False)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    if groups:
        ax.legend(loc="upper right", framealpha=0.9)
    fig.tight_layout()
    return to_bgr(fig)


def sources_figure(
    camera_depth_m: np.ndarray | None,
    lidar_depth_m: np.ndarray | None,
    fused: FusedDepth,
    *,
    max_m: float,
    width: int = 1200,
) -> np.ndarray:
    """The paper's Fig. 2: (a) camera depth, (b) projected LiDAR depth, (c) fused by source.

    Depth colours are those of ``wastedepth fuse --overlay`` (:func:`wastedepth.viz.draw.colorize`:
    near = red ... far = blue, black = no data) over 0..``max_m`` metres, with one colour bar for
    the three panels; in (c) camera pixels are grey (bright = near) and LiDAR pixels in colour,
    as :func:`wastedepth.viz.draw.draw_sources` draws them. LiDAR points are grown to discs of
    radius
    2 px (the nearest wins) so the beams stay visible at page size. Returns a BGR image
    ``width`` px wide.
    """
    H, W = fused.shape
    zero = np.zeros((H, W), np.float32)
    cam = zero if camera_depth_m is None else np.asarray(camera_depth_m, np.float32)
    lid = zero if lidar_depth_m is None else np.asarray(lidar_depth_m, np.float32)
    n_cam = int((fused.source == SOURCE_CAMERA).sum())
    n_lid = int((fused.source == SOURCE_LIDAR).sum())
    panels = (
        (colorize(cam, 0.0, max_m), "(a) camera depth"),
        (colorize(splat(lid, 2), 0.0, max_m), "(b) LiDAR depth"),
        (
            draw_sources(fused, vrange=(0.0, max_m), lidar_radius=2, legend=False),
            f"(c) fused: grey = camera ({n_cam} px), colour = LiDAR ({n_lid} px)",
        ),
    )
    tile_w = (width - 80) / 3
    _, fig = new_figure((width, int(round(tile_w * H / W + 40))))
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    axes = fig.subplots(1, 3)
    for ax, (img, name) in zip(axes, panels, strict=True):
        ax.imshow(img, interpolation="antialiased")
        ax.set_title(name, fontsize=8.5)
        ax.set_axis_off()
    scale = ScalarMappable(Normalize(0.0, max_m), ListedColormap(turbo_rgb() / 255.0))
    fig.subplots_adjust(left=0.005, right=0.925, top=0.9, bottom=0.02, wspace=0.03)
    bar = fig.colorbar(scale, cax=fig.add_axes((0.935, 0.06, 0.012, 0.8)))
    bar.set_label("depth (m)")
    return to_bgr(fig)
