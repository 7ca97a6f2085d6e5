"""100 MB payloads through a real router process (issue 24, attack 4): its memory comes back.

Before: Zenoh reassembles a fragmented message up to ``transport/link/rx/max_message_size``
(1 GiB) before anything of wastedepth can refuse it, and a router that had passed 100 MB
payloads kept +197 MB (measured here with zenoh's default, the control). Every session now
gets :data:`wastedepth.transport.SESSION_LIMITS` (33 MiB): the router drops such a message while
reassembling it. Each round ends on a barrier (a small message after the big one, on the same
link and key, delivered in order), never on a sleep; RSS is read from ``/proc``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from harness import free_port, scaled, wait_for

from wastedepth.transport import SESSION_LIMITS, Transport, make_config
from wastedepth.transport.limits import MAX_MESSAGE_BYTES

pytestmark = pytest.mark.timeout(300)
KEY = "atk/payload"
BIG = 100 << 20
ZENOH_DEFAULT = "transport/link/rx/max_message_size:1073741825"  # zenoh's 1 GiB, counted as set
BUDGET_MB = 50


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


class Net:
    """``wastedepth router`` as a process; an attacker and a subscriber session (this one)."""

    def __init__(self, tmp: Path, cfg: list[str]):
        tmp.mkdir(parents=True, exist_ok=True)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.log = tmp / "router.log"
        with open(self.log, "wb") as f:
            self.router = subprocess.Popen(
                [sys.executable, "-m", "wastedepth", "router", "--listen", self.endpoint,
                 *[f"--cfg={c}" for c in cfg]],
                stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
            )  # fmt: skip
        out = lambda: self.log.read_text(errors="replace")  # noqa: E731
        wait_for(lambda: "listening" in out(), 60, "the router to listen", out)
        self.sessions = [self._open(cfg) for _ in range(2)]
        self.got: list[int] = []
        self.arrived = threading.Condition()
        self.sessions[1].session.declare_subscriber(KEY, self._on)
        self._until_routed()

    def _until_routed(self) -> None:
        """Put a 2-byte probe until the subscriber hears one: the router learns of the
        subscription some time after its declaration, and a put before that is lost."""
        deadline = time.monotonic() + scaled(60)
        while time.monotonic() < deadline:
            self.sessions[0].session.put(KEY, b"pp")
            with self.arrived:
                if self.arrived.wait_for(lambda: 2 in self.got, 0.2):
                    return
        raise AssertionError("the subscriber never heard a probe through the router")

    def _open(self, cfg: list[str]) -> Transport:
        return Transport.open(
            make_config(mode="client", connect=[self.endpoint], cfg=cfg, multicast_scouting=False)
        )

    def _on(self, sample) -> None:
        with self.arrived:
            self.got.append(len(sample.payload))
            self.arrived.notify_all()

    def send(self, payload: bytes) -> None:
        """``payload``, then a 1-byte barrier; returns once the barrier has arrived."""
        n = len(self.got)
        put = self.sessions[0].session.put
        put(KEY, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        put(KEY, b"b", congestion_control=zenoh.CongestionControl.BLOCK)
        with self.arrived:
            ok = self.arrived.wait_for(lambda: 1 in self.got[n:], scaled(60))
        assert ok, f"the barrier after a {len(payload)}-byte payload never came"

    def close(self) -> None:
        for t in self.sessions:
            t.close()
        self.router.terminate()
        try:
            self.router.wait(scaled(30))
        except subprocess.TimeoutExpired:  # a router still closing 300 links on a loaded host
            self.router.kill()
            self.router.wait()


def attack(tmp: Path, cfg: list[str], rounds: int) -> tuple[float, list[float], list[int]]:
    """The router's RSS after a first small message (baseline) and after each round of one
    100 MB payload; the payload sizes the subscriber got."""
    net = Net(tmp, cfg)
    try:
        net.send(b"x" * 1000)
        base = rss_mb(net.router.pid)
        payload = b"\x01" * BIG
        after = []
        for _ in range(rounds):
            net.send(payload)
            after.append(rss_mb(net.router.pid))
        net.send(b"x" * 1000)  # and the router still forwards
        return base, after, list(net.got)
    finally:
        net.close()


def test_every_session_has_the_message_size_limit():
    for mode in ("router", "peer", "client"):
        conf = make_config(mode=mode)
        for key, value in SESSION_LIMITS.items():
            assert json.loads(conf.get_json(key)) == value, mode


def test_100_mb_payloads_leave_the_router_at_most_two_message_buffers(tmp_path):
    base, after, got = attack(tmp_path, [], 3)
    print(f"limited: router RSS {base:.0f} MB, after each round {[round(a) for a in after]}, "
          f"load {os.getloadavg()[0]:.1f}")  # fmt: skip
    assert BIG not in got  # dropped by the router, never delivered
    assert got.count(1000) == 2
    # Issue 24's +50 MB holds on a quiet host (the slow test: 10 rounds). On a loaded one the
    # router can keep a second message-size reassembly buffer: +55 and +57 MB, seen at load 4-11
    # (and +32 the round after once). Never the payload itself (zenoh's default keeps +197 MB:
    # the slow control), so what every round leaves is bounded by two message-size buffers.
    two_buffers_mb = 2 * MAX_MESSAGE_BYTES / 2**20
    assert max(after) - base <= two_buffers_mb, (base, after)


@pytest.mark.slow
def test_zenoh_default_keeps_the_memory_the_control(tmp_path):
    """zenoh's 1 GiB (the check above sees the attack), and 10 rounds with the limit beside."""
    base0, after0, got0 = attack(tmp_path / "default", [ZENOH_DEFAULT], 3)
    base, after, _ = attack(tmp_path / "limited", [], 10)
    load = os.getloadavg()[0]
    print(f"zenoh default: {base0:.0f} MB -> {[round(a) for a in after0]} (delivered "
          f"{got0.count(BIG)}); limited: {base:.0f} MB -> {[round(a) for a in after]}, "
          f"load {load:.1f}")  # fmt: skip
    assert max(after0) - base0 > BUDGET_MB
    assert max(after) - base <= BUDGET_MB, (base, after)


def test_a_query_with_a_payload_or_a_parameter_bomb_is_refused_before_its_handler(tmp_path):
    """600 KB query payloads (the issue's attack from client sessions) and 600 KB parameter
    strings get one error reply; the handler sees only the well-formed query."""
    from wastedepth.transport import open_router

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([ep])
    conf = lambda: make_config(mode="client", connect=[ep], multicast_scouting=False)  # noqa: E731
    server, client = Transport.open(conf()), Transport.open(conf())
    seen: list[dict] = []
    server.queryable("q/objects", lambda req: seen.append(req.params) or [("q/objects", b"ok", "")])
    try:
        wait_for(lambda: client.get("q/objects"), 30, "the queryable")

        def errors(selector: str, **kw) -> list[str]:
            replies = client.session.get(selector, timeout=scaled(10), **kw)
            return [r.err.payload.to_string() for r in replies if r.err is not None]

        n = len(seen)
        big = b"\x00" * (600 << 10)
        assert errors("q/objects", payload=big) == ["a query carries parameters, not a payload"]
        assert errors("q/objects", attachment=b"a") == ["a query carries no attachment"]
        assert errors("q/objects?m=" + "x" * (600 << 10)) == ["query parameters over 4096 bytes"]
        assert len(seen) == n and errors("q/objects?method=median") == []
        assert seen[-1] == {"method": "median"}
        assert server.refused_queries == {"payload": 1, "attachment": 1, "parameters_too_long": 1}
    finally:
        client.close()
        server.close()
        router.close()
