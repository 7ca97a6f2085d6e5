"""Builders for the service tests: a router on a free loopback port, service processes, a client.

Real Zenoh sessions (multicast scouting off, random free ports) and real OS processes; services
are stopped with SIGINT like a user's Ctrl-C, and their logs are shown when a test fails.
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from wastedepth.cli import main as cli_main
from wastedepth.transport import Rejects, Transport, make_config, open_router

SHARED = Path(
    os.environ.get(
        "WASTEDEPTH_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"
    )
)
YOLOX = SHARED / "onnx_yolox_nano" / "yolox_nano.onnx"
YOLOX_NAMES = SHARED / "onnx_yolox_nano" / "coco_classes.txt"
NANODET = SHARED / "onnx_nanodet_m" / "nanodet_m_320.onnx"
NANODET_NAMES = SHARED / "onnx_nanodet_m" / "coco_classes.txt"


def _ephemeral_ports() -> tuple[int, int]:
    """The kernel's range for sockets bound to port 0 (Linux's default where it is unreadable)."""
    try:
        lo, hi = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    except (OSError, ValueError):
        return 32768, 60999
    return lo, hi


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now, for a router that a test (or its subprocess) opens later.

    Drawn below the kernel's ephemeral range, so that no socket bound to port 0 meanwhile (every
    peer's listener, in this test or in the other worker's) can be given it first.
    """
    lo, _ = _ephemeral_ports()
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(max(1024, lo - 20000), lo)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket() as s:  # every one tried is taken: let the kernel choose
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*argv: str, stdin: str = "") -> subprocess.CompletedProcess:
    """``wastedepth ARGV`` run in this process: its exit status, stdout and stderr (text).

    The same ``wastedepth.cli.main`` as the installed command, argparse's exit 2 included, without
    the 0.3-0.6 s of CPU that a fresh interpreter spends importing: for the tests of bad flags and
    of commands that end by themselves. What starts services or needs its own signals runs as a
    subprocess.
    """
    out, err = io.StringIO(), io.StringIO()
    saved = sys.stdin
    sys.stdin = io.StringIO(stdin)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli_main(list(argv))
            except SystemExit as e:  # argparse's usage errors
                code = e.code if isinstance(e.code, int) else int(e.code is not None)
    finally:
        sys.stdin = saved
    return subprocess.CompletedProcess(["wastedepth", *argv], code, out.getvalue(), err.getvalue())


def interrupt(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    """Stop a process as a user's Ctrl-C would (SIGINT), killing it after ``timeout`` s; its
    exit code. For tests' ``finally`` clauses: it never raises."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


class Service:
    """One service process (``python -m wastedepth.services.<name>``) with its log in a file."""

    def __init__(self, name: str, args: list[str], log_dir: Path, prefix: list[str] | None = None):
        self.name = name
        self.log = log_dir / f"{name}-{time.monotonic_ns()}.log"
        cmd = [*(prefix or []), sys.executable, "-m", f"wastedepth.services.{name}", *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(
                cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
            )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(
                f"{self.name} did not stop on {sig!r}:\n{self.output()[-3000:]}"
            ) from None


class Pipeline:
    """A router in this process, service processes connected to it, and a client session.

    Fusion serves its query endpoint itself (``--no-query-process``) unless
    ``query_process``: fusion's query process (its default) costs a process start, 0.6 s of CPU,
    that only the tests that query need; they ask for it.
    """

    def __init__(self, log_dir: Path, query_process: bool = False):
        self.query_process = query_process
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.router = open_router([self.endpoint])
        self.log_dir = log_dir
        self.services: list[Service] = []
        self.client = Transport.open(make_config(connect=[self.endpoint], multicast_scouting=False))

    def common(self, robot: str) -> list[str]:
        return ["--connect", self.endpoint, "--no-multicast-scouting", "--robot", robot]

    def start(self, name: str, robot: str, *args: str) -> Service:
        own = ["--no-query-process"] if name == "fusion" and not self.query_process else []
        s = Service(name, [*self.common(robot), *own, *map(str, args)], self.log_dir)
        self.services.append(s)
        return s

    def logs(self) -> str:
        return "\n".join(
            f"----- {s.name} (rc {s.proc.poll()}):\n{s.output()[-2500:]}" for s in self.services
        )

    def close(self) -> dict[str, int]:
        codes = {}
        for s in reversed(self.services):
            codes[f"{s.name}:{s.pid}"] = s.stop()
        self.client.close()
        self.router.close()
        return codes


class Collector:
    """Decoded messages of one type arriving on a key, kept in arrival order (thread-safe)."""

    def __init__(self, transport: Transport, key: str, model):
        self.items: list = []
        self.lock = threading.Lock()
        self._arrived = threading.Condition(self.lock)
        self.rejects = Rejects()
        transport.subscribe(key, model, self._on, self.rejects)

    def _on(self, key, msg) -> None:
        with self._arrived:
            self.items.append((time.monotonic(), msg))
            self._arrived.notify_all()

    def wait(
        self, predicate: Callable[[list], object], timeout: float, what: str, logs=None
    ) -> object:
        """Wait for an arrival after which ``predicate(items)`` is truthy, and return that value.

        ``items`` is the list of ``(arrival monotonic s, message)``; the predicate runs under the
        collector's lock (it must not call :meth:`snapshot` or :meth:`since`). Woken by each
        arrival, not by polling; fails naming ``what`` after ``scaled(timeout)`` seconds.
        """
        limit = scaled(timeout)
        found = []
        with self._arrived:
            ok = self._arrived.wait_for(
                lambda: found.append(predicate(self.items)) or found[-1], limit
            )
        if ok:
            return found[-1]
        extra = f"\n{logs()}" if logs else ""
        raise AssertionError(f"timed out after {limit:.0f} s waiting for {what}{extra}")

    def snapshot(self) -> list:
        with self.lock:
            return [m for _, m in self.items]

    def since(self, t0: float) -> list:
        with self.lock:
            return [m for t, m in self.items if t >= t0]


def scaled(seconds: float) -> float:
    """A deadline for waiting on other processes, stretched by how busy the machine is.

    ``seconds`` is what an idle machine needs with a wide margin; with a 1-minute load average
    above the core count, processes get proportionally less CPU and the wait is stretched by
    load / cores (never shortened).
    """
    load = os.getloadavg()[0] / (os.cpu_count() or 1)
    return seconds * max(1.0, load)


def wait_for(
    predicate: Callable[[], object], timeout: float, what: str, logs=None, period: float = 0.05
):
    """Poll ``predicate`` until truthy (returned) or fail after ``scaled(timeout)`` s naming
    ``what``. For states no event announces (a process's exit, a liveliness table); messages
    are waited for with :meth:`Collector.wait`."""
    limit = scaled(timeout)
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(period)
    extra = f"\n{logs()}" if logs else ""
    raise AssertionError(f"timed out after {limit:.0f} s waiting for {what}{extra}")
