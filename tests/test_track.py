"""Tracking (wastedepth.track): ids kept through motion and a short occlusion, the depth
smoothed, the wire's version 3 (and version 2 payloads still read), the map's merging and its
bad input; the simulated drive measured with motmetrics (slow)."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.messages import ObjectDepthsMsg
from wastedepth.services.fusion_objects import (
    Latest,
    parse_query_params,
    query_answer,
    track_states,
)

from wastedepth.errors import InputError
from wastedepth.track import Tracker, TrackerConfig
from wastedepth.track.wastemap import WasteMap

K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
# Still objects on the ground (world = first camera frame, y down): x, y, z metres, half size.
OBJECTS = np.array([[-0.6, 0.5, 2.0], [0.0, 0.5, 3.0], [0.5, 0.5, 2.5], [0.25, 0.5, 2.6]])
HALF_M = 0.08


def pose(k: int, speed: float = 0.03, yaw_deg: float = 0.4) -> np.ndarray:
    """(4, 4) T_world_cam of frame k: forward ``speed`` m and ``yaw_deg`` per frame."""
    a = math.radians(yaw_deg * k)
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [0, 0, speed * k]
    return T


def observe(k: int, rng, hidden=(), noise_m: float = 0.03):
    """Boxes (N, 4), classes (N,), noisy camera positions (N, 3) and object ids of frame k."""
    T = pose(k)
    cam = (OBJECTS - T[:3, 3]) @ T[:3, :3]
    boxes, xyz, ids = [], [], []
    for i, p in enumerate(cam):
        if i in hidden or p[2] < 0.5:
            continue
        u, v = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
        h = K[0, 0] * HALF_M / p[2]
        boxes.append([u - h, v - h, u + h, v + h] + rng.normal(0, 1.0, 4))
        xyz.append(p + rng.normal(0, [0.01, 0.01, noise_m]))
        ids.append(i)
    n = len(ids)
    return (
        np.array(boxes).reshape(n, 4),
        np.array(ids, np.int64) % 2,
        np.array(xyz).reshape(n, 3),
        ids,
    )


@pytest.mark.parametrize("with_pose", [True, False])
def test_ids_kept_through_motion_and_a_short_occlusion(with_pose):
    rng = np.random.default_rng(1)
    tr = Tracker(TrackerConfig(max_missed_s=1.0), K=K)
    seen: dict[int, set[int]] = {}
    for k in range(40):
        hidden = (1,) if 15 <= k < 22 else ()  # object 1 hidden for 7 frames (0.47 s)
        boxes, cls, xyz, ids = observe(k, rng, hidden)
        tf = tr.update(k * 66_666_667, boxes, cls, xyz, pose(k) if with_pose else None)
        assert tf.world is with_pose
        for g, t in zip(ids, tf.track_id, strict=True):
            seen.setdefault(g, set()).add(int(t))
    assert all(len(v) == 1 for v in seen.values()), seen  # one id per object, none shared
    assert len({next(iter(v)) for v in seen.values()}) == len(OBJECTS)
    assert tf.frames_seen.min() >= 33 and np.all(tf.first_ns == 0)


def test_track_ends_after_max_missed_and_a_new_id_follows():
    rng = np.random.default_rng(2)
    tr = Tracker(TrackerConfig(max_missed_s=0.2), K=K)
    b, c, x, _ = observe(0, rng)
    first = tr.update(0, b, c, x).track_id
    tr.update(int(0.5e9), np.zeros((0, 4)), np.zeros(0), np.zeros((0, 3)))
    assert tr.ended == []  # late, but missed in one frame only (a fusion skipping frames)
    for k in range(3):
        tr.update(int(0.51e9) + k, np.zeros((0, 4)), np.zeros(0), np.zeros((0, 3)))
    assert {t.track_id for t in tr.ended} == set(first.tolist()) and tr.tracks == []
    again = tr.update(int(0.6e9), b, c, x).track_id
    assert set(again.tolist()).isdisjoint(first.tolist())
    with pytest.raises(InputError, match="older"):
        tr.update(0, b, c, x)
    with pytest.raises(InputError, match="expected boxes"):
        tr.update(int(1e9), b, c[:1], x)


def test_smoothed_depth_beats_single_frames_with_a_pose():
    rng = np.random.default_rng(3)
    tr = Tracker(TrackerConfig(sigma_z_m=0.05, sigma_z_sq=0.0), K=K)  # the noise it is told
    e1, et = [], []
    for k in range(60):
        boxes, cls, xyz, ids = observe(k, rng, noise_m=0.05)
        T = pose(k)
        truth = ((OBJECTS - T[:3, 3]) @ T[:3, :3])[ids, 2]
        tf = tr.update(k * 66_666_667, boxes, cls, xyz, T)
        if k >= 5:
            e1 += list(np.abs(xyz[:, 2] - truth))
            et += list(np.abs(tf.depth_m - truth))
    assert np.percentile(et, 95) <= 0.5 * np.percentile(e1, 95)
    assert np.all(tf.sigma_m < 0.05) and np.all(tf.depth_sigma_m <= tf.sigma_m + 1e-12)


def test_an_outlier_depth_is_left_out_and_a_moved_object_reset():
    tr = Tracker(K=K)
    box = np.array([[300.0, 200, 340, 240]])
    p = np.array([[0.0, 0.2, 2.0]])
    for k in range(10):
        tf = tr.update(k, box, [0], p)
    tf = tr.update(10, box, [0], p + [0, 0, -0.25])  # caught on an occluder in front
    assert abs(tf.depth_m[0] - 2.0) < 0.01
    for k in range(11, 14):  # it really moved: after reset_after outliers the filter follows
        tf = tr.update(k, box, [0], p + [0, 0, 0.4])
    assert abs(tf.depth_m[0] - 2.4) < 0.05 and tf.track_id[0] == 1


def test_empty_frames_and_no_depth():
    tr = Tracker()
    tf = tr.update(0, np.zeros((0, 4)), [], np.zeros((0, 3)))
    assert tf.track_id.shape == (0,) and tf.xyz_cam.shape == (0, 3)
    tf = tr.update(1, [[0, 0, 10, 10]], [2], [[np.nan] * 3])
    assert tf.track_id.tolist() == [1] and np.isnan(tf.depth_m[0]) and np.isnan(tf.sigma_m[0])
    tf = tr.update(2, [[1, 0, 11, 10]], [2], [[0.0, 0.0, 1.0]])  # no depth gate without depth
    assert tf.track_id.tolist() == [1] and tf.depth_m[0] == 1.0


def _objects_msg(tracks=None) -> ObjectDepthsMsg:
    from wastedepth.schemas.messages import Latencies, ObjectDepth

    objs = [
        ObjectDepth(
            id=i,
            class_id=0,
            class_name="plastic",
            score=0.9,
            box=(0, 0, 10, 10),
            depth_m=2.0,
            method="frustum",
            n_points=5,
            frac_camera=1.0,
            frac_lidar=0.0,
            track_id=None if tracks is None else tracks[i][0],
            track=None if tracks is None else tracks[i][1],
        )
        for i in range(2)
    ]
    lat = Latencies(inference_ms=1, detection_ms=1, fusion_ms=1, estimate_ms=1, total_ms=1)
    return ObjectDepthsMsg(
        robot="r",
        frame_id="f",
        seq=1,
        stamp_ns=5,
        detector_id="d",
        model_id="m",
        method="frustum",
        shrink=0.4,
        objects=objs,
        camera_depth=True,
        lidar=False,
        latency=lat,
        published_ns=6,
    )


def test_version_3_carries_tracks_and_version_2_payloads_still_decode():
    tr = Tracker(K=K)
    tf = tr.update(5, [[0, 0, 10, 10], [50, 50, 60, 60]], [0, 0], [[0, 0, 2.0], [1, 1, 3.0]])
    msg = _objects_msg(track_states(tf))
    back = decode(encode(msg), ObjectDepthsMsg)
    assert back == msg and [o.track_id for o in back.objects] == [1, 2]
    assert back.objects[1].track.ref_frame == "camera"
    assert back.objects[1].track.depth_m == pytest.approx(3.0)
    v2 = msgpack.unpackb(encode(msg))
    v2["schema_version"] = 2
    for o in v2["objects"]:
        del o["track_id"], o["track"]
    old = decode(msgpack.packb(v2), ObjectDepthsMsg)
    assert old.schema_version == 2 and old.objects[0].track_id is None
    v4 = dict(v2, schema_version=4)
    with pytest.raises(Exception, match="version"):
        decode(msgpack.packb(v4), ObjectDepthsMsg)


def test_query_filters_by_track_id():
    tr = Tracker(K=K)
    tf = tr.update(5, [[0, 0, 10, 10], [50, 50, 60, 60]], [0, 0], [[0, 0, 2.0], [1, 1, 3.0]])
    latest = Latest(_objects_msg(track_states(tf)), None, None, 0.0)
    p = parse_query_params({"track_id": "2"})
    payload, _ = query_answer(latest, p, None, now_ns=10)
    assert [o.track_id for o in decode(payload, ObjectDepthsMsg).objects] == [2]
    payload, _ = query_answer(latest, parse_query_params({"track_id": "9"}), None, now_ns=10)
    assert decode(payload, ObjectDepthsMsg).objects == []
    for bad in ("0", "-1", "1.5", "nan", "x" * 100):
        with pytest.raises(InputError, match="track_id"):
            parse_query_params({"track_id": bad})


def test_map_merges_an_object_seen_again_under_a_new_track():
    m = WasteMap(frame="world")
    P = np.eye(3) * 0.02**2
    a, b = np.array([1.0, 0.5, 3.0]), np.array([1.5, 0.5, 3.0])
    m.update(1, [1, 2], [0, 0], [a, b], [P, P], [5, 5], names={0: "plastic"})
    assert len(m.entries) == 2  # two objects of one frame stay two, however close
    m.update(2, [7], [0], [a + 0.03], [P], [1])  # track 1's object, back in view as track 7
    m.update(3, [8], [1], [a], [P], [1])  # another class at the same place: another object
    objs = m.objects(now_ns=3)
    assert [o.track_ids for o in objs] == [(1, 7), (2,), (8,)]
    assert np.allclose(objs[0].xyz_m, a + 0.015) and objs[0].observations == 2
    assert objs[0].sigma_m < 0.02 and objs[0].class_name == "plastic"
    near = m.objects(now_ns=3, centre=a, radius_m=0.1)
    assert [o.map_id for o in near] == [objs[0].map_id, objs[2].map_id]
    assert m.remove(objs[0].map_id) and not m.remove(objs[0].map_id)
    with pytest.raises(InputError, match="no map entry"):
        m.objects(now_ns=3, map_id=objs[0].map_id)


def test_map_endpoint_bad_input_is_one_clear_error_and_export_writes_every_entry():
    import json as _json

    from wastedepth.schemas.codec import decode_json
    from wastedepth.schemas.messages import WasteMap as WasteMapMsg
    from wastedepth.services.fusion_map import map_answer, remove_answer

    from wastedepth.track.export import to_csv, to_geojson

    m = WasteMap(frame="world")
    P = np.eye(3) * 0.02**2
    m.update(1, [1, 2], [0, 1], [[1.0, 0.5, 3.0], [-1, 0.5, 2]], [P, P], [5, 5], {0: "a", 1: "b"})
    for params, text in [
        ({"radius": "1e12", "near": "0,0,0"}, "radius"),
        ({"radius": "nan", "near": "0,0,0"}, "finite"),
        ({"near": "0,0"}, "x,y,z"),
        ({"radius": "1"}, "together"),
        ({"id": "99"}, "no map entry with id 99"),
        ({"id": "-3"}, "integer"),
        ({"max_age": "-1"}, ">= 0"),
        ({"bogus": "1"}, "unknown map parameter"),
        ({"format": "xml"}, "json or msgpack"),
    ]:
        with pytest.raises(InputError, match=text):
            map_answer("r", m, params, now_ns=2)
    payload, enc = map_answer("r", m, {"near": "1,0.5,3", "radius": "0.5", "format": "json"}, 2)
    msg = decode_json(payload, WasteMapMsg)
    assert enc == "application/json" and [e.class_name for e in msg.entries] == ["a"]
    full = decode_json(map_answer("r", m, {"format": "json"}, 2)[0], WasteMapMsg)
    gj = _json.loads(to_geojson(full))
    assert [f["properties"]["class"] for f in gj["features"]] == ["a", "b"]
    # the ground plane first: the odometry frame's x, y (REP 103), the camera frame's x, z
    assert gj["features"][0]["geometry"]["coordinates"] == [1.0, 0.5, 3.0]
    cam = _json.loads(to_geojson(full.model_copy(update={"frame": "camera"})))
    assert cam["features"][0]["geometry"]["coordinates"] == [1.0, 3.0, -0.5]
    assert to_csv(full).splitlines()[0].startswith("id,class_name,x_m")
    assert len(to_csv(full).splitlines()) == 3
    left = decode_json(remove_answer("r", m, {"id": "1"}, 3)[0], WasteMapMsg)
    assert [e.id for e in left.entries] == [2]
    with pytest.raises(InputError, match="no map entry with id 1"):
        remove_answer("r", m, {"id": "1"}, 3)


@pytest.mark.slow
def test_tracks_on_a_simulated_drive_keep_their_ids_through_a_short_occlusion():
    """The rendered drive (a waste field, the head swinging): one object's detections are
    dropped for 6 frames (0.4 s) mid-sight; every object keeps one id, the map has each once."""
    from wastedepth.eval.drive import drive, drive_poses, waste_field, world_centres
    from wastedepth.eval.tracking import SimDetector, map_summary, mot_summary, track_drive

    scene = waste_field(5, n_sets=1)
    frames = list(drive(scene, drive_poses(scene, 24, sweep_deg=10.0)))
    detector = SimDetector(seed=5, miss=0.0)
    hide = max(frames[0].frame.truth, key=lambda t: t.n_pixels).id  # the best seen

    def occluding(frame, k):
        dets, ids = detector(frame, k)
        if 8 <= k < 14:
            keep = ids != hide
            dets, ids = dets[np.flatnonzero(keep)], ids[keep]
        return dets, ids

    log = track_drive(frames, occluding)
    a = log.arrays()
    ids_of = {int(g): set(a["track"][a["gt"] == g].tolist()) for g in np.unique(a["gt"])}
    assert all(len(v) == 1 for v in ids_of.values()), ids_of
    assert 14 in set(a["k"][a["gt"] == hide].tolist())  # seen again after the occlusion
    assert mot_summary(log)["switches"] == 0
    m = map_summary(log, world_centres(scene, frames))
    assert m["duplicates"] == 0 and m["missing"] == 0 and m["median_error_m"] < 0.1, m


def test_map_keeps_at_most_max_entries_forgetting_the_one_seen_longest_ago():
    m = WasteMap(max_entries=3)
    P = np.eye(3) * 0.01**2
    for k in range(5):
        m.update(k, [k + 1], [0], [[float(k), 0.0, 2.0]], [P], [1])
    assert sorted(m.entries) == [3, 4, 5] and sorted(m.by_track) == [3, 4, 5]


def _lying_cylinders(k: int, rng, radius_m: float = 0.06, cut_after: int | None = None):
    """Frame k of still lying cylinders (axis across the view) at ``OBJECTS``: boxes 2 r high,
    3 r wide, and the point an estimate measures: on the visible surface, 0.87 r in front of the
    axis along the ray (the median visible depth of a cylinder), noisy. From ``cut_after`` on
    the detector sees a sliver at the image's left border (a box 0.5 r wide, cut by it)."""
    T = pose(k)
    cam = (OBJECTS - T[:3, 3]) @ T[:3, :3]
    u = cam / np.linalg.norm(cam, axis=1, keepdims=True)
    surface = cam - 0.87 * radius_m * u + rng.normal(0, 0.003, cam.shape)
    uv = cam[:, :2] / cam[:, 2:] * 615.0 + [320, 240]
    half = 615.0 * radius_m / cam[:, 2:] * [1.5, 1.0]
    boxes = np.concatenate([uv - half, uv + half], axis=1)
    if cut_after is not None and k >= cut_after:
        boxes[:, 0], boxes[:, 2] = 0.0, 0.5 * 615.0 * radius_m / cam[:, 2]
    return boxes, np.zeros(len(cam), np.int64), surface, cam


