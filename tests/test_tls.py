"""Mutual TLS and access control on real Zenoh sessions over loopback, with certificates made here.

A router under its own certificate enforces the ACL of :mod:`wastedepth.trust.acl`; robot, detector
and client sessions connect with :func:`wastedepth.trust.secure.tls_overrides`, laid over the config
through ``--cfg`` entries exactly as a service's command line would. Negative checks wait on a
*barrier*, never on a sleep: a message the sender is allowed, sent after the forged ones over the
same link, at the same priority. Zenoh delivers a link's messages in order and runs a session's
callbacks in that order, so once the barrier has arrived, a forged message that the router had
forwarded would have arrived before it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from factories import detections_message
from harness import Service, free_port, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import encode_json
from wastedepth.schemas.messages import (
    CameraFrame,
    DetectionsMsg,
    Latencies,
    ObjectDepth,
    ObjectDepthsMsg,
)

from wastedepth.errors import ConfigError
from wastedepth.transport import Rejects, Transport, make_config
from wastedepth.trust import certs
from wastedepth.trust.certs import Identity
from wastedepth.trust.secure import tls_overrides

pytestmark = pytest.mark.timeout(120)

TLS = "transport/link/tls/"
IDENTITIES = [
    Identity("robot", "r1"),
    Identity("robot", "r2"),
    Identity("detector", "gpu"),
    Identity("detector", "cpu"),
    Identity("client", "client"),
    Identity("recorder", "rec"),
]


def _cfg(overrides: dict) -> list[str]:
    """The overrides as ``--cfg PATH:JSON`` entries (what ``up --secure`` passes to services)."""
    return [f"{k}:{json.dumps(v)}" for k, v in overrides.items()]


class SecureNet:
    """A TLS router with the ACL of IDENTITIES on a free loopback port, and sessions to it."""

    def __init__(self, cert_dir):
        self.dir = cert_dir
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        over = tls_overrides(
            cert_dir, "router", "router", router=True, endpoint=self.endpoint, acl=IDENTITIES
        )
        self.router = Transport.open(make_config(cfg=_cfg(over)))
        self.sessions: list[Transport] = [self.router]

    def overrides(self, role: str, name: str) -> dict:
        return tls_overrides(self.dir, role, name, endpoint=self.endpoint)

    def open(self, role: str, name: str, **replace) -> Transport:
        over = {**self.overrides(role, name), **replace}
        t = Transport.open(make_config(cfg=_cfg({k: v for k, v in over.items() if v is not None})))
        self.sessions.append(t)
        return t

    def close(self) -> None:
        for t in reversed(self.sessions):
            t.close()


@pytest.fixture()
def net(tmp_path):
    n = SecureNet(tmp_path / "certs")
    yield n
    n.close()


class Inbox:
    """Decoded messages of one subscription, with a condition to wait on."""

    def __init__(self, t: Transport, key: str, model):
        self.items: list = []
        self.rejects = Rejects()
        self._lock = threading.Lock()
        t.subscribe(key, model, self._on, self.rejects)

    def _on(self, key, msg) -> None:
        with self._lock:
            self.items.append((key, msg))

    def snapshot(self) -> list:
        with self._lock:
            return list(self.items)


def _objects(robot="r1") -> ObjectDepthsMsg:
    lat = Latencies(inference_ms=1, detection_ms=2, fusion_ms=3, estimate_ms=0.5, total_ms=9)
    obj = ObjectDepth(
        id=0,
        class_id=1,
        class_name="carton",
        score=0.9,
        box=(1, 2, 3, 4),
        depth_m=1.25,
        method="median",
        n_points=7,
        frac_camera=1,
        frac_lidar=0,
    )
    return ObjectDepthsMsg(
        robot=robot,
        frame_id="f-1",
        seq=1,
        stamp_ns=1,
        detector_id="gpu",
        model_id="m",
        method="median",
        shrink=0.4,
        objects=[obj],
        camera_depth=True,
        lidar=False,
        latency=lat,
        published_ns=2,
    )


def _frame(robot: str, seq: int, fill: int) -> CameraFrame:
    depth = Image.depth(np.full((4, 4), fill, np.uint16))
    return CameraFrame(
        robot=robot, frame_id=f"f-{seq}", seq=seq, stamp_ns=seq, depth=depth, published_ns=0
    )


def _serve_objects(robot: Transport, seen: list) -> None:
    """A queryable under the robot's certificate answering with one ObjectDepths (JSON)."""

    def handler(req):
        seen.append(req.key)
        return [(keys.query_objects("r1"), encode_json(_objects()), "application/json")]

    robot.queryable(keys.query_objects("r1"), handler)


