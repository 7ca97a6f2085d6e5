"""``segment3d``: an object's depth from its box's 3D points, the ground taken out first.

``frustum`` clusters a box's points in 3D but keeps the ground: on sparse LiDAR the rings that
hit the road in front of a car, or the grass under a bottle, touch the object's own points and
chain to its cluster (on unseen KITTI frames that left it 2.7x the limit of a perfect
segmentation). This method reads a box in four steps, each one rule:

1. **Ground** (needs the scan's :class:`~wastedepth.estimate.ground.GroundModel`, carried by the
   fused depth as ``FusedDepth.ground``): points less than
   ``min(seg_ground_m, seg_ground_rel * H)`` above the ground leave, ``H`` the box's height in
   metres at the region's median depth (so a 20 cm bottle keeps its lower part while a car
   loses the road). If that leaves fewer than ``min_support_points``, the ground stays (a flat
   object lying on the ground is still an object), but only as *measured*: the interpolated
   points near the ground (``FusedDepth.interpolated``) leave, since a point densified between
   two ground returns is the ground's chord, not a sign of anything on it (a 9x11 px can
   between two VLP-16 rings took its depth from them, issue 22). A region left with nothing
   has no depth (``Status.GROUND_ONLY``): no LiDAR return on the object.
2. **3D connectivity**: the rest are clustered on a voxel grid (26-neighbourhood, cells of
   ``max(frustum_cell_abs_m, seg_cell_rel * z)``;
   :func:`~wastedepth.estimate.frustum.cell_clusters`), read in the box shrunk by at most
   ``seg_shrink`` (0.2: on sparse LiDAR the 40 % box leaves too few of the object's points,
   and the ground and clutter the wider box takes in are what steps 1 and 3 remove).
3. **Choice**: each cluster scores the sum of its points' centre weights (a Gaussian of the
   distance from the box centre, ``centre_sigma`` box half-sizes: a post at the side of the box
   loses to the object at its centre), times, where the detection's class has an expected
   height (:data:`CLASS_HEIGHT_M`), ``exp(-0.5 (ln(z_k / z_size) / seg_size_sigma)^2)`` with
   ``z_size = f_y * height / box height (px)``: the depth at which an object of that class
   fills the box (a wall far behind a small object is too far for its size). With a mask, every
   pixel weighs 1: the mask's pixels lead.
4. **Depth**: the median ``z`` of the chosen cluster's points.

Where the camera depth dominates the region (0.3-3 m: dense, clean depth steps) the method
reads it as ``centre_cluster`` does, like ``frustum``; without a ground model it is ``frustum``
with the choice rule above.
"""

from __future__ import annotations

import math

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate.frustum import _labels_by_cell, back_project_pixels, cell_clusters
from wastedepth.estimate.ground import GroundModel
from wastedepth.estimate.paper import Support, median_sorted, source_fractions, std
from wastedepth.estimate.regions import Pixels
from wastedepth.estimate.robust import RobustParams
from wastedepth.estimate.status import Status

# Typical heights (m) of what the detectors here name: KITTI's classes, COCO's people and
# vehicles, the waste classes of the bundled detector and its class map. Lower-case keys.
CLASS_HEIGHT_M = {
    "car": 1.5,
    "van": 2.1,
    "truck": 3.0,
    "bus": 3.0,
    "tram": 3.4,
    "pedestrian": 1.7,
    "person": 1.7,
    "person_sitting": 1.2,
    "cyclist": 1.7,
    "bicycle": 1.1,
    "motorcycle": 1.2,
    "plastic": 0.22,
    "bottle": 0.22,
    "glass": 0.25,
    "carton": 0.2,
    "cup": 0.12,
    "metal": 0.12,
    "can": 0.12,
}


def class_height(name: str | None) -> float | None:
    """The expected height (m) of a class name (any case), or None when it is not known."""
    return None if name is None else CLASS_HEIGHT_M.get(name.lower())


def _mid(v: np.ndarray) -> float:
    """The upper median of ``v`` (n > 0): one partition, none of ``np.median``'s overhead."""
    k = len(v) // 2
    return float(np.partition(v, k)[k])


def segment_support(
    px: Pixels,
    box: np.ndarray,
    camera: CameraIntrinsics,
    p: RobustParams,
    *,
    ground: GroundModel | None = None,
    height_m: float | None = None,
    masked: bool = False,
) -> Support | Status:
    """The ``segment3d`` depth of a LiDAR-dominated region with at least one depth pixel, or
    ``Status.GROUND_ONLY`` when it holds nothing but interpolated ground.

    Args:
        px: the region's pixels; box: (4,) its xyxy box (pixels).
        ground: the scan's ground (camera frame through its ``T_lidar_cam``), or None.
        height_m: the class's expected height, or None (no size rule).
        masked: the region is a mask (uniform weights).
    """
    chosen = segment_kept(px, box, camera, p, ground=ground, height_m=height_m, masked=masked)
    if len(chosen) == 0:
        return Status.GROUND_ONLY
    sup = np.sort(px.vals[chosen])
    fc, fl = source_fractions(px.srcs[chosen])
    return Support(median_sorted(sup), len(sup), std(sup), fc, fl, float(sup[0]), float(sup[-1]))


def segment_kept(
    px: Pixels,
    box: np.ndarray,
    camera: CameraIntrinsics,
    p: RobustParams,
    *,
    ground: GroundModel | None = None,
    height_m: float | None = None,
    masked: bool = False,
) -> np.ndarray:
    """(k,) indices into ``px.vals`` of the points :func:`segment_support` keeps: the chosen
    cluster, after the ground left (steps 1-3 of the module); empty when only interpolated
    ground was there. Arguments as there."""
    xs, ys = px.coords()
    z = px.vals.astype(np.float64)
    pts = back_project_pixels(xs.astype(np.float64), ys.astype(np.float64), z, camera)
    fy = float(camera.K[1, 1])
    box_h_px = max(float(box[3] - box[1]), 1.0)
    z_ref = _mid(z)
    keep = np.ones(len(z), bool)
    if ground is not None:
        margin = min(p.seg_ground_m, p.seg_ground_rel * box_h_px * z_ref / fy)
        above = ground.height_cam(pts) > margin
        if np.count_nonzero(above) >= p.min_support_points:
            keep = above
        elif px.interp is not None and not p.seg_keep_interp_ground:
            keep = above | ~px.interp  # the measured returns, whatever their height
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return idx
    sub = pts[idx]
    z_ref = _mid(sub[:, 2])
    cell = max(p.frustum_cell_abs_m, p.seg_cell_rel * z_ref)
    step = max(1, math.ceil(len(idx) / p.frustum_max_points))
    labels = cell_clusters(sub, cell) if step == 1 else _labels_by_cell(sub, cell, step)
    if masked:
        w = np.ones(len(idx))
    else:
        w = px.weights(box, p.centre_sigma)[idx]
    score = np.bincount(labels, weights=w)
    if height_m is not None and math.isfinite(p.seg_size_sigma):
        cnt = np.bincount(labels).astype(np.float64)
        z_k = np.bincount(labels, weights=sub[:, 2]) / np.maximum(cnt, 1)
        z_size = fy * height_m / box_h_px
        r = np.log(np.maximum(z_k, 1e-3) / z_size) / p.seg_size_sigma
        score = score * np.exp(-0.5 * r * r)
    k = int(np.argmax(score))
    return idx[labels == k]
