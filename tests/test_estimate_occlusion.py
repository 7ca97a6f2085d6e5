"""Occlusion-aware estimation: the objects of a frame inform each other (estimate.occlusion)."""

from __future__ import annotations

import numpy as np
import pytest

from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate import (
    DEFAULT_METHOD,
    PAPER_METHODS,
    ROBUST_METHODS,
    estimate_depths,
    estimate_methods,
)
from wastedepth.eval.runner import FUSED, fuse_frame
from wastedepth.eval.sim import OperatingPoint, load_detector, match, run_detector
from wastedepth.simulate import Simulator, load_scenario
from wastedepth.types import SOURCE_CAMERA, FusedDepth

CAM = CameraIntrinsics(K=[[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]], width=640, height=480)


def two_boxes(far_m=4.0, near_m=2.0, bg_m=10.0):
    """A wall at ``bg_m``; a far object [200, 300) x [100, 300) at ``far_m``; a nearer object
    [230, 330) x [180, 330) at ``near_m`` covering the far one's centre and lower part."""
    d = np.full((480, 640), bg_m, np.float32)
    d[100:300, 200:300] = far_m
    d[180:330, 230:330] = near_m
    src = np.full(d.shape, SOURCE_CAMERA, np.uint8)
    boxes = np.array([[200, 100, 300, 300], [230, 180, 330, 330]], float)
    return FusedDepth(d, src), boxes


def test_farther_object_of_a_constructed_overlap_is_exact():
    fused, boxes = two_boxes()
    # Alone, the far box's centre lies on the near object: every method reads the occluder.
    alone = estimate_depths(fused, boxes[:1], CAM, method=DEFAULT_METHOD)
    assert alone.depth_m[0] == pytest.approx(2.0)
    assert alone.occluded[0] == 0.0  # nothing else in the frame to tell it otherwise
    both = estimate_depths(fused, boxes, CAM, method=DEFAULT_METHOD)
    assert both.depth_m.tolist() == [4.0, 2.0]  # exact: the far object's own pixels only
    assert 0.3 < both.occluded[0] < 0.9 and both.occluded[1] == 0.0
    assert both.confidence[0] < both.confidence[1] <= 1.0
    assert both.xyz_m[0, 2] == 4.0


def test_every_project_method_reads_the_far_object_the_paper_methods_read_it_alone():
    fused, boxes = two_boxes()
    res = estimate_methods(fused, boxes, CAM, methods=ROBUST_METHODS + PAPER_METHODS)
    for m in ROBUST_METHODS:
        assert res[m].depth_m[0] == pytest.approx(4.0, abs=1e-6), m
        assert res[m].depth_m[1] == pytest.approx(2.0, abs=1e-6), m
    for m in PAPER_METHODS:
        assert np.isnan(res[m].occluded).all() and np.isnan(res[m].confidence).all(), m
    assert res["median"].depth_m[0] == pytest.approx(2.0)  # the paper's median: the occluder


def test_objects_side_by_side_at_one_depth_keep_their_pixels():
    d = np.full((480, 640), 10.0, np.float32)
    d[100:300, 200:330] = 3.0  # one surface, two overlapping boxes on it
    fused = FusedDepth(d, np.full(d.shape, SOURCE_CAMERA, np.uint8))
    boxes = np.array([[200, 100, 280, 300], [250, 100, 330, 300]], float)
    r = estimate_depths(fused, boxes, CAM, method=DEFAULT_METHOD)
    assert r.depth_m.tolist() == [3.0, 3.0]
    assert r.occluded.tolist() == [0.0, 0.0]


def test_occluder_in_front_of_the_background_only_is_not_mistaken():
    """A near object whose box overlaps a far object's box keeps its own depth, and the far
    object is not stripped to the background when the near one covers little of it."""
    fused, boxes = two_boxes()
    boxes[1] = [290, 100, 390, 300]  # the near box barely touches the far one
    d = fused.depth_m.copy()
    d[:, :] = 10.0
    d[100:300, 200:300] = 4.0
    d[100:300, 295:390] = 2.0
    fused = FusedDepth(d, fused.source)
    r = estimate_depths(fused, boxes, CAM, method=DEFAULT_METHOD)
    assert r.depth_m.tolist() == [4.0, 2.0]


