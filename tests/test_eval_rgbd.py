"""Camera-only depth on the real RealSense and TUM frames for the hand-labelled boxes."""

from __future__ import annotations

import numpy as np
import pytest

from wastedepth.estimate import DEFAULT_METHOD, METHODS, ROBUST_METHODS
from wastedepth.eval.real import rgbd as rgbd_real
from wastedepth.io import read_image_rgb


def test_the_hand_labelled_boxes_lie_inside_their_images(shared_data):
    boxes = rgbd_real.load_boxes()
    files = {"rgbd_realsense_6dposeannotator": "rgb.png", "rgbd_open3d_testdata": "TUM_color.png"}
    assert set(boxes) == set(files)
    for name, objs in boxes.items():
        h, w = read_image_rgb(shared_data / name / files[name]).shape[:2]
        assert objs and all(set(o) == {"label", "xyxy"} for o in objs)
        for o in objs:
            x1, y1, x2, y2 = o["xyxy"]
            assert 0 <= x1 < x2 <= w and 0 <= y1 < y2 <= h, o


@pytest.mark.parametrize(
    ("name", "lo_m", "hi_m"),
    [("rgbd_realsense_6dposeannotator", 0.3, 0.6), ("rgbd_open3d_testdata", 2.0, 3.0)],
)
def test_every_object_gets_a_depth_and_the_methods_agree(shared_data, name, lo_m, hi_m):
    """No ground truth: the objects lie where the scene puts them (a table-top at 0.4-0.5 m, a
    desk at 2-3 m), and the project's methods agree on each within a few centimetres."""
    frame = rgbd_real.load_frame(shared_data, name)
    rows = rgbd_real.evaluate(frame, rgbd_real.load_boxes()[name], METHODS, DEFAULT_METHOD)
    for r in rows:
        assert lo_m < r["default_m"] < hi_m, r["label"]
        assert r["region_p10_m"] <= r["default_m"] <= r["region_p90_m"], r["label"]
        assert r["fill"] > 0.4 and 0 <= r["confidence"] <= 1
        assert r["project_range_m"] < 0.1, r["label"]
        assert all(np.isfinite(r[f"{m}_m"]) for m in ROBUST_METHODS)
