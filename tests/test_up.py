"""``wastedepth up`` as a user runs it: a subprocess, stopped with Ctrl-C (SIGINT); its services
supervised (killed with SIGKILL, restarted); its flags checked before anything starts."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import pytest
from harness import Collector, cli, free_port, scaled, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ObjectDepthsMsg

from wastedepth.supervise import STANDBY_FLAG, restart_delay
from wastedepth.transport import Transport, make_config

pytestmark = pytest.mark.timeout(180)
STANDBY = STANDBY_FLAG.encode()


def _children(pid: int, spares: bool = False) -> dict[int, str]:
    """The child processes of ``pid``: pid -> the wastedepth service module it runs; with
    ``spares``, those started as spares (``--standby``) only, else only the others."""
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid and (STANDBY in cmd) == spares:
                mod = next((c.decode() for c in cmd if c.startswith(b"wastedepth.services.")), "")
                out[int(d.name)] = mod.rsplit(".", 1)[-1]
    return out


def _spare_ready(up_pid: int, name: str, log: Path) -> bool:
    """Whether service ``name`` has a spare that has logged that it is ready."""
    spares = [p for p, m in _children(up_pid, spares=True).items() if m == name]
    return bool(spares) and f"[{spares[0]}] INFO standby: ready" in log.read_text()


def _up(
    tmp_path: Path, *extra: str, log_dir: bool = True, listen: str | None = None
) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / "up.out"
    argv = [
        sys.executable, "-m", "wastedepth", "up", "--no-tty", "--period", "0.5",
        "--listen", listen or f"tcp/127.0.0.1:{free_port()}", "--detector-args", "--threads 1",
        *extra,
    ]  # fmt: skip
    if log_dir:
        argv += ["--log-dir", str(tmp_path)]
    with open(log, "wb") as f:
        up = subprocess.Popen(
            argv,
            stdout=f,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", TMPDIR=str(tmp_path)),
        )
    return up, log


# What each process of ``up`` must not load (issue 25: each library's pages count in the RSS of
# every process that maps them): OpenCV only in the services that process images, onnxruntime
# only in the detector, and no plotting or SciPy anywhere.
NOT_LOADED = {
    "up": {"cv2", "onnxruntime"},
    "ingest": {"onnxruntime"},
    "fusion": {"onnxruntime"},
    "query_process": {"cv2", "onnxruntime"},
}
NOWHERE = {"matplotlib", "scipy", "torch"}


def _packages_mapped(pid: int) -> set[str]:
    """The installed packages whose files (extension modules, bundled libraries) ``pid`` maps:
    what it has imported of them (``/proc/<pid>/maps``, from outside the process)."""
    return set(re.findall(r"/site-packages/([A-Za-z0-9_]+)", Path(f"/proc/{pid}/maps").read_text()))


def _frames_seen(log: Path) -> int:
    """The latest frame number the live table showed."""
    found = re.findall(r"wastedepth up  robot \S+  frame (\d+)", log.read_text())
    return int(found[-1]) if found else -1


def test_up_stops_cleanly_on_sigint_with_130_and_leaves_no_temp_folder(tmp_path):
    """Its services and their spares stop; none is left behind. While they run, none has loaded
    a heavy library it does not use (:data:`NOT_LOADED`)."""
    up, log = _up(tmp_path, "--standby-after", "1", log_dir=False)
    try:
        kids = wait_for(lambda: len(_children(up.pid)) >= 3 and _children(up.pid), 60, "services")
        wait_for(
            lambda: "depth m" in log.read_text(), 90, "the live table", lambda: log.read_text()
        )
        spares = wait_for(lambda: len(_children(up.pid, True)) >= 3 and _children(up.pid, True),
                          60, "a spare of each service")  # fmt: skip
        kids = {**kids, **spares}
        fusion = next(p for p, m in kids.items() if m == "fusion" and p not in spares)
        query = wait_for(lambda: _children(fusion) and next(iter(_children(fusion))), 60,
                         "fusion's query process")  # fmt: skip
        roles = {up.pid: "up", query: "query_process", **kids}
        wait_for(lambda: all({"numpy", "zenoh"} <= _packages_mapped(p) for p in roles), 60,
                 "every process past its imports (a spare may still be starting)")  # fmt: skip
        for pid, role in roles.items():
            loaded = _packages_mapped(pid)
            assert not loaded & (NOT_LOADED.get(role, set()) | NOWHERE), (
                f"{role}{' (spare)' if pid in spares else ''} maps {sorted(loaded)}"
            )
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 130, log.read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
    text = log.read_text()
    assert "wastedepth up: stopped" in text and "Traceback" not in text, text[-3000:]
    wait_for(lambda: not [k for k in kids if Path(f"/proc/{k}").exists()], 5, "no orphans")
    assert not list(tmp_path.glob("wastedepth-up-*")), "up left its temporary log folder"


@pytest.mark.parametrize(
    "standby", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["spare", "anew"]
)
def test_a_killed_service_is_restarted_and_objects_flow_again(tmp_path, standby):
    """kill -9 of each service in turn: its spare takes over (or, --no-standby, it starts
    anew), and objects of frames captured after the kill flow again. The time is printed (the
    goal of issue 11 is 3 s; bench_restart.py measures it step by step); the deadline here only
    proves the restart."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    flags = ("--standby-after", "1") if standby else ("--no-standby",)
    up, log = _up(tmp_path, *flags, listen=endpoint)
    how = "its standby took over" if standby else "started anew"
    client = None
    try:
        wait_for(lambda: _frames_seen(log) >= 0, 120, "objects", lambda: log.read_text())
        client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
        objects = Collector(client, keys.objects("r1"), ObjectDepthsMsg)
        took = {}
        for name in ("detector", "fusion", "ingest"):
            if standby:
                wait_for(lambda n=name: _spare_ready(up.pid, n, tmp_path / f"{n}.log"), 90,
                         f"a spare of {name} ready", lambda: log.read_text()[-3000:])  # fmt: skip
            victim = next(p for p, m in _children(up.pid).items() if m == name)
            killed_ns, killed_mono = time.time_ns(), time.monotonic()
            os.kill(victim, signal.SIGKILL)
            wait_for(
                lambda n=name: f"service {n} restarted (restart 1: {how})" in log.read_text(),
                30,
                f"{name} restarted",
                lambda: log.read_text()[-3000:],
            )
            # Objects of new frames again: ingest numbers frames from 0 after its restart.
            seen = _frames_seen(log) if name != "ingest" else -1
            mark = len(log.read_text())
            wait_for(
                lambda s=seen, m=mark: (
                    re.search(r"frame (\d+)", log.read_text()[m:]) and _frames_seen(log) != s
                ),
                60,
                f"objects after {name} was killed",
                lambda: log.read_text()[-3000:],
            )
            # The time from the kill to the first objects of a frame captured after it, by the
            # client's clock of arrival (measured and printed; the goal of issue 11 is 3 s).
            first = objects.wait(
                lambda items, k=killed_ns: next(
                    (t for t, m in items if m.stamp_ns > k and m.objects and not m.stale), None
                ),
                30,
                f"objects of a frame captured after {name} was killed",
            )
            took[name] = first - killed_mono
        print("kill -9 -> objects of a new frame: "
              + ", ".join(f"{n} {s:.2f} s" for n, s in took.items()))  # fmt: skip
        assert "restarts 1" in log.read_text()
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 130, log.read_text()[-3000:]
    finally:
        if client is not None:
            client.close()
        if up.poll() is None:
            up.kill()
    text = log.read_text()
    assert "was killed by SIGKILL; restarting" in text and "giving up" not in text


