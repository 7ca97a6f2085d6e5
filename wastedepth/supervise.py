"""Service processes under supervision: started, watched, restarted with backoff, stopped.

``wastedepth up`` runs each service as its own process (``python -m wastedepth.services.<name>``)
and hands them to a :class:`Supervisor`. A service that dies (a non-zero exit, a signal such as
``kill -9``) is restarted at once the first time and then after a backoff that doubles from
``backoff_s`` up to ``max_backoff_s`` (policy ``on-failure``), as soon as the backoff allows (a
thread waits on each process, so a death is acted on when it happens, not when the caller next
polls), unless it has died ``max_failures`` times within ``window_s``: then the supervisor gives
up and says why. One that exits 2 (bad flags, config or input at start-up) would fail again: it is
not restarted. A service that exits 0 has finished (ingest at the end of a recording) and is not
restarted. Stopping sends SIGINT to each (a user's Ctrl-C), then SIGKILL after a grace period.

A restart is fast because it usually starts nothing: once a service has run ``standby_after_s``,
a spare of it is started with ``--standby`` (see :func:`wastedepth.services.common.
await_takeover`): it does everything that opens no connection (imports, flags, the detector's
model and its warm-up, the simulator's scene, recorded sources) and then waits on its stdin. When
the service dies, the spare is told to take over (a line on its stdin) and only opens its Zenoh
session, subscribes and goes; a new spare follows ``standby_after_s`` later. A spare that dies
before it is needed is reported and not replaced (that service's restarts then start cold); one
whose supervisor goes away reads the end of its stdin and exits.

Children run with one OpenBLAS thread (``OPENBLAS_NUM_THREADS=1`` unless the environment sets
it): the services are several processes on one host, and numpy's pool of one thread per core in
each of them oversubscribes the cores; on 2 loaded cores it made the simulator's scene render
(ingest's start) about twice as slow, in wall time and in CPU time (its threads spin).

A service that stops making progress is restarted too: each process writes a heartbeat to a
pipe of its own (:mod:`wastedepth.lifeline`: the time its work loop last made progress), read
by a thread of the supervisor; one whose last reported progress is ``stall_after_s`` old
(SIGSTOP, an endless loop, a step that never returns) is reported ``stuck``, killed, and
restarted as a death is (its spare takes over). A process that has not written its first
heartbeat yet (still importing) is not judged. A stopped process (SIGSTOP: Linux says so, state
``T``) is judged on ``stall_after_s`` itself; any other on ``stall_after_s`` stretched by the
load per core (never shortened), since on a machine loaded beyond its cores a heartbeat thread
can wait seconds for a core (load 12-32 on 2 cores while this was written).

Every process is started by one thread of the supervisor that lives until :meth:`Supervisor.stop`
has ended them all: the services ask Linux for SIGKILL when the thread that started them ends
(``PR_SET_PDEATHSIG``, :func:`wastedepth.lifeline.bind_to_supervisor`), so that they end with
the supervisor (``kill -9`` of ``up`` included) and not when a watch thread that restarted one
returns.

The restart decision is the pure :func:`restart_delay`, tested without processes.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path

from wastedepth.lifeline import HEARTBEAT_FD_ENV, SUPERVISOR_PID_ENV, BeatReader, stalled_for

RESTART_POLICIES = ("on-failure", "never")
EXIT_USAGE = 2  # a service refused its flags, config or input at start-up
STANDBY_FLAG = "--standby"  # a service's flag: prepare, then wait on stdin to take over
TAKE_OVER = b"go\n"  # what a spare reads on its stdin when it is to take over


def child_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of the service processes: ``base`` (this process's) with one OpenBLAS
    thread unless it says otherwise (see the module's docstring)."""
    env = dict(os.environ if base is None else base)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


@dataclass(frozen=True)
class ServiceSpec:
    """One node of the pipeline graph: a service (``kind``: ingest, detector, fusion) for a
    robot (``*`` = every robot), with its flags; ``name`` tells it apart in logs and messages."""

    name: str
    args: tuple[str, ...] = ()
    kind: str | None = None  # the service module; default: the name
    robot: str | None = None

    @property
    def module(self) -> str:
        return f"wastedepth.services.{self.kind or self.name}"

    @property
    def command(self) -> list[str]:
        robot = () if self.robot is None else ("--robot", self.robot)
        return [sys.executable, "-m", self.module, *robot, *self.args]


