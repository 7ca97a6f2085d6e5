"""What fusion publishes and serves, without Zenoh: ObjectDepths from a real pipeline's estimate,
stale copies, and the query endpoint's parameters and answers."""

from __future__ import annotations

import numpy as np
import pytest
from factories import detections_message, make_calibration, small_lidar
from wastedepth.schemas.codec import decode, decode_json
from wastedepth.schemas.convert import msg_to_detections
from wastedepth.schemas.messages import ObjectDepthsMsg
from wastedepth.services.fusion_history import FrameEntry
from wastedepth.services.fusion_objects import (
    Latest,
    estimate_detections,
    objects_from_estimate,
    objects_message,
    parse_query_params,
    query_answer,
    stale_copy,
)

from wastedepth.errors import InputError
from wastedepth.pipeline import DepthPipeline
from wastedepth.types import LidarScan

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def fused():
    """A flat wall 2 m away seen by the camera (no LiDAR), two boxes on it and one with no
    depth (a hole in the camera image), scores 1.0, 0.5 and 0.2."""
    pipe = DepthPipeline(make_calibration(), small_lidar())
    depth = np.full((480, 640), 2.0, np.float32)
    depth[:, 600:] = 0.0
    det = detections_message(
        "f-0", T0, [[100, 100, 200, 200], [300, 200, 360, 260], [610, 10, 630, 50]]
    )
    det = det.model_copy(
        update={"scores": det.scores.from_numpy(np.array([1.0, 0.5, 0.2], np.float32))}
    )
    dets = msg_to_detections(det)
    f = pipe.fuse(depth, 1.0, None).copy()
    est = pipe.estimate(f, dets, method="median", shrink=0.4)
    return pipe, det, dets, f, est


def _message(fused, scan=None) -> ObjectDepthsMsg:
    pipe, det, dets, f, est = fused
    entry = FrameEntry("f-0", 0, T0, None, 0.001)
    return objects_message(
        "r1",
        det,
        entry,
        est,
        dets,
        camera_depth=True,
        scan=scan,
        times=(T0 + 20_000_000, 1.5, 0.5),
        now_ns=T0 + 30_000_000,
    )


def test_objects_from_estimate_one_per_detection_none_without_depth(fused):
    _, _, dets, _, est = fused
    objs = objects_from_estimate(est, dets)
    assert [o.id for o in objs] == [0, 1, 2]
    assert objs[0].depth_m == pytest.approx(2.0, abs=1e-3) and objs[0].frac_camera == 1.0
    assert objs[0].xyz_m is not None and objs[0].xyz_m[2] == pytest.approx(objs[0].depth_m)
    assert objs[2].depth_m is None and objs[2].xyz_m is None and objs[2].n_points == 0
    assert objs[2].frac_camera == 0.0 and objs[2].frac_lidar == 0.0
    assert all(o.method == "median" and not o.stale for o in objs)
    assert objects_from_estimate(est, dets, stale=True)[0].stale


def test_objects_message_carries_frame_scan_and_latencies(fused):
    msg = _message(fused)
    assert (msg.frame_id, msg.seq, msg.stamp_ns, msg.detector_id) == ("f-0", 0, T0, "det")
    assert msg.camera_depth and not msg.lidar and msg.lidar_seq is None
    assert msg.latency.detection_ms == pytest.approx(20.0)
    assert msg.latency.total_ms == pytest.approx(30.0)
    assert (msg.latency.fusion_ms, msg.latency.estimate_ms) == (1.5, 0.5)
    scan = (7, LidarScan(np.zeros((0, 3), np.float32), stamp_ns=T0 + 40_000_000))
    msg = _message(fused, scan)
    assert msg.lidar and msg.lidar_seq == 7 and msg.lidar_offset_ms == pytest.approx(40.0)
    stale = stale_copy(msg, T0 + 10**9)
    assert stale.stale and all(o.stale for o in stale.objects)
    assert stale.published_ns == T0 + 10**9 and not msg.stale


def test_parse_query_params():
    assert parse_query_params({}) == {}
    p = parse_query_params(
        {"method": "center", "shrink": "0.2", "min_score": "0.5", "max_age": "2", "format": "json"}
    )
    assert p == {
        "method": "centre",
        "shrink": 0.2,
        "min_score": 0.5,
        "max_age": 2.0,
        "format": "json",
    }
    for bad, word in [
        ({"method": "nonsense"}, "nonsense"),
        ({"shrink": "1.0"}, "[0, 1)"),
        ({"shrink": "lots"}, "shrink"),
        ({"min_score": "x"}, "min_score"),
        ({"min_score": "nan"}, "finite"),  # the one check: parsing alone used to take these
        ({"max_age": "-1"}, "must be in [0, 1e+09]"),
        ({"format": "xml"}, "json or msgpack"),
        ({"colour": "red"}, "known: method"),
    ]:
        with pytest.raises(InputError) as e:
            parse_query_params(bad)
        assert word in str(e.value), (bad, str(e.value))


