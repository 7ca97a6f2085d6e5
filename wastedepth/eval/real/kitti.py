"""Real-data evaluation on the KITTI object samples: LiDAR-only depth of labelled objects.

KITTI has no depth camera, so this measures the LiDAR half of the pipeline on real clutter:
the projected (and densified) Velodyne depth inside each labelled 2D box, with every estimator
and box shrink, on the full 64-beam scan and on the same scan thinned to 16 beams (every 4th
ring) to mimic the paper's VLP-16.

The frames are read by :mod:`~wastedepth.eval.real.kitti_files`, their ground truth (the median
camera-frame Z of the 64-beam points inside each labelled 3D box) is defined in
:mod:`~wastedepth.eval.real.kitti_truth`, and the ring ids and per-scan LiDAR models come from
:mod:`~wastedepth.eval.real.lidar_rings`; their public names are importable from here too.
"""

from __future__ import annotations

from wastedepth.eval.paper import SHRINKS
from wastedepth.eval.progress import Progress
from wastedepth.eval.real.kitti_files import (
    KittiFrame,
    KittiObject,
    calib_from_p2,
    load_frames,
    read_labels,
    read_matrices,
    rect_from_matrices,
)
from wastedepth.eval.real.kitti_truth import (
    EVAL_CLASSES,
    GROUND_MARGIN_M,
    MIN_GT_POINTS,
    GroundTruth,
    box_bound_depth,
    detections_of,
    ground_truth,
    points_in_box,
)
from wastedepth.eval.real.lidar_rings import infer_rings, lidar_model_from_scan, thin_rings
from wastedepth.eval.runner import Modality, estimate_sweep, fuse

__all__ = [
    "EVAL_CLASSES",
    "GROUND_MARGIN_M",
    "MIN_GT_POINTS",
    "SHRINKS",
    "GroundTruth",
    "box_bound_depth",
    "KittiFrame",
    "KittiObject",
    "calib_from_p2",
    "detections_of",
    "evaluate",
    "ground_truth",
    "infer_rings",
    "lidar_model_from_scan",
    "load_frames",
    "points_in_box",
    "read_labels",
    "read_matrices",
    "rect_from_matrices",
    "thin_rings",
]


def evaluate(
    frames: list[KittiFrame],
    *,
    methods: tuple[str, ...],
    shrinks: tuple[float, ...] = SHRINKS,
    beams: tuple[int, ...] = (64, 16),
    densify: tuple[int, ...] = (1, 2),
    progress: bool = True,
) -> tuple[list[dict], list[str]]:
    """Every method x shrink on every labelled object, LiDAR only, per beam count and densify.

    Returns (records, skipped): one record per (object, beams, densify, method, shrink) with the
    estimate ``est_m`` (NaN = no depth), the ground truth ``true_m`` and ``box_bound_m``, the
    depth of that beam count's points inside the labelled 3D box (the limit, see
    :func:`box_bound_depth`); and a note per object left out for lack of ground truth.
    """

    records: list[dict] = []
    skipped: list[str] = []
    with Progress(len(frames) * len(beams) * len(densify), "KITTI frames", enabled=progress) as bar:
        for fr in frames:
            gts, sk = ground_truth(fr)
            skipped += sk
            dets = detections_of(gts, fr.calib.camera.width, fr.calib.camera.height)
            for nb in beams:
                every = max(1, round(64 / nb))
                scan = fr.scan if every == 1 else thin_rings(fr.scan, every)
                model = (
                    fr.lidar_model
                    if every == 1
                    else lidar_model_from_scan(scan, f"HDL-64E/{every}")
                )
                bounds = [box_bound_depth(fr, scan, g.obj) for g in gts]
                for f in densify:
                    bar.update()
                    if not gts:
                        continue
                    fused = fuse(
                        Modality("lidar", camera=False, densify=f),
                        fr.calib,
                        scan=scan,
                        lidar_model=model,
                    )
                    sweep = estimate_sweep(
                        fused, fr.calib, dets.xyxy, methods=methods, shrinks=shrinks
                    )
                    for (m, s), est in sweep.items():
                        for g, e, bound in zip(gts, est, bounds, strict=True):
                            x1, y1, x2, y2 = g.obj.xyxy
                            records.append(
                                {
                                    "dataset": "kitti",
                                    "frame": fr.name,
                                    "object": g.index,
                                    "class": g.obj.kind,
                                    "occluded": g.obj.occluded,
                                    "truncated": g.obj.truncated,
                                    "box_h_px": round(y2 - y1, 1),
                                    "box_w_px": round(x2 - x1, 1),
                                    "label_z_m": g.obj.loc_m[2],
                                    "true_m": g.depth_m,
                                    "n_gt_points": g.n_points,
                                    "beams": nb,
                                    "densify": f,
                                    "method": m,
                                    "shrink": s,
                                    "est_m": float(e),
                                    "box_bound_m": bound,
                                }
                            )
    return records, skipped
