"""``wastedepth up --view`` as a user runs it: a real WebSocket client speaking ``foxglove.sdk.v1``
connects to the live server, sees the channels advertised, subscribes, and decodes an image,
annotations whose labels are the depths fusion is publishing right then (with their track ids),
and a point cloud."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from harness import Collector, free_port, interrupt, wait_for
from test_view import CLOSE_S
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ObjectDepthsMsg

from wastedepth.recording.foxglove_views import depth_label
from wastedepth.transport import Transport, make_config

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]
V = "wastedepth/r1/view/"
WANT = (V + "camera", V + "annotations", V + "lidar")


async def _client(port: int) -> tuple[dict, dict]:
    """(channels advertised, the first decoded message of each of WANT)."""
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], close_timeout=CLOSE_S
    ) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels, got, subscribed = {}, {}, {}
        while len(got) < len(WANT):
            m = await asyncio.wait_for(ws.recv(), 60)
            if isinstance(m, str) and json.loads(m)["op"] == "advertise":
                channels.update({c["topic"]: c for c in json.loads(m)["channels"]})
                new = [t for t in WANT if t in channels and t not in subscribed.values()]
                subs = [{"id": len(subscribed) + i, "channelId": channels[t]["id"]}
                        for i, t in enumerate(new)]  # fmt: skip
                subscribed.update({s["id"]: t for s, t in zip(subs, new, strict=True)})
                if subs:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif isinstance(m, bytes) and m[0] == 1:  # messageData
                sub, _ = struct.unpack_from("<IQ", m, 1)
                got.setdefault(subscribed[sub], json.loads(m[13:]))
        return channels, got


def test_a_foxglove_client_decodes_the_live_view_of_wastedepth_up(tmp_path):
    port, view = free_port(), free_port()
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(
            [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--period", "0.5",
             "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(tmp_path), "--view",
             "--view-port", str(view), "--detector-args", "--threads 1", "--no-standby"],
            stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
    client = None
    try:
        wait_for(lambda: "depth m" in log.read_text(), 200, "objects from up", log.read_text)
        client = Transport.open(make_config(connect=[f"tcp/127.0.0.1:{port}"],
                                            multicast_scouting=False))  # fmt: skip
        live = Collector(client, keys.objects("r1"), ObjectDepthsMsg)
        channels, got = asyncio.run(asyncio.wait_for(_client(view), 180))
        published = live.snapshot()
    finally:
        if client is not None:
            client.close()
        interrupt(up)
    assert channels[V + "camera"]["schemaName"] == "foxglove.CompressedImage"
    img = got[V + "camera"]
    assert img["format"] == "jpeg" and base64.b64decode(img["data"])[:2] == b"\xff\xd8"
    texts = sorted(t["text"] for t in got[V + "annotations"]["texts"])
    assert texts and all(" m" in t and "#" in t for t in texts), texts
    # the labels of some frame fusion published: its depths and track ids, live
    labels = [
        sorted(depth_label(o.class_name, o.score, o.depth_m, o.track_id) for o in m.objects)
        for m in published
    ]
    assert texts in labels, (texts, labels[-3:])
    cloud = got[V + "lidar"]
    pts = np.frombuffer(base64.b64decode(cloud["data"]), "<f4")
    assert pts.size >= 4 * 1000 and np.isfinite(pts).all()
