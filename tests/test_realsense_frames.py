"""Colour conversion of RealSense frames (pure)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from wastedepth.errors import InputError
from wastedepth.sources.realsense_frames import rgb_from_color


def test_rgb_from_color_converts_each_format_to_a_fresh_rgb_array():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (4, 6, 3), dtype=np.uint8)
    got = rgb_from_color(rgb, "rgb8", 6, 4)
    np.testing.assert_array_equal(got, rgb)
    assert got is not rgb and not np.shares_memory(got, rgb)
    np.testing.assert_array_equal(rgb_from_color(rgb[..., ::-1].copy(), "bgr8", 6, 4), rgb)
    rgba = np.dstack([rgb, np.full((4, 6), 255, np.uint8)])
    np.testing.assert_array_equal(rgb_from_color(rgba, "rgba8", 6, 4), rgb)
    np.testing.assert_array_equal(
        rgb_from_color(rgba[..., [2, 1, 0, 3]].copy(), "bgra8", 6, 4), rgb
    )
    yuyv = rng.integers(0, 256, (4, 6, 2), dtype=np.uint8)
    np.testing.assert_array_equal(
        rgb_from_color(yuyv.ravel(), "yuyv", 6, 4), cv2.cvtColor(yuyv, cv2.COLOR_YUV2RGB_YUYV)
    )


def test_rgb_from_color_refuses_unknown_formats_and_wrong_sizes():
    with pytest.raises(InputError, match="'y16' is not supported"):
        rgb_from_color(np.zeros(8, np.uint8), "y16", 2, 2)
    with pytest.raises(InputError, match="rgb8 frame of 4x2 needs 24 bytes, got 12"):
        rgb_from_color(np.zeros((2, 2, 3), np.uint8), "rgb8", 4, 2)
