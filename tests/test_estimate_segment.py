"""segment3d (estimate.segment) and the per-scan ground (estimate.ground): constructed scenes
where each rule decides the answer, real KITTI and VLP-16 scans, and the out-of-sample split."""

from __future__ import annotations

import numpy as np
import pytest

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, CameraIntrinsics
from wastedepth.estimate import REASONS, RobustParams, Status, estimate_depths
from wastedepth.estimate.ground import fit_ground, ground_model
from wastedepth.eval.real.kitti_cv import choose_out_of_frame
from wastedepth.fusion import FusionConfig
from wastedepth.pipeline import DepthPipeline
from wastedepth.sensors import LidarModel
from wastedepth.types import Detections, FusedDepth, LidarScan

CAM = CameraIntrinsics(K=[[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]], width=640, height=480)
HEIGHT_M = 0.8  # LiDAR above the ground; the camera 0.1 m below it


def _calib() -> Calibration:
    T = np.eye(4)
    T[:3, :3] = R_OPTICAL_FROM_LIDAR
    T[:3, 3] = [0.0, -0.1, 0.0]
    return Calibration(CAM, T)


def _cast(d: np.ndarray, boxes) -> np.ndarray:
    """Distance along unit LiDAR-frame rays ``d`` (n, 3) from the origin to the ground plane
    (z = -HEIGHT_M) and the axis-aligned ``boxes`` [(lo, hi)], inf where nothing is hit."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < 0, -HEIGHT_M / d[:, 2], np.inf)
        for lo, hi in boxes:
            t1, t2 = np.asarray(lo) / d, np.asarray(hi) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            t = np.where((tmax >= tmin) & (tmin > 0), np.minimum(t, tmin), t)
    return t


def _scan(boxes, *, step_deg: float = 0.4, ring: bool = True) -> LidarScan:
    """A spinning LiDAR's scan of the scene: rings ``step_deg`` apart from -15 to +4 degrees,
    0.1-degree azimuth steps over the camera's view, 1 cm range noise."""
    beams = int(19.0 / step_deg)
    el = np.radians(-15.0 + step_deg * np.arange(beams))
    az = np.radians(np.arange(-40.0, 40.0, 0.1))
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    r = _cast(d, boxes) + np.random.default_rng(0).normal(0, 0.01, len(d))
    hit = np.isfinite(r) & (r < 60)
    rings = np.repeat(np.arange(beams), len(az)).astype(np.uint16)
    return LidarScan(xyz=d[hit] * r[hit, None], ring=rings[hit] if ring else None)


def _image_box(lo, hi, calib: Calibration) -> np.ndarray:
    c = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    pc = c @ calib.T_cam_lidar[:3, :3].T + calib.T_cam_lidar[:3, 3]
    uv = pc[:, :2] / pc[:, 2:] * 700.0 + [320.0, 240.0]
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def _depth(
    scene, box, *, names=None, fit=True, params=None, ring=True, step_deg=0.4, mask=None
) -> float:
    """segment3d's depth of ``box`` in the LiDAR-only fused depth of ``scene``."""
    calib = _calib()
    pipe = DepthPipeline(calib, None, FusionConfig(densify_factor=1, fit_ground=fit))
    fused = pipe.fuse(None, 0.001, _scan(scene, ring=ring, step_deg=step_deg))
    boxes = None if box is None else np.asarray(box, np.float32)[None]
    if names is not None:
        boxes = Detections(boxes, np.ones(1), np.zeros(1, np.int32), names)
    masks = None if mask is None else mask[None]
    est = estimate_depths(fused, boxes, CAM, method="segment3d", params=params, masks=masks)
    return float(est.depth_m[0])


def _box3d(x, y, w, depth, h, z0=-HEIGHT_M):
    """(lo, hi) of an axis-aligned box standing at z0: front face at x, centred on y."""
    return (x, y - w / 2, z0), (x + depth, y + w / 2, z0 + h)


