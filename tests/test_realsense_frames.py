"""Colour conversion, colour/depth pairing and stream counters for RealSense frames (pure)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from wastedepth.errors import InputError
from wastedepth.sources.realsense_frames import ColorDepthPairer, StreamCounter, rgb_from_color

MS = 1_000_000
TOL = 33 * MS  # half a 15 FPS period


def test_every_colour_frame_gets_its_nearest_depth_in_either_arrival_order():
    jitter = [0, 3, -4, 2, 5, -1]  # depth stamps a few ms off the colour ones
    for depth_first in (True, False):
        p = ColorDepthPairer(TOL)
        pairs = []
        for k, j in enumerate(jitter):
            t = 1000 * MS + k * 66 * MS
            order = [("depth", t + j * MS, f"d{k}"), ("color", t, f"c{k}")]
            for kind, stamp, item in order if depth_first else order[::-1]:
                pairs += p.push(kind, stamp, item)
        pairs += p.flush()
        assert pairs == [(f"c{k}", f"d{k}") for k in range(len(jitter))], depth_first
        assert p.unmatched == 0


def test_a_colour_frame_without_depth_in_tolerance_gets_none_and_is_counted():
    p = ColorDepthPairer(TOL)
    out = p.push("color", 0, "c0") + p.push("depth", 0, "d0")
    out += p.push("color", 66 * MS, "c1")  # its depth was dropped
    out += p.push("color", 133 * MS, "c2") + p.push("depth", 133 * MS, "d2")
    assert out == [("c0", "d0"), ("c1", None), ("c2", "d2")]
    assert p.unmatched == 1


def test_a_depth_frame_is_used_once_and_a_stalled_depth_stream_does_not_hold_colour():
    p = ColorDepthPairer(TOL, max_pending=2)
    out = p.push("depth", 0, "d0") + p.push("color", 0, "c0")
    # The depth stream stops: colour frames leave once two newer ones wait behind them.
    for k in range(1, 5):
        out += p.push("color", k * 66 * MS, f"c{k}")
    assert out == [("c0", "d0"), ("c1", None), ("c2", None)]
    assert p.flush() == [("c3", None), ("c4", None)]
    assert p.flush() == [] and p.unmatched == 4


def test_pairer_rejects_unknown_kinds_and_negative_tolerance():
    with pytest.raises(ValueError, match="kind"):
        ColorDepthPairer(TOL).push("infrared", 0, None)
    with pytest.raises(ValueError, match="tolerance"):
        ColorDepthPairer(-1)


def test_stream_counter_counts_gaps_and_back_steps_and_restarts():
    c = StreamCounter()
    for n, t in [(1, 10), (2, 20), (5, 50), (6, 45), (7, 70)]:
        c.update(n, t)
    assert (c.frames_dropped, c.stamps_back) == (2, 1)
    c.restart()
    c.update(1, 5)  # a new pass: neither a gap nor a step back
    c.update(3, 30)
    assert (c.frames_dropped, c.stamps_back) == (3, 1)
    c.update(1, 40)  # the device restarted its counter
    assert c.frames_dropped == 3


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
