"""A second real ground truth: a chessboard at measured positions, seen by a VLP-16 and a
fisheye camera (ACFR's calibration samples, ``vlp16_fisheye_camera_acfr``).

Two frames, LiDAR only (no depth camera), the pipeline as ``wastedepth fuse`` runs it
(VLP-16 model, densify x2, the refit rational distortion): the board's box (its target points
projected) read by each method. References, both from the source: the board centre's
camera-frame Z measured by the calibration (``poses.csv``) and the median camera-frame Z of
the board's own LiDAR points (``*_target.pcd``). Pose 1's board is tilted ~45 degrees and its
box takes in the wall behind; pose 40 is a square-on board at ~3 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wastedepth.calib import Calibration
from wastedepth.calib_io import load_calibration
from wastedepth.estimate import estimate_methods
from wastedepth.eval.runner import Modality, fuse
from wastedepth.io import read_pcd
from wastedepth.projection import transform_points
from wastedepth.sensors import VLP16
from wastedepth.types import FusedDepth

FOLDER = "vlp16_fisheye_camera_acfr"
CALIB_FILE = "calib_rational_fit_DERIVED.json"
# (frame, board box in the image (xyxy px), board centre camera-frame Z (m), from poses.csv)
BOARDS = (
    ("pose1", (196.0, 21.0, 806.0, 664.0), 1.514),
    ("pose40", (1277.0, 351.0, 1589.0, 649.0), 2.960),
)


@dataclass(frozen=True)
class Board:
    """One chessboard frame fused as the eval reads it."""

    name: str
    box: tuple[float, float, float, float]
    centre_z: float  # the measured board centre's camera-frame Z (poses.csv), m
    board_z: float  # the median camera-frame Z of the board's own LiDAR points, m
    calib: Calibration
    fused: FusedDepth
    image: Path  # the frame's camera image


def read_boards(folder: Path) -> list[Board]:
    """Both boards of ``folder``, each scan fused (LiDAR only, VLP-16, densify x2)."""
    calib = load_calibration(folder / CALIB_FILE, image_size=(1920, 1208))
    out = []
    for name, box, centre_z in BOARDS:
        scan = read_pcd(folder / f"{name}_full.pcd")
        target = read_pcd(folder / f"{name}_target.pcd").xyz.astype(np.float64)
        board_z = float(np.median(transform_points(calib.T_cam_lidar, target)[:, 2]))
        fused = fuse(
            Modality("lidar", camera=False, densify=2), calib, scan=scan, lidar_model=VLP16
        )
        out.append(Board(name, box, centre_z, board_z, calib, fused, folder / f"{name}.png"))
    return out


def evaluate(
    folder: Path, methods: tuple[str, ...], shrink: float = 0.4, boards: list[Board] | None = None
) -> list[dict]:
    """One record per (board, method): the estimate and both references, metres (``boards``:
    :func:`read_boards` of ``folder`` when the caller has them)."""
    recs = []
    for b in read_boards(folder) if boards is None else boards:
        name, box, centre_z, board_z, calib = b.name, b.box, b.centre_z, b.board_z, b.calib
        res = estimate_methods(
            b.fused, np.array([box]), calib.camera, methods=methods, shrink=shrink
        )
        for m, est in res.items():
            z = float(est.depth_m[0]) if est.valid[0] else float("nan")
            recs.append(
                {
                    "frame": name,
                    "method": m,
                    "shrink": shrink,
                    "est_m": z,
                    "board_points_m": board_z,
                    "board_centre_m": centre_z,
                    "err_points_m": z - board_z,
                    "err_centre_m": z - centre_z,
                }
            )
    return recs
