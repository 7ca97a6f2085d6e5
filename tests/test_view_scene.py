"""The view's 3D side: a ``foxglove.SceneUpdate`` entity per object (at its 3D position, labelled
with class, track id and depth) and per map entry, and the camera <-> odometry frame transform
of a posed frame; checked against Foxglove's published schema (by hand, in test_record_files),
then served live and decoded by a real ``foxglove.sdk.v1`` WebSocket client."""

from __future__ import annotations

import asyncio
import json
import struct

import numpy as np
import pytest
from test_pose import drive
from test_record_files import validate_view
from test_view import CLOSE_S, ROBOT, T0, _messages
from wastedepth.schemas.codec import decode_json
from wastedepth.schemas.convert import camera_pose
from wastedepth.schemas.messages import CameraFrame, WasteMap
from wastedepth.services.fusion_map import map_answer

from wastedepth.recording import foxglove_views as fx
from wastedepth.track import WasteMap as Map


def _map_msg() -> WasteMap:
    m = Map(frame="world")
    m.update(T0, [1, 2], [0, 1], [[1.0, 2.0, 0.0], [4.0, -1.0, 0.0]], [np.eye(3) * 1e-4] * 2,
             [1, 1], {0: "plastic", 1: "carton"})  # fmt: skip
    return decode_json(map_answer(ROBOT, m, {"format": "json"}, T0)[0], WasteMap)


def _posed_frame() -> CameraFrame:
    return CameraFrame(robot=ROBOT, frame_id="p1", seq=1, stamp_ns=T0, published_ns=T0,
                       pose=camera_pose(drive(1.0)))  # fmt: skip


def test_an_entity_per_object_and_per_map_entry_and_the_odometry_transform():
    objs = dict(_messages())[f"wastedepth/{ROBOT}/objects"]
    scene = fx.scene_update(objs)
    validate_view(fx.SCENE_UPDATE, scene)
    ents = scene["entities"]
    assert [e["id"] for e in ents] == ["track-1", "track-2"]
    for e, o in zip(ents, objs.objects, strict=True):
        p = e["spheres"][0]["pose"]["position"]
        np.testing.assert_allclose([p["x"], p["y"], p["z"]], o.track.xyz_m)
        assert e["texts"][0]["text"] == fx.depth_label(o.class_name, o.score, o.depth_m,
                                                       o.track_id)  # fmt: skip
    wmap = _map_msg()
    ms = fx.map_scene(wmap)
    validate_view(fx.SCENE_UPDATE, ms)
    assert [e["id"] for e in ms["entities"]] == [f"map-{e.id}" for e in wmap.entries]
    assert {e["frame_id"] for e in ms["entities"]} == {"odom"}
    assert ms["deletions"][0]["type"] == 1  # an entry removed from the map disappears
    tf = fx.pose_transform(_posed_frame())
    validate_view(fx.FRAME_TRANSFORM, tf)
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("odom", "camera_color_optical_frame")
    np.testing.assert_allclose([tf["translation"][a] for a in "xyz"], drive(1.0)[:3, 3])
    assert fx.pose_transform(_posed_frame().model_copy(update={"pose": None})) is None
    # one mapping for the recording and the live view
    names = [n for n, _, _ in fx.view_messages(f"wastedepth/{ROBOT}/objects", objs)]
    assert names == ["annotations", "scene"]
    assert [n for n, _, _ in fx.view_messages(f"wastedepth/{ROBOT}/camera/frame",
                                              _posed_frame())] == ["tf_odom"]  # fmt: skip


def test_a_foxglove_client_decodes_the_live_scene_map_and_odometry_transform():
    foxglove = pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets")
    from wastedepth.view_live import LiveView

    ctx = foxglove.Context()
    server = foxglove.start_server(host="127.0.0.1", port=0, context=ctx)
    live = LiveView(context=ctx)
    msgs = [
        (f"wastedepth/{ROBOT}/objects", dict(_messages())[f"wastedepth/{ROBOT}/objects"]),
        (f"wastedepth/{ROBOT}/query/map", _map_msg()),
        (f"wastedepth/{ROBOT}/camera/frame", _posed_frame()),
    ]
    for key, msg in msgs:
        live.log(key, msg)
    v = f"wastedepth/{ROBOT}/view/"
    want = {v + "scene", v + "map", v + "tf_odom"}

    async def client():
        url = f"ws://127.0.0.1:{server.port}"
        async with websockets.connect(
            url, subprotocols=["foxglove.sdk.v1"], close_timeout=CLOSE_S
        ) as ws:
            channels = {}
            while not want <= set(channels):
                m = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if m["op"] == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
            subs = [{"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(sorted(want))]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            got = {}
            for _ in range(100):
                for key, msg in msgs:
                    live.log(key, msg)
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 1:
                    sub, _ = struct.unpack_from("<IQ", data, 1)
                    got[sorted(want)[sub]] = json.loads(data[13:])
                if len(got) == len(want):
                    return channels, got
            raise AssertionError(f"messages of only {sorted(got)}")

    try:
        channels, got = asyncio.run(client())
    finally:
        server.stop()
    assert channels[v + "scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert [e["id"] for e in got[v + "scene"]["entities"]] == ["track-1", "track-2"]
    assert len(got[v + "map"]["entities"]) == 2
    assert got[v + "tf_odom"]["parent_frame_id"] == "odom"
