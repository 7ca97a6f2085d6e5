"""The worst objects of a real data set: ranked by |error| (no depth first), tabled, pictured."""

from __future__ import annotations

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.eval import worst
from wastedepth.eval.results import Results
from wastedepth.types import SOURCE_LIDAR, FusedDepth

CAM = CameraIntrinsics(K=[[500.0, 0, 160.0], [0, 500.0, 120.0], [0, 0, 1]], width=320, height=240)


def _frame() -> worst.Frame:
    """Three boxes on a LiDAR-like depth image: one read right, one 1 m off, one empty."""
    d = np.zeros((240, 320), np.float32)
    d[::4, ::3] = 9.0  # a wall at 9 m, sparse as LiDAR rows
    d[36:84, 36:84] = d[36:84, 196:244] = 0.0  # the wall hidden behind the two objects
    d[40:80:4, 40:80:3] = 3.0  # object 0 at 3 m
    d[40:80:4, 200:240:3] = 6.0  # object 1 at 6 m, its reference says 5
    src = np.where(d > 0, SOURCE_LIDAR, 0).astype(np.uint8)
    boxes = np.array([[40, 40, 80, 80], [200, 40, 240, 80], [120, 150, 122, 152]], float)
    d[150:152, 120:122] = 0.0
    rgb = np.full((240, 320, 3), 90, np.uint8)
    return worst.Frame(
        "f", rgb, FusedDepth(d, src), CAM, boxes, ["a", "b", "c"], np.array([3.0, 5.0, 4.0])
    )


def test_worst_objects_ranked_tabled_and_pictured(tmp_path):
    res = Results(tmp_path)
    worst.worst_part(res, "toy", [_frame()], "segment3d")
    rows = res.data["worst_toy"]
    assert [r["object"] for r in rows] == [2, 1, 0]  # no depth, then |error| 1 m, then 0
    assert np.isnan(rows[0]["est_m"]) and rows[0]["points_read"] == 0
    assert rows[1]["err_m"] == 1.0 and rows[2]["err_m"] == 0.0
    assert rows[2]["points_kept"] == rows[2]["points_read"] > 0  # only the object in its box
    img = res.figures["worst_toy"]
    assert img.is_file() and (tmp_path / "worst_toy.csv").is_file()
    tile = worst.object_tile(_frame().rgb, _frame().fused.depth_m, np.array([40, 40, 80, 80.0]),
                             None, "caption")  # fmt: skip
    # grey dots drawn (no region read), the white box, a white caption strip on top
    assert (tile == worst.OTHER).all(axis=2).any() and (tile[0] == 255).all()
