"""DepthPipeline on ray-cast scenes of exact depth: sources by range, degraded streams, errors."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from factories import (
    Box,
    Scene,
    box_xyxy,
    make_calibration,
    render_depth_m,
    small_lidar,
    synthetic_scan,
)

from wastedepth.errors import InputError
from wastedepth.estimate import DEFAULT_METHOD, METHODS, Status
from wastedepth.fusion import FusionConfig
from wastedepth.io import depth_m_to_z16
from wastedepth.pipeline import DepthPipeline, lidar_model_from_scan
from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, Detections, LidarScan

MODEL = small_lidar(16, azimuth_step_deg=0.4)
NEAR = Box((2.0, -0.3, -1.0), (2.3, 0.1, -0.5))  # camera range (about 2 m)
FAR = Box((5.0, 0.6, -1.0), (5.6, 1.4, 0.2))  # LiDAR range (about 5 m)
SCENE = Scene(sensor_height_m=1.0, wall_x_m=9.0, boxes=(NEAR, FAR))


@pytest.fixture(scope="module")
def frame():
    calib = make_calibration(xyz=(0.0, -0.1, -0.05))
    scan = synthetic_scan(MODEL, SCENE)
    depth = render_depth_m(calib, SCENE)
    boxes = np.stack([box_xyxy(calib, NEAR), box_xyxy(calib, FAR)])
    return calib, scan, depth_m_to_z16(depth), depth, boxes


def test_camera_near_lidar_far(frame):
    calib, scan, raw, depth, boxes = frame
    pipe = DepthPipeline(calib, MODEL)
    fused = pipe.fuse(raw, 0.001, scan)
    res = pipe.estimate_methods(fused, boxes, methods=METHODS)
    near, far = 2.0 - 0.05, 5.0 - 0.05  # camera-frame Z of the box faces (camera 5 cm ahead)
    for m in ("median", "nearest_cluster", "centre_cluster"):
        r = res[m]
        assert r.depth_m[0] == pytest.approx(near, abs=0.01), m
        assert r.depth_m[1] == pytest.approx(far, abs=0.05), m
        assert r.frac_camera[0] == 1.0  # near: the camera's band
        # far: LiDAR where beams landed, far camera depth filling between them
        assert 0 < r.frac_lidar[1] < 1 and r.frac_camera[1] + r.frac_lidar[1] == pytest.approx(1.0)
    # The far face is LiDAR where a beam landed; camera depth fills between the beams.
    x0, y0, x1, y1 = res["median"].region_xyxy[1]
    src = fused.source[y0:y1, x0:x1]
    assert (src == SOURCE_LIDAR).any() and (src == SOURCE_CAMERA).any()
    assert pipe.stats.frames == 1 and pipe.stats.nonfinite_points == 0
    # xyz: the near box's centre in the camera frame (x right, y down).
    xyz = res["median"].xyz_m[0]
    assert xyz[2] == pytest.approx(near, abs=0.01)
    assert xyz[0] == pytest.approx(-(-0.3 + 0.1) / 2 * 1.0, abs=0.05)


def test_densification_adds_points(frame):
    calib, scan, *_ = frame
    one = DepthPipeline(calib, MODEL, FusionConfig(densify_factor=1))
    two = DepthPipeline(calib, MODEL, FusionConfig(densify_factor=2))
    n1 = np.count_nonzero(one.lidar_depth(scan))
    n2 = np.count_nonzero(two.lidar_depth(scan))
    assert n2 > 1.5 * n1


def test_camera_only_and_lidar_only(frame):
    calib, scan, raw, depth, boxes = frame
    pipe = DepthPipeline(calib, MODEL)
    cam = pipe.fuse(raw, 0.001, None)
    assert not (cam.source == SOURCE_LIDAR).any()
    r = pipe.estimate(cam, boxes)
    assert r.valid.all() and r.method == DEFAULT_METHOD and (r.frac_camera == 1).all()
    lid = pipe.fuse(None, 0.001, scan)
    assert not (lid.source == SOURCE_CAMERA).any()
    r = pipe.estimate(lid, boxes, method="median")
    assert r.depth_m[1] == pytest.approx(4.95, abs=0.05) and r.frac_lidar[1] == 1.0
    none = pipe.fuse(None, 0.001, None)
    r = pipe.estimate(none, boxes)
    assert not r.valid.any() and (r.status == Status.NO_DEPTH).all()
    assert [d["depth_m"] for d in r.to_dicts()] == [None, None]


def test_nan_points_dropped_and_counted_and_empty_scan(frame):
    calib, scan, raw, *_ = frame
    pipe = DepthPipeline(calib, MODEL)
    clean = pipe.fuse(raw, 0.001, scan).copy()
    xyz = scan.xyz.copy()
    xyz[::50] = np.nan
    xyz[1::97, 1] = np.inf
    bad = LidarScan(xyz=xyz, ring=scan.ring)
    n_bad = int((~np.isfinite(xyz).all(axis=1)).sum())
    fused = pipe.fuse(raw, 0.001, bad)
    assert pipe.stats.last_nonfinite == n_bad and pipe.stats.nonfinite_points == n_bad
    assert np.isfinite(fused.depth_m).all()
    assert (fused.source == SOURCE_LIDAR).sum() > 0.8 * (clean.source == SOURCE_LIDAR).sum()
    empty = pipe.fuse(raw, 0.001, LidarScan(xyz=np.zeros((0, 3), np.float32)))
    assert not (empty.source == SOURCE_LIDAR).any() and (empty.source == SOURCE_CAMERA).any()
    assert pipe.stats.last_nonfinite == 0


def test_size_mismatch_names_both_sizes(frame):
    calib, *_ = frame
    pipe = DepthPipeline(calib, MODEL)
    with pytest.raises(InputError, match=r"320x240.*640x480"):
        pipe.fuse(np.zeros((240, 320), np.uint16), 0.001, None)


def test_detections_and_their_masks(frame):
    calib, scan, raw, depth, boxes = frame
    pipe = DepthPipeline(calib, MODEL)
    fused = pipe.fuse(raw, 0.001, scan)
    masks = np.zeros((2, 480, 640), bool)
    for i, (x0, y0, x1, y1) in enumerate(np.round(boxes).astype(int)):
        masks[i, y0 + 2 : y1 - 2, x0 + 2 : x1 - 2] = True
    det = Detections(boxes, [0.9, 0.8], [0, 1], ("carton", "can"), masks)
    by_box = pipe.estimate(fused, det, method="median")
    by_mask = pipe.estimate(fused, det, masks=True, method="median")
    assert by_mask.used_mask and not by_box.used_mask
    assert by_mask.depth_m == pytest.approx(by_box.depth_m, abs=0.05)
    with pytest.raises(InputError, match="masks=True"):
        pipe.estimate(fused, boxes, masks=True)


def test_buffers_reused_and_no_growth(frame):
    calib, scan, raw, _, boxes = frame
    pipe = DepthPipeline(calib, MODEL)
    a = pipe.fuse(raw, 0.001, scan)
    assert pipe.fuse(raw, 0.001, scan).depth_m is a.depth_m
    for _ in range(5):
        pipe.estimate(pipe.fuse(raw, 0.001, scan), boxes)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    for _ in range(30):
        pipe.estimate(pipe.fuse(raw, 0.001, scan), boxes)
    grown = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    assert grown < 50_000  # bytes: nothing kept per frame


def test_lidar_model_from_a_ringless_scan():
    scan = synthetic_scan(MODEL, SCENE, with_ring=False)
    m = lidar_model_from_scan(scan)
    assert m.n_rings == 16
    assert np.allclose(sorted(m.elevations_deg), sorted(MODEL.elevations_deg), atol=0.1)
    with pytest.raises(InputError, match="too few"):
        lidar_model_from_scan(np.zeros((5, 3), np.float32))