def _barrier(client: Transport, seen: list, n: int) -> None:
    """Query the objects until the robot's queryable has seen ``n`` queries and one answered."""
    wait_for(
        lambda: client.get(keys.query_objects(keys.ANY), timeout=1.0) and len(seen) >= n,
        30,
        "the client's query to reach the robot",
    )


def test_refused_without_a_certificate_with_a_foreign_one_or_over_plain_tcp(net, tmp_path):
    net.open("client", "client")  # the control: the folder's own client certificate gets in
    with pytest.raises(ConfigError, match="cannot open the zenoh session"):
        net.open(
            "client",
            "client",
            **{TLS + "connect_certificate": None, TLS + "connect_private_key": None},
        )
    foreign = tls_overrides(tmp_path / "foreign", "client", "client", endpoint=net.endpoint)
    with pytest.raises(ConfigError, match="cannot open the zenoh session"):
        net.open(
            "client",
            "client",
            **{
                k: v
                for k, v in foreign.items()
                if "private" in k or k.endswith("connect_certificate")
            },
        )
    with pytest.raises(ConfigError, match="cannot open the zenoh session"):  # trusting it, too
        net.open("client", "client", **foreign)
    tcp = net.endpoint.replace("tls/", "tcp/")
    with pytest.raises(ConfigError, match="cannot open the zenoh session"):
        Transport.open(make_config(mode="client", connect=[tcp], multicast_scouting=False))