def _scene(near_xyxy, near_m=2.0, far_xyxy=(200, 100, 300, 300), far_m=4.0, bg_m=10.0):
    """A wall at ``bg_m``, a far object filling ``far_xyxy`` at ``far_m`` and a nearer one
    filling ``near_xyxy`` at ``near_m`` (integer pixel boxes, exclusive ends)."""
    d = np.full((480, 640), bg_m, np.float32)
    x0, y0, x1, y1 = far_xyxy
    d[y0:y1, x0:x1] = far_m
    x0, y0, x1, y1 = near_xyxy
    d[y0:y1, x0:x1] = near_m
    return FusedDepth(d, np.full(d.shape, SOURCE_CAMERA, np.uint8))


def test_a_narrow_object_dead_in_front_of_the_far_box_centre_leaves_it():
    """A tall bottle before a carton, centred on the carton's box (the boxes' centres nearly
    coincide, which once left the carton read at the bottle, 1.1 m short in simulation)."""
    near = (235, 150, 265, 260)
    fused = _scene(near)
    boxes = np.array([[200, 100, 300, 300], near], float)
    r = estimate_depths(fused, boxes, CAM)
    assert r.depth_m.tolist() == [4.0, 2.0]
    assert r.occluded[0] > 0.3


def test_a_nearer_object_whose_region_lies_in_the_far_box_gives_its_surface_back():
    """The far object's box was drawn over both (its visible top and the near object below):
    the near one's region lies wholly inside the far box, so only its whole region says the
    cluster is its own."""
    near = (220, 180, 280, 300)
    fused = _scene(near, far_xyxy=(215, 120, 285, 180))
    boxes = np.array([[215, 120, 285, 300], near], float)
    alone = estimate_depths(fused, boxes[:1], CAM)
    assert alone.depth_m[0] == pytest.approx(2.0)  # its centre lies on the near object
    r = estimate_depths(fused, boxes, CAM)
    assert r.depth_m.tolist() == [4.0, 2.0]


def test_a_loose_box_reaching_over_a_farther_object_reads_its_own():
    """The near object's box reaches up over the farther object seen above it (boxed too), so
    its centre, and most of its region, lie on the farther surface: that surface is the far
    box's, and the near object is read at its own."""
    near = (220, 200, 280, 260)
    fused = _scene(near, far_xyxy=(215, 100, 285, 200))
    boxes = np.array([[220, 120, 280, 260], [215, 100, 285, 200]], float)
    alone = estimate_depths(fused, boxes[:1], CAM)
    assert alone.depth_m[0] == pytest.approx(4.0)
    r = estimate_depths(fused, boxes, CAM)
    assert r.depth_m.tolist() == [2.0, 4.0]


def test_two_objects_in_one_box_do_not_swap_depths():
    """Two detections with the same box (one per object, a near one below a far one seen above
    it): the boxes cannot say which is in front, so both keep the surface both read and the
    near one is read right, instead of each giving it to the other."""
    fused = _scene((220, 180, 280, 300), far_xyxy=(220, 120, 280, 180))
    boxes = np.array([[220, 120, 280, 300], [220, 120, 280, 300]], float)
    r = estimate_depths(fused, boxes, CAM)
    assert r.depth_m.tolist() == [2.0, 2.0]


def test_boxes_drawn_twice_on_one_object_keep_it():
    """A whole-object box and a tighter one inside it, both on the one object before a wall:
    each region lies in the other's box, and taking the shared surface from the outer box
    would leave the wall, which fills the space around that box as well."""
    object_xyxy = (240, 140, 300, 300)
    fused = _scene(object_xyxy, near_m=3.0, far_xyxy=object_xyxy, far_m=3.0)
    boxes = np.array([[225, 120, 315, 320], [238, 138, 302, 302]], float)
    for shrink in (0.0, 0.4):
        r = estimate_depths(fused, boxes, CAM, shrink=shrink)
        assert r.depth_m.tolist() == [3.0, 3.0], shrink


def test_masks_bound_the_region():
    fused, boxes = two_boxes()
    masks = np.zeros((2, 480, 640), bool)
    masks[0, 100:180, 200:300] = True  # the far object's visible part
    masks[0, 180:300, 200:230] = True
    masks[1, 180:330, 230:330] = True
    r = estimate_depths(fused, boxes, CAM, method=DEFAULT_METHOD, masks=masks)
    assert r.depth_m.tolist() == [4.0, 2.0]
    assert r.used_mask


