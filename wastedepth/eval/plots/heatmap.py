"""Heatmap grids (the paper's Fig. 6): panels of per-object values on one shared colour scale.

Drawn with matplotlib (Agg); darker = smaller = better, as in the paper, on matplotlib's
``Blues`` map. The grid is laid out to stay readable on a page: at most :data:`MAX_WIDTH_PX`
wide, panels wrapping onto more rows rather than shrinking their cells.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wastedepth.eval.plots.draw import DPI, new_figure, pyplot, to_bgr

MAX_WIDTH_PX = 1400
_NO_DATA = "#c8c8c8"


def blues(t: np.ndarray) -> np.ndarray:
    """Map t in [0, 1] (0 = best) to BGR (..., 3) uint8: dark blue for 0, near white for 1.

    >>> blues(np.array([0.0, 1.0])).tolist()
    [[107, 48, 8], [255, 251, 247]]
    """
    pyplot()  # matplotlib present (or the error saying how to install it)
    from matplotlib import colormaps

    t = np.clip(np.asarray(t, float), 0.0, 1.0)
    rgba = colormaps["Blues"](1.0 - t)
    return np.round(rgba[..., 2::-1] * 255).astype(np.uint8)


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

    Each cell is annotated with ``fmt.format(value * scale)`` (by default metres shown as mm),
    in white on dark cells. The colour scale runs from 0 to ``vmax`` (default: the 95th
    percentile of all values, so one outlier does not wash out the rest; larger values saturate
    to the lightest colour). ``cols`` is the most panels per row; fewer are used when ``cols``
    panels of ``cell`` = (width, height) pixel cells would be wider than :data:`MAX_WIDTH_PX`.
    Returns a BGR uint8 image.
    """
    from matplotlib import colormaps

    allv = np.concatenate([np.asarray(p.values, float).ravel() for p in panels])
    fin = allv[np.isfinite(allv)]
    if vmax is None:
        vmax = float(np.percentile(fin, 95)) if fin.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    cw, ch = cell
    nr = max(len(p.row_labels) for p in panels)
    nc = max(len(p.col_labels) for p in panels)
    label_px = 7 * max(len(s) for p in panels for s in p.row_labels) + 24
    panel_w, panel_h = label_px + nc * cw + 20, nr * ch + 70
    cols = max(1, min(cols, len(panels), (MAX_WIDTH_PX - 110) // panel_w))
    rows = math.ceil(len(panels) / cols)
    width, height = cols * panel_w + 110, rows * panel_h + 60
    _, fig = new_figure((width, height))
    cmap = colormaps["Blues_r"].with_extremes(bad=_NO_DATA, over=colormaps["Blues_r"](1.0))
    fig.suptitle(title, fontsize=11)
    image = None
    for k, p in enumerate(panels):
        ox = (k % cols) * panel_w + label_px
        oy = height - 40 - (k // cols + 1) * panel_h + 45
        ax = fig.add_axes((ox / width, oy / height, nc * cw / width, nr * ch / height))
        v = np.full((nr, nc), np.nan)
        pv = np.asarray(p.values, float)
        v[: pv.shape[0], : pv.shape[1]] = pv[:nr, :nc]
        image = ax.imshow(v, cmap=cmap, vmin=0.0, vmax=vmax, aspect="auto")
        for i in range(len(p.row_labels)):
            for j in range(len(p.col_labels)):
                val = v[i, j]
                text = fmt.format(val * scale) if np.isfinite(val) else "-"
                dark = np.isfinite(val) and val / vmax < 0.55
                ax.text(j, i, text, ha="center", va="center", fontsize=7,
                        color="white" if dark else "black")  # fmt: skip
        ax.set_xticks(range(len(p.col_labels)), list(p.col_labels), fontsize=7)
        ax.set_yticks(range(len(p.row_labels)), list(p.row_labels), fontsize=7)
        ax.tick_params(length=0)
        ax.grid(False)
        for side in ax.spines.values():
            side.set_visible(False)
        ax.set_title(p.title, fontsize=9, pad=3)
        ax.set_xlabel(xlabel, fontsize=8, labelpad=2)
    fig.text(8 / width, 0.5, ylabel, rotation=90, va="center", fontsize=9)
    cax = fig.add_axes(((width - 70) / width, 0.15, 14 / width, 0.7))
    bar = fig.colorbar(image, cax=cax, extend="max" if fin.size and fin.max() > vmax else None)
    bar.set_label(value_label)
    bar.ax.yaxis.set_major_formatter(lambda t, _: fmt.format(t * scale))
    fig.set_dpi(DPI)
    return to_bgr(fig)
