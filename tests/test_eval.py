"""Evaluation: metrics on hand-computed cases, KITTI geometry, plots, `wastedepth eval --quick`."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from wastedepth.eval import metrics, plots
from wastedepth.eval.real import kitti
from wastedepth.eval.sim import iou_matrix, match
from wastedepth.types import FusedDepth

# ------------------------------------------------------------------ metrics


def test_error_stats_hand_computed():
    # errors: |1.0-1.1| = 0.1, |2.5-2.0| = 0.5, |3.0-3.2| = 0.2, one missing
    s = metrics.error_stats([1.0, 2.5, 3.0, math.nan], [1.1, 2.0, 3.2, 4.0])
    assert (s.n, s.n_missing) == (3, 1)
    assert s.median_m == pytest.approx(0.2)
    assert s.mean_m == pytest.approx(0.8 / 3)
    assert s.std_m == pytest.approx(np.std([0.1, 0.5, 0.2]))
    assert s.max_m == pytest.approx(0.5)
    assert s.bias_m == pytest.approx((-0.1 + 0.5 - 0.2) / 3)
    assert s.rmse_m == pytest.approx(math.sqrt((0.01 + 0.25 + 0.04) / 3))
    assert s.rel_median == pytest.approx(np.median([0.1 / 1.1, 0.5 / 2.0, 0.2 / 3.2]))
    assert s.coverage == pytest.approx(0.75)
    assert s.paper_form(2) == "0.20 ± 0.17"


def test_error_stats_empty_and_all_missing():
    e = metrics.error_stats([], [])
    assert e.n == 0 and math.isnan(e.median_m) and math.isnan(e.coverage)
    m = metrics.error_stats([math.nan, math.nan], [1.0, 2.0])
    assert (m.n, m.n_missing, m.coverage) == (0, 2, 0.0)
    assert m.paper_form() == "n/a"


def test_error_stats_rejects_bad_input():
    with pytest.raises(ValueError, match="same length"):
        metrics.error_stats([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        metrics.error_stats([1.0], [math.nan])


def test_range_bins_edges():
    assert metrics.range_bin(0.29) is None
    assert metrics.range_bin(0.3) == "0.3-1"
    assert metrics.range_bin(0.999) == "0.3-1"
    assert metrics.range_bin(1.0) == "1-2"
    assert metrics.range_bin(4.5) == "4.5-6"
    assert metrics.range_bin(6.0) == "4.5-6"
    assert metrics.range_bin(6.0001) is None


def test_group_stats_and_pivot():
    recs = [
        {"m": "a", "s": 0.0, "est_m": 1.1, "true_m": 1.0},
        {"m": "a", "s": 0.0, "est_m": 0.7, "true_m": 1.0},
        {"m": "a", "s": 0.4, "est_m": 1.0, "true_m": 1.0},
        {"m": "b", "s": 0.0, "est_m": math.nan, "true_m": 1.0},
    ]
    rows = metrics.group_stats(recs, ("m", "s"))
    assert [(r["m"], r["s"], r["n"], r["n_missing"]) for r in rows] == [
        ("a", 0.0, 2, 0),
        ("a", 0.4, 1, 0),
        ("b", 0.0, 0, 1),
    ]
    assert rows[0]["median_m"] == pytest.approx(0.2)  # median of 0.1 and 0.3
    rk, ck, mat = metrics.pivot(rows, "m", "s", "median_m")
    assert rk == ["a", "b"] and ck == [0.0, 0.4]
    assert mat[0, 1] == pytest.approx(0.0) and math.isnan(mat[1, 1]) and math.isnan(mat[1, 0])


def test_csv_and_json_writers(tmp_path):
    p = metrics.write_csv([{"a": 1, "b": math.nan}, {"a": 2, "c": "x"}], tmp_path / "t.csv")
    assert p.read_text().splitlines() == ["a,b,c", "1,,", "2,,x"]
    j = metrics.write_json({"v": math.nan, "w": np.float32(1.5)}, tmp_path / "t.json")
    assert json.loads(j.read_text()) == {"v": None, "w": 1.5}


# ------------------------------------------------------------------ matching


def test_iou_and_greedy_match():
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [50, 50, 60, 60]], float)
    det = np.array([[1, 0, 11, 10], [20, 0, 30, 10], [0, 0, 10, 10]], float)
    iou = iou_matrix(gt, det)
    assert iou[0, 0] == pytest.approx(90 / 110)
    assert iou[1, 1] == pytest.approx(1.0)
    # The highest-scoring detection takes its best ground truth first; the weaker duplicate gets
    # none.
    assert match(gt, det, np.array([0.9, 0.8, 0.5])).tolist() == [0, 1, -1]
    assert match(gt, det, np.array([0.5, 0.8, 0.9])).tolist() == [2, 1, -1]
    assert match(gt, np.zeros((0, 4)), np.zeros(0)).tolist() == [-1, -1, -1]


# ------------------------------------------------------------------ KITTI geometry


def test_points_in_box_rotated():
    # A 2 m long, 1 m wide, 1.5 m high box at z = 10 m, turned 90 degrees: its length runs along z.
    obj = kitti.KittiObject(
        "Car", 0.0, 0, (0, 0, 1, 1), (1.5, 1.0, 2.0), (0.0, 1.0, 10.0), math.pi / 2
    )
    pts = np.array(
        [
            [0.0, 0.5, 10.9],  # inside: 0.9 m along the length
            [0.0, 0.5, 11.1],  # beyond the half-length
            [0.45, 0.5, 10.0],  # inside across the width
            [0.6, 0.5, 10.0],  # beyond the half-width
            [0.0, 0.95, 10.0],  # in the ground margin (lowest 15 cm)
            [0.0, -0.6, 10.0],  # above the roof (y up is negative)
        ]
    )
    assert kitti.points_in_box(pts, obj).tolist() == [True, False, True, False, False, False]


def test_infer_rings_from_point_order():
    # Three lasers, each sweeping azimuth upwards; elevations +2, -5, -10 degrees, stored top first.
    az = np.radians(np.linspace(-40, 40, 50))
    rings = []
    for el in (2.0, -5.0, -10.0):
        e = np.radians(el)
        rings.append(
            np.stack(
                [np.cos(az) * np.cos(e), np.sin(az) * np.cos(e), np.full_like(az, np.sin(e))], 1
            )
            * 20
        )
    xyz = np.concatenate(rings)
    r = kitti.infer_rings(xyz)
    assert r.tolist() == [0] * 50 + [1] * 50 + [2] * 50
    # Stored bottom first, the ids still count from the top beam.
    assert kitti.infer_rings(np.concatenate(rings[::-1])).tolist() == [2] * 50 + [1] * 50 + [0] * 50


def test_calib_from_p2_matches_project_loader(shared_data):
    from wastedepth.calib_io import load_calibration

    path = shared_data / "kitti_object_samples" / "training" / "calib" / "000001.txt"
    mats = kitti.read_matrices(path)
    mine = kitti.calib_from_p2(mats["P2"], kitti.rect_from_matrices(mats), 1242, 375)
    theirs = load_calibration(path, image_size=(1242, 375))
    np.testing.assert_allclose(mine.T_cam_lidar, theirs.T_cam_lidar, atol=1e-9)
    np.testing.assert_allclose(mine.camera.K, theirs.camera.K)


def test_kitti_ground_truth_is_the_visible_surface(shared_data):
    frames, notes = kitti.load_frames(shared_data / "kitti_object_samples", limit=1)
    gts, _ = kitti.ground_truth(frames[0])  # training/000000: one pedestrian, label z = 8.41 m
    assert len(gts) == 1 and gts[0].obj.kind == "Pedestrian"
    assert 8.0 < gts[0].depth_m < gts[0].obj.loc_m[2] + 0.05
    assert gts[0].n_points > 100
    thin = kitti.thin_rings(frames[0].scan, 4)
    assert int(thin.ring.max()) + 1 == math.ceil((int(frames[0].scan.ring.max()) + 1) / 4)


# ------------------------------------------------------------------ estimator sweep


def _fused(depth: np.ndarray) -> FusedDepth:
    return FusedDepth(depth.astype(np.float32))


def test_sweep_measures_the_library_estimators():
    """What the evaluation measures is the shipped estimator, for boxes and for masks."""
    from wastedepth.calib import Calibration, CameraIntrinsics
    from wastedepth.estimate import estimate_depths
    from wastedepth.eval.runner import estimate_sweep

    rng = np.random.default_rng(3)
    d = np.full((60, 80), 20.0) + rng.normal(0, 0.02, (60, 80))
    d[10:50, 30:50] = 5.0 + rng.normal(0, 0.01, (40, 20))  # the object, centred in every box
    d[30:60, 0:28] = 3.0  # an occluder entering from the left
    d[rng.random(d.shape) < 0.1] = 0
    cam = CameraIntrinsics(np.array([[500.0, 0, 40], [0, 500.0, 30], [0, 0, 1]]), 80, 60)
    boxes = np.array([[20, 5, 60, 55], [0, 0, 80, 60], [28, 8, 52, 52]], float)
    masks = np.zeros((3, 60, 80), bool)
    masks[:, 10:50, 30:50] = True
    out = estimate_sweep(
        _fused(d),
        Calibration(cam, np.eye(4)),
        boxes,
        methods=("centre_cluster", "median"),
        shrinks=(0.0, 0.4),
        masks=masks,
    )
    for s in (0.0, 0.4):
        got = out[("centre_cluster", s)]
        np.testing.assert_allclose(got, 5.0, atol=0.01)  # neither the wall nor the occluder
        lib = estimate_depths(_fused(d), boxes, cam, method="centre_cluster", shrink=s).depth_m
        np.testing.assert_array_equal(got, lib)
    np.testing.assert_allclose(out[("centre_cluster", None)], 5.0, atol=0.01)
    empty = estimate_sweep(
        _fused(np.zeros((60, 80))),
        Calibration(cam, np.eye(4)),
        boxes[:1],
        methods=("centre_cluster",),
        shrinks=(0.4,),
    )
    assert math.isnan(empty[("centre_cluster", 0.4)][0])  # no data: NaN, never 0


# ------------------------------------------------------------------ plots


def test_plots_render(tmp_path):
    s = [plots.Series("a", [0, 10, 20], [0.01, 0.02, math.nan], [0.005, 0.0, 0.0])]
    img = plots.line_plot(
        s, title="t", xlabel="x", ylabel="y", hlines=[plots.HLine("mask", 0.015, band=0.002)]
    )
    assert img.shape == (460, 760, 3) and img.dtype == np.uint8 and (img < 250).any()
    hm = plots.heatmap_grid(
        [plots.Panel("m", np.array([[0.01, math.nan]]), ["o"], ["0", "10"])],
        title="t",
        xlabel="x",
        ylabel="y",
        value_label="mm",
    )
    assert hm.ndim == 3
    bar = plots.bar_chart(
        ["a", "b"], [("g", [0.1, math.nan], None)], title="t", ylabel="y", logy=True
    )
    assert plots.save_png(bar, tmp_path / "b.png").stat().st_size > 1000
    assert plots.nice_ticks(0, 0.05).tolist() == pytest.approx([0, 0.01, 0.02, 0.03, 0.04, 0.05])


# ------------------------------------------------------------------ end to end


# Every part end to end (four parts, the detector, matplotlib figures): about 20 s alone, but
# over the default 300 s on this 2-core machine when nine agents share it.
@pytest.mark.timeout(900)
def test_eval_quick_end_to_end(tmp_path, shared_data):
    from wastedepth.cli import main

    out = tmp_path / "results"
    page = tmp_path / "docs" / "results.md"
    rc = main(
        [
            "eval",
            "--quick",
            "--no-progress",
            "--out",
            str(out),
            "--data",
            str(shared_data),
            "--report",
            str(page),
        ]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    names = [h["name"] for h in summary["summary"]]
    assert any(n.startswith("simulation 0.3-6 m") for n in names)
    assert any(n.startswith("KITTI 16 beams") for n in names)
    for f in (
        "table3.csv",
        "exp1_by_setting.csv",
        "kitti_by_setting.csv",
        "litter.csv",
        "exp1_fig6_gt.png",
        "exp1_fig7_paper_gt.png",
        "kitti_shrink_16beams.png",
        "litter_overlay.png",
        "sim_fig2_sources.png",
        "kitti_out_of_sample.csv",
        "chessboard.csv",
        "worst_kitti16.csv",
        "worst_kitti16.png",
        "worst_kitti64.png",
        "worst_chessboard.png",
        "worst_litter.png",
    ):
        assert (out / f).stat().st_size > 0, f
    # The simulated estimates are real numbers close to the truth (a smoke check, not the goal).
    sim = [h for h in summary["summary"] if h["name"].startswith("simulation 0.3-6 m")]
    assert all(h["value"] is not None and h["value"] < 0.1 for h in sim)
    # Every simulation headline has its bootstrap interval; the default's p95 and p99 are there.
    default = summary["default_method"]
    assert all(h["ci95"] is not None and len(h["ci95"]) == 2 for h in sim)
    for stat in ("p95", "p99"):
        assert any(n.startswith(f"simulation 0.3-6 m: {default} {stat} |error|") for n in names)
    assert any(n.startswith("KITTI 16 beams: 3D-box bound") for n in names)
    assert any(n.startswith("KITTI 16 beams, out of sample: segment3d") for n in names)
    assert any(n.startswith("chessboard pose40") for n in names)
    assert any(n.startswith("real RGB-D (no ground truth)") for n in names)
    # overall_records.csv keeps the columns others recompute from.
    with (out / "overall_records.csv").open() as f:
        header = next(csv.reader(f))
    for col in (
        "experiment",
        "scene",
        "frame",
        "object",
        "class",
        "true_m",
        "modality",
        "boxes",
        "method",
        "shrink",
        "est_m",
    ):
        assert col in header, col
    text = page.read_text()
    assert "Table 3" in text and "img/eval_" in text
    # The detector part on real photos: its JSON, and the page's section read from it.
    det = json.loads((out / "detector.json").read_text())
    assert det["images"] == 6 and "## Real images" in text
    assert f"`{det['model_id']}`" in text and "img/eval_detector_sheet.png" in text
    assert text.index("What holds on real data") < text.index("## Summary")
    assert all((page.parent / p).exists() for p in _linked_images(text))


def _linked_images(md: str) -> list[str]:
    import re

    return re.findall(r"\]\((img/[^)]+)\)", md)