def test_to_dicts_carries_occluded_and_confidence():
    fused, boxes = two_boxes()
    recs = estimate_depths(fused, boxes, CAM).to_dicts(["far", "near"])
    assert recs[0]["label"] == "far" and 0 < recs[0]["occluded"] < 1
    assert 0 <= recs[0]["confidence"] <= 1
    med = estimate_depths(fused, boxes, CAM, method="median").to_dicts()
    assert med[0]["occluded"] is None and med[0]["confidence"] is None


@pytest.fixture(scope="module")
def exp3():
    # The simulation-only model's boxes: it finds this half-hidden can at 3.6 m, which the
    # bundled real-image model (simulated recall 0.76 at 3-4.5 m) misses at 0.25; what is tested
    # is the estimator reading a detector's boxes together, not the detector.
    from wastedepth.detect import default_model_path

    detector, note = load_detector(default_model_path().with_name("wastedet_sim.onnx"))
    assert detector is not None, note
    return Simulator(load_scenario("paper_exp3")), detector


@pytest.mark.parametrize("frame", [0, 1, 2])
def test_half_occluded_can_of_paper_exp3(exp3, frame):
    """Object 4 (a tall can 47 % visible behind a carton, 3.57 m) with a detector's boxes: read
    at its occluder (0.44 m short) before the frame's objects informed each other."""
    sim, detector = exp3
    fr = sim.frame(frame)
    fused = fuse_frame(FUSED, fr, sim.rig.lidar)
    can = fr.truth[4]
    assert can.class_name == "metal" and can.visible_fraction < 0.5
    dets = run_detector(detector, fr.rgb, OperatingPoint("conf 0.25", conf=0.25))
    idx = match(np.array([t.xyxy for t in fr.truth]), dets.xyxy, dets.score)
    assert idx[4] >= 0, "the simulation-only detector finds the can"
    r = estimate_depths(fused, dets, fr.calib.camera)
    k = int(idx[4])
    assert abs(r.depth_m[k] - can.depth_m) <= 0.05
    assert r.occluded[k] > 0.3
    # The carton in front keeps its own depth.
    carton = int(idx[3])
    assert abs(r.depth_m[carton] - fr.truth[3].depth_m) <= 0.05


def _reference_refine(boxes, pixels, first, support, params, depth_m=None):
    """The occlusion step as it was before its work was bounded (issue 24): every object
    against every other, no budget. The reference the bounded one must equal on real frames."""
    from wastedepth.estimate import occlusion as occ
    from wastedepth.estimate.paper import Support
    from wastedepth.estimate.regions import Pixels

    n = len(boxes)
    cur = list(first)
    occluded = np.full(n, np.nan)  # not assessed: no depth pixels, or no depth at the end
    for _ in range(occ.ROUNDS):
        nxt = list(cur)
        for i in range(n):
            px = pixels[i]
            if not isinstance(px, Pixels) or not len(px.vals):
                continue
            others = [
                j
                for j in range(n)
                if j != i and isinstance(cur[j], Support) and occ._overlaps(boxes[j], px.region)
            ]
            others = [
                j
                for j in others
                if occ._not_behind(first[i], cur[j], params)
                and occ._owns_its_cluster(pixels[j], cur[j], boxes[i], params)
                and not occ._keeps_shared(depth_m, boxes, i, j, cur, params)
            ]
            if not others:
                continue
            nested = {j for j in others if occ._region_inside(pixels[j], boxes[i], params)}
            nxt[i] = occ._without_nearer(
                i, px, first[i], others, boxes, cur, support, params, depth_m, nested
            )
        cur = nxt
    for i, px in enumerate(pixels):
        if isinstance(px, Pixels) and len(px.vals) and isinstance(cur[i], Support):
            occluded[i] = occ._hidden_share(i, px, cur, pixels, boxes, params)
    return cur, occluded