def test_client_queries_objects_with_the_cli_and_sees_liveliness(net, tmp_path):
    robot = net.open("robot", "r1")
    seen: list = []
    _serve_objects(robot, seen)
    robot.alive_token(keys.alive("r1", "fusion"))
    conf = tmp_path / "client.json5"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "wastedepth",
            "certs",
            "config",
            str(net.dir),
            "--role",
            "client",
            "--name",
            "client",
            "--endpoint",
            net.endpoint,
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    conf.write_text(out)
    q = subprocess.run(
        [sys.executable, "-m", "wastedepth", "query", "--config", str(conf), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert q.returncode == 0, q.stderr
    got = ObjectDepthsMsg.model_validate_json(q.stdout.strip())
    assert got.robot == "r1" and got.objects[0].depth_m == 1.25
    # The CLI's wildcard query reached the robot, and was asked again (no new robot answered)
    assert set(seen) == {keys.query_objects(keys.ANY)} and len(seen) >= 2, seen
    client = net.open("client", "client")
    alive: list = []
    client.on_alive(keys.alive(keys.ANY), lambda k, up: alive.append((k, up)))
    wait_for(lambda: alive, 10, "the robot's liveliness token at the client")
    assert alive[0] == (keys.alive("r1", "fusion"), True)


def test_client_cannot_publish_detections_or_frames(net):
    robot = net.open("robot", "r1")
    seen: list = []
    _serve_objects(robot, seen)
    dets = Inbox(robot, keys.detections("r1"), DetectionsMsg)
    frames = Inbox(robot, keys.camera_frame("r1"), CameraFrame)
    detector = net.open("detector", "gpu")
    client = net.open("client", "client")
    pub = detector.publisher(keys.detections("r1", "gpu"))
    wait_for(
        lambda: pub.put(detections_message("f-1", 1, detector_id="gpu")) and dets.snapshot(),
        30,
        "the detector's detections at the robot",
    )
    for i in range(20):
        forged = detections_message("f-1", 1, [[0, 0, 10, 10]], seq=100 + i, detector_id="gpu")
        client.put(keys.detections("r1", "gpu"), forged)
        client.put(keys.camera_frame("r1"), _frame("r1", 100 + i, fill=9999))
    _barrier(client, seen, 1)
    n = len(dets.snapshot())
    wait_for(
        lambda: (
            pub.put(detections_message("f-2", 2, detector_id="gpu")) and len(dets.snapshot()) > n
        ),
        30,
        "detections after the forged ones",
    )
    assert all(m.seq < 100 for _, m in dets.snapshot()), "a client's detections were delivered"
    assert frames.snapshot() == [], "a client's camera frame was delivered"


def test_client_cannot_read_the_camera(net):
    robot = net.open("robot", "r1")
    client = net.open("client", "client")
    frames = Inbox(client, keys.camera_frame(keys.ANY), CameraFrame)
    objects = Inbox(client, keys.objects(keys.ANY), ObjectDepthsMsg)
    pub_frame = robot.publisher(keys.camera_frame("r1"))
    pub_objects = robot.publisher(keys.objects("r1"))

    def frame_then_objects():
        pub_frame.put(_frame("r1", 1, fill=1))
        pub_objects.put(_objects())
        return objects.snapshot()

    wait_for(frame_then_objects, 30, "objects at the client")
    assert frames.snapshot() == [], "the client received camera frames"


def test_a_recorder_receives_the_camera_detections_and_objects(net):
    """What ``wastedepth record`` records under --secure: its own role receives every key."""
    robot = net.open("robot", "r1")
    detector = net.open("detector", "gpu")
    recorder = net.open("recorder", "rec")
    got: set[str] = set()
    recorder.subscribe_raw(keys.everything(keys.ANY), lambda key, _payload: got.add(str(key)))
    want = {keys.camera_frame("r1"), keys.detections("r1", "gpu"), keys.objects("r1")}
    pubs = [robot.publisher(keys.camera_frame("r1")), robot.publisher(keys.objects("r1")),
            detector.publisher(keys.detections("r1", "gpu"))]  # fmt: skip

    def publish():
        pubs[0].put(_frame("r1", 1, fill=1))
        pubs[1].put(_objects())
        pubs[2].put(detections_message("f-1", 1, detector_id="gpu"))
        return want <= got

    wait_for(publish, 30, "every key at the recorder", lambda: str(got))


def test_detector_cannot_publish_under_another_detector_id(net):
    robot = net.open("robot", "r1")
    dets = Inbox(robot, keys.detections("r1"), DetectionsMsg)
    detector = net.open("detector", "gpu")

    def forged_then_own():
        detector.put(keys.detections("r1", "cpu"), detections_message("f-1", 1, detector_id="cpu"))
        detector.put(keys.detections("r1", "gpu"), detections_message("f-1", 1, detector_id="gpu"))
        return dets.snapshot()

    wait_for(forged_then_own, 30, "the detector's own detections")
    got = {k for k, _ in dets.snapshot()}
    assert got == {keys.detections("r1", "gpu")}, got


def test_a_robot_cannot_publish_as_another_robot(net):
    frames = Inbox(net.router, keys.camera_frame(keys.ANY), CameraFrame)  # in the router: no ACL
    r2 = net.open("robot", "r2")

    def forged_then_own():
        r2.put(keys.camera_frame("r1"), _frame("r1", 1, fill=9999))
        r2.put(keys.camera_frame("r2"), _frame("r2", 1, fill=1))
        return frames.snapshot()

    wait_for(forged_then_own, 30, "robot r2's own frames")
    assert {m.robot for _, m in frames.snapshot()} == {"r2"}


def test_a_certificate_outside_the_acl_is_denied_everything(net):
    robot = net.open("robot", "r1")
    seen: list = []
    _serve_objects(robot, seen)
    certs.ensure(net.dir, "client", "mallory")  # the right CA, but not among the router's subjects
    mallory = net.open("client", "mallory")
    assert mallory.get(keys.query_objects(keys.ANY), timeout=1.0) == []
    client = net.open("client", "client")
    _barrier(client, seen, 1)
    assert seen == [keys.query_objects(keys.ANY)]  # the client's query only


DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
DEPLOYED = {  # file: (role, name, router, endpoint) of deploy/*-mtls.json5
    "router-mtls.json5": ("router", "router", True, "tls/127.0.0.1:7447"),
    "robot-mtls.json5": ("robot", "r1", False, "tls/127.0.0.1:7447"),
    "ingest-mtls.json5": ("ingest", "r1", False, "tls/127.0.0.1:7447"),
    "fusion-mtls.json5": ("fusion", "r1", False, "tls/127.0.0.1:7447"),
    "gpu-mtls.json5": ("detector", "gpu", False, "tls/ROBOT_IP:7447"),
    "client-mtls.json5": ("client", "client", False, "tls/ROBOT_IP:7447"),
}
DEPLOY_ACL = [Identity("ingest", "r1"), Identity("fusion", "r1"), Identity("robot", "r1"),
              Identity("detector", "gpu"), Identity("client", "client")]  # fmt: skip
DEPLOY_IDS = [Identity("router", "router"), *DEPLOY_ACL]


def _drop_nulls(v):
    if isinstance(v, dict):
        return {k: _drop_nulls(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_drop_nulls(x) for x in v]
    return v


@pytest.mark.parametrize("name", sorted(DEPLOYED))
def test_deploy_mtls_configs_are_what_tls_overrides_gives(tmp_path, name):
    role, ident, router, endpoint = DEPLOYED[name]
    over = tls_overrides(
        tmp_path, role, ident, router=router, endpoint=endpoint, acl=DEPLOY_ACL if router else None
    )
    conf = make_config(config_file=DEPLOY / name)
    for path, want in over.items():
        if isinstance(want, str):
            want = want.replace(str(tmp_path.resolve()), "/etc/wastedepth/certs")
        got = _drop_nulls(json.loads(conf.get_json(path)))
        assert got == want, f"{name}: {path}"


def test_deploy_mtls_configs_run(tmp_path):
    """The deploy files' keys on real sessions: their certificate paths and endpoints replaced."""
    d = tmp_path / "certs"
    for i in DEPLOY_IDS:
        certs.ensure(d, i.role, i.name)
    ep = f"tls/127.0.0.1:{free_port()}"

    def open_deployed(name: str, endpoint_key: str) -> Transport:
        cfg = [f"{endpoint_key}:{json.dumps([ep])}"]
        for key in (
            "root_ca_certificate",
            "listen_certificate",
            "listen_private_key",
            "connect_certificate",
            "connect_private_key",
        ):
            path = json.loads(make_config(config_file=DEPLOY / name).get_json(TLS + key))
            if path:
                cfg.append(f"{TLS}{key}:{json.dumps(str(d / Path(path).name))}")
        return Transport.open(make_config(config_file=DEPLOY / name, cfg=cfg))

    sessions = [open_deployed("router-mtls.json5", "listen/endpoints")]
    try:
        robot = open_deployed("fusion-mtls.json5", "connect/endpoints")
        detector = open_deployed("gpu-mtls.json5", "connect/endpoints")
        client = open_deployed("client-mtls.json5", "connect/endpoints")
        sessions += [robot, detector, client]
        seen: list = []
        _serve_objects(robot, seen)
        dets = Inbox(robot, keys.detections("r1"), DetectionsMsg)
        pub = detector.publisher(keys.detections("r1", "gpu"))
        wait_for(
            lambda: pub.put(detections_message("f-1", 1, detector_id="gpu")) and dets.snapshot(),
            30,
            "detections through the deployed configs",
        )
        _barrier(client, seen, 1)
    finally:
        for t in reversed(sessions):
            t.close()


def test_the_services_run_over_tls_under_the_acl(tmp_path):
    """ingest, detector and fusion as processes with tls_overrides, each with its own
    certificate; a client queries objects."""
    d = tmp_path / "certs"
    ids = [Identity("ingest", "r1"), Identity("fusion", "r1"), Identity("detector", "gpu"),
           Identity("client", "client")]  # fmt: skip
    ep = f"tls/127.0.0.1:{free_port()}"
    router_over = tls_overrides(d, "router", "router", router=True, endpoint=ep, acl=ids)
    router = Transport.open(make_config(cfg=_cfg(router_over)))
    client_over = tls_overrides(d, "client", "client", endpoint=ep)
    client = Transport.open(make_config(cfg=_cfg(client_over)))
    alive: set = set()
    client.on_alive(keys.alive(keys.ANY), lambda k, up: (alive.add if up else alive.discard)(k))
    services = []

    def start(name: str, role: str, ident: str, *args: str) -> None:
        cfg = [f"--cfg={c}" for c in _cfg(tls_overrides(d, role, ident, endpoint=ep))]
        services.append(Service(name, [*cfg, "--robot", "r1", *args], tmp_path))

    logs = lambda: "\n".join(f"--- {s.name}\n{s.output()[-2000:]}" for s in services)  # noqa: E731
    try:
        start("fusion", "fusion", "r1")
        start("detector", "detector", "gpu", "--detector-id", "gpu", "--threads", "1")
        start("ingest", "ingest", "r1", "--scenario", "paper_exp1")

        def objects():
            replies = client.get(keys.query_objects(keys.ANY), {"format": "json"}, timeout=2.0)
            msgs = [ObjectDepthsMsg.model_validate_json(r.payload) for r in replies if r.payload]
            return [m for m in msgs if m.objects and m.lidar and m.detector_id == "gpu"]

        got = wait_for(objects, 120, "objects over TLS", logs)
        assert got[0].robot == "r1" and got[0].camera_depth
        want = {keys.alive("r1", i) for i in ("ingest", "fusion", "detector-gpu")}
        wait_for(lambda: want <= alive, 30, f"liveliness of {want} at the client", logs)
    finally:
        for s in reversed(services):
            s.stop()
        client.close()
        router.close()
    for s in services:
        assert "Traceback" not in s.output(), s.output()[-3000:]
