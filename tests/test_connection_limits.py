"""Idle TCP connections against a real router process (issue 24, attack 2), over TCP and TLS.

Before: 300 idle TCP connections, no certificate needed, held zenoh's 100 pending-accept places
(``transport/unicast/accept_pending``) for its 10 s ``accept_timeout``; every connection past
them, a new session's included, was closed at once, and a new session opened only 10.3-10.7 s
later. Now a router has :data:`wastedepth.transport.ROUTER_LIMITS`. What is checked is the
router's own decision, not a time: none of the attacker's connections is closed before its
accept timeout could run out (zenoh closes a link over ``accept_pending`` within milliseconds),
and a session opened during the attack receives what a session opened before it publishes. The
control (zenoh's defaults) shows the check sees the attack; its timings are printed (``-s``).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from harness import free_port, scaled, wait_for
from wastedepth.schemas import keys

from wastedepth.transport import (
    ROUTER_LIMITS,
    Transport,
    make_config,
    raise_open_file_limit,
)
from wastedepth.trust.certs import Identity

pytestmark = pytest.mark.timeout(180)
# zenoh's defaults (10 s, 100), off by one so that make_config counts them as set
ZENOH_DEFAULTS = ["transport/unicast/accept_timeout:10001", "transport/unicast/accept_pending:101"]
EARLY_S = 1.0  # a close sooner than this after connecting is zenoh's over-the-limit close
ROBOT_KEY = keys.objects("r1")  # a robot may publish it, a client receive it (under the ACL)


class Router:
    """``wastedepth router`` as a process on a free loopback port, TCP or TLS (mutual, ACL)."""

    def __init__(self, tmp: Path, proto: str, cfg: list[str] = ()):
        tmp.mkdir(parents=True, exist_ok=True)
        self.proto, self.certs = proto, tmp / "certs"
        self.port = free_port()
        self.endpoint = f"{proto}/127.0.0.1:{self.port}"
        over = {"listen/endpoints": [self.endpoint]}
        if proto == "tls":
            from wastedepth.trust.secure import tls_overrides

            ids = [Identity("robot", "r1"), Identity("client", "client")]
            over = tls_overrides(
                self.certs, "router", "router", router=True, endpoint=self.endpoint, acl=ids
            )
        args = [f"--cfg={k}:{json.dumps(v)}" for k, v in over.items()]
        args += [f"--cfg={c}" for c in cfg]
        self.log = tmp / f"router-{self.port}.log"
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "wastedepth", "router", *args],
                stdout=f,
                stderr=subprocess.STDOUT,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
            )
        wait_for(lambda: "listening" in self.output(), 60, "the router to listen", self.output)

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def session(self, role: str) -> Transport:
        """A client session of ``role`` (robot ``r1`` or client ``client``), retrying for 30 s."""
        over: dict = {"mode": "client", "connect/endpoints": [self.endpoint]}
        if self.proto == "tls":
            from wastedepth.trust.secure import tls_overrides

            name = "r1" if role == "robot" else "client"
            over = tls_overrides(self.certs, role, name, endpoint=self.endpoint)
        over["connect/timeout_ms"] = int(scaled(30) * 1000)
        over["connect/retry"] = {"period_init_ms": 100, "period_max_ms": 500}
        cfg = [f"{k}:{json.dumps(v)}" for k, v in over.items()]
        return Transport.open(make_config(cfg=cfg, multicast_scouting=False))

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(scaled(30))
        except subprocess.TimeoutExpired:  # a router still closing 300 links on a loaded host
            self.proc.kill()
            self.proc.wait()


class IdleAttack:
    """``n`` TCP connections to ``port`` that never send a byte, each reopened when the router
    closes it; records how long each lived."""

    def __init__(self, port: int, n: int):
        self.port, self.n = port, n
        self.open: dict[socket.socket, float] = {}
        self.lifetimes: list[float] = []
        self.stop = threading.Event()
        raise_open_file_limit(n + 1024)
        for _ in range(n):
            self._connect()
        self.thread = threading.Thread(target=self._run, name="idle-attack", daemon=True)
        self.thread.start()

    def _connect(self) -> None:
        s = socket.socket()
        s.settimeout(5)
        try:
            s.connect(("127.0.0.1", self.port))
        except OSError:  # the backlog full: counted as a connection that lived 0 s
            s.close()
            self.lifetimes.append(0.0)
            return
        s.setblocking(False)
        self.open[s] = time.monotonic()

    def _run(self) -> None:
        while not self.stop.is_set():
            for s, t0 in list(self.open.items()):
                try:
                    closed = s.recv(1) == b""
                except BlockingIOError:
                    closed = False
                except OSError:
                    closed = True
                if closed:
                    self.lifetimes.append(time.monotonic() - t0)
                    del self.open[s]
                    s.close()
            while len(self.open) < self.n and not self.stop.is_set():
                self._connect()
            self.stop.wait(0.02)

    def early_closes(self) -> int:
        return sum(1 for t in list(self.lifetimes) if t < EARLY_S)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        for s in self.open:
            s.close()


def _publish(t: Transport, stop: threading.Event) -> threading.Thread:
    def run() -> None:
        while not stop.is_set():
            t.session.put(ROBOT_KEY, b"x")
            stop.wait(0.02)

    th = threading.Thread(target=run, name="publisher", daemon=True)
    th.start()
    return th


def run_attack(tmp: Path, proto: str, n: int, cfg: list[str] = ()) -> dict:
    """A publisher opened before ``n`` idle connections, a subscriber opened during them: how
    many attack connections the router closed early, and when the subscriber got a sample."""
    router = Router(tmp, proto, cfg)
    stop = threading.Event()
    sessions: list[Transport] = []
    try:
        robot = router.session("robot")
        sessions.append(robot)
        _publish(robot, stop)
        attack = IdleAttack(router.port, n)
        try:
            got = threading.Event()
            t0 = time.monotonic()
            client = router.session("client")
            opened = time.monotonic() - t0
            sessions.append(client)
            client.session.declare_subscriber(ROBOT_KEY, lambda _s: got.set())
            assert got.wait(scaled(30)), f"no sample during the attack\n{router.output()}"
            return {
                "open_s": opened,
                "sample_s": time.monotonic() - t0,
                "early_closes": attack.early_closes(),
                "held": len(attack.open),
            }
        finally:
            attack.close()
    finally:
        stop.set()
        for t in reversed(sessions):
            t.close()
        router.close()


def test_router_limits_are_laid_over_zenoh_defaults_only():
    conf = make_config(mode="router")
    for key, value in ROUTER_LIMITS.items():
        assert json.loads(conf.get_json(key)) == value
    mine = make_config(mode="router", cfg=["transport/unicast/accept_pending:50"])
    assert json.loads(mine.get_json("transport/unicast/accept_pending")) == 50
    client = make_config(mode="client")
    assert json.loads(client.get_json("transport/unicast/accept_pending")) == 100  # zenoh's


@pytest.mark.parametrize("proto", ["tcp", "tls"])
def test_300_idle_connections_do_not_shut_out_a_new_session(tmp_path, proto):
    if proto == "tls":
        pytest.importorskip("cryptography")
    r = run_attack(tmp_path, proto, 300)
    print(f"{proto} limited, 300 idle: {r}, load {os.getloadavg()[0]:.1f}")
    assert r["early_closes"] == 0, r


@pytest.mark.slow
def test_zenoh_defaults_are_what_the_limits_fix(tmp_path):
    """The control: with zenoh's defaults the router closes attack connections at once (the
    check above sees the attack) and a new TCP session waits for the accept timeout; the
    limited router beside it, in the same run."""
    base = run_attack(tmp_path / "defaults", "tcp", 300, ZENOH_DEFAULTS)
    fixed = run_attack(tmp_path / "limited", "tcp", 300)
    load = os.getloadavg()[0]
    print(f"tcp zenoh defaults, 300 idle: {base}\ntcp limited, 300 idle: {fixed}, load {load:.1f}")
    assert base["early_closes"] > 0, base
    assert fixed["early_closes"] == 0, fixed


@pytest.mark.slow
@pytest.mark.parametrize("proto", ["tcp", "tls"])
def test_3000_idle_connections(tmp_path, proto):
    """Far past zenoh's default places, still within the router's: no early close, a new
    session gets samples (TLS: the connections never pass the TLS handshake)."""
    if proto == "tls":
        pytest.importorskip("cryptography")
    r = run_attack(tmp_path, proto, 3000)
    print(f"{proto} limited, 3000 idle: {r}, load {os.getloadavg()[0]:.1f}")
    assert r["early_closes"] == 0, r


@pytest.mark.parametrize("name", ["router.json5", "router-mtls.json5"])
def test_deploy_router_configs_carry_the_limits(name):
    import zenoh

    conf = zenoh.Config.from_file(str(Path(__file__).parents[1] / "deploy" / name))
    for key, value in ROUTER_LIMITS.items():
        assert json.loads(conf.get_json(key)) == value, f"{name}: {key}"


@pytest.mark.slow
def test_a_killed_fusion_comes_back_under_the_attack(tmp_path):
    """The issue's combination: 300 idle connections held (re-opened) against the pipeline's
    router, then kill -9 of fusion; a new fusion connects and objects flow again."""
    import signal

    from harness import Collector, Pipeline
    from wastedepth.schemas.messages import ObjectDepthsMsg

    scene = Path(__file__).parent / "data" / "e2e_scene.toml"
    p = Pipeline(tmp_path)
    attack = None
    try:
        objects = Collector(p.client, keys.objects("r1"), ObjectDepthsMsg)
        fusion = p.start("fusion", "r1")
        p.start("detector", "r1", "--threads", "1")
        p.start("ingest", "r1", "--scenario", str(scene), "--camera-fps", "10")
        objects.wait(lambda items: items, 120, "objects", p.logs)
        attack = IdleAttack(p.port, 300)
        fusion.proc.send_signal(signal.SIGKILL)
        fusion.proc.wait()
        t0 = time.monotonic()
        p.start("fusion", "r1")
        objects.wait(lambda items: any(t > t0 for t, m in items if m.objects), 60, "objects "
                     "from the new fusion", p.logs)  # fmt: skip
        back = time.monotonic() - t0
        print(
            f"objects again {back:.1f} s after a new fusion started (a process start "
            f"included), early closes {attack.early_closes()}, load {os.getloadavg()[0]:.1f}"
        )
        assert attack.early_closes() == 0
    finally:
        if attack is not None:
            attack.close()
        p.services = [s for s in p.services if s.alive()]
        p.close()