def test_ground_in_front_leaves_the_object():
    # A 0.6 m high bin at 6 m; its box drawn loose at the bottom takes in the road before it,
    # whose rings (0.2 degrees apart: a dense LiDAR, or a densified one) chain to the bin's
    # foot in 3D.
    obj = _box3d(6.0, 0.0, 0.6, 0.4, 0.6)
    box = _image_box(*obj, _calib())
    box[3] += 1.2 * (box[3] - box[1])  # the box reaches down over the ground in front
    with_ground = _depth([obj], box, step_deg=0.2)
    without = _depth([obj], box, fit=False, step_deg=0.2)
    assert abs(with_ground - 6.0) < 0.05, with_ground
    assert abs(without - 6.0) > 0.15, without  # the rule switched off: the road's depth


def test_wall_far_behind_loses_on_the_class_size():
    # A pedestrian at 10 m before a building at 25 m that fills the rest of a box drawn five
    # times too wide on each side: the building holds more of the box's centre weight, but a
    # pedestrian that fills the box's height is at ~10 m, not 25.
    obj = _box3d(10.0, 0.0, 0.5, 0.3, 1.7)
    wall = _box3d(25.0, 0.0, 30.0, 0.2, 5.0)
    box = _image_box(*obj, _calib())
    cx, w = (box[0] + box[2]) / 2, box[2] - box[0]
    box[0], box[2] = cx - 5 * w, cx + 5 * w
    names = ("Pedestrian",)
    assert abs(_depth([obj, wall], box, names=names) - 10.0) < 0.05
    off = RobustParams(seg_size_sigma=float("inf"))
    assert _depth([obj, wall], box, names=names, params=off) > 24.0  # rule off: the wall
    assert _depth([obj, wall], box) > 24.0  # no class, no size rule


def test_post_beside_loses_on_the_centre():
    # A 0.4 m box at 7 m and, 0.5 m to its side at the same range, a 2 m post that holds
    # more of the box's points.
    obj = _box3d(7.0, 0.0, 0.4, 0.4, 0.4)
    post = _box3d(7.6, -0.65, 0.3, 0.3, 2.0)
    calib = _calib()
    b_obj, b_post = _image_box(*obj, calib), _image_box(*post, calib)
    box = np.array([b_obj[0] - 4, b_post[1], b_post[2], b_obj[3] + 4])
    box[0] = 2 * ((b_obj[0] + b_obj[2]) / 2) - box[2]  # centred on the object
    assert abs(_depth([obj, post], box) - 7.0) < 0.05
    flat = RobustParams(centre_sigma=1e6)  # rule off: every point weighs the same
    assert _depth([obj, post], box, params=flat) > 7.3


def test_a_mask_leads():
    # The post-beside scene with a mask: the mask's pixels are the object, whatever the centre.
    obj = _box3d(7.0, 0.0, 0.4, 0.4, 0.4)
    post = _box3d(7.6, -0.65, 0.3, 0.3, 2.0)
    calib = _calib()
    mask = np.zeros((480, 640), bool)
    x0, y0, x1, y1 = np.round(_image_box(*post, calib)).astype(int)
    mask[y0:y1, x0:x1] = True
    b_obj = _image_box(*obj, calib)
    assert abs(_depth([obj, post], b_obj) - 7.0) < 0.05
    assert abs(_depth([obj, post], None, mask=mask) - 7.6) < 0.05  # the mask holds the post


def test_ringless_cloud_fits_the_same_ground():
    scene = [_box3d(6.0, 0.0, 0.6, 0.4, 0.6), _box3d(9.0, 0.0, 6.0, 0.2, 3.0)]
    scan = _scan(scene)
    a = fit_ground(scan.xyz, scan.ring)
    b = fit_ground(scan.xyz, None)
    for g in (a, b):
        assert g is not None
        assert abs(g.plane[3] / g.plane[2] - HEIGHT_M) < 0.02  # ground 0.8 m below
        assert abs(g.plane[2]) > 0.999
    # and the estimator reads a ringless scan as it reads one with rings
    obj = _box3d(6.0, 0.0, 0.6, 0.4, 0.6)
    box = _image_box(*obj, _calib())
    box[3] += 1.2 * (box[3] - box[1])
    assert abs(_depth([obj], box, ring=False, step_deg=0.2) - 6.0) < 0.05