def restart_delay(
    failures: deque[float],
    now: float,
    *,
    backoff_s: float = 0.5,
    max_backoff_s: float = 8.0,
    max_failures: int | None = 5,
    window_s: float = 60.0,
) -> float | None:
    """Seconds to wait before restarting a service whose failure times are ``failures`` (the
    newest last, ``now`` included), or None to give up (``max_failures`` within ``window_s``;
    ``max_failures`` None: never). The one backoff rule of ``up``'s supervisor and of fusion's
    query process.

    The first failure in the window is restarted at once (one crash costs no wait); a second
    waits ``backoff_s``, and each further one twice as long as the one before, at most
    ``max_backoff_s``; a window without failures starts over.

    >>> restart_delay(deque([10.0]), 10.0)
    0.0
    >>> restart_delay(deque([1.0, 2.0, 3.0]), 3.0)
    1.0
    >>> restart_delay(deque([1.0, 2.0, 3.0, 4.0, 5.0]), 5.0) is None
    True
    >>> restart_delay(deque([1.0, 2.0, 3.0, 4.0, 5.0]), 5.0, max_failures=None)
    4.0
    """
    recent = [t for t in failures if now - t <= window_s]
    if max_failures is not None and len(recent) >= max_failures:
        return None
    if len(recent) <= 1:
        return 0.0
    return min(max_backoff_s, backoff_s * 2 ** (len(recent) - 2))