def test_query_answer_reuses_recomputes_and_filters(fused):
    pipe, _, dets, f, _ = fused
    msg = _message(fused)
    latest = Latest(msg, f, dets, 0.0)
    payload, enc = query_answer(latest, {}, pipe, T0)
    assert enc == "application/msgpack" and decode(payload, ObjectDepthsMsg) == msg
    assert query_answer(latest, {}, pipe, T0)[0] is payload  # encoded once
    payload, enc = query_answer(latest, {"format": "json"}, pipe, T0)
    assert enc == "application/json" and decode_json(payload, ObjectDepthsMsg) == msg
    avg = decode(
        query_answer(latest, {"method": "average", "shrink": 0.1}, pipe, T0)[0], ObjectDepthsMsg
    )
    assert (avg.method, avg.shrink) == ("average", 0.1) and avg.frame_id == msg.frame_id
    assert avg.objects[0].depth_m == pytest.approx(2.0, abs=1e-3)
    assert all(o.method == "average" for o in avg.objects)
    hi = decode(query_answer(latest, {"min_score": 0.5}, pipe, T0)[0], ObjectDepthsMsg)
    assert [o.id for o in hi.objects] == [0, 1]
    fresh = decode(query_answer(latest, {"max_age": 1.0}, pipe, T0 + 10**8)[0], ObjectDepthsMsg)
    assert len(fresh.objects) == 3
    old = decode(query_answer(latest, {"max_age": 1.0}, pipe, T0 + 2 * 10**9)[0], ObjectDepthsMsg)
    assert old.objects == [] and old.frame_id == msg.frame_id
    with pytest.raises(InputError, match="calibration"):
        query_answer(latest, {"method": "average"}, None, T0)


def test_estimate_detections_fuses_the_best_boxes_and_keeps_their_ids(fused):
    """A message over ``max_boxes`` is fused for its best-scored boxes only; each object keeps
    the index of its box in the message, in what is published and in a recomputed answer."""
    pipe, det, dets, f, full = fused
    est, kept, ids = estimate_detections(pipe, f, det, max_boxes=2, method="median", shrink=0.4)
    assert ids.tolist() == [0, 1] and len(kept) == 2
    np.testing.assert_array_equal(est.depth_m, full.depth_m[:2])
    flipped = det.model_copy(
        update={"scores": det.scores.from_numpy(np.array([0.2, 0.5, 1.0], np.float32))}
    )
    est, kept, ids = estimate_detections(pipe, f, flipped, max_boxes=2, method="median", shrink=0.4)
    assert ids.tolist() == [1, 2]
    np.testing.assert_array_equal(kept.xyxy, dets.xyxy[1:])
    entry = FrameEntry("f-0", 0, T0, None, 0.001)
    msg = objects_message(
        "r1", flipped, entry, est, kept, camera_depth=True, scan=None, times=(T0, 0.0, 0.0),
        now_ns=T0, ids=ids,
    )  # fmt: skip
    assert [o.id for o in msg.objects] == [1, 2]
    assert [o.box for o in msg.objects] == [tuple(map(float, b)) for b in dets.xyxy[1:]]
    latest = Latest(msg, f, kept, 0.0)
    again = decode(query_answer(latest, {"method": "average"}, pipe, T0)[0], ObjectDepthsMsg)
    assert [o.id for o in again.objects] == [1, 2]


def test_a_query_finding_the_latest_old_answers_stale(fused):
    """The fusion worker that republishes old objects as stale may be what is stuck (one
    message held it for minutes while queries said ``stale: false``): the query endpoint, in
    fusion or its query process, marks them stale itself once served ``stale_after`` ago."""
    import time
    from types import SimpleNamespace

    from wastedepth.services.fusion_query import QueryEndpoint

    msg = _message(fused)
    ep = QueryEndpoint(
        "r1",
        recompute=lambda *a: False,
        asked=lambda p: None,
        count=lambda name, n: None,
        busy_text="busy",
        stale_after=0.5,
    )
    plain, as_json = SimpleNamespace(params={}), SimpleNamespace(params={"format": "json"})
    now = time.monotonic()
    ep.serve(Latest(msg, None, None, now))
    assert decode(ep.on_query(plain)[0][1], ObjectDepthsMsg).stale is False
    ep.serve(Latest(msg, None, None, now - 0.6))
    old = decode(ep.on_query(plain)[0][1], ObjectDepthsMsg)
    assert old.stale and all(o.stale for o in old.objects) and old.frame_id == msg.frame_id
    assert decode_json(ep.on_query(as_json)[0][1], ObjectDepthsMsg).stale
    ep.serve(Latest(msg, None, None, time.monotonic()))  # a new one: fresh again
    assert decode(ep.on_query(plain)[0][1], ObjectDepthsMsg).stale is False
    never = QueryEndpoint(
        "r1", recompute=lambda *a: False, asked=lambda p: None, count=lambda name, n: None,
        busy_text="busy",
    )  # fmt: skip
    never.serve(Latest(msg, None, None, now - 60))
    assert decode(never.on_query(plain)[0][1], ObjectDepthsMsg).stale is False