def test_kitti_box_with_more_ground_than_object(shared_data):
    """KITTI training/000004 #0, a car at 36.9 m, 16 beams: four fifths of its 40 % box are
    road; segment3d reads the car, not the road behind it."""
    from wastedepth.estimate.frustum import back_project_pixels
    from wastedepth.estimate.regions import shrink_boxes
    from wastedepth.eval.real import kitti
    from wastedepth.eval.real.kitti_cv import prepare

    root = shared_data / "kitti_object_samples"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    frames, _ = kitti.load_frames(root, limit=5)  # training/000000 to 000004
    (case,) = prepare([f for f in frames if f.name == "training/000004"], beams=(16,))
    H, W = case.fused.depth_m.shape
    x0, y0, x1, y1 = shrink_boxes(case.dets.xyxy[:1].astype(float), 0.4, W, H)[0]
    d = case.fused.depth_m[y0:y1, x0:x1]
    v, u = np.nonzero(d > 0)
    pts = back_project_pixels(u + x0.astype(float), v + y0.astype(float), d[v, u], case.camera)
    assert np.mean(ground_model(case.fused.ground).height_cam(pts) < 0.15) > 0.5  # mostly ground
    est = estimate_depths(case.fused, case.dets[:1], case.camera, method="segment3d")
    assert abs(est.depth_m[0] - case.true_m[0]) < 0.5


def test_chessboard_real_ground_truth(shared_data):
    """ACFR's VLP-16 frames of a chessboard at measured positions: segment3d reads the board
    to within 2 cm of its own points' median depth (1.493 m tilted before a wall, 2.962 m)."""
    from wastedepth.eval.real import chessboard

    folder = shared_data / chessboard.FOLDER
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    recs = chessboard.evaluate(folder, ("segment3d",))
    assert [r["frame"] for r in recs] == ["pose1", "pose40"]
    for r in recs:
        assert abs(r["err_points_m"]) < 0.02, r


def test_out_of_sample_choice_never_uses_the_scored_frame():
    # Grid entry 1 is perfect on frame "a" and bad elsewhere; entry 0 the reverse. Scored
    # out of sample, "a" must get entry 0 (chosen on b and c), b and c entry 0 as well.
    good, bad = np.full(3, 0.01), np.full(3, 1.0)
    table = [[bad, good], [good, bad], [good, bad]]
    assert choose_out_of_frame(table, ["a", "b", "c"]) == {"a": 0, "b": 0, "c": 0}
    # with two frames favouring entry 1, the third is scored with entry 1 even though entry 0
    # is best on it, and so on: each choice follows the other frames only
    table = [[good, bad], [bad, good], [bad, good]]
    assert choose_out_of_frame(table, ["a", "b", "c"]) == {"a": 1, "b": 0, "c": 0}
    assert choose_out_of_frame([[bad, good]], ["solo"]) == {"solo": 0}


def test_kept_points_are_the_support_and_leave_the_ground():
    # The bin before the road of test_ground_in_front_leaves_the_object: the points
    # kept_points marks are exactly the support of the estimate (count and median), all on
    # the bin (at its depth, above the ground), and the road before it is dropped.
    from wastedepth.estimate import kept_points
    from wastedepth.estimate.frustum import back_project_pixels

    obj = _box3d(6.0, 0.0, 0.6, 0.4, 0.6)
    calib = _calib()
    box = _image_box(*obj, calib)
    box[3] += 1.2 * (box[3] - box[1])
    pipe = DepthPipeline(calib, None, FusionConfig(densify_factor=1))
    fused = pipe.fuse(None, 0.001, _scan([obj], step_deg=0.2))
    boxes = np.asarray(box, np.float32)[None]
    est = estimate_depths(fused, boxes, CAM, method="segment3d")
    [(px, kept)] = kept_points(fused, boxes, CAM, method="segment3d")
    assert kept.sum() == est.n_points[0] and 0 < kept.sum() < len(kept)
    assert float(np.median(px.vals[kept])) == pytest.approx(est.depth_m[0], abs=1e-6)
    xs, ys = px.coords()
    pts = back_project_pixels(xs.astype(float), ys.astype(float), px.vals.astype(float), CAM)
    h = ground_model(fused.ground).height_cam(pts)
    assert (np.abs(px.vals[kept] - 6.0) < 0.15).all()
    assert (h[kept] > 0.05).all()
    assert (h[~kept] < 0.05).sum() > 10  # the road in front: read, and dropped
    assert kept_points(fused, np.array([[0.0, 0.0, 4.0, 4.0]]), CAM) == [None]  # no depth there