def _random_frame(rng: np.random.Generator):
    """A wall 8-12 m away before which 2-6 objects (20-120 px a side) stand at 1-7 m, each
    detected by a box drawn a few pixels off; most objects after the first stand partly in
    front of an earlier one, over its centre (the case the occlusion step is for). Half the
    frames are read mostly by the LiDAR (the frustum method's 3D path), half by the camera."""
    from wastedepth.types import SOURCE_LIDAR

    d = np.full((480, 640), rng.uniform(8, 12), np.float32)
    boxes, depths = [], []
    for k in range(rng.integers(2, 7)):
        w, h = rng.uniform(20, 120, 2)
        if k and rng.random() < 0.7:  # in front of an earlier object, over its centre
            j = int(rng.integers(k))
            cx, cy = (boxes[j][0] + boxes[j][2]) / 2, (boxes[j][1] + boxes[j][3]) / 2
            x0, y0 = cx - rng.uniform(0.1, 0.9) * w, cy - rng.uniform(0.1, 0.9) * h
            z = depths[j] - rng.uniform(0.5, 2.0)
        else:
            x0, y0, z = rng.uniform(0, 560), rng.uniform(0, 400), rng.uniform(3, 7)
        x0, y0 = max(x0, 0.0), max(y0, 0.0)
        x1, y1, z = min(x0 + w, 640), min(y0 + h, 480), max(z, 0.8)
        r = d[int(y0) : int(y1), int(x0) : int(x1)]
        np.minimum(r, z, out=r)
        boxes.append([x0, y0, x1, y1])
        depths.append(z)
    seen = np.clip(np.array(boxes) + rng.normal(0, 3, (len(boxes), 4)), 0, [640, 480, 640, 480])
    d += rng.normal(0, 0.02, d.shape).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = 0.0
    src = np.full(d.shape, SOURCE_CAMERA, np.uint8)
    if rng.random() < 0.5:
        src[rng.random(d.shape) < 0.8] = SOURCE_LIDAR
    src[d == 0] = 0
    return FusedDepth(d, src), seen


def test_bounded_occlusion_step_equals_the_reference_on_random_frames(monkeypatch):
    """On frames of a few objects (what a detector sees) the bounded step never reaches its
    bounds: every project method gives exactly what the unbounded reference gives."""
    import wastedepth.estimate.core as core

    rng = np.random.default_rng(24)
    frames = [_random_frame(rng) for _ in range(16)]
    fast = [estimate_methods(f, b, CAM, methods=ROBUST_METHODS) for f, b in frames]
    monkeypatch.setattr(core, "refine", _reference_refine)
    ref = [estimate_methods(f, b, CAM, methods=ROBUST_METHODS) for f, b in frames]
    monkeypatch.setattr(core, "refine", lambda b, px, first, *a: (list(first), np.zeros(len(b))))
    alone = [estimate_methods(f, b, CAM, methods=ROBUST_METHODS) for f, b in frames]
    moved = 0
    for got, want, unrefined in zip(fast, ref, alone, strict=True):
        for m in ROBUST_METHODS:
            for field in ("depth_m", "status", "n_points", "spread_m", "occluded", "confidence"):
                np.testing.assert_array_equal(getattr(got[m], field), getattr(want[m], field))
            moved += int(np.sum(np.abs(want[m].depth_m - unrefined[m].depth_m) > 0.1))
    assert moved >= 10, f"the step moved only {moved} depths: the frames must test it"


def test_occlusion_work_is_bounded_whatever_the_box_count():
    """1000 overlapping boxes (a buggy model's or an attacker's): the step reads at most its
    budget of pairs, each reading at most one re-estimate, instead of growing with N^2."""
    from wastedepth.estimate import occlusion as occ
    from wastedepth.estimate.regions import object_pixels, shrink_boxes

    rng = np.random.default_rng(1)
    fused, _ = _random_frame(rng)
    xy = rng.uniform(0, 400, (1000, 2))
    boxes = np.hstack([xy, xy + rng.uniform(60, 240, (1000, 2))]).clip(0, [640, 480, 640, 480])
    regions = shrink_boxes(boxes, 0.4, 640, 480)
    pixels = [object_pixels(fused, boxes[i], regions[i], None, True) for i in range(len(boxes))]
    from wastedepth.estimate.robust import RobustParams, robust_support

    params = RobustParams()
    calls = [0]

    def support(i, px):
        calls[0] += 1
        return robust_support("centre_cluster", px.vs, px.vals, px.srcs, params, box=boxes[i],
                              region=px.region, sel=px.sel)  # fmt: skip

    first = [support(i, px) for i, px in enumerate(pixels)]
    calls[0] = 0
    est, occluded = occ.refine(boxes, pixels, first, support, params, fused.depth_m)
    assert calls[0] <= occ.ROUNDS * occ.MAX_PAIRS, calls[0]
    assert len(est) == 1000 and np.isnan(occluded).sum() > 900  # past the budget: not assessed
    assert occ.overlapping(boxes[:3], [None, regions[0]]) == [
        [],
        [j for j in range(3) if occ._overlaps(boxes[j], tuple(regions[0]))],
    ]
