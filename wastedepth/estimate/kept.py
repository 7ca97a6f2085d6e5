"""Which of an object's depth points its estimate rests on, for pictures and audits.

:func:`kept_points` replays an object's first reading (before the frame's other objects are
taken into account, :mod:`~wastedepth.estimate.occlusion`) and says, per depth pixel of the
region read, whether the estimate kept it: for ``segment3d`` on LiDAR the chosen 3D cluster
(:func:`~wastedepth.estimate.segment.segment_kept`: the ground and the other clusters left);
for every other reading the pixels inside its support's depth range, which is what the
range methods' support is (for ``frustum`` on LiDAR, a cluster's range, a superset of it).
"""

from __future__ import annotations

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate.core import _request, _support_of, _wide_pixels
from wastedepth.estimate.ground import ground_model
from wastedepth.estimate.paper import Support
from wastedepth.estimate.regions import DEFAULT_SHRINK, Pixels, object_pixels
from wastedepth.estimate.robust import DEFAULT_METHOD, RobustParams
from wastedepth.estimate.segment import segment_kept
from wastedepth.types import SOURCE_LIDAR, FusedDepth


def kept_points(
    fused: FusedDepth,
    boxes,
    camera: CameraIntrinsics,
    *,
    method: str = DEFAULT_METHOD,
    shrink: float = DEFAULT_SHRINK,
    params: RobustParams | None = None,
) -> list[tuple[Pixels, np.ndarray] | None]:
    """Per object, the region's :class:`Pixels` as the first reading reads them and an (n,)
    bool mask of those the estimate kept; None for an object without depth pixels.

    Args: as :func:`~wastedepth.estimate.estimate_methods` (boxes only, no masks).
    """
    req = _request(fused, boxes, camera, (method,), None, shrink, params)
    name = req.names[0]
    out: list[tuple[Pixels, np.ndarray] | None] = []
    for i in range(len(req.xyxy)):
        px = object_pixels(fused, req.xyxy[i], req.regions[i], None, True)
        if not isinstance(px, Pixels) or not len(px.vals):
            out.append(None)
            continue
        lidar_led = np.count_nonzero(px.srcs == SOURCE_LIDAR) * 2 > len(px.srcs)
        if name == "segment3d" and lidar_led:
            if req.shrink > req.params.seg_shrink:
                px = _wide_pixels(fused, req, i, px)
            idx = segment_kept(
                px,
                req.xyxy[i],
                camera,
                req.params,
                ground=ground_model(fused.ground),
                height_m=req.heights[i],
            )
            kept = np.zeros(len(px.vals), bool)
            kept[idx] = True
        else:
            s = _support_of(name, fused, req, i, px, [], True)
            kept = (
                (px.vals >= s.lo_m) & (px.vals <= s.hi_m)
                if isinstance(s, Support)
                else np.zeros(len(px.vals), bool)
            )
        out.append((px, kept))
    return out
