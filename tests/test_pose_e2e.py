"""A bag with the robot's ``/tf`` through ``serve ingest --bag`` and fusion as real processes: the
frames carry the camera's pose to fusion, whose tracks and map are then in the odometry frame;
replayed twice, the bag gives the same map. The test stands in for the detector (fixed boxes, as
in ``test_bag_e2e``), so the map depends on the bag alone.
"""

from __future__ import annotations

import numpy as np
import pytest
from harness import Pipeline, wait_for
from test_bag import load_kitti, write_bag
from test_bag_e2e import KITTI_BOXES, BoxDetector
from test_pose import base_to_camera, drive, posed_messages
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import WasteMap

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]


def _replay(tmp_path, bag, name: str) -> tuple[WasteMap, list]:
    """The map after both frames of ``bag`` went through, and the fused messages."""
    (tmp_path / name).mkdir()
    p = Pipeline(tmp_path / name)
    try:
        det = BoxDetector(p.client, "posed", KITTI_BOXES, (1242, 375))
        p.start("fusion", "posed")
        p.start("ingest", "posed", "--bag", str(bag), "--loop")

        def two():
            got = det.results(lidar=True)
            return got if len({m.seq for m in got}) >= 3 else None

        msgs = wait_for(two, 120, "three fused frames of the posed bag", p.logs)
        (rep,) = p.client.get(keys.query_map("posed"), timeout=5.0)
        return decode(rep.payload, WasteMap), msgs
    finally:
        p.close()


def test_bag_with_tf_maps_in_the_odom_frame_the_same_twice(tmp_path, shared_data):
    kitti = load_kitti(shared_data)
    bag = write_bag(tmp_path / "posed", "ros1", posed_messages("ros1", kitti, frames=1, t0_s=2.0))
    first, msgs = _replay(tmp_path, bag, "one")
    second, _ = _replay(tmp_path, bag, "two")
    assert first.frame == "world" and first.entries, first
    tracked = [o for m in msgs for o in m.objects if o.track is not None]
    assert tracked and all(o.track.ref_frame == "world" for o in tracked)
    # In the odometry frame: the bag's one frame, looped, measures each object at the same
    # place, so its track's position is that camera-frame position moved by the frame's pose,
    # then back along the camera's ray to the object's centre (behind its visible surface).
    T = drive(2.0) @ base_to_camera("ros1", kitti)
    for o in tracked:
        if o.xyz_m is not None:
            surface = T[:3, :3] @ np.asarray(o.xyz_m) + T[:3, 3]
            ray = T[:3, :3] @ np.asarray(o.xyz_m) / np.linalg.norm(o.xyz_m)
            behind = np.subtract(o.track.ref_xyz_m, surface)
            # (by 0.85 x half the box's smaller side: KITTI's objects are cars, up to a metre)
            assert 0.0 < behind @ ray < 1.5 and np.linalg.norm(np.cross(behind, ray)) < 2e-3
            assert np.linalg.norm(np.subtract(o.track.ref_xyz_m, o.xyz_m)) > 1.0
    # Each loop repeats the same frames and poses: the same entries at the same places (how
    # many loops each run fused before the query differs).
    a = sorted((e.class_id, e.xyz_m) for e in first.entries)
    b = sorted((e.class_id, e.xyz_m) for e in second.entries)
    assert len(a) == len(b)
    for (ca, xa), (cb, xb) in zip(a, b, strict=True):
        assert ca == cb
        np.testing.assert_allclose(xa, xb, atol=1e-6)