# A sparse LiDAR (2-degree rings, VLP-16-like) densified x8: its rings hit the ground 0.8 m
# below at 6.5 m (-7 degrees) and 9.1 m (-5 degrees), and the points densified between those
# two returns fill the image rows of anything small lying between them.
SPARSE_DEG = 2.0
SPARSE = LidarModel(
    "2-degree rings",
    tuple(-15.0 + SPARSE_DEG * k for k in range(int(19.0 / SPARSE_DEG))),
    azimuth_step_deg=0.1,
)


def _sparse_fused(scene, factor: int = 8):
    pipe = DepthPipeline(_calib(), SPARSE, FusionConfig(densify_factor=factor))
    return pipe.fuse(None, 0.001, _scan(scene, step_deg=SPARSE_DEG))


def test_small_object_between_two_rings_gets_no_depth():
    # A 12 cm can at 7.5 m: the -5 degree ring passes 2 cm over it, the -7 degree ring meets
    # the ground before it. Its box holds only points densified between those two ground
    # returns, whose depth is the ground behind the can (up to 9 m along its top rows).
    can = _box3d(7.5, 0.0, 0.1, 0.1, 0.12)
    box = _image_box(*can, _calib())[None]
    fused = _sparse_fused([can])
    est = estimate_depths(fused, box, CAM, method="segment3d")
    assert est.status[0] == Status.GROUND_ONLY and np.isnan(est.depth_m[0])
    assert est.reasons == [REASONS[Status.GROUND_ONLY]]
    # the rule switched off: the ground's chord is read as the can, 0.8 m behind it
    old = RobustParams(seg_keep_interp_ground=True)
    off = estimate_depths(fused, box, CAM, method="segment3d", params=old)
    assert off.valid[0] and off.depth_m[0] - 7.5 > 0.5, off.depth_m
    # and every pixel of its box is an interpolated one (what the rule reads)
    x0, y0, x1, y1 = est.region_xyxy[0]
    region = fused.depth_m[y0:y1, x0:x1] > 0
    assert region.any() and fused.interpolated[y0:y1, x0:x1][region].all()


def test_small_object_a_ring_hits_keeps_its_measured_depth():
    # The same can at 8.5 m: the -5 degree ring hits it 6 cm up, within the ground margin. Its
    # returns are measured, so they stay, and the points densified between them and the
    # ground in front (one plane, to the densification's tolerance) do not move the depth.
    can = _box3d(8.5, 0.0, 0.1, 0.1, 0.12)
    box = _image_box(*can, _calib())[None]
    fused = _sparse_fused([can])
    est = estimate_depths(fused, box, CAM, method="segment3d", shrink=0.0)  # the whole box
    assert est.valid[0] and abs(est.depth_m[0] - 8.5) < 0.05, est.depth_m
    x0, y0, x1, y1 = est.region_xyxy[0]
    assert fused.interpolated[y0:y1, x0:x1].any()  # the box holds interpolated points too


def test_pipeline_marks_the_pixels_of_interpolated_points():
    # The pixels a densified point wins are marked, the measured returns' pixels are not, and
    # without densification nothing is; the mark goes with a copy of the frame.
    scene = [_box3d(6.0, 0.0, 0.6, 0.4, 0.6)]
    one, eight = _sparse_fused(scene, 1), _sparse_fused(scene, 8).copy()
    assert not one.interpolated.any()
    lidar = eight.depth_m > 0
    marked = eight.interpolated
    assert (marked <= lidar).all()
    measured = (one.depth_m > 0) & (np.abs(one.depth_m - eight.depth_m) < 1e-6)
    assert not (marked & measured).any()  # a return's own pixel is never marked
    assert 0.7 < marked.sum() / lidar.sum() < 0.95  # x8: 7 of every 8 rows are interpolated
    assert FusedDepth(eight.depth_m).interpolated is None  # not known: the rule does not apply
