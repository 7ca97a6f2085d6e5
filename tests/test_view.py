"""The live view (``wastedepth view``): a real foxglove-sdk server, and a real WebSocket client
speaking ``foxglove.sdk.v1`` that sees the channels advertised, subscribes and decodes an image,
annotations with the live depths and track ids, and a point cloud."""

from __future__ import annotations

import asyncio
import base64
import json
import struct

import numpy as np
import pytest
from factories import make_calibration
from wastedepth.schemas.array import Image
from wastedepth.schemas.convert import calibration_to_msg
from wastedepth.schemas.messages import CameraFrame, LidarScanMsg

from wastedepth.sensors import VLP16

foxglove = pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

ROBOT = "r1"
# The client's wait for the server's answer to its close frame: the SDK's server does not answer
# while it is sending, and websockets would wait its default 10 s at the end of every test.
CLOSE_S = 0.5
T0 = 1_700_000_000_000_000_000


def _messages():
    from test_track import _objects_msg
    from wastedepth.schemas.array import Array
    from wastedepth.services.fusion_objects import track_states

    from wastedepth.track import Tracker

    rgb = np.zeros((48, 64, 3), np.uint8)
    frame = CameraFrame(
        robot=ROBOT,
        frame_id="f1",
        seq=1,
        stamp_ns=T0,
        published_ns=T0,
        rgb=Image(encoding="rgb8", width=64, height=48, data=rgb.tobytes()),
    )
    tf = Tracker().update(T0, [[0, 0, 10, 10], [20, 20, 30, 30]], [0, 0], [[0, 0, 2.0]] * 2)
    objs = _objects_msg(track_states(tf)).model_copy(update={"robot": ROBOT, "stamp_ns": T0})
    pts = np.array([[1.0, 0.0, 0.0], [2.0, 1.0, 0.5]], "<f4")
    scan = LidarScanMsg(
        robot=ROBOT,
        seq=1,
        stamp_ns=T0,
        published_ns=T0,
        points=Array(dtype="<f4", shape=(2, 3), data=pts.tobytes()),
    )
    calib = calibration_to_msg(ROBOT, make_calibration(), VLP16, T0)
    return [
        (f"wastedepth/{ROBOT}/camera/rgb", frame),
        (f"wastedepth/{ROBOT}/objects", objs),
        (f"wastedepth/{ROBOT}/lidar/scan", scan),
        (f"wastedepth/{ROBOT}/camera/calibration", calib),
    ]


def test_a_foxglove_client_sees_the_channels_and_decodes_the_live_messages():
    from wastedepth.view_live import LiveView

    ctx = foxglove.Context()
    server = foxglove.start_server(host="127.0.0.1", port=0, context=ctx)
    live = LiveView(context=ctx)
    msgs = _messages()
    for key, msg in msgs:  # the channels exist from their first message on
        live.log(key, msg)

    async def client():
        url = f"ws://127.0.0.1:{server.port}"
        async with websockets.connect(
            url, subprotocols=["foxglove.sdk.v1"], close_timeout=CLOSE_S
        ) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            channels = {}
            while len(channels) < 5:  # camera, annotations, scene, lidar, tf
                m = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if m["op"] == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
            subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            topic_of = {i: t for i, t in enumerate(channels)}
            got = {}
            for _ in range(100):
                for key, msg in msgs:
                    live.log(key, msg)
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 1:  # messageData
                    sub, _t = struct.unpack_from("<IQ", data, 1)
                    got[topic_of[sub]] = json.loads(data[13:])
                if len(got) == 5:
                    return channels, got
            raise AssertionError(f"messages of only {sorted(got)}")

    try:
        channels, got = asyncio.run(client())
    finally:
        server.stop()
    v = f"wastedepth/{ROBOT}/view/"
    assert channels[v + "camera"]["schemaName"] == "foxglove.CompressedImage"
    assert channels[v + "annotations"]["encoding"] == "json"
    img = got[v + "camera"]
    assert img["format"] == "jpeg" and base64.b64decode(img["data"])[:2] == b"\xff\xd8"
    texts = [t["text"] for t in got[v + "annotations"]["texts"]]
    assert texts == ["plastic #1 0.90 2.00 m", "plastic #2 0.90 2.00 m"]
    cloud = got[v + "lidar"]
    pts = np.frombuffer(base64.b64decode(cloud["data"]), "<f4").reshape(-1, 4)
    assert np.allclose(pts[:, :3], [[1, 0, 0], [2, 1, 0.5]])
    assert got[v + "tf"]["child_frame_id"] == "lidar"


def test_serve_view_relays_what_zenoh_delivers_and_bad_flags_exit_2():
    """``serve_view`` (what ``wastedepth view`` and ``up --view`` run) on a router's session
    logs the robot's messages that a publisher sends over real Zenoh to a real client."""
    import re
    import threading

    from harness import cli, free_port

    from wastedepth.transport import Transport, make_config, open_router
    from wastedepth.view_live import serve_view

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    pub = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    stop, said = threading.Event(), []
    th = threading.Thread(
        target=serve_view, args=(router, ROBOT, "127.0.0.1", 0, stop, said.append)
    )
    th.start()
    try:
        msgs = _messages()
        pubs = {key: pub.publisher(key) for key, _ in msgs}

        async def client():
            while not said:
                await asyncio.sleep(0.05)
            port = int(re.search(r":(\d+) ", said[0]).group(1))
            async with websockets.connect(
                f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], close_timeout=CLOSE_S
            ) as ws:
                for _ in range(200):
                    for key, msg in msgs:
                        pubs[key].put(msg)
                    try:
                        m = await asyncio.wait_for(ws.recv(), 0.2)
                    except TimeoutError:
                        continue
                    if isinstance(m, str) and json.loads(m)["op"] == "advertise":
                        topics = {c["topic"] for c in json.loads(m)["channels"]}
                        if f"wastedepth/{ROBOT}/view/annotations" in topics:
                            return topics
                raise AssertionError("no annotations channel advertised")

        topics = asyncio.run(asyncio.wait_for(client(), 60))
        assert f"wastedepth/{ROBOT}/view/annotations" in topics
    finally:
        stop.set()
        th.join(10)
        pub.close()
        router.close()
    out = cli("view", "--port", "70000")
    assert out.returncode == 2 and "--port" in out.stderr
    out = cli("up", "--secure", "certs", "--view", "--view-host", "0.0.0.0")
    assert out.returncode == 2 and "--view-beyond-loopback" in out.stderr
