"""The results page's plots (matplotlib, Agg): pixel sizes, what they show, readable widths."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np

from wastedepth.eval import plots
from wastedepth.eval.plots.heatmap import MAX_WIDTH_PX
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, FusedDepth
from wastedepth.viz.draw import turbo_rgb


def _is_white(img: np.ndarray) -> np.ndarray:
    return np.all(img > 245, axis=-1)


def test_line_and_bar_plots_have_the_asked_size_and_draw_in_colour():
    s = [
        plots.Series("a", [0, 10, 20], [0.01, 0.02, math.nan], [0.005, 0.0, 0.0]),
        plots.Series("b", [0, 10, 20], [0.02, 0.01, 0.03], dashed=True, color=(40, 39, 214)),
    ]
    img = plots.line_plot(
        s, title="t", xlabel="x", ylabel="y", hlines=[plots.HLine("mask", 0.015, band=0.002)]
    )
    assert img.shape == (460, 760, 3) and img.dtype == np.uint8
    red = (img[..., 2] > 180) & (img[..., 1] < 80) & (img[..., 0] < 80)  # series b, BGR red
    assert red.sum() > 200
    bar = plots.bar_chart(
        ["a", "b", "c"],
        [("g", [0.1, math.nan, 0.01], [0.01, 0.5, 0.0]), ("h", [0.2, 0.3, 0.4], None)],
        title="t",
        ylabel="y",
        logy=True,
        value_fmt="{:.2f}",
        size=(600, 300),
    )
    assert bar.shape == (300, 600, 3) and (~_is_white(bar)).mean() > 0.05


def test_heatmap_wraps_panels_to_a_readable_width():
    rows = [f"{i} plastic" for i in range(8)]
    cols = [str(10 * k) for k in range(10)]
    rng = np.random.default_rng(0)
    panels = [plots.Panel(f"m{k}", rng.uniform(0, 0.05, (8, 10)), rows, cols) for k in range(8)]
    panels[0].values[0, 0] = np.nan
    img = plots.heatmap_grid(
        panels, title="t", xlabel="shrink", ylabel="object", value_label="mm", cols=4
    )
    # The old cv2 grid of this (the Exp. 1 figure) was 2172 px wide at cols=4.
    assert img.shape[1] <= MAX_WIDTH_PX and img.shape[0] > img.shape[1] // 2
    one = plots.heatmap_grid(panels[:1], title="t", xlabel="x", ylabel="y", value_label="mm")
    assert one.shape[1] < img.shape[1]


def test_blues_runs_dark_to_light():
    c = plots.blues(np.linspace(0, 1, 5)).astype(int)
    assert c.shape == (5, 3) and (np.diff(c.sum(axis=1)) > 0).all()


def test_sources_figure_uses_the_overlay_colours_and_has_a_colour_bar():
    H, W = 120, 160
    cam = np.full((H, W), 1.0, np.float32)  # near: red on the overlay map
    cam[:, W // 2 :] = 0.0
    lid = np.zeros((H, W), np.float32)
    lid[::6, :] = 7.5  # far beams: blue
    src = np.where(cam > 0, SOURCE_CAMERA, np.where(lid > 0, SOURCE_LIDAR, 0)).astype(np.uint8)
    fused = FusedDepth(np.where(cam > 0, cam, lid), src)
    img = plots.sources_figure(cam, lid, fused, max_m=8.0, width=900)
    assert img.shape[1] == 900
    b, g, r = (img[..., k].astype(int) for k in range(3))
    third = img.shape[1] // 3
    near = (r > 150) & (b < 80)
    assert near[:, :third].sum() > 500  # (a): the near camera half is red, as in fuse overlays
    far = (b > 120) & (r < 90)
    assert far[:, third : 2 * third].sum() > 100  # (b): far beams blue
    # a colour bar right of the panels, running through the overlay colours
    strip = img[:, int(0.93 * 900) : int(0.95 * 900)]
    lut_bgr = turbo_rgb()[:, ::-1].astype(int)
    hits = [np.abs(strip.reshape(-1, 3) - c).sum(axis=1).min() < 30 for c in lut_bgr[::32]]
    assert sum(hits) >= 6


def test_without_matplotlib_the_figures_say_how_to_install_it(tmp_path):
    # matplotlib is the optional 'eval' extra: importing the plots and saving PNGs work without
    # it; drawing a figure is one clear error naming the extra.
    code = f"""
import sys
sys.modules["matplotlib"] = None  # as if not installed
import numpy as np
from wastedepth.errors import ConfigError
from wastedepth.eval import plots
plots.save_png(np.zeros((4, 4, 3), np.uint8), {str(tmp_path / "x.png")!r})
try:
    plots.line_plot([], title="t", xlabel="x", ylabel="y")
except ConfigError as e:
    print("refused:", e)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "refused:" in p.stdout and "pip install -e '.[eval]'" in p.stdout
    assert (tmp_path / "x.png").stat().st_size > 0
