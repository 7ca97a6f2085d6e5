"""A rogue router holding another role's certificate of the deployment's CA (issue 24, attack 5).

Before: every certificate named ``127.0.0.1`` and allowed server use, so a router set up with
the client's certificate (handed out to clients) passed the services' name check and received
a robot's camera frames, RGB, scans, detections and calibration within 1.7 s. Now only a
``router`` certificate names hosts and serves TLS (:mod:`wastedepth.trust.certs`); the services
refuse
any other router, and it receives nothing. The control, a router with the router's certificate,
shows the rogue's subscription would see what a robot sends.
"""

from __future__ import annotations

import json
import threading

import pytest
from harness import Service, free_port, wait_for

from wastedepth.errors import ConfigError
from wastedepth.transport import Transport, make_config

pytest.importorskip("cryptography")

from wastedepth.trust.secure import tls_overrides  # noqa: E402

pytestmark = pytest.mark.timeout(180)
TLS = "transport/link/tls/"


def _cfg(over: dict) -> list[str]:
    return [f"{k}:{json.dumps(v)}" for k, v in over.items()]


class Rogue:
    """A router on a free loopback port that shows ``name``'s certificate (of the same CA, with
    client authentication on like the real one) and subscribes to every key."""

    def __init__(self, d, name: str):
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        over = {
            "mode": "router",
            "listen/endpoints": [self.endpoint],
            "transport/link/protocols": ["tls"],
            TLS + "root_ca_certificate": str(d / "ca.pem"),
            TLS + "listen_certificate": str(d / f"{name}.pem"),
            TLS + "listen_private_key": str(d / f"{name}.key"),
            TLS + "enable_mtls": True,
        }
        self.t = Transport.open(make_config(cfg=_cfg(over)))
        self.keys: list[str] = []
        self.lock = threading.Lock()
        self.t.session.declare_subscriber("**", self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.keys.append(str(sample.key_expr))

    def received(self) -> list[str]:
        with self.lock:
            return list(self.keys)

    def close(self) -> None:
        self.t.close()


@pytest.fixture()
def certs_dir(tmp_path):
    """A deployment's folder as ``up --secure`` makes it."""
    d = tmp_path / "certs"
    tls_overrides(d, "router", "router", router=True)
    for role, name in (("ingest", "r1"), ("fusion", "r1"), ("detector", "gpu"),
                       ("client", "client"), ("robot", "r1")):  # fmt: skip
        tls_overrides(d, role, name)
    tls_overrides(d, "recorder", "recorder")
    return d


def _robot_session(d, endpoint: str) -> Transport:
    """A session with ingest's certificate, as ``up --secure`` gives it."""
    over = tls_overrides(d, "ingest", "r1", endpoint=endpoint)
    return Transport.open(make_config(cfg=_cfg(over)))


@pytest.mark.parametrize("name", ["client", "gpu", "recorder", "r1", "ingest-r1", "fusion-r1"])
def test_a_router_with_another_roles_certificate_is_refused(certs_dir, name):
    rogue = Rogue(certs_dir, name)
    try:
        with pytest.raises(ConfigError, match="cannot open the zenoh session"):
            _robot_session(certs_dir, rogue.endpoint)
        assert rogue.received() == []
    finally:
        rogue.close()


def test_the_router_certificate_is_trusted_the_control(certs_dir):
    """The same rogue set-up with the router's own certificate gets the robot's puts."""
    rogue = Rogue(certs_dir, "router")
    robot = _robot_session(certs_dir, rogue.endpoint)
    try:
        wait_for(
            lambda: robot.session.put("wastedepth/r1/camera/rgb", b"x") or rogue.received(),
            30,
            "a robot's put at the router",
        )
    finally:
        robot.close()
        rogue.close()


def test_ingest_gives_a_rogue_router_with_the_client_certificate_nothing(certs_dir, tmp_path):
    """The real ingest process, as ``up --secure`` starts it, pointed at the rogue: it retries
    (its log says so, twice) and the rogue has received no key."""
    rogue = Rogue(certs_dir, "client")
    over = tls_overrides(certs_dir, "ingest", "r1", endpoint=rogue.endpoint)
    args = [f"--cfg={c}" for c in _cfg(over)]
    ingest = Service("ingest", [*args, "--robot", "r1", "--scenario", "paper_exp1"], tmp_path)
    try:
        wait_for(
            lambda: ingest.output().count("retrying in") >= 2 or not ingest.alive(),
            60,
            "ingest to be refused twice",
            ingest.output,
        )
        assert ingest.alive(), ingest.output()[-3000:]
        assert rogue.received() == []
    finally:
        ingest.stop()
        rogue.close()
