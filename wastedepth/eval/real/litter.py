"""The real litter frame (EPVelasco, VLP-16 + RGB camera, the paper's robot): a qualitative check.

The frame has no depth camera and no measured ground truth. We place boxes by hand on the four
litter items visible in ``frame0.jpg`` (:data:`LITTER_BOXES`), estimate their depth from the
(densified) VLP-16 scan with every method, and draw the overlay.

As a *plausibility reference* (not a ground truth) we use the ground plane: litter lies on the
ground, so the depth at which the camera ray through the bottom-centre pixel of a box meets a
plane fitted to the LiDAR's ground returns (RANSAC) is where the item touches the ground. An
estimate far from it is suspicious; agreement within a few decimetres is what a flat-lying item
of 5-10 cm should give at 5-15 m.

Calibration (``SOURCE.md``): the repository maps LiDAR points to ``p = [-y, -z, x]`` and then
applies ``[R | T]``, so ``T_cam_lidar = [R | T] @ M`` with ``M`` that axis permutation. The
file's ``ring`` ids are sorted by elevation (ring 0 = -15 deg), the ROS driver's convention,
not the VLP-16 laser-id order of :data:`wastedepth.sensors.VLP16`; the LiDAR model is built from
the scan itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, CameraIntrinsics
from wastedepth.eval.real.lidar_rings import lidar_model_from_scan
from wastedepth.eval.runner import Modality, estimate_sweep, fuse
from wastedepth.io import read_image_rgb, read_pcd
from wastedepth.projection import transform_points

SCAN_FILE = "1621940222454757.pcd"  # the frame's VLP-16 scan, beside frame0.jpg

# Boxes placed by hand on frame0.jpg (1280x720; xyxy pixels, exclusive right/bottom), looked at
# in 4x crops: the items' visible extent, shadows left out.
LITTER_BOXES: tuple[dict, ...] = (
    {"label": "carton (juice)", "xyxy": (15, 340, 84, 372)},
    {"label": "carton (brown)", "xyxy": (310, 141, 351, 158)},
    {"label": "carton (white)", "xyxy": (880, 215, 920, 231)},
    {"label": "can", "xyxy": (733, 109, 742, 120)},
)
_K = np.array([[893.509583, 0.0, 632.748104], [0.0, 910.772888, 393.341688], [0.0, 0.0, 1.0]])
_R = np.array(
    [
        [0.999478, 0.0301283, 0.0116781],
        [-0.0240397, 0.9348230, -0.3542980],
        [-0.0215914, 0.3538320, 0.9350600],
    ]
)
_T = np.array([0.0103788, -0.00362065, -0.0790913])


def litter_calibration(width: int = 1280, height: int = 720) -> Calibration:
    """The frame's calibration as transcribed in SOURCE.md (no distortion given)."""
    Rt = np.eye(4)
    Rt[:3, :3] = _orthonormal(_R)
    Rt[:3, 3] = _T
    M = np.eye(4)
    M[:3, :3] = R_OPTICAL_FROM_LIDAR  # [x, y, z] -> [-y, -z, x]
    return Calibration(CameraIntrinsics(_K, width, height), Rt @ M)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """The nearest rotation to a matrix printed with 6 digits (SVD projection)."""
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def fit_ground_plane(
    xyz_cam: np.ndarray, *, seed: int = 0, iters: int = 300, tol_m: float = 0.04
) -> np.ndarray:
    """(4,) plane ``n . p + d = 0`` (unit n pointing up, i.e. -y in the camera frame) by RANSAC.

    Candidates are the points in the lower part of the view within 25 m; the plane with most
    inliers is refined by least squares on its inliers.
    """
    p = np.asarray(xyz_cam, float)
    p = p[(p[:, 2] > 1.0) & (p[:, 2] < 25.0) & (p[:, 1] > 0.0)]  # below the camera, ahead
    rng = np.random.default_rng(seed)
    best, best_n = None, -1
    for _ in range(iters):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        if abs(n[1]) < 0.8:  # not a near-horizontal plane
            continue
        cnt = int((np.abs((p - a) @ n) < tol_m).sum())
        if cnt > best_n:
            best, best_n = (n, a), cnt
    n, a = best
    inl = p[np.abs((p - a) @ n) < tol_m]
    c = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - c)
    n = vt[-1] * (-1 if vt[-1][1] > 0 else 1)
    return np.append(n, -n @ c)


def ray_plane_depth(u: float, v: float, K: np.ndarray, plane: np.ndarray) -> float:
    """Camera-frame Z where the ray through pixel (u, v) meets ``plane`` (NaN if it never does)."""
    ray = np.linalg.solve(K, [u, v, 1.0])  # z = 1
    denom = plane[:3] @ ray
    if abs(denom) < 1e-9:
        return float("nan")
    t = -plane[3] / denom
    return float(t) if t > 0 else float("nan")


def evaluate(
    folder: str | Path, *, methods: tuple[str, ...], shrinks=(0.0, 0.4), densify=(1, 2, 4)
):
    """Estimates for the hand-placed boxes: records, fused depth per densify factor, and the frame.

    Returns (records, {densify: FusedDepth}, rgb, calib).
    """

    folder = Path(folder)
    rgb = read_image_rgb(folder / "frame0.jpg")
    scan = read_pcd(folder / SCAN_FILE)
    calib = litter_calibration(rgb.shape[1], rgb.shape[0])
    model = lidar_model_from_scan(scan, "VLP-16 (rings by elevation)")
    plane = fit_ground_plane(transform_points(calib.T_cam_lidar, scan.xyz))
    boxes = np.array([b["xyxy"] for b in LITTER_BOXES], float)
    ref = [
        ray_plane_depth((b[0] + b[2]) / 2 - 0.5, b[3] - 1.5, calib.camera.K, plane) for b in boxes
    ]
    records, fused_by = [], {}
    for f in densify:
        fused = fuse(
            Modality("lidar", camera=False, densify=f), calib, scan=scan, lidar_model=model
        )
        fused_by[f] = fused
        sweep = estimate_sweep(fused, calib, boxes, methods=methods, shrinks=shrinks)
        for (m, s), est in sweep.items():
            for i, b in enumerate(LITTER_BOXES):
                records.append(
                    {
                        "dataset": "litter",
                        "object": i,
                        "label": b["label"],
                        "densify": f,
                        "method": m,
                        "shrink": s,
                        "est_m": float(est[i]),
                        "ground_ref_m": ref[i],
                    }
                )
    return records, fused_by, rgb, calib