@pytest.mark.slow
def test_a_stopped_detector_is_restarted_and_kill_9_of_up_leaves_no_service(tmp_path):
    """SIGSTOP of the detector: its heartbeat stops, up reports it stuck and its spare takes
    over; objects of frames captured after the stop flow again within --stall-after (3 s) and
    the restart. Then kill -9 of up: every service and spare ends with it (PDEATHSIG)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up, log = _up(tmp_path, "--standby-after", "1", listen=endpoint)
    client = None
    try:
        wait_for(lambda: _frames_seen(log) >= 0, 120, "objects", lambda: log.read_text())
        client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
        objects = Collector(client, keys.objects("r1"), ObjectDepthsMsg)
        wait_for(lambda: _spare_ready(up.pid, "detector", tmp_path / "detector.log"), 90,
                 "a spare of the detector ready", lambda: log.read_text()[-3000:])  # fmt: skip
        victim = next(p for p, m in _children(up.pid).items() if m == "detector")
        stopped_ns, stopped = time.time_ns(), time.monotonic()
        os.kill(victim, signal.SIGSTOP)
        first = objects.wait(
            lambda items: next(
                (t for t, m in items if m.stamp_ns > stopped_ns and m.objects and not m.stale),
                None,
            ),
            3.0 + 10.0,
            "objects of a frame captured after the detector was stopped",
        )
        print(f"SIGSTOP of the detector -> objects of a new frame in {first - stopped:.2f} s")
        for line in (
            "service detector stuck: its heartbeat reports no progress for 3.",
            "service detector restarted (restart 1: its standby took over)",
        ):
            wait_for(lambda s=line: s in log.read_text(), 5, line,
                     lambda: log.read_text()[-3000:])  # fmt: skip

        kids = {**_children(up.pid), **_children(up.pid, spares=True)}
        assert {"ingest", "detector", "fusion"} <= set(kids.values()), kids
        os.kill(up.pid, signal.SIGKILL)
        up.wait(10)
        killed = time.monotonic()
        wait_for(lambda: not [k for k in kids if _running(k)], 2.0, "no service left",
                 lambda: str({k: m for k, m in kids.items() if _running(k)}))  # fmt: skip
        print(f"kill -9 of up -> no service left in {time.monotonic() - killed:.2f} s")
    finally:
        if client is not None:
            client.close()
        if up.poll() is None:
            up.kill()
            up.wait()


@pytest.mark.slow
def test_up_refuses_to_run_beside_a_fusion_alive_for_its_robot(tmp_path):
    """A fusion of robot r1 started by hand (or left from an earlier run) reaches up's router:
    up stops its own services and exits 2 naming it; the other fusion is not touched."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open(tmp_path / "other.log", "wb") as f:
        other = subprocess.Popen(
            [sys.executable, "-m", "wastedepth.services.fusion", "--robot", "r1", "--connect",
             endpoint, "--no-multicast-scouting"],
            stdout=f, stderr=subprocess.STDOUT,
        )  # fmt: skip
    up, log = _up(tmp_path, "--no-standby", listen=endpoint)
    try:
        assert up.wait(scaled(150)) == 2, log.read_text()[-3000:]
        text = log.read_text()
        assert "wastedepth up: not running a second pipeline: r1/fusion" in text, text
        assert f"(pid {other.pid} on " in text or "r1/fusion alive already" in text, text
        assert other.poll() is None
    finally:
        for p in (up, other):
            if p.poll() is None:
                p.kill()
                p.wait()


