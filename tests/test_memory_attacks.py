"""Memory after repeated attacks on the real pipeline under ``up --secure`` (issue 24, attack 4).

Before: sessions with the client certificate sending 600 KB query payloads grew the router and
fusion's query process by 275-355 MB per 50 sessions, round after round, never freed; 100 MB
payloads left the router +205 MB and fusion +168 MB. Here ``wastedepth up --secure`` runs the
whole pipeline (router in ``up``, fusion, its query process), and each round is:

- 50 sessions with the client's certificate, one after another, each asking
  ``wastedepth/r1/query/objects`` with a 600 KB payload (refused before any handler: one error
  reply each, counted in fusion's status) and closing;
- one session with ingest's certificate (the insider that may publish camera frames to fusion)
  putting a 100 MB camera frame, and a client session asking with a 100 MB query payload: both
  over the message-size limit, dropped by the router while it reassembles them.

A round ends on barriers, never on a sleep: after the 100 MB put, a small message on the same
link that a recorder receives; after the 100 MB query, a plain query on the same session that is
answered. The RSS of the router (``up``), fusion and the query process is read from ``/proc``
before the first round (after a warm-up query, once fusion has served objects) and after each
round; each must stay within +50 MB of its baseline. The baseline waits until the RSS has
settled (:class:`Settled`). Under ``-m slow`` only (each starts the whole pipeline: 2 rounds
took 30-35 s at load 9-19): 2 rounds, the issue's 10, and the control with zenoh's own
message-size limit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from harness import free_port, scaled, wait_for
from wastedepth.schemas import keys

from wastedepth.transport import Transport, make_config

pytest.importorskip("cryptography")

from wastedepth.trust.secure import tls_overrides  # noqa: E402

pytestmark = pytest.mark.timeout(900)
BUDGET_MB = 50
SESSIONS = 50
QUERY_PAYLOAD = 600 << 10
BIG = 100 << 20
REFUSED = "a query carries parameters, not a payload"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def children(pid: int) -> dict[str, int]:
    """The wastedepth service modules the children of ``pid`` run -> their pid."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            mods = [c.decode() for c in cmd if c.startswith(b"wastedepth.services.")]
            if mods:
                out[mods[0].rsplit(".", 1)[-1]] = int(d.name)
    return out


class SecureUp:
    """``wastedepth up --secure`` without spares on a free TLS port; sessions of its folder."""

    def __init__(self, tmp: Path, env: dict[str, str] | None = None):
        self.certs = tmp / "certs"
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        self.log = tmp / "up.out"
        argv = [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--no-standby",
                "--secure", str(self.certs), "--listen", self.endpoint, "--log-dir", str(tmp),
                "--detector-args", "--threads 1"]  # fmt: skip
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(
                argv, stdout=f, stderr=subprocess.STDOUT,
                env=dict(os.environ, PYTHONUNBUFFERED="1", TMPDIR=str(tmp), **(env or {})),
            )  # fmt: skip

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def session(self, role: str, name: str) -> Transport:
        over = tls_overrides(self.certs, role, name, endpoint=self.endpoint)
        return Transport.open(make_config(cfg=[f"{k}:{json.dumps(v)}" for k, v in over.items()]))

    def pids(self) -> dict[str, int]:
        """router (up itself), fusion and fusion's query process."""
        kids = children(self.proc.pid)
        fusion = kids.get("fusion")
        query = children(fusion).get("query_process") if fusion else None
        if fusion is None or query is None:
            return {}
        return {"router": self.proc.pid, "fusion": fusion, "query": query}

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(scaled(30))
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def ask(t: Transport, payload: bytes | None = None) -> list[str]:
    """One query of r1's objects; the error texts and ``ok`` per reply."""
    kw = {} if payload is None else {"payload": payload}
    replies = t.session.get(keys.query_objects("r1"), timeout=scaled(20), **kw)
    return ["ok" if r.ok is not None else r.err.payload.to_string() for r in replies]


class Barrier:
    """A recorder session hearing ``wastedepth/r1/sim/truth`` (ingest's, small): the marks put
    there after a 100 MB camera frame on the same link."""

    def __init__(self, up: SecureUp):
        self.t = up.session("recorder", "recorder")
        self.marks: set[bytes] = set()
        self.cond = threading.Condition()
        self.t.subscribe_raw(keys.sim_truth("r1"), self._on)

    def _on(self, _key: str, payload: bytes) -> None:
        if payload.startswith(b"mark-"):
            with self.cond:
                self.marks.add(payload)
                self.cond.notify_all()

    def after(self, sender: Transport, put) -> None:
        """``put()`` on ``sender``, then a mark on the same link, until the mark is heard."""
        mark = f"mark-{time.monotonic_ns()}".encode()
        put()
        deadline = time.monotonic() + scaled(60)
        while time.monotonic() < deadline:
            sender.session.put(keys.sim_truth("r1"), mark)
            with self.cond:
                if self.cond.wait_for(lambda: mark in self.marks, 0.5):
                    return
        raise AssertionError("the mark after a 100 MB camera frame never came")


