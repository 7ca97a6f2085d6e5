"""What the evaluation's plots share: matplotlib (Agg) figures of a pixel size, colours, ticks.

matplotlib is the optional ``eval`` extra (``pip install -e '.[eval]'``); it is imported when the
first figure is drawn, so that the rest of ``wastedepth`` (and :func:`save_png`) works without
it. Figures are rendered off-screen with the Agg backend and returned as BGR uint8 images, the
form :func:`save_png` and the report pages take. Colours in the plot APIs are BGR 0-255 tuples,
as elsewhere in the project. The figure kinds are in :mod:`~wastedepth.eval.plots`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from wastedepth.errors import ConfigError

DPI = 100  # pixels per inch of the rendered figures: sizes in pixels are figsize * DPI
FONT_PT = 9.0
# zlib level of every PNG the evaluation writes: 6 makes files 1.5 % larger than 9 in a quarter
# of the time (the 22 figures of a run: 1.7 s against 7.2 s CPU); the pixels are the same.
PNG_COMPRESSION = 6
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


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend; ConfigError saying how to install it if absent.

    Lazy because matplotlib is an optional extra that only ``wastedepth eval`` needs.
    """
    try:
        import matplotlib
    except ImportError:
        raise ConfigError(
            "the evaluation's figures need matplotlib: pip install -e '.[eval]'"
        ) from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "font.size": FONT_PT,
            "axes.titlesize": FONT_PT + 2,
            "axes.labelsize": FONT_PT + 0.5,
            "legend.fontsize": FONT_PT - 0.5,
            "axes.spines.top": False,
            "axes.spines.right": False,
            "axes.grid": True,
            "grid.color": "#e1e1e1",
            "savefig.dpi": DPI,
        }
    )
    return plt


def rgb(color: tuple[int, int, int]) -> tuple[float, float, float]:
    """A BGR 0-255 colour as matplotlib's RGB 0-1."""
    b, g, r = color
    return (r / 255.0, g / 255.0, b / 255.0)


def new_figure(size: tuple[int, int]):
    """A figure of ``size`` = (width, height) pixels and its pyplot module."""
    plt = pyplot()
    w, h = size
    return plt, plt.figure(figsize=(w / DPI, h / DPI), dpi=DPI)


def to_bgr(fig) -> np.ndarray:
    """Render ``fig`` with Agg and close it: (height, width, 3) uint8 BGR."""
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    out = cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)
    pyplot().close(fig)
    return out


def save_png(img: np.ndarray, path: str | Path) -> Path:
    """Write ``img`` (BGR) as a compressed PNG, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]):
        raise OSError(f"could not write {path}")
    return path


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """About ``n`` round tick values covering [lo, hi] (steps of 1, 2, 2.5 or 5 x 10^k).

    >>> nice_ticks(0.0, 0.9).round(6).tolist()
    [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    """
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw)
    start = math.floor(lo / step + 1e-9) * step
    stop = math.ceil(hi / step - 1e-9) * step
    return start + step * np.arange(int(round((stop - start) / step)) + 1)


def data_ylim(
    ylim: tuple[float, float] | None, logy: bool, values: np.ndarray, headroom: float
) -> tuple[float, float]:
    """The y range: ``ylim`` if given; else the finite ``values`` with headroom, 0 as the floor
    of a linear axis and whole decades on a log axis."""
    if ylim is not None:
        return ylim
    v = values[np.isfinite(values)]
    if logy:
        pos = v[v > 0]
        if not pos.size:
            return (0.1, 1.0)
        lo, hi = math.log10(pos.min() / 1.5), math.log10(pos.max() * headroom)
        return (10 ** math.floor(lo), 10 ** math.ceil(hi))
    top = float(v.max()) * headroom if v.size and v.max() > 0 else 1.0
    return (min(0.0, float(v.min())) if v.size else 0.0, top)


def plain_log_labels(ax) -> None:
    """Label a log y axis with plain numbers (0.02, not 2 x 10^-2), major and minor ticks."""
    from matplotlib.ticker import FuncFormatter

    label = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_formatter(label)
    ax.yaxis.set_minor_formatter(label)
