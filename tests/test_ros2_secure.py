"""A ROS 2 robot on rmw_zenoh under mutual TLS and access control, on real Zenoh sessions.

The layout of deploy/README.md: wastedepth's secure router (TLS only, the ACL of
:mod:`wastedepth.trust.acl` with the robot's ROS domain) and the robot's ``rmw_zenohd``, a
stand-in router that the robot's node reaches over plain TCP on loopback (as rmw_zenoh's nodes
do) and that connects to the secure router over TLS with the robot's certificate, router to
router. The robot's node publishes the real KITTI frame (image, PointCloud2, CameraInfo, and
``/tf_static`` transient local) with rmw_zenoh's tokens and attachments (``ros2_robot``).

Negative checks wait on a barrier, never on a sleep (as ``test_tls.py``): after its forged
samples the client queries the robot's ``query/objects``, served on the robot node's own session;
the query crosses the same links as a forged sample would, in order, so once the robot node has
seen it, a forged sample the router had let through would have arrived before it.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
from harness import free_port, scaled, wait_for
from ros2_robot import Robot, Streamer, kitti_frame
from test_bag import load_kitti
from test_ros2_source import Pump, _image
from wastedepth.schemas import keys

from wastedepth.errors import ConfigError
from wastedepth.ros2 import types as rt
from wastedepth.ros2 import wire
from wastedepth.sources.base import CameraEvent, ScanEvent
from wastedepth.sources.ros2 import Ros2Source
from wastedepth.transport import Transport, make_config, rmw
from wastedepth.trust.certs import Identity
from wastedepth.trust.secure import tls_overrides

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]
IDS = [Identity("robot", "r1"), Identity("detector", "gpu"), Identity("client", "client")]
IMAGE_TOPIC = "/kitti/camera/image_raw"
RMW_ZENOHD = Path(__file__).parents[1] / "deploy" / "ros2-rmw-zenohd.json5"


def _cfg(overrides: dict) -> list[str]:
    return [f"{k}:{json.dumps(v)}" for k, v in overrides.items()]


def _open(cert_dir, role: str, name: str, endpoint: str) -> Transport:
    """A client session of the secure router with ``role``/``name``'s certificate."""
    return Transport.open(make_config(cfg=_cfg(tls_overrides(cert_dir, role, name,
                                                             endpoint=endpoint))))  # fmt: skip


def rmw_zenohd(cert_dir, secure_endpoint: str, listen: str, robot: str = "r1") -> Transport:
    """A stand-in for the robot's ``rmw_zenohd``: deploy/ros2-rmw-zenohd.json5 (a router for the
    robot's nodes on plain TCP ``listen``, linked to wastedepth's secure router over TLS with the
    robot's certificate), its endpoints and certificate paths replaced."""
    tls = "transport/link/tls/"
    files = {"root_ca_certificate": "ca.pem", "connect_certificate": f"{robot}.pem",
             "connect_private_key": f"{robot}.key"}  # fmt: skip
    over = {"listen/endpoints": [listen], "connect/endpoints": [secure_endpoint]}
    over.update({tls + k: str(Path(cert_dir, f)) for k, f in files.items()})
    return Transport.open(make_config(config_file=RMW_ZENOHD, cfg=_cfg(over)))


class Seen:
    """Image samples (their CDR) received on the robot node's own session."""

    def __init__(self, t: Transport):
        self.payloads: list[bytes] = []
        self.lock = threading.Lock()
        key = wire.topic_key_any_hash(0, IMAGE_TOPIC, rt.IMAGE)
        rmw.subscribe(t, key, lambda k, p, a: self._on(p))

    def _on(self, payload: bytes) -> None:
        with self.lock:
            self.payloads.append(payload)

    def snapshot(self) -> list[bytes]:
        with self.lock:
            return list(self.payloads)


