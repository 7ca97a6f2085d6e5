"""Ground truth of the KITTI labels, and the labelled 2D boxes as detections.

Ground truth (defined here, used on every KITTI table): the **median camera-frame Z of the
full 64-beam LiDAR points inside the object's labelled 3D box**, excluding the lowest 15 cm
of the box (road points under wheels and feet). This is the depth of the object's visible
surface as a LiDAR sees it, the same quantity the simulator's ground truth measures (median Z
of the visible surface), and unlike the label's box-centre ``z`` it does not sit half a car
length behind the surface. Objects with fewer than :data:`MIN_GT_POINTS` points inside their
box have no trustworthy ground truth and are skipped (listed in the results).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wastedepth.eval.real.kitti_files import KittiFrame, KittiObject
from wastedepth.projection import transform_points
from wastedepth.types import Detections

EVAL_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Cyclist")
MIN_GT_POINTS = 8
GROUND_MARGIN_M = 0.15


def points_in_box(
    xyz_rect: np.ndarray, obj: KittiObject, *, ground_margin_m: float = GROUND_MARGIN_M
) -> np.ndarray:
    """(N,) bool: which rectified-camera points lie inside the object's 3D box.

    The box frame: origin at the bottom centre, x along the length (yaw ``rotation_y`` about
    the camera y axis), y down (the box spans y in [-h, 0]), z across the width. The lowest
    ``ground_margin_m`` of the box is left out so road points do not count as the object.
    """
    h, w, length = obj.hwl_m
    c, s = math.cos(obj.rotation_y), math.sin(obj.rotation_y)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # object -> camera rotation
    local = (np.asarray(xyz_rect, float) - np.asarray(obj.loc_m)) @ R  # = R^T (p - loc)
    return (
        (np.abs(local[:, 0]) <= length / 2)
        & (np.abs(local[:, 2]) <= w / 2)
        & (local[:, 1] >= -h)
        & (local[:, 1] <= -ground_margin_m)
    )


@dataclass(frozen=True)
class GroundTruth:
    """The ground truth of one labelled object: depth (m) and how many points support it."""

    index: int
    obj: KittiObject
    depth_m: float
    n_points: int


def ground_truth(frame: KittiFrame) -> tuple[list[GroundTruth], list[str]]:
    """Ground truth of every evaluable object of ``frame`` (see the module docstring)."""
    xyz = frame.scan.xyz.astype(np.float64)
    rect = transform_points(frame.T_rect_lidar, xyz)
    zcam = transform_points(frame.calib.T_cam_lidar, xyz)[:, 2]
    out, skipped = [], []
    for i, obj in enumerate(frame.objects):
        if obj.kind not in EVAL_CLASSES:
            continue
        inside = points_in_box(rect, obj)
        n = int(inside.sum())
        if n < MIN_GT_POINTS:
            skipped.append(
                f"{frame.name} #{i} {obj.kind} at z={obj.loc_m[2]:.1f} m: "
                f"{n} LiDAR points in its box"
            )
            continue
        out.append(GroundTruth(i, obj, float(np.median(zcam[inside])), n))
    return out, skipped


def detections_of(gts: list[GroundTruth], width: int, height: int) -> Detections:
    """The labelled 2D boxes of ``gts`` as Detections (score 1), clipped to the image."""
    names = EVAL_CLASSES
    if not gts:
        return Detections.empty(names)
    xyxy = np.array([g.obj.xyxy for g in gts], np.float32)
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, width)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, height)
    return Detections(
        xyxy, np.ones(len(gts), np.float32), np.array([names.index(g.obj.kind) for g in gts]), names
    )


def box_bound_depth(frame: KittiFrame, scan, obj: KittiObject) -> float:
    """The limit a perfect segmentation of ``scan`` reaches: the median camera-frame Z of its
    points inside the object's labelled 3D box (same ground margin as the ground truth); NaN
    when none of its points is inside. With the 16-beam scan this is what any estimator from
    those beams could at best report, against the 64-beam ground truth."""
    xyz = scan.xyz.astype(np.float64)
    inside = points_in_box(transform_points(frame.T_rect_lidar, xyz), obj)
    if not inside.any():
        return float("nan")
    return float(np.median(transform_points(frame.calib.T_cam_lidar, xyz[inside])[:, 2]))
