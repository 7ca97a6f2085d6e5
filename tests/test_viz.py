"""The pictures: sizes, colours where there is data and black where there is none, labels drawn."""

from __future__ import annotations

import numpy as np
from factories import make_camera

from wastedepth import viz
from wastedepth.estimate import estimate_depths
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, FusedDepth


def test_colorize_near_warm_far_cold_and_black_holes():
    d = np.array([[0.0, 1.0, 9.0]], np.float32)
    rgb = viz.colorize(d, 1.0, 9.0)
    assert rgb[0, 0].tolist() == [0, 0, 0]
    assert rgb[0, 1, 0] > rgb[0, 1, 2] and rgb[0, 2, 2] > rgb[0, 2, 0]  # red near, blue far


def test_overlay_and_sources_keep_the_image_size():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    lid = np.zeros((120, 160), np.float32)
    lid[::7, ::5] = rng.uniform(3, 20, lid[::7, ::5].shape)
    cam = np.where(np.arange(160) < 80, 1.5, 0.0).astype(np.float32) * np.ones((120, 1), np.float32)
    src = np.where(cam > 0, SOURCE_CAMERA, np.where(lid > 0, SOURCE_LIDAR, 0)).astype(np.uint8)
    fused = FusedDepth(np.where(cam > 0, cam, lid), src)
    boxes = np.array([[10, 10, 60, 60], [100, 100, 100, 110]], float)  # the second is empty
    objs = estimate_depths(fused, boxes, make_camera(160, 120))
    out = viz.overlay(rgb, lid, boxes, ["bottle", "can"], objs, fused=fused)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    assert not np.array_equal(out, rgb)
    # the valid box is drawn green, the empty one red
    assert tuple(out[10, 30]) == viz._OK
    pic = viz.draw_sources(fused)
    assert pic.shape == rgb.shape
    assert (pic[60, 40] == pic[60, 40, 0]).all()  # camera pixels are grey
    assert viz.format_depth(2.434, True) == "2.43 m"
    assert viz.format_depth(np.nan, False) == "no depth"