def test_robot_certificate_feeds_ros2_topics_and_others_are_refused(tmp_path, shared_data):
    d = tmp_path / "certs"
    secure_ep = f"tls/127.0.0.1:{free_port()}"
    router_over = tls_overrides(d, "router", "router", router=True, endpoint=secure_ep, acl=IDS,
                                ros2_domains={"r1": 0})  # fmt: skip
    sessions = [Transport.open(make_config(cfg=_cfg(router_over)))]
    robot_ep = f"tcp/127.0.0.1:{free_port()}"
    tls_overrides(d, "robot", "r1", endpoint=secure_ep)  # the robot's certificate, made here
    sessions.append(rmw_zenohd(d, secure_ep, robot_ep))
    robot = Robot(robot_ep, name="kitti_player")
    kitti = load_kitti(shared_data)
    streamer = Streamer(robot, *kitti_frame(kitti), period_s=0.2)
    queried: list = []

    def serve(req):
        queried.append(req.key)
        return [(keys.query_objects("r1"), b"{}", "application/json")]

    robot.t.queryable(keys.query_objects("r1"), serve)
    seen = Seen(robot.t)
    src = None
    try:
        # ingest's side: a client of the secure router with the robot's certificate
        ingest = _open(d, "robot", "r1", secure_ep)
        src = Ros2Source(ingest, wait_s=scaled(15))
        assert src.topics["rgb"] == IMAGE_TOPIC and src.topics["lidar"] is not None
        parts = src.calib_parts()  # CameraInfo and /tf_static (its @adv cache) through the ACL
        np.testing.assert_allclose(parts.T_cam_lidar, kitti[1].T_cam_lidar, atol=1e-9)
        pump = Pump(src)
        try:
            cam = pump.next(CameraEvent, timeout=30)
            np.testing.assert_array_equal(cam.rgb, kitti[0][0][0])
            lid, scan = pump.next(ScanEvent, timeout=30).scan, kitti[0][0][1]
            np.testing.assert_array_equal(lid.xyz[np.lexsort(lid.xyz.T)],
                                          scan.xyz[np.lexsort(scan.xyz.T)])  # fmt: skip
        finally:
            pump.close()
            src = None

        # a client's and a detector's certificate: their samples on the robot's sensor keys,
        # and a publisher token on them, are dropped at the router
        good = robot.pubs[IMAGE_TOPIC]
        forged_cdr = robot.cdr(_image(robot.store, data=np.full(24, 7, np.uint8)))
        att = wire.Attachment(1, 1, bytes(16)).to_bytes()
        forgers = [_open(d, "client", "client", secure_ep), _open(d, "detector", "gpu", secure_ep)]
        sessions += forgers
        fake_token = wire.Entity(
            domain=0, zid="f0", node_id=0, entity_id=1, kind=wire.PUBLISHER, enclave="",
            namespace="/", node="forger", topic="/camera/camera/color/image_raw",
            msgtype=rt.IMAGE, type_hash=rt.type_hash(robot.store, rt.IMAGE),
            qos=wire.qos_chunk(),
        ).key()  # fmt: skip
        for f in forgers:
            f.alive_token(fake_token)
            for _ in range(10):
                f.session.put(good.key, forged_cdr, attachment=att)
        wait_for(
            lambda: forgers[0].get(keys.query_objects(keys.ANY), timeout=1.0) and queried,
            30,
            "the client's query to reach the robot's node",
        )
        n = len(seen.snapshot())
        wait_for(lambda: len(seen.snapshot()) > n, 30, "the robot's own images after the forged")
        assert forged_cdr not in seen.snapshot(), "a forged image reached the robot's network"
        tokens = robot.t.alive_keys(f"{wire.ADMIN_SPACE}/0/**")
        assert fake_token not in tokens and any("/kitti_player" in k for k in tokens)
        # a certificate of another CA does not get in at all
        foreign = tls_overrides(tmp_path / "foreign", "robot", "r1", endpoint=secure_ep)
        with pytest.raises(ConfigError, match="cannot open the zenoh session"):
            Transport.open(make_config(cfg=_cfg(foreign)))
    finally:
        if src is not None:
            src.close()
        streamer.close()
        robot.close()
        for t in reversed(sessions):
            t.close()


def test_up_secure_takes_a_ros2_robot_through_its_rmw_zenohd(tmp_path, shared_data):
    """``up --secure DIR --ros2 --ros2-out``: the robot's rmw_zenohd (the deploy recipe) links
    to up's TLS router with the robot's certificate; the robot's sensor topics reach ingest and
    fusion (the bundled detector on the KITTI frame) and the MarkerArray and fusion's tokens
    come back to the robot's node; the client's certificate (which up issues) cannot publish on
    the robot's camera topic."""
    import os
    import signal
    import subprocess
    import sys

    from wastedepth.trust import certs

    d = tmp_path / "certs"
    for role, name in (("robot", "r1"), ("client", "client")):  # the robot's, before up starts
        certs.ensure(d, role, name)
    up_ep = f"tls/127.0.0.1:{free_port()}"
    robot_ep = f"tcp/127.0.0.1:{free_port()}"
    zenohd = rmw_zenohd(d, up_ep, robot_ep)  # retries until up's router is there
    robot = Robot(robot_ep, name="kitti_player")
    streamer = Streamer(robot, *kitti_frame(load_kitti(shared_data)), period_s=0.2)
    store = rt.typestore()
    markers: list = []
    key = wire.topic_key(0, "/wastedepth/r1/markers", rt.MARKER_ARRAY,
                         rt.type_hash(store, rt.MARKER_ARRAY))  # fmt: skip
    rmw.subscribe(robot.t, key, lambda k, p, a: markers.append(p))
    queried: list = []
    robot.t.queryable(keys.query_objects("r1"),
                      lambda req: queried.append(1) or [(keys.query_objects("r1"), b"{}",
                                                         "application/json")])  # fmt: skip
    seen = Seen(robot.t)
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(
            [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--no-standby", "--secure",
             str(d), "--listen", up_ep, "--ros2", "--ros2-out",
             "--detector-args", "--threads 1 --conf 0.05"],
            stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
    client = None
    try:
        wait_for(lambda: markers, 150, "a MarkerArray at the robot's node", log.read_text)
        got = store.deserialize_cdr(markers[-1], rt.MARKER_ARRAY)
        assert got.markers and got.markers[0].header.frame_id
        tokens = robot.t.alive_keys(f"{wire.ADMIN_SPACE}/0/**")
        names = {wire.parse_token(k).topic for k in tokens if f"/{wire.PUBLISHER}/" in k}
        assert {"/wastedepth/r1/detections_3d", "/wastedepth/r1/markers"} <= names
        client = _open(d, "client", "client", up_ep)
        forged = robot.cdr(_image(robot.store, data=np.full(24, 7, np.uint8)))
        for _ in range(10):
            client.session.put(robot.pubs[IMAGE_TOPIC].key, forged,
                               attachment=wire.Attachment(1, 1, bytes(16)).to_bytes())  # fmt: skip
        wait_for(lambda: client.get(keys.query_objects(keys.ANY), timeout=1.0) and queried, 30,
                 "the client's query at the robot's node", log.read_text)  # fmt: skip
        n = len(seen.snapshot())
        wait_for(lambda: len(seen.snapshot()) > n, 30, "the robot's own images after the forged")
        assert forged not in seen.snapshot(), "the client's image reached the robot's network"
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
        if client is not None:
            client.close()
        streamer.close()
        robot.close()
        zenohd.close()
