"""The one colour/depth pairing rule (pure): the RealSense, bag and ROS 2 sources all use it.

The same rule on real frames: test_bag.py (the D435 frame of ``rgbd_realsense_6dposeannotator``
in bags, depth late, early and stopped) and test_realsense.py (SDK playback).
"""

from __future__ import annotations

import pytest

from wastedepth.sources.pairing import ColorDepthPairer, Paired

MS = 1_000_000
TOL = 33 * MS  # half a 15 FPS period


def test_every_colour_frame_gets_its_nearest_depth_in_either_arrival_order():
    jitter = [0, 3, -4, 2, 5, -1]  # depth stamps a few ms off the colour ones
    for depth_first in (True, False):
        p = ColorDepthPairer(TOL, max_pending=2)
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


def test_other_items_keep_their_place_behind_an_undecided_colour_frame():
    p = ColorDepthPairer(TOL)
    assert p.push("other", None, "s0") == ["s0"]  # nothing ahead of it
    assert p.push("color", 100 * MS, "c0") == []
    assert p.push("other", None, "s1") == []  # waits behind c0
    assert p.push("depth", 90 * MS, "d_old") == []  # before c0: c0 is not yet decided
    assert p.push("depth", 101 * MS, "d0") == [Paired("c0", "d0"), "s1"]
    assert (p.unmatched, p.unpaired_depth) == (0, 1)  # d_old was passed over


def test_depth_too_old_or_beyond_max_depth_is_counted_unpaired():
    p = ColorDepthPairer(TOL, max_depth=2)
    for k in range(4):
        p.push("depth", k * MS, f"d{k}")
    assert p.unpaired_depth == 2  # only the two newest are kept
    assert p.push("color", 200 * MS, "c0") == []  # no depth at or after it yet
    assert p.push("depth", 300 * MS, "d9") == [Paired("c0", None)]  # d2, d3 too old, d9 too far
    assert (p.unmatched, p.unpaired_depth) == (1, 4)
    assert p.flush() == [] and p.unpaired_depth == 5


def test_without_a_depth_stream_colour_leaves_at_once_uncounted():
    p = ColorDepthPairer(None)
    assert p.push("color", 0, "c0") == [Paired("c0", None)]
    assert p.push("depth", 0, "d0") == []  # a stray depth frame is counted, never held
    assert (p.unmatched, p.unpaired_depth) == (0, 1)