def _running(pid: int) -> bool:
    """Whether ``pid`` runs (not a zombie left for init to reap)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_up_gives_up_at_once_on_a_start_up_error(tmp_path):
    """A service that exits 2 (bad config) would fail again: not restarted, up says why."""
    bad = tmp_path / "bad.json5"
    bad.write_text("{ this is not json5")
    up, log = _up(tmp_path, "--fusion-args", f"--config {bad}")
    try:
        assert up.wait(120) == 1, log.read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
    text = log.read_text()
    assert "giving up: service fusion exited 2, a start-up error (not restarted)" in text, text
    assert "not a valid zenoh JSON5 config" in text and "restarted (restart" not in text


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--shrink", "1.5"], "fusion: --shrink: expected a box fraction in [0, 1), got 1.5"),
        (["--method", "medain"], "fusion: unknown depth method 'medain'"),
        (["--recording", "nope/"], "--recording nope: not a folder written by wastedepth"),
        (["--detector-args=--conf 1.5"], "detector: --conf: expected a confidence in [0, 1]"),
        (["--ingest-args=--bogus"], "ingest: unrecognized arguments: --bogus"),
        (["--pcap", "missing.pcap"], "ingest: --pcap missing.pcap: no such file"),
        (["--duration", "-1"], "--duration: expected seconds > 0"),
        (["--secure", "certs"], "a secure router listens on one tls/ endpoint only"),
    ],
)
def test_bad_flags_are_one_line_and_exit_2_before_anything_starts(
    tmp_path, monkeypatch, argv, message
):
    monkeypatch.chdir(tmp_path)  # in this process (harness.cli): nothing may start to be stopped
    out = cli("up", "--listen", f"tcp/127.0.0.1:{free_port()}", *argv)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert "router on" not in out.stdout  # nothing was started


def test_restart_is_at_once_then_backoff_doubles_and_gives_up_after_five_in_a_minute():
    f = deque()
    delays = []
    for t in (0.0, 1.0, 2.0, 3.0):
        f.append(t)
        delays.append(restart_delay(f, t))
    assert delays == [0.0, 0.5, 1.0, 2.0]  # the first at once
    f.append(4.0)
    assert restart_delay(f, 4.0) is None
    assert restart_delay(deque([0.0, 1.0, 2.0, 3.0, 70.0]), 70.0) == 0.0  # old ones forgotten
    assert restart_delay(deque([float(t) for t in range(5)]), 4.0, max_backoff_s=1.5) is None
    assert restart_delay(deque([0.0, 1.0, 2.0, 3.0]), 3.0, max_backoff_s=1.5) == 1.5
    # fusion's query process never gives up: 0.2 s doubling, at most 5 s
    many = deque(float(t) for t in range(9))
    assert restart_delay(many, 8.0, backoff_s=0.2, max_backoff_s=5.0, max_failures=None) == 5.0


@pytest.mark.slow
def test_a_fleet_of_three_robots_shares_one_detector_and_matches_each_own_truth(tmp_path):
    up, log = _up(tmp_path, "--robots", "3", "--duration", "60", "--no-standby")
    try:
        assert up.wait(170) == 0, log.read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
    final = log.read_text().rsplit("final:", 1)[1]
    rows = {
        m[0]: m
        for m in re.findall(r"^(r\d)\s+(\d+) (\S+)\s+(\d+)\s+(\d+)\s+(\d+)\s+(\S+)", final, re.M)
    }
    assert sorted(rows) == ["r1", "r2", "r3"], final
    # Each robot's objects were matched against its own scene's ground truth (paper_exp1,
    # paper_exp2 and paper_exp3 hold 8, 6 and 9 objects): most found, with small errors.
    expected = {"r1": 8, "r2": 6, "r3": 9}
    for robot, (*_, truth, found, median) in rows.items():
        assert int(truth) == expected[robot] and int(found) >= int(truth) - 2, (robot, final)
        assert float(median) < 0.02, (robot, final)
    assert "_shared/detector-wastedet" in final


def _secure_session(certs: Path, role: str, name: str, endpoint: str) -> Transport:
    import json

    from wastedepth.trust.secure import tls_overrides

    over = tls_overrides(certs, role, name, endpoint=endpoint)
    return Transport.open(make_config(cfg=[f"{k}:{json.dumps(v)}" for k, v in over.items()]))


def _forgeries_refused(certs: Path, endpoint: str) -> None:
    """Sessions holding the real services' own certificates (ingest-r1, fusion-r1) publish what
    the other service publishes, marked ``forged``, then something of their own (a barrier); a
    recorder watching every key of r1 gets the barriers and the real pipeline's traffic, never a
    forgery. Zenoh forwards one link's messages of one priority in order, so once a barrier has
    arrived, a forgery sent before it on the same link would have too. The control: the robot's
    own certificate (all of r1's services in one, in the access control) publishes objects."""
    import zenoh

    from wastedepth.trust.certs import issue

    issue(certs, "robot", "r1")  # made only on demand (the picker's): the control's
    seen: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(key: str, payload: bytes) -> None:
        with lock:
            seen.append((key, payload))

    def got(mark: bytes) -> set[str]:
        with lock:
            return {k for k, p in seen if mark in p}

    sessions = [_secure_session(certs, "recorder", "recorder", endpoint)]
    sessions[0].subscribe_raw(keys.everything("r1"), on)
    block = zenoh.CongestionControl.BLOCK
    try:
        wait_for(lambda: {keys.camera_frame("r1"), keys.objects("r1")} <= {k for k, _ in seen},
                 60, "the real ingest's frames and fusion's objects at the recorder")  # fmt: skip
        forgeries = {  # certificate -> what it may not publish, then its barrier (its own)
            ("ingest", "r1"): ([keys.objects("r1"), keys.detections("r1", "wastedet")],
                               keys.camera_rgb("r1")),
            ("fusion", "r1"): ([keys.camera_frame("r1"), keys.lidar_scan("r1"),
                                keys.camera_calibration("r1"), keys.detections("r1", "wastedet")],
                               keys.objects("r1")),
        }  # fmt: skip
        for (role, name), (forged, own) in forgeries.items():
            t = _secure_session(certs, role, name, endpoint)
            sessions.append(t)
            mark = f"barrier-{role}".encode()

            def forge_then_barrier(t=t, forged=forged, own=own, mark=mark):
                for key in forged:
                    t.session.put(key, b"forged " + key.encode(), congestion_control=block)
                t.session.put(own, mark, congestion_control=block)
                return got(mark)

            wait_for(forge_then_barrier, 60, f"{role}'s barrier at the recorder")
        robot = _secure_session(certs, "robot", "r1", endpoint)
        sessions.append(robot)
        wait_for(lambda: robot.session.put(keys.objects("r1"), b"control") or got(b"control"),
                 60, "the robot certificate's objects at the recorder (the control)")  # fmt: skip
        assert got(b"forged") == set(), "a service published what its certificate may not"
    finally:
        for t in reversed(sessions):
            t.close()


def test_up_secure_runs_over_mutual_tls_each_service_with_its_own_certificate(tmp_path):
    """The real pipeline over TLS, ingest and fusion with certificates of their own: neither
    can publish what the other does; a client's certificate queries the objects."""
    certs = tmp_path / "certs"
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    up, log = _up(tmp_path, "--secure", str(certs), listen=endpoint)
    try:
        wait_for(lambda: _frames_seen(log) >= 0, 120, "objects over TLS", lambda: log.read_text())
        assert (certs / "client.pem").is_file() and (certs / "client.key").is_file()
        assert {p.name for p in certs.glob("*.pem")} == {
            "ca.pem", "router.pem", "ingest-r1.pem", "fusion-r1.pem", "wastedet.pem",
            "client.pem", "recorder.pem",
        }  # fmt: skip
        _forgeries_refused(certs, endpoint)
        conf = tmp_path / "client.json5"
        made = subprocess.run(
            [sys.executable, "-m", "wastedepth", "certs", "config", str(certs), "--role",
             "client", "--name", "client", "--endpoint", endpoint],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert made.returncode == 0, made.stderr
        conf.write_text(made.stdout)
        query = [sys.executable, "-m", "wastedepth", "query", "--robot", "r1", "--json"]
        ok = subprocess.run([*query, "--config", str(conf)], capture_output=True, text=True,
                            timeout=60)  # fmt: skip
        assert ok.returncode == 0 and '"depth_m"' in ok.stdout, ok.stderr
        plain = subprocess.run([*query, "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "2"],
                               capture_output=True, text=True, timeout=60)  # fmt: skip
        assert plain.returncode != 0 and "router not reachable" in plain.stderr, plain
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 130, log.read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
    assert f"router on {endpoint}" in log.read_text()
