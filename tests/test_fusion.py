"""Fusion rules of wastedepth.fusion, pixel by pixel, and the buffer reuse of the Fuser."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.errors import ConfigError, InputError
from wastedepth.fusion import Fuser, FusionConfig, fuse_depth
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, SOURCE_NONE

CFG = FusionConfig()


def expected_pixel(c: float, lid: float, cfg: FusionConfig = CFG) -> tuple[float, int]:
    """The documented rules, written out for one pixel (the oracle; float32 thresholds, as the
    images are float32)."""
    f = np.float32
    c, lid = f(c), f(lid)
    if f(cfg.camera_min_m) <= c <= f(cfg.camera_max_m):
        return float(c), SOURCE_CAMERA
    if lid > 0 and lid >= f(cfg.lidar_min_m):
        return float(lid), SOURCE_LIDAR
    if f(cfg.camera_max_m) < c <= f(cfg.camera_fill_max_m):
        return float(c), SOURCE_CAMERA
    if lid > 0:
        return float(lid), SOURCE_LIDAR
    return 0.0, SOURCE_NONE


# (camera metres, LiDAR metres) -> (fused, source): every case the module docstring names.
CASES = [
    ((1.5, 0.0), (1.5, SOURCE_CAMERA)),  # camera in range, no LiDAR
    ((1.5, 5.0), (1.5, SOURCE_CAMERA)),  # camera in range beats LiDAR behind
    ((2.0, 1.0), (2.0, SOURCE_CAMERA)),  # camera in range beats a near LiDAR return
    ((0.3, 0.0), (0.3, SOURCE_CAMERA)),  # band edges are inclusive
    ((3.0, 0.0), (3.0, SOURCE_CAMERA)),
    ((4.0, 4.2), (4.2, SOURCE_LIDAR)),  # camera beyond 3 m, LiDAR present -> LiDAR
    ((4.0, 2.0), (4.0, SOURCE_CAMERA)),  # both out of band: the camera (rule 3 before 4)
    ((4.0, 0.0), (4.0, SOURCE_CAMERA)),  # camera beyond 3 m, no LiDAR -> camera fills
    ((12.0, 0.0), (0.0, SOURCE_NONE)),  # camera beyond its fill limit -> invalid
    ((0.0, 6.0), (6.0, SOURCE_LIDAR)),  # camera invalid -> LiDAR
    ((0.0, 1.0), (1.0, SOURCE_LIDAR)),  # camera invalid -> even a near LiDAR return
    ((0.2, 0.0), (0.0, SOURCE_NONE)),  # camera under its minimum -> invalid
    ((0.2, 2.5), (2.5, SOURCE_LIDAR)),
    ((0.0, 0.0), (0.0, SOURCE_NONE)),
]


def test_lidar_min_zero_lets_every_return_win_outside_the_camera_band():
    cfg = FusionConfig(lidar_min_m=0.0)
    fd = Fuser(1, 1, cfg).fuse(np.array([[4000]], np.uint16), 0.001, np.array([[2.0]], np.float32))
    assert (fd.depth_m[0, 0], fd.source[0, 0]) == (2.0, SOURCE_LIDAR)


@pytest.mark.parametrize(("inputs", "want"), CASES)
def test_documented_cases(inputs, want):
    c, lv = inputs
    raw = np.array([[round(c * 1000)]], np.uint16)
    lid = np.array([[lv]], np.float32)
    fd = Fuser(1, 1).fuse(raw, 0.001, lid)
    assert fd.depth_m[0, 0] == pytest.approx(want[0], abs=1e-6)
    assert fd.source[0, 0] == want[1]
    assert expected_pixel(c, lv) == (pytest.approx(want[0]), want[1])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.integers(0, 15000), min_size=12, max_size=12),
    st.lists(st.one_of(st.just(0.0), st.floats(0.0625, 80.0, width=32)), min_size=12, max_size=12),
    st.floats(0.1, 1.0),
    st.floats(1.0, 6.0),
    st.floats(0.0, 8.0),
)
def test_matches_oracle(raw, lidar, cmin, cmax, lmin):
    cfg = FusionConfig(camera_min_m=cmin, camera_max_m=cmax, lidar_min_m=lmin)
    raw_a = np.array(raw, np.uint16).reshape(3, 4)
    lid = np.array(lidar, np.float32).reshape(3, 4)
    fd = Fuser(4, 3, cfg).fuse(raw_a, 0.001, lid)
    cam_m = raw_a.astype(np.float32) * np.float32(0.001)
    for (r, col), c in np.ndenumerate(cam_m):
        d, s = expected_pixel(float(c), float(lid[r, col]), cfg)
        assert fd.source[r, col] == s
        assert fd.depth_m[r, col] == pytest.approx(d, rel=1e-6)


def test_camera_only_and_lidar_only():
    raw = np.array([[1500, 0, 5000]], np.uint16)
    lid = np.array([[0.0, 7.0, 8.0]], np.float32)
    cam_only = Fuser(3, 1).fuse(raw, 0.001, None)
    assert cam_only.depth_m[0].tolist() == pytest.approx([1.5, 0.0, 5.0])
    assert cam_only.source.tolist() == [[SOURCE_CAMERA, SOURCE_NONE, SOURCE_CAMERA]]
    lid_only = Fuser(3, 1).fuse(None, 0.001, lid)
    assert lid_only.depth_m.tolist() == [[0.0, 7.0, 8.0]]
    assert lid_only.source.tolist() == [[SOURCE_NONE, SOURCE_LIDAR, SOURCE_LIDAR]]
    nothing = Fuser(3, 1).fuse(None, 0.001, None)
    assert not nothing.depth_m.any() and not nothing.source.any()


def test_float_metres_camera_and_nan_holes():
    cam = np.array([[1.0, np.nan, np.inf, 2.0]], np.float32)
    fd = fuse_depth(cam, np.array([[0.0, 5.0, 0.0, 9.0]], np.float32))
    assert fd.depth_m[0].tolist() == [1.0, 5.0, 0.0, 2.0]
    assert fd.source.tolist() == [[SOURCE_CAMERA, SOURCE_LIDAR, SOURCE_NONE, SOURCE_CAMERA]]


def test_depth_scale_applies():
    fd = Fuser(1, 1).fuse(np.array([[200]], np.uint16), 0.01, None)  # 200 x 1 cm = 2 m
    assert fd.depth_m[0, 0] == pytest.approx(2.0)


def test_size_mismatch_names_both_sizes():
    fuser = Fuser(640, 480)
    with pytest.raises(InputError, match=r"640x480.*1242x375"):
        fuser.fuse(np.zeros((375, 1242), np.uint16), 0.001, None)
    with pytest.raises(InputError, match="LiDAR"):
        fuser.fuse(None, 0.001, np.zeros((10, 10), np.float32))
    with pytest.raises(InputError, match="uint16"):
        fuser.fuse(np.zeros((480, 640), np.int32), 0.001, None)
    with pytest.raises(InputError, match="depth_scale"):
        fuser.fuse(np.zeros((480, 640), np.uint16), 0.0, None)


def test_bad_config():
    with pytest.raises(ConfigError):
        FusionConfig(camera_min_m=3.0, camera_max_m=1.0)
    with pytest.raises(ConfigError):
        FusionConfig(densify_factor=0)
    with pytest.raises(ConfigError):
        FusionConfig(lidar_min_m=float("nan"))


def test_buffers_are_reused_and_copy_keeps_a_frame():
    fuser = Fuser(64, 48)
    raw = np.full((48, 64), 1000, np.uint16)
    a = fuser.fuse(raw, 0.001, None)
    kept = a.copy()
    b = fuser.fuse(raw * 2, 0.001, None)
    assert a.depth_m is b.depth_m  # the same buffers, frame after frame
    assert np.all(kept.depth_m == 1.0) and np.all(b.depth_m == 2.0)


def test_no_per_frame_allocation_of_frame_buffers():
    fuser = Fuser(640, 480)
    rng = np.random.default_rng(1)
    raw = rng.integers(0, 6000, (480, 640)).astype(np.uint16)
    lid = np.where(rng.random((480, 640)) < 0.05, rng.uniform(0.5, 30, (480, 640)), 0).astype(
        np.float32
    )
    fuser.fuse(raw, 0.001, lid)
    tracemalloc.start()
    for _ in range(20):
        fuser.fuse(raw, 0.001, lid)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 480 * 640  # less than one byte per pixel: no frame-sized temporaries


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 6.0), st.booleans())
def test_sparse_lidar_path_equals_dense(seed, lmin, with_camera):
    rng = np.random.default_rng(seed)
    h, w = 12, 16
    raw = rng.integers(0, 12000, (h, w)).astype(np.uint16)
    hits = rng.integers(0, h * w, 60)
    z = rng.uniform(0.2, 20.0, 60).astype(np.float32)
    buf = np.full(h * w, np.inf, np.float32)
    np.minimum.at(buf, hits, z)
    lid = np.where(np.isfinite(buf), buf, 0).astype(np.float32).reshape(h, w)
    cfg = FusionConfig(lidar_min_m=lmin)
    cam = raw if with_camera else None
    dense = Fuser(w, h, cfg).fuse(cam, 0.001, lid).copy()
    sparse = Fuser(w, h, cfg).fuse(cam, 0.001, lid, lidar_flat=hits)
    assert np.array_equal(dense.depth_m, sparse.depth_m)
    assert np.array_equal(dense.source, sparse.source)