@dataclass
class Managed:
    """One supervised service: its spec, its current process, its spare and its history."""

    spec: ServiceSpec
    log: Path
    proc: subprocess.Popen | None = None
    started: float = 0.0  # monotonic time at which ``proc`` started or took over
    spare: subprocess.Popen | None = None  # a standby ready to take over
    standby_ok: bool = True  # False once a spare died unasked: restarts start cold
    restarts: int = 0
    failures: deque = field(default_factory=lambda: deque(maxlen=64))
    restart_at: float | None = None  # monotonic time of the pending restart
    finished: bool = False  # exited 0: done, not restarted
    last_code: int | None = None
    stalled: bool = False  # ``proc`` was killed for its stopped heartbeat

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    """Starts the services, restarts the ones that die (through their spares when they have
    one), and stops them all."""

    def __init__(
        self,
        log_dir: Path,
        common: list[str],
        *,
        policy: str = "on-failure",
        backoff_s: float = 0.5,
        max_failures: int = 5,
        window_s: float = 60.0,
        standby: bool = True,
        standby_after_s: float = 10.0,
        stall_after_s: float | None = 3.0,
    ):
        if policy not in RESTART_POLICIES:
            raise ValueError(f"restart policy {policy!r}: expected one of {RESTART_POLICIES}")
        self.log_dir = log_dir
        self.common = list(common)
        self.policy = policy
        self.backoff_s = backoff_s
        self.max_failures = max_failures
        self.window_s = window_s
        self.standby = standby and policy != "never"
        self.standby_after_s = standby_after_s
        self.env = child_environment()
        self.services: dict[str, Managed] = {}
        self.gave_up: str | None = None  # why the supervisor stopped restarting
        self._lock = threading.Lock()  # the services' state, shared with the watch threads
        self._stopping = threading.Event()
        self._events: list[str] = []  # what the watch threads did, for the next poll
        self.stall_after_s = stall_after_s  # None: heartbeats are not judged
        # The one thread that starts every process (see the module's docstring).
        self._spawner = ThreadPoolExecutor(1, thread_name_prefix="spawn")
        self._beats: dict[int, tuple[subprocess.Popen, BeatReader]] = {}  # read fd -> process
        self.spawned: set[int] = set()  # the pid of every process started, spares included
        self._monitor: threading.Thread | None = None

    def start(self, spec: ServiceSpec) -> None:
        with self._lock:
            self._start(spec)
            if self._monitor is None:
                self._monitor = threading.Thread(target=self._heartbeats, name="heartbeats",
                                                 daemon=True)  # fmt: skip
                self._monitor.start()

    def _spawn(self, m: Managed, standby: bool) -> subprocess.Popen:
        """Start ``m``'s service (a spare with ``standby``) from the spawning thread, with a
        heartbeat pipe of its own."""
        spec = m.spec
        argv = [*spec.command[:3], *self.common, *spec.command[3:]]
        r, w = os.pipe()
        env = {**self.env, HEARTBEAT_FD_ENV: str(w), SUPERVISOR_PID_ENV: str(os.getpid())}

        def popen() -> subprocess.Popen:
            with open(m.log, "ab") as f:
                return subprocess.Popen(
                    [*argv, STANDBY_FLAG] if standby else argv,
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.PIPE if standby else subprocess.DEVNULL,
                    start_new_session=True,
                    env=env,
                    pass_fds=(w,),
                )

        try:
            proc = self._spawner.submit(popen).result()
        except BaseException:
            os.close(r)
            raise
        finally:
            os.close(w)  # the child's now: its end closes the pipe
        self.spawned.add(proc.pid)
        os.set_blocking(r, False)
        self._beats[r] = (proc, BeatReader())
        return proc

    def _heartbeats(self) -> None:
        """Read every process's heartbeat (a thread); kill the running service whose heartbeat
        reports no progress for ``stall_after_s`` (its watch thread then restarts it)."""
        while not self._stopping.is_set():
            fds = list(self._beats)
            ready = select.select(fds, [], [], 0.1)[0] if fds else []
            if not fds:
                self._stopping.wait(0.1)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if data:
                    self._beats[fd][1].feed(data)
                else:  # the process and its write end are gone
                    del self._beats[fd]
                    os.close(fd)
            if self.stall_after_s is not None:
                with self._lock:
                    self._events += self._judge(time.monotonic())

    def _judge(self, now: float) -> list[str]:
        """Kill the running services stalled ``stall_after_s`` when stopped, else that
        stretched by the load per core (reported ``stuck``)."""
        events = []
        if self._stopping.is_set():  # stop() ends them all: none is judged meanwhile
            return events
        stretch = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
        for m in self.services.values():
            age = self.stalled_s(m.spec.name, now)
            if age <= self.stall_after_s or not m.running or m.stalled:
                continue
            if age > self.stall_after_s * stretch or _stopped(m.proc.pid):
                m.stalled = True
                m.proc.kill()
                events.append(f"service {m.spec.name} stuck: its heartbeat reports no progress "
                              f"for {age:.1f} s (stopped, or a loop that does not end); "
                              "killing it")  # fmt: skip
        return events

    def stalled_s(self, name: str, now: float | None = None) -> float:
        """Seconds since service ``name``'s running process last reported progress (0 before
        its first heartbeat, or when not running)."""
        m = self.services.get(name)
        if m is None or not m.running:
            return 0.0
        now = time.monotonic() if now is None else now
        for proc, reader in list(self._beats.values()):
            if proc is m.proc:
                return stalled_for(reader.last, now)
        return 0.0

    def _start(self, spec: ServiceSpec) -> bool:
        """Start ``spec``'s service: its spare takes over when it has one (True), else a new
        process starts (False)."""
        m = self.services.get(spec.name) or Managed(spec, self.log_dir / f"{spec.name}.log")
        self.services[spec.name] = m
        spare, m.spare = m.spare, None
        took_over = spare is not None and _release(spare, TAKE_OVER)
        m.proc = spare if took_over else self._spawn(m, standby=False)
        m.stalled = False
        m.started = time.monotonic()
        m.restart_at = None
        threading.Thread(
            target=self._watch, args=(m, m.proc), name=f"watch {spec.name}", daemon=True
        ).start()
        return took_over

    def _watch(self, m: Managed, proc: subprocess.Popen) -> None:
        """Wait for ``proc`` to end, then restart it as soon as its backoff allows (a thread):
        a death is acted on when it happens, not at the caller's next :meth:`poll`, which only
        reports it."""
        proc.wait()
        with self._lock:
            if self._stopping.is_set() or m.proc is not proc:
                return
            self._events += self._check(m, time.monotonic())
            if m.restart_at is None:
                return
        while True:
            at = m.restart_at
            if at is None or self._stopping.wait(max(0.0, at - time.monotonic())):
                return
            with self._lock:
                if m.proc is not proc or self._stopping.is_set():
                    return  # restarted by poll(), or stopping
                if m.restart_at is not None and time.monotonic() >= m.restart_at:
                    self._events += self._restart_due(m, time.monotonic())
                    return

    def _check(self, m: Managed, now: float) -> list[str]:
        """A service found dead: finished (exit 0), restart scheduled, or given up."""
        name = m.spec.name
        if m.proc is None or m.restart_at is not None or m.finished or self.gave_up:
            return []
        code = m.proc.poll()
        if code is None:
            return []
        m.last_code = code
        if code == 0:
            m.finished = True
            self._drop_spare(m)
            return [f"service {name} finished"]
        m.failures.append(now)
        if code == EXIT_USAGE:  # the project's exit for bad input at start-up: it would again
            self.gave_up = f"service {name} exited {code}, a start-up error (not restarted)"
            return [self.gave_up]
        delay = (
            None
            if self.policy == "never"
            else restart_delay(
                m.failures,
                now,
                backoff_s=self.backoff_s,
                max_failures=self.max_failures,
                window_s=self.window_s,
            )
        )
        what = describe_exit(code) + (" (stuck)" if m.stalled else "")
        if delay is None:
            self.gave_up = f"service {name} {what}" + (
                f", its {self.max_failures}th failure within {self.window_s:g} s"
                if self.policy != "never"
                else " (--restart never)"
            )
            return [self.gave_up]
        m.restart_at = now + delay
        return [f"service {name} {what}; restarting " + (f"in {delay:g} s" if delay else "now")]

    def _restart_due(self, m: Managed, now: float) -> list[str]:
        if m.restart_at is None or now < m.restart_at or self.gave_up:
            return []
        m.restarts += 1
        how = "its standby took over" if self._start(m.spec) else "started anew"
        return [f"service {m.spec.name} restarted (restart {m.restarts}: {how})"]

    def _tend_spare(self, m: Managed, now: float) -> list[str]:
        """Start ``m``'s spare once its process has run ``standby_after_s``; report one that
        died unasked (its restarts then start cold)."""
        if m.spare is not None:
            code = m.spare.poll()
            if code is None:
                return []
            m.spare, m.standby_ok = None, False
            return [f"the standby of {m.spec.name} {describe_exit(code)}; its restarts start cold"]
        due = now - m.started >= self.standby_after_s and not self._stopping.is_set()
        if self.standby and m.standby_ok and due and m.running and not m.finished:
            m.spare = self._spawn(m, standby=True)
        return []

    def _drop_spare(self, m: Managed) -> None:
        """End ``m``'s spare, if any: the end of its stdin tells it to exit."""
        spare, m.spare = m.spare, None
        if spare is not None:
            _release(spare, b"")

    def poll(self, now: float | None = None) -> list[str]:
        """Check every service once (deaths are also acted on as they happen, by a thread per
        process): schedule restarts of the dead, start the due ones, start the spares due.

        Returns lines describing what happened since the last call (a death, a restart, giving
        up, a spare lost), for the user.
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            events, self._events = self._events, []
            for m in list(self.services.values()):
                events += self._check(m, now)
                if self.gave_up:
                    break
                events += self._restart_due(m, now)
                events += self._tend_spare(m, now)
        return events

    def finished(self, name: str) -> bool:
        m = self.services.get(name)
        return m is not None and m.finished

    def restarts(self) -> dict[str, int]:
        """Restarts so far by service name."""
        return {n: m.restarts for n, m in self.services.items()}

    def tail(self, name: str, n: int = 15) -> str:
        try:
            lines = self.services[name].log.read_text(errors="replace").splitlines()
        except (KeyError, OSError):
            return ""
        return "\n".join(lines[-n:])

    def pids(self) -> list[int]:
        """The running services' processes (not their spares)."""
        return [m.proc.pid for m in self.services.values() if m.running]

    def spare_pids(self) -> dict[str, int]:
        """The spares waiting to take over, by service name."""
        with self._lock:
            return {
                n: m.spare.pid
                for n, m in self.services.items()
                if m.spare is not None and m.spare.poll() is None
            }

    def stop(self, grace_s: float = 5.0) -> dict[str, int]:
        """SIGINT to every running service, SIGKILL after ``grace_s``; their exit codes. The
        spares get SIGINT too (and the end of their stdin), and the same grace."""
        self._stopping.set()
        with self._lock:
            spares = [m.spare for m in self.services.values() if m.spare is not None]
            for m in self.services.values():
                m.restart_at = None
                self._drop_spare(m)
            for proc in [*spares, *(m.proc for m in self.services.values() if m.running)]:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace_s
        codes = {}
        for name, m in self.services.items():
            if m.proc is not None:
                codes[name] = _wait(m.proc, deadline)
        for spare in spares:
            _wait(spare, deadline)
        # Only now: the services end when the thread that started them does (PDEATHSIG).
        self._spawner.shutdown(wait=False)
        if self._monitor is not None:
            self._monitor.join(timeout=1.0)
        for fd in list(self._beats):
            del self._beats[fd]
            with suppress(OSError):  # closed by a monitor that outlived its join
                os.close(fd)
        return codes


def _stopped(pid: int) -> bool:
    """Whether process ``pid`` is stopped (SIGSTOP, a debugger: Linux's state ``T``/``t``)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state in ("T", "t")


def _release(proc: subprocess.Popen, line: bytes) -> bool:
    """Write ``line`` to a spare's stdin and close it (an empty line: only close, the spare
    reads the end and exits). False when the spare is gone already."""
    try:
        if line:
            proc.stdin.write(line)
        proc.stdin.close()
    except (BrokenPipeError, OSError, ValueError):
        return False
    return proc.poll() is None


def _wait(proc: subprocess.Popen, deadline: float) -> int:
    """``proc``'s exit code, killing it at ``deadline`` (monotonic s)."""
    try:
        return proc.wait(max(0.1, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def describe_exit(code: int) -> str:
    """``exited 2`` or ``was killed by SIGKILL``."""
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited {code}"
