"""The pictures: sizes, colours where there is data and black where there is none, labels drawn."""

from __future__ import annotations

import numpy as np
from factories import make_camera

from wastedepth.estimate import estimate_depths
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, FusedDepth
from wastedepth.viz import draw as viz
from wastedepth.viz.figures import overlay_depth


def test_colorize_near_warm_far_cold_and_black_holes():
    d = np.array([[0.0, 1.0, 9.0]], np.float32)
    rgb = viz.colorize(d, 1.0, 9.0)
    assert rgb[0, 0].tolist() == [0, 0, 0]
    assert rgb[0, 1, 0] > rgb[0, 1, 2] and rgb[0, 2, 2] > rgb[0, 2, 0]  # red near, blue far


def test_the_results_page_overlay_uses_the_same_depth_colours():
    """One depth colour map: the page's Fig. 1 overlay (BGR for cv2.imwrite) draws near as red
    and far as blue, exactly the pixels of colorize."""
    rgb = np.zeros((1, 3, 3), np.uint8)
    d = np.array([[0.0, 1.0, 9.0]], np.float32)
    bgr = overlay_depth(rgb, d, 9.0)
    assert bgr[0, 0].tolist() == [0, 0, 0]
    assert bgr[0, 1, 2] > bgr[0, 1, 0] and bgr[0, 2, 0] > bgr[0, 2, 2]  # red near, blue far
    assert bgr[0, 1:].tolist() == viz.colorize(d, 0.0, 9.0)[0, 1:, ::-1].tolist()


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


def _disjoint(rects) -> bool:
    return not any(
        a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
        for i, a in enumerate(rects)
        for b in rects[i + 1 :]
    )


def test_labels_of_close_objects_never_cover_each_other():
    # 40 objects in one small cluster of a 640 x 480 frame: more labels than fit above and below
    # the cluster, so some must move sideways; none may overlap another.
    rng = np.random.default_rng(1)
    placed: list = []
    for _ in range(40):
        x, y = rng.uniform(300, 330), rng.uniform(220, 240)
        x_l, y_l = viz.label_origin(placed, (150, 16), (x, y, x + 12, y + 20), (480, 640))
        assert 0 <= x_l <= 640 - 150 and 16 <= y_l <= 479
    assert len(placed) == 40 and _disjoint(placed)


def test_drawn_labels_do_not_overlap_on_the_picture():
    # Boxes side by side with long labels, each label drawn on its own canvas but placed against
    # the others: the pixels the label boxes cover are disjoint.
    placed: list = []
    masks = []
    for k in range(6):
        out = np.zeros((240, 320, 3), np.uint8)
        viz._label(
            out, f"object {k} 2.43 m", (0, 0), (255, 255, 255), placed, (100 + 3 * k, 100, 110, 120)
        )
        masks.append(out.any(axis=-1))
    assert all(m.sum() > 200 for m in masks)
    assert not np.any(np.sum(masks, axis=0) > 1)
