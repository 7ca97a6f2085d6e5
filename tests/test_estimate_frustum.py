"""The frustum method: the points in a box clustered in 3D (estimate.frustum), as properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate import Status, estimate_depths
from wastedepth.estimate.frustum import back_project_pixels, cell_clusters
from wastedepth.estimate.regions import back_project
from wastedepth.types import SOURCE_LIDAR, SOURCE_NONE, FusedDepth

CAM = CameraIntrinsics(K=[[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]], width=640, height=480)
BOX = np.array([[260.0, 180.0, 380.0, 300.0]])


def lidar_image(points_uvz: list[tuple[int, int, float]]) -> FusedDepth:
    d = np.zeros((480, 640), np.float32)
    for u, v, z in points_uvz:
        d[v, u] = z
    return FusedDepth(d, np.where(d > 0, SOURCE_LIDAR, SOURCE_NONE).astype(np.uint8))


@st.composite
def object_and_background(draw):
    """A compact object near the box centre (sparse LiDAR rows) and any background: scattered
    points, a wall, ground rows, nearer specks at the box edges, at depths apart from it.

    The background holds at most 3x the object's points (up to 600): the box is drawn around
    the object. Beyond that the "background" is what the box is about: hypothesis found 214
    wall points beating a 30-point object that fills 1 % of a 120 px box, and 197 specks in
    front chaining into one surface; no detector draws those boxes around that object."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    z_obj = draw(st.floats(2.0, 40.0))
    pts = []
    # The object: 3-6 LiDAR rows of 10-40 points, a 0.5-1 m wide blob at z_obj +- 5 cm.
    for v in range(220, 220 + 8 * draw(st.integers(3, 6)), 8):
        for u in range(300, 300 + draw(st.integers(10, 40))):
            pts.append((u, v, z_obj + float(rng.normal(0, 0.02))))
    kind = draw(st.sampled_from(["scatter", "wall", "edges"]))
    n_bg = draw(st.integers(0, min(600, 3 * len(pts))))
    margin = 0.15 * z_obj + 1.0  # the background stays out of the object's 3D neighbourhood
    for _ in range(n_bg):
        u, v = int(rng.integers(260, 380)), int(rng.integers(180, 300))
        if 298 <= u <= 342 and 218 <= v <= 270:
            continue  # the object's own pixels
        if kind == "wall":
            z = z_obj + margin + 5.0
        elif kind == "edges":  # nearer specks where occluders and ground enter a box
            u = int(rng.choice([int(rng.integers(260, 275)), int(rng.integers(365, 380))]))
            z = max(0.5, z_obj - margin - float(rng.uniform(0, 3)))
        else:
            z = float(
                rng.choice(
                    [
                        rng.uniform(0.5, max(0.6, z_obj - margin)),
                        rng.uniform(z_obj + margin, z_obj + margin + 60),
                    ]
                )
            )
        pts.append((u, v, z))
    return z_obj, pts


@given(object_and_background())
@settings(max_examples=60, deadline=None)
def test_a_lone_cluster_is_found_whatever_the_background(case):
    z_obj, pts = case
    r = estimate_depths(lidar_image(pts), BOX, CAM, method="frustum", shrink=0.0)
    assert r.status[0] == Status.OK
    assert abs(r.depth_m[0] - z_obj) < 0.1
    assert r.frac_lidar[0] == 1.0


@given(st.integers(0, 300), st.floats(1.0, 60.0))
@settings(max_examples=30, deadline=None)
def test_a_box_with_no_points_reports_no_depth_never_zero(n_outside, z):
    rng = np.random.default_rng(n_outside)
    pts = [(int(rng.integers(0, 250)), int(rng.integers(0, 480)), z) for _ in range(n_outside)]
    r = estimate_depths(lidar_image(pts), BOX, CAM, method="frustum", shrink=0.0)
    assert r.status[0] == Status.NO_DEPTH and not r.valid[0]
    assert np.isnan(r.depth_m[0]) and r.to_dicts()[0]["depth_m"] is None


def test_cell_clusters_split_at_gaps_in_every_axis():
    p = np.array(
        [[0.0, 0.0, 5.0], [0.05, 0.0, 5.0], [0.0, 0.5, 5.0], [0.0, 0.0, 5.5], [0.1, 0.1, 5.1]]
    )
    lab = cell_clusters(p, 0.1).tolist()
    assert lab[0] == lab[1] == lab[4]  # neighbouring cells, diagonal ones included
    assert len({lab[0], lab[2], lab[3]}) == 3  # 0.5 m up, 0.5 m back: apart
    assert sorted(set(lab)) == [0, 1, 2]
    assert len(cell_clusters(np.zeros((0, 3)), 0.1)) == 0


def test_back_projection_agrees_with_the_regions_one():
    u = np.array([0.0, 320.0, 639.0])
    v = np.array([0.0, 240.0, 479.0])
    z = np.array([1.0, 2.0, 3.0])
    ref = back_project(np.stack([u, v], axis=1), z, CAM)
    assert back_project_pixels(u, v, z, CAM) == pytest.approx(ref)


def test_ground_in_front_of_the_object_is_not_chained_to_it():
    """Ground rows across the box bottom, each 0.35 m nearer than the last (a LiDAR's rings on
    the road in front of the object's foot): along depth alone they chain into the object's
    cluster (gaps under the 0.48 m tolerance at 12 m) and drag it 1.4 m near; in 3D each ring
    is apart from the object and the next ring."""
    pts = []
    z_obj = 12.0
    for v in range(215, 255, 8):
        for u in range(305, 335):
            pts.append((u, v, z_obj))
    for k, v in enumerate(range(262, 300, 5)):
        for u in range(262, 378):
            pts.append((u, v, 11.65 - k * 0.35))
    fused = lidar_image(pts)
    r = estimate_depths(fused, BOX, CAM, method="frustum", shrink=0.0)
    assert r.depth_m[0] == pytest.approx(z_obj, abs=0.01) and r.n_points[0] == 150
    depth_only = estimate_depths(fused, BOX, CAM, method="centre_cluster", shrink=0.0)
    assert depth_only.depth_m[0] < z_obj - 1.0
