"""Estimator semantics: the paper's equations exactly, the no-depth states, the robust methods."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.calib import CameraIntrinsics
from wastedepth.errors import InputError
from wastedepth.estimate import (
    DEFAULT_METHOD,
    METHODS,
    PAPER_METHODS,
    ROBUST_METHODS,
    ObjectDepths,
    Status,
    estimate_depths,
    estimate_methods,
    shrink_boxes,
)
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, Detections, FusedDepth

CAM = CameraIntrinsics(K=[[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]], width=640, height=480)


def small_camera(w: int, h: int) -> CameraIntrinsics:
    return CameraIntrinsics(K=[[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]], width=w, height=h)


def one(fused, box, method, **kw):
    cam = small_camera(fused.shape[1], fused.shape[0])
    r = estimate_depths(fused, [box], cam, method=method, **kw)
    return r.depth_m[0], Status(int(r.status[0])), r


def test_average_ignores_zeros():
    d = np.array([[0, 2.0, 0, 4.0]], np.float32)
    z, st_, r = one(FusedDepth(d), (0, 0, 4, 1), "average", shrink=0.0)
    assert z == pytest.approx(3.0)  # mean of non-zero pixels, not sum / (n*m) = 1.5
    assert r.n_points[0] == 2


def test_median_odd_and_even_as_eq4():
    odd = FusedDepth(np.array([[5.0, 1.0, 0.0, 3.0]], np.float32))
    assert one(odd, (0, 0, 4, 1), "median", shrink=0.0)[0] == pytest.approx(3.0)
    even = FusedDepth(np.array([[5.0, 1.0, 0.0, 3.0, 4.0]], np.float32))
    # sorted non-zero: 1, 3, 4, 5 -> (3 + 4) / 2
    assert one(even, (0, 0, 5, 1), "median", shrink=0.0)[0] == pytest.approx(3.5)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.one_of(st.just(0.0), st.floats(0.3, 60.0)), min_size=1, max_size=40))
def test_paper_methods_against_numpy(values):
    d = np.array([values], np.float32)
    fd = FusedDepth(d)
    nz = d[d > 0].astype(np.float64)
    res = estimate_methods(
        fd,
        [(0, 0, len(values), 1)],
        small_camera(len(values), 1),
        methods=PAPER_METHODS,
        shrink=0.0,
    )
    if len(nz) == 0:
        for m in ("average", "median", "nearest"):
            assert res[m].status[0] == Status.NO_DEPTH and math.isnan(res[m].depth_m[0])
        return
    assert res["average"].depth_m[0] == pytest.approx(nz.mean(), rel=1e-9)
    assert res["median"].depth_m[0] == pytest.approx(np.median(nz), rel=1e-9)
    assert res["nearest"].depth_m[0] == pytest.approx(nz.min(), rel=1e-9)
    centre = d[0, len(values) // 2]
    if centre > 0:
        assert res["centre"].depth_m[0] == pytest.approx(centre)
    else:
        assert res["centre"].status[0] == Status.CENTRE_NO_DEPTH


def test_centre_pixel_is_floor_of_box_centre_and_zero_means_no_depth():
    d = np.zeros((10, 10), np.float32)
    d[4, 5] = 2.5  # floor((3 + 8) / 2) = 5, floor((2 + 7) / 2) = 4
    z, s, r = one(FusedDepth(d), (3, 2, 8, 7), "centre")
    assert (z, s) == (pytest.approx(2.5), Status.OK)
    assert r.n_points[0] == 1 and r.spread_m[0] == 0.0
    d[4, 5] = 0.0
    d[4, 4] = 9.0  # data beside the centre does not count
    z, s, r = one(FusedDepth(d), (3, 2, 8, 7), "centre")
    assert math.isnan(z) and s == Status.CENTRE_NO_DEPTH and not r.valid[0]
    assert r.to_dicts()[0]["depth_m"] is None and np.isnan(r.xyz_m[0]).all()


def test_shrink_is_sides_times_one_minus_shrink_about_the_centre():
    assert shrink_boxes(np.array([[0, 0, 100, 50]]), 0.4, 640, 480).tolist() == [[20, 10, 80, 40]]
    assert shrink_boxes(np.array([[0, 0, 100, 50]]), 0.0, 640, 480).tolist() == [[0, 0, 100, 50]]
    # A 1-pixel box keeps its pixel whatever the shrink.
    assert shrink_boxes(np.array([[7, 3, 8, 4]]), 0.9, 640, 480).tolist() == [[7, 3, 8, 4]]
    # Clipping at the image border.
    assert shrink_boxes(np.array([[-50, -10, 30, 20]]), 0.0, 640, 480).tolist() == [[0, 0, 30, 20]]


def test_shrink_drops_the_border_pixels():
    d = np.full((100, 100), 9.0, np.float32)
    d[30:70, 30:70] = 2.0  # object inside the central 40% of the box
    z_full = one(FusedDepth(d), (0, 0, 100, 100), "average", shrink=0.0)[0]
    z_shrunk = one(FusedDepth(d), (0, 0, 100, 100), "average", shrink=0.6)[0]
    assert z_full > 4 and z_shrunk == pytest.approx(2.0)


def test_empty_box_outside_box_and_partly_outside():
    d = np.full((20, 30), 3.0, np.float32)
    fd = FusedDepth(d)
    boxes = [(5, 5, 5, 10), (100, 100, 120, 130), (-10, -10, 4, 4), (25, 15, 60, 40)]
    for m in METHODS:
        r = estimate_depths(fd, boxes, small_camera(30, 20), method=m, shrink=0.0)
        assert r.status[0] == Status.EMPTY_BOX
        assert r.status[1] == Status.OUTSIDE_IMAGE
        assert np.isnan(r.depth_m[:2]).all() and not r.valid[:2].any()
        if m != "centre":  # partly outside: clipped, the visible part counts
            assert r.valid[2] and r.valid[3] and r.depth_m[2] == pytest.approx(3.0)
            assert r.region_xyxy[3].tolist() == [25, 15, 30, 20]
    # The centre of a box partly outside may itself lie outside.
    r = estimate_depths(fd, [(20, 10, 60, 30)], small_camera(30, 20), method="centre", shrink=0.0)
    assert r.status[0] == Status.OUTSIDE_IMAGE
    assert r.reasons == ["region outside the image"]


def test_no_data_in_region():
    d = np.zeros((20, 20), np.float32)
    d[0, 0] = 1.0
    z, s, r = one(FusedDepth(d), (5, 5, 15, 15), "median")
    assert math.isnan(z) and s == Status.NO_DEPTH and r.n_points[0] == 0
    rec = r.to_dicts(["bottle"])[0]
    assert rec["label"] == "bottle" and rec["depth_m"] is None and rec["valid"] is False


def test_nan_box_is_an_input_error():
    fd = FusedDepth(np.ones((10, 10), np.float32))
    with pytest.raises(InputError, match="box 1"):
        estimate_depths(fd, [(0, 0, 5, 5), (0, np.nan, 5, 5)], small_camera(10, 10))
    with pytest.raises(InputError, match="shrink"):
        estimate_depths(fd, [(0, 0, 5, 5)], small_camera(10, 10), shrink=1.0)
    with pytest.raises(InputError, match="unknown depth method"):
        estimate_depths(fd, [(0, 0, 5, 5)], small_camera(10, 10), method="mode")
    with pytest.raises(InputError, match=r"\(N, 4\)"):
        estimate_depths(fd, [(0, 0, 5)], small_camera(10, 10))


def test_no_boxes_gives_empty_result():
    fd = FusedDepth(np.ones((10, 10), np.float32))
    r = estimate_depths(fd, np.zeros((0, 4)), small_camera(10, 10))
    assert isinstance(r, ObjectDepths) and len(r) == 0 and r.to_dicts() == []
    assert len(estimate_depths(fd, Detections.empty(), small_camera(10, 10))) == 0


def test_masks_select_pixels_and_centroid_gives_xyz():
    d = np.full((40, 40), 8.0, np.float32)
    d[10:20, 10:30] = 2.0
    mask = np.zeros((1, 40, 40), bool)
    mask[0, 10:20, 10:30] = True
    cam = small_camera(40, 40)
    r = estimate_depths(FusedDepth(d), None, cam, masks=mask, method="average")
    assert r.depth_m[0] == pytest.approx(2.0) and r.n_points[0] == 200 and r.used_mask
    assert r.shrink == 0.0
    # centroid (19.5, 14.5) -> x = (19.5 - 20) * 2 / 100, y = (14.5 - 20) * 2 / 100
    assert r.xyz_m[0] == pytest.approx([-0.01, -0.11, 2.0])
    empty = estimate_depths(FusedDepth(d), [(0, 0, 40, 40)], cam, masks=np.zeros((1, 40, 40), bool))
    assert empty.status[0] == Status.EMPTY_MASK
    no_box = estimate_depths(FusedDepth(d), None, cam, masks=np.zeros((1, 40, 40), bool))
    assert no_box.status[0] == Status.EMPTY_MASK and no_box.reasons == ["empty mask"]
    with pytest.raises(InputError, match="masks"):
        estimate_depths(FusedDepth(d), [(0, 0, 4, 4)], cam, masks=np.zeros((1, 30, 40), bool))


def test_xyz_back_projects_the_box_centre():
    d = np.full((480, 640), 2.0, np.float32)
    r = estimate_depths(FusedDepth(d), [(400, 300, 420, 320)], CAM, method="median")
    # centre in pixel-centre coordinates (409.5, 309.5)
    assert r.xyz_m[0] == pytest.approx([(409.5 - 320) * 2 / 500, (309.5 - 240) * 2 / 500, 2.0])


def test_sensor_fractions_follow_the_support():
    d = np.full((10, 10), 2.0, np.float32)
    src = np.full((10, 10), SOURCE_CAMERA, np.uint8)
    d[:, 5:] = 7.0
    src[:, 5:] = SOURCE_LIDAR
    d[:, 9] = 0.0
    src[:, 9] = 0
    res = estimate_methods(
        FusedDepth(d, src),
        [(0, 0, 10, 10)],
        small_camera(10, 10),
        methods=("average", "nearest_cluster"),
        shrink=0.0,
    )
    a, c = res["average"], res["nearest_cluster"]
    assert a.frac_camera[0] == pytest.approx(50 / 90) and a.frac_lidar[0] == pytest.approx(40 / 90)
    assert c.depth_m[0] == pytest.approx(2.0) and c.frac_camera[0] == 1.0 and c.n_points[0] == 50


def bottle_in_front_of_wall(rng, bottle_frac_cols=0.3, noise=0.01):
    """A thin bottle at 2 m, a wall 3 m behind it, both noisy; the box is the bottle's own box
    but wider than the bottle, so its 40%-shrunk part still holds mostly wall."""
    d = (5.0 + rng.normal(0, noise, (200, 200))).astype(np.float32)
    w = max(1, int(60 * 0.6 * bottle_frac_cols))
    c0 = 100 - w // 2
    d[40:160, c0 : c0 + w] = (2.0 + rng.normal(0, noise / 2, (120, w))).astype(np.float32)
    d[rng.random(d.shape) < 0.05] = 0.0  # sensor holes
    return FusedDepth(d), (70, 40, 130, 160)


@pytest.mark.parametrize("frac", [0.2, 0.3, 0.5])
def test_robust_methods_return_the_bottle_where_average_returns_the_wall(frac):
    rng = np.random.default_rng(7)
    fd, box = bottle_in_front_of_wall(rng, frac)
    res = estimate_methods(fd, [box], small_camera(200, 200), methods=METHODS)
    assert abs(res["average"].depth_m[0] - 2.0) > 0.8  # pulled to the background
    for m in ("nearest_cluster", "histogram_peak"):
        assert res[m].depth_m[0] == pytest.approx(2.0, abs=0.02), m
        assert res[m].spread_m[0] < 0.05
    # The centre-weighted cluster needs the object to hold the centre of the box: half of the
    # shrunk box's width here; thinner objects in loose boxes lose to the wall around them.
    if frac >= 0.5:
        assert res["centre_cluster"].depth_m[0] == pytest.approx(2.0, abs=0.02)
    else:
        assert res["centre_cluster"].depth_m[0] == pytest.approx(5.0, abs=0.05)


def test_robust_methods_skip_specks_in_front():
    rng = np.random.default_rng(3)
    d = (3.0 + rng.normal(0, 0.01, (50, 50))).astype(np.float32)
    specks = rng.random(d.shape) < 0.04
    d[specks] = rng.uniform(0.5, 1.5, specks.sum())  # grass blades / flying pixels in front
    res = estimate_methods(FusedDepth(d), [(0, 0, 50, 50)], small_camera(50, 50), methods=METHODS)
    assert res["nearest"].depth_m[0] < 1.0  # the paper's nearest takes a speck
    for m in ROBUST_METHODS:
        assert res[m].depth_m[0] == pytest.approx(3.0, abs=0.03), m


def test_histogram_peak_resists_a_bridge_of_mixed_pixels():
    rng = np.random.default_rng(5)
    obj = 2.0 + rng.normal(0, 0.005, 400)
    wall = 5.0 + rng.normal(0, 0.01, 900)
    bridge = np.linspace(2.05, 4.95, 60)  # mixed pixels at the edges, 5 cm apart: chains a gap rule
    d = np.concatenate([obj, wall, bridge]).astype(np.float32).reshape(1, -1)
    res = estimate_methods(
        FusedDepth(d),
        [(0, 0, d.shape[1], 1)],
        small_camera(d.shape[1], 1),
        methods=("histogram_peak",),
        shrink=0.0,
    )
    assert res["histogram_peak"].depth_m[0] == pytest.approx(2.0, abs=0.02)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.5, 40.0), st.integers(1, 200))
def test_every_method_returns_a_constant_depth(z, n):
    d = np.full((1, n), z, np.float32)
    res = estimate_methods(
        FusedDepth(d), [(0, 0, n, 1)], small_camera(n, 1), methods=METHODS, shrink=0.0
    )
    for m, r in res.items():
        assert r.depth_m[0] == pytest.approx(np.float32(z), rel=1e-6), m
        assert r.valid[0]


def test_default_method_is_a_named_method():
    assert DEFAULT_METHOD in METHODS
    assert (
        estimate_depths(
            FusedDepth(np.ones((4, 4), np.float32)),
            [(0, 0, 4, 4)],
            small_camera(4, 4),
            method="center_cluster",
        ).method
        == "centre_cluster"
    )
    assert (
        estimate_depths(
            FusedDepth(np.ones((4, 4), np.float32)), [(0, 0, 4, 4)], small_camera(4, 4)
        ).method
        == DEFAULT_METHOD
    )


def test_centre_cluster_tells_an_occluder_from_a_thin_object():
    """An occluder entering the box from a side is a near minority like a thin object in front of
    a wall; only the centre weighting tells them apart."""
    rng = np.random.default_rng(11)
    d = (6.0 + rng.normal(0, 0.02, (100, 100))).astype(np.float32)  # the object fills the box
    d[:, :30] = (3.0 + rng.normal(0, 0.01, (100, 30))).astype(np.float32)  # occluder from the left
    res = estimate_methods(
        FusedDepth(d), [(0, 0, 100, 100)], small_camera(100, 100), methods=METHODS, shrink=0.0
    )
    assert res["nearest_cluster"].depth_m[0] == pytest.approx(3.0, abs=0.02)  # takes the occluder
    assert res["centre_cluster"].depth_m[0] == pytest.approx(6.0, abs=0.02)
    assert res["centre_cluster"].n_points[0] == 7000
    assert res["centre_cluster"].frac_camera[0] == 1.0


def test_centre_cluster_prefers_the_centred_object():
    cam = small_camera(40, 40)
    # A person at 5 m filling the middle 40 % of a box whose sides show a wall at 20 m: the
    # centre wins over the majority.
    d = np.full((40, 40), 20.0, np.float32)
    d[:, 12:28] = 5.0
    r = estimate_depths(FusedDepth(d), [(0, 0, 40, 40)], cam, method="centre_cluster", shrink=0.0)
    assert r.depth_m[0] == pytest.approx(5.0)
    # An occluder at 3 m entering from the left third, object at 8 m: the object wins.
    d = np.full((40, 40), 8.0, np.float32)
    d[:, :14] = 3.0
    r = estimate_depths(FusedDepth(d), [(0, 0, 40, 40)], cam, method="centre_cluster", shrink=0.0)
    assert r.depth_m[0] == pytest.approx(8.0)
    # No data: NaN and not valid, never 0.
    r = estimate_depths(
        FusedDepth(np.zeros((40, 40), np.float32)),
        [(0, 0, 40, 40)],
        cam,
        method="centre_cluster",
        shrink=0.4,
    )
    assert math.isnan(r.depth_m[0]) and not r.valid[0]


def test_centre_cluster_on_an_off_centre_majority():
    rng = np.random.default_rng(2)
    d = (5.0 + rng.normal(0, 0.01, (60, 60))).astype(np.float32)
    d[18:42, 18:42] = 2.0  # an object at the centre holding 16% of the pixels
    r = estimate_depths(
        FusedDepth(d), [(0, 0, 60, 60)], small_camera(60, 60), method="centre_cluster", shrink=0.0
    )
    assert r.depth_m[0] == pytest.approx(2.0)
    assert r.spread_m[0] == pytest.approx(0.0, abs=1e-6)
