"""The supervisor's spares (``--standby``) with real service processes and a real router: a
spare opens nothing until told, takes over at once when its service stalls (SIGSTOP: its
heartbeat stops) or dies, and a spare lost unasked leaves that service's restarts cold, with the
backoff."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import Collector, free_port, scaled, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ServiceStatus
from wastedepth.services import ingest

from wastedepth.supervise import STANDBY_FLAG, ServiceSpec, Supervisor
from wastedepth.transport import Transport, make_config, open_router

pytestmark = pytest.mark.timeout(180)


def _sockets(pid: int) -> list[str]:
    """The sockets process ``pid`` holds open."""
    out = []
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:"):
            out.append(target)
    return out


class _Events:
    """What the supervisor's polls reported, kept."""

    def __init__(self, sup: Supervisor):
        self.sup, self.lines = sup, []

    def poll(self) -> list[str]:
        self.lines += self.sup.poll()
        return self.lines

    def seen(self, text: str):
        return lambda: any(text in line for line in self.poll())

    def spare(self) -> int | None:
        """The pid of the fusion's spare, once a poll started one."""
        self.poll()
        return self.sup.spare_pids().get("fusion")


def test_a_spare_takes_over_a_stalled_service_and_one_lost_unasked_leaves_restarts_cold(
    tmp_path,
):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    status = Collector(client, keys.status("sv"), ServiceStatus)
    sup = Supervisor(
        tmp_path,
        ["--connect", endpoint, "--no-multicast-scouting"],
        standby_after_s=0.0,
        stall_after_s=1.0,
    )
    ev = _Events(sup)
    log = tmp_path / "fusion.log"
    logs = lambda: log.read_text(errors="replace")[-3000:]  # noqa: E731
    pids = []
    try:
        sup.start(ServiceSpec("fusion", robot="sv"))
        first = sup.pids()[0]
        status.wait(lambda items: any(m.pid == first for _, m in items), 60, "fusion's status")
        spare = wait_for(ev.spare, 30, "a spare")
        pids += [first, spare]
        wait_for(lambda: f"[{spare}] INFO standby: ready" in logs(), 60, "the spare ready", logs)
        assert _sockets(spare) == [], "a spare opened a connection before it was told to"
        assert STANDBY_FLAG.encode() in Path(f"/proc/{spare}/cmdline").read_bytes()

        # Stopped, it writes no heartbeat: stuck after 1 s, killed, its spare takes over.
        os.kill(first, signal.SIGSTOP)
        stopped = time.monotonic()
        wait_for(ev.seen("restarted (restart 1: its standby took over)"), 30, "takeover", logs)
        print(f"SIGSTOP -> its spare took over in {time.monotonic() - stopped:.2f} s")
        assert any(line.startswith("service fusion stuck: its heartbeat reports no progress "
                                   "for 1.") for line in ev.lines), ev.lines  # fmt: skip
        assert "service fusion was killed by SIGKILL (stuck); restarting now" in ev.lines
        assert sup.pids() == [spare]
        status.wait(lambda items: any(m.pid == spare for _, m in items), 30, "the spare serving")

        # The next spare, killed before it is needed: reported, not replaced; restarts go cold.
        second = wait_for(ev.spare, 30, "a spare")
        pids.append(second)
        os.kill(second, signal.SIGKILL)
        wait_for(ev.seen("the standby of fusion was killed by SIGKILL; its restarts start cold"),
                 30, "the lost spare reported", logs)  # fmt: skip
        for _ in range(3):  # standby_after_s=0: a replacement would start at the next poll
            ev.poll()
            assert sup.spare_pids() == {}
        os.kill(spare, signal.SIGKILL)
        wait_for(ev.seen("restarted (restart 2: started anew)"), 30, "a cold restart", logs)
        assert "service fusion was killed by SIGKILL; restarting in 0.5 s" in ev.lines
        cold = sup.pids()[0]
        pids.append(cold)
        assert cold not in (first, spare, second)
        status.wait(lambda items: any(m.pid == cold for _, m in items), 60, "the cold restart")
    finally:
        codes = sup.stop(grace_s=scaled(5))  # fusion's clean exit took 4-7 s at load 12 on 2 cores
        client.close()
        router.close()
    assert codes == {"fusion": 0}, logs()
    wait_for(lambda: not [p for p in pids if Path(f"/proc/{p}").exists()], 10, "no orphans")


def test_a_spare_of_ingest_opens_no_device_and_the_end_of_stdin_ends_it(tmp_path):
    """A spare with a live source (a Velodyne UDP port here) must not hold it while the
    running ingest does: it waits before opening its sources. EOF: it exits 0."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "ingest.log"
    with open(log, "wb") as f:
        spare = subprocess.Popen(
            [sys.executable, "-m", "wastedepth.services.ingest", "--connect",
             f"tcp/127.0.0.1:{free_port()}", "--no-multicast-scouting", "--velodyne-udp",
             f"127.0.0.1:{port}", "--no-depth", STANDBY_FLAG],
            stdin=subprocess.PIPE, stdout=f, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        text = lambda: log.read_text(errors="replace")  # noqa: E731
        wait_for(lambda: "standby: ready" in text(), 60, "the spare ready", text)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))  # free: the spare has not opened it
        assert _sockets(spare.pid) == []
        spare.stdin.close()
        assert spare.wait(30) == 0, text()
        assert "standby: not needed any more; exiting" in text()
    finally:
        if spare.poll() is None:
            spare.kill()
            spare.wait()


@pytest.mark.parametrize(
    "argv, device",
    [
        ([], False),
        (["--velodyne-udp", "0.0.0.0:2368"], True),
        (["--realsense"], True),
        (["--realsense", "0123456789"], True),
        (["--realsense", "walk.bag"], False),
        (["--pcap", "capture.pcap"], False),
        (["--scenario", "paper_exp2"], False),
    ],
)
def test_only_live_sensors_count_as_devices_a_spare_must_not_open(argv, device):
    assert ingest.opens_device(ingest.build_parser().parse_args(argv)) is device
