"""Camera-only depth on the two real RGB-D frames, for boxes labelled by hand: no ground truth.

The frames (``../shared/data/rgbd_realsense_6dposeannotator``, a RealSense D400-series
capture; ``rgbd_open3d_testdata``, a TUM RGB-D capture) have real depth noise, holes and edge
artefacts, which the simulator only imitates, but no measured object depths. For each box of
``tests/data/real_rgbd_boxes.json`` (how it was made: ``real_rgbd_boxes.md`` beside it) this
reports what can be said without ground truth: how much of the region has depth, the spread of
the depths inside it (10th-90th percentile range, and the default method's support spread),
every method's depth and how far the methods disagree (max - min over the project's methods,
and the default against the paper's median).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wastedepth.calib import Calibration, CameraIntrinsics
from wastedepth.calib_io import load_calibration
from wastedepth.estimate import ROBUST_METHODS
from wastedepth.eval.runner import CAMERA_ONLY, estimate_sweep_full, fuse
from wastedepth.io import read_depth, read_image_rgb
from wastedepth.types import FusedDepth

BOXES_FILE = Path(__file__).resolve().parents[3] / "tests" / "data" / "real_rgbd_boxes.json"
TUM_K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class RgbdFrame:
    """One real frame: colour (H, W, 3) uint8, its fused camera-only depth, the calibration."""

    name: str
    rgb: np.ndarray
    fused: FusedDepth
    calib: Calibration


def load_frame(data: Path, name: str) -> RgbdFrame:
    """The frame ``name`` of the shared data folder, fused camera-only (no LiDAR)."""
    folder = data / name
    if name == "rgbd_realsense_6dposeannotator":
        rgb = read_image_rgb(folder / "rgb.png")
        raw, scale = read_depth(folder / "depth.png", 0.001)
        calib = load_calibration(folder / "realsense_intrinsic.json", require_extrinsics=False)
    elif name == "rgbd_open3d_testdata":
        rgb = read_image_rgb(folder / "TUM_color.png")
        raw, scale = read_depth(folder / "TUM_depth.png", 1.0 / 5000.0)
        h, w = rgb.shape[:2]
        calib = Calibration(CameraIntrinsics(TUM_K, w, h), np.eye(4))
    else:
        raise ValueError(f"unknown RGB-D frame {name!r}")
    fused = fuse(CAMERA_ONLY, calib, depth_raw=raw, depth_scale=scale)
    return RgbdFrame(name, rgb, fused, calib)


def load_boxes(path: Path = BOXES_FILE) -> dict[str, list[dict]]:
    """{frame name: [{"label", "xyxy"}, ...]} from the hand-labelled file."""
    return json.loads(Path(path).read_text())


def evaluate(
    frame: RgbdFrame, boxes: list[dict], methods: tuple[str, ...], default: str
) -> list[dict]:
    """One row per box (see the module docstring); depths in metres, NaN = no depth."""
    xyxy = np.array([b["xyxy"] for b in boxes], float)
    sweep = estimate_sweep_full(frame.fused, frame.calib, xyxy, methods=methods, shrinks=(0.4,))
    project = [m for m in methods if m in ROBUST_METHODS]
    rows = []
    for i, b in enumerate(boxes):
        x0, y0, x1, y1 = sweep[(default, 0.4)].region_xyxy[i].tolist()
        region = frame.fused.depth_m[y0:y1, x0:x1]
        vals = region[region > 0]
        d = sweep[(default, 0.4)]
        row = {
            "frame": frame.name,
            "object": i,
            "label": b["label"],
            "fill": float(vals.size / max(region.size, 1)),
            "region_p10_m": float(np.percentile(vals, 10)) if vals.size else float("nan"),
            "region_p90_m": float(np.percentile(vals, 90)) if vals.size else float("nan"),
            "default_m": float(d.depth_m[i]),
            "default_spread_m": float(d.spread_m[i]),
            "occluded": float(d.occluded[i]),
            "confidence": float(d.confidence[i]),
        }
        for m in methods:
            row[f"{m}_m"] = float(sweep[(m, 0.4)].depth_m[i])
        got = [row[f"{m}_m"] for m in project if np.isfinite(row[f"{m}_m"])]
        row["project_range_m"] = float(max(got) - min(got)) if got else float("nan")
        row["default_minus_median_m"] = row["default_m"] - row.get("median_m", float("nan"))
        rows.append(row)
    return rows