class Settled:
    """True once the RSS of each process has moved by at most 2 MB over its last 5 samples, one
    a second: fusion fills its frame history in its first seconds (+40 MB measured with no
    attack), which is not what the attack costs."""

    def __init__(self, pids: dict[str, int]):
        self.pids = pids
        self.samples: list[list[float]] = []
        self.last = 0.0

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self.last >= 1.0:
            self.last = now
            self.samples = [*self.samples[-4:], [rss_mb(p) for p in self.pids.values()]]
        return len(self.samples) == 5 and all(
            max(col) - min(col) <= 2.0 for col in zip(*self.samples, strict=True)
        )


def attack_round(up: SecureUp, barrier: Barrier, insider: Transport, strict: bool = True) -> None:
    """One round (see the module docstring); ``strict``: every refusal and the plain query's
    answer asserted (the control, whose router lets the 100 MB query through and leaves the
    plain one after it unanswered, asks none)."""
    block = zenoh.CongestionControl.BLOCK
    for _ in range(SESSIONS):
        with up.session("client", "client") as t:
            got = ask(t, b"\x00" * QUERY_PAYLOAD)
            assert got == [REFUSED] or not strict, got
    barrier.after(insider, lambda: insider.session.put(
        keys.camera_frame("r1"), b"\x01" * BIG, congestion_control=block))  # fmt: skip
    with up.session("client", "client") as t:
        big = t.session.get(keys.query_objects("r1"), payload=b"\x02" * BIG, timeout=scaled(20))
        if strict:  # the plain query after it, on the same link, is answered
            assert ask(t) == ["ok"]
        del big


def run_attack(tmp: Path, rounds: int, env: dict | None = None) -> dict[str, list[float]]:
    """The RSS (MB) of router, fusion and query process: the baseline, then after each round
    (``env``: the control's, with zenoh's own message-size limit)."""
    up = SecureUp(tmp, env)
    try:
        pids = wait_for(up.pids, 120, "fusion and its query process", up.output)
        barrier = Barrier(up)
        insider = up.session("ingest", "r1")
        with up.session("client", "client") as t:
            wait_for(lambda: ask(t) == ["ok"], 120, "fusion's objects", up.output)
        settled = Settled(pids)
        wait_for(settled, 120, "the processes' RSS to settle", lambda: str(settled.samples))
        rss = {name: [rss_mb(pid)] for name, pid in pids.items()}
        for k in range(rounds):
            attack_round(up, barrier, insider, strict=env is None)
            for name, pid in pids.items():
                rss[name].append(rss_mb(pid))
            print(f"round {k + 1}: " + ", ".join(f"{n} {v[-1]:.0f}" for n, v in rss.items()),
                  flush=True)  # fmt: skip
        assert up.pids() == pids, "a process was restarted during the attack"
        insider.close()
        barrier.t.close()
        return rss
    finally:
        up.close()


def _check(rss: dict[str, list[float]]) -> None:
    load = os.getloadavg()[0]
    for name, values in rss.items():
        print(f"{name}: baseline {values[0]:.0f} MB, after each round "
              f"{[round(v) for v in values[1:]]} (max +{max(values) - values[0]:.0f}), "
              f"load {load:.1f}")  # fmt: skip
    for name, values in rss.items():
        assert max(values[1:]) - values[0] <= BUDGET_MB, (name, values)


@pytest.mark.slow
def test_memory_returns_after_two_rounds_of_query_payloads_and_100_mb(tmp_path):
    _check(run_attack(tmp_path, 2))


@pytest.mark.slow
def test_memory_returns_after_ten_rounds_of_query_payloads_and_100_mb(tmp_path):
    _check(run_attack(tmp_path, 10))


@pytest.mark.slow
def test_zenoh_default_message_size_keeps_the_memory_the_control(tmp_path):
    """Every process with zenoh's 1 GiB message-size limit (a config file that sets it, so
    wastedepth's 33 MiB is not laid over it): the 100 MB payloads get through and the memory
    stays taken (measured, 3 rounds: router +111-157 MB, fusion +98-183, query process
    +104-114; the plain query after a 100 MB one went unanswered), so the check above sees
    the attack."""
    cfg = tmp_path / "zenoh-default.json5"
    cfg.write_text("{ transport: { link: { rx: { max_message_size: 1073741825 } } } }")
    rss = run_attack(tmp_path, 3, {"WASTEDEPTH_ZENOH_CONFIG": str(cfg)})
    for name, values in rss.items():
        print(f"zenoh default: {name} {values[0]:.0f} MB -> {[round(v) for v in values[1:]]}")
    assert any(max(v[1:]) - v[0] > BUDGET_MB for v in rss.values()), rss