@pytest.mark.parametrize("offset", [0.85, 0.0])
def test_the_position_is_the_objects_centre_and_the_depth_its_surfaces(offset):
    """An estimate measures the visible surface; the track's position is the centre behind it
    (``centre_offset``: 0 keeps the surface point, some 5 cm in front), its depth the surface's."""
    rng = np.random.default_rng(4)
    tr = Tracker(TrackerConfig(centre_offset=offset, image_size=(640, 480)), K=K)
    for k in range(30):
        boxes, cls, meas, cam = _lying_cylinders(k, rng)
        tf = tr.update(k * 66_666_667, boxes, cls, meas, pose(k))
    centre_err = np.linalg.norm(tf.xyz_ref - OBJECTS, axis=1)
    assert np.abs(tf.depth_m - meas[:, 2]).max() < 0.01  # the surface's depth, either way
    if offset:
        assert centre_err.max() < 0.01, centre_err
    else:
        assert centre_err.min() > 0.04, centre_err


@pytest.mark.parametrize("border_px", [2.0, -np.inf])
def test_a_box_cut_by_the_border_leaves_the_centre_offset_alone(border_px):
    """Seen whole for 5 frames, then as a sliver at the border: the offset stays the whole
    boxes' (``border_px`` -inf: no box counts as cut, and the slivers pull the offset down)."""
    rng = np.random.default_rng(6)
    tr = Tracker(TrackerConfig(image_size=(640, 480), border_px=border_px), K=K)
    for k in range(30):
        boxes, cls, meas, cam = _lying_cylinders(k, rng, cut_after=5)
        tr.update(k * 66_666_667, boxes[:1], cls[:1], meas[:1], pose(k))
    (t,) = tr.tracks
    centre_err = np.linalg.norm(np.linalg.solve(t.info, t.info_x) - OBJECTS[0])
    if np.isfinite(border_px):
        assert t.offset_m == pytest.approx(0.85 * 0.06, rel=0.05) and centre_err < 0.01
    else:
        assert t.offset_m < 0.6 * 0.85 * 0.06 and centre_err > 0.02


