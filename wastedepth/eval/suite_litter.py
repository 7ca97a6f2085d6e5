"""The ``litter`` part of ``wastedepth eval``: the real VLP-16 frames.

Runs :func:`wastedepth.eval.real.litter.evaluate` and adds its records, the overlay of the most
densified LiDAR image with the default method's depths, and how many items got a depth; then
the chessboard frames (:mod:`~wastedepth.eval.real.chessboard`, a measured ground truth): every
method's depth of the board and the default's error.
"""

from __future__ import annotations

import numpy as np

from wastedepth.estimate import estimate_depths
from wastedepth.eval import worst
from wastedepth.eval.real import chessboard, litter
from wastedepth.eval.real.lidar_rings import lidar_model_from_scan
from wastedepth.eval.results import EvalConfig, Results
from wastedepth.eval.runner import Modality, fuse
from wastedepth.io import read_image_rgb, read_pcd
from wastedepth.viz import draw as viz


def litter_part(cfg: EvalConfig, res: Results, methods, default) -> None:
    """The litter frame (skipped, with a note, when its folder is not there)."""

    folder = cfg.data / "vlp16_camera_epvelasco"
    if not folder.is_dir():
        res.notes.append(f"litter frame skipped: {folder} not found")
        return
    densify = (1, 4) if cfg.quick else (1, 2, 4, 8)
    recs, fused_by, rgb, calib = litter.evaluate(folder, methods=methods, densify=densify)
    res.table("litter", recs)
    f = max(densify)
    scan = read_pcd(folder / litter.SCAN_FILE)
    _, lid = fuse(
        Modality("lidar", camera=False, densify=f),
        calib,
        scan=scan,
        lidar_model=lidar_model_from_scan(scan, "VLP-16"),
        with_lidar_image=True,
    )
    boxes = np.array([b["xyxy"] for b in litter.LITTER_BOXES], float)
    objs = estimate_depths(fused_by[f], boxes, calib.camera, method=default, shrink=0.0)
    refs = {r["object"]: r["ground_ref_m"] for r in recs}
    labels = [f"{b['label']} (ground {refs[i]:.2f} m):" for i, b in enumerate(litter.LITTER_BOXES)]
    img = viz.overlay(rgb, lid, boxes, labels, objs, vrange=(2.0, 20.0))
    res.figure("litter_overlay", img[:, :, ::-1])
    worst.worst_part(
        res,
        "litter",
        [
            worst.Frame(
                "frame0",
                rgb,
                fused_by[f],
                calib.camera,
                boxes,
                [b["label"] for b in litter.LITTER_BOXES],
                np.array([refs[i] for i in range(len(boxes))]),
            )
        ],
        default,
        shrink=0.0,
    )
    n_ok = int(np.isfinite(objs.depth_m).sum())
    res.headline(
        f"litter frame: items with a depth (densify x{f}, {default}, whole box)",
        n_ok,
        unit=f"of {len(boxes)}",
    )
    chessboard_part(cfg, res, methods, default)


def chessboard_part(cfg: EvalConfig, res: Results, methods, default) -> None:
    """The ACFR chessboard frames (skipped, with a note, when their folder is not there)."""
    folder = cfg.data / chessboard.FOLDER
    if not folder.is_dir():
        res.notes.append(f"chessboard frames skipped: {folder} not found")
        return
    boards = chessboard.read_boards(folder)
    recs = chessboard.evaluate(folder, tuple(dict.fromkeys((*methods, default))), boards=boards)
    res.table("chessboard", recs)
    worst.worst_part(
        res,
        "chessboard",
        [
            worst.Frame(
                b.name,
                read_image_rgb(b.image),
                b.fused,
                b.calib.camera,
                np.array([b.box]),
                ["board"],
                np.array([b.board_z]),
            )
            for b in boards
        ],
        default,
    )
    for r in recs:
        if r["method"] != default:
            continue
        res.headline(
            f"chessboard {r['frame']} (real VLP-16, LiDAR only): {default} |error|",
            abs(r["err_points_m"]),
            detail=f"depth {r['est_m']:.3f} m; board points {r['board_points_m']:.3f} m, "
            f"measured board centre {r['board_centre_m']:.3f} m (error {r['err_centre_m']:+.3f})",
        )