@pytest.mark.parametrize("still", [True, False])
def test_with_a_pose_a_still_objects_position_is_the_mean_of_all_its_views(still):
    """The filter forgets (the visible surface changes with the view) and so its position
    wanders with the noise; the still mean of every accepted view is several times closer."""
    rng = np.random.default_rng(5)
    cfg = TrackerConfig(centre_offset=0.0, sigma_z_m=0.03, sigma_z_sq=0.0, still=still)
    tr = Tracker(cfg, K=K)
    errs = []
    for k in range(60):
        boxes, cls, xyz, ids = observe(k, rng, noise_m=0.03)
        tf = tr.update(k * 66_666_667, boxes, cls, xyz, pose(k))
        if k >= 40:
            errs += list(np.linalg.norm(tf.xyz_ref - OBJECTS[ids], axis=1))
    if still:
        assert np.percentile(errs, 95) < 0.006, np.percentile(errs, 95)
    else:
        assert np.percentile(errs, 95) > 0.008, np.percentile(errs, 95)


def test_map_never_links_a_new_track_to_an_object_of_the_same_frame():
    """A new track listed before a known one of the same frame, near it and uncertain: two
    objects (the known track's entry is taken first, whatever the order)."""
    m = WasteMap(frame="world")
    P = np.eye(3) * 0.02**2
    a = np.array([1.0, 0.5, 3.0])
    m.update(1, [1], [0], [a], [P], [5])
    m.update(2, [2, 1], [0, 0], [a + [0.3, 0, 0], a], [np.eye(3) * 0.1**2, P], [1, 6])
    assert sorted(o.track_ids for o in m.objects(now_ns=2)) == [(1,), (2,)]
