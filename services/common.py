"""Plumbing shared by the service processes: flags, signals, meters, status and liveliness.

A service builds a :class:`ServiceRuntime` in ``main()``: it owns the stop event (set by SIGINT or
SIGTERM), the counters and meters that go into the ServiceStatus published about once a second on
``wastedepth/<robot>/status/<instance>``, and the liveliness token
``wastedepth/<robot>/alive/<instance>``. Nothing here knows about depth or detection.

A service started with ``--standby`` is a supervisor's spare (:mod:`wastedepth.supervise`): it
runs up to the point where it would open its Zenoh session (or, for ingest, a device) and waits
there, in :func:`await_takeover`, for a line on its stdin; the end of stdin ends it. Each start
logs ``start-up:`` lines (session open, sources open; imports done at debug level, so that a
refused flag stays one line) with the seconds since the process started.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
from wastedepth.schemas import keys
from wastedepth.schemas.limits import DEFAULT_LIMITS, NAMES, Limits, parse_limit
from wastedepth.schemas.messages import LatencySummary, ServiceStatus

from wastedepth.errors import ConfigError, WastedepthError
from wastedepth.lifeline import Heartbeat, bind_to_supervisor
from wastedepth.memory import release_free_memory
from wastedepth.transport import Rejects, Transport, add_config_arguments

# The robot segment under which a service serving every robot (--robot '*') reports itself.
SHARED_ROBOT = "_shared"


def add_service_arguments(parser: argparse.ArgumentParser, instance_default: str) -> None:
    """Flags every service takes: the Zenoh flags, the robot, the instance name, logging."""
    add_config_arguments(parser)
    parser.add_argument("--robot", default="r1", help="robot namespace (default: r1)")
    parser.add_argument(
        "--instance",
        default=instance_default,
        help=f"name of this instance in status and liveliness keys (default: {instance_default})",
    )
    parser.add_argument(
        "--status-period",
        type=float,
        default=1.0,
        metavar="S",
        help="seconds between status publications (default: 1)",
    )
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective zenoh configuration and exit",
    )
    parser.add_argument(
        "--standby",
        action="store_true",
        help="(for a supervisor) a spare: prepare what opens no connection (imports, flags, "
        "model, scene, recordings), then wait for a line on stdin before opening the session",
    )
    parser.add_argument(
        "--stuck-after",
        type=float,
        default=1.5,
        metavar="S",
        help="status says 'stuck' when the work loop has made no progress for S s (default "
        "1.5; a supervisor restarts the service after its --stall-after)",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0)
    parser.set_defaults(heartbeat=None)  # run_main's: the beat to a supervisor (lifeline.py)


def process_age_s() -> float:
    """Seconds since this process started (from Linux's ``/proc``, to the kernel's 10 ms tick;
    NaN where that cannot be read): the ``start-up:`` log lines' clock."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")
    return uptime_s - ticks / os.sysconf("SC_CLK_TCK")


def await_takeover(args: argparse.Namespace, log: logging.Logger) -> None:
    """A spare (``--standby``) waits here until its supervisor writes a line on its stdin, then
    goes on as the service (once: the flag is cleared); the end of stdin (its supervisor no longer
    needs it, or is gone) exits it with 0. Without ``--standby``, returns at once."""
    if not getattr(args, "standby", False):
        return
    log.info("standby: ready %.2f s after the process started; waiting to take over",
             process_age_s())  # fmt: skip
    line = sys.stdin.readline()
    args.standby = False
    if not line:
        log.info("standby: not needed any more; exiting")
        raise SystemExit(0)
    log.info("standby: taking over")


def add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    """``--limit NAME=VALUE``: the caps on received messages (``schemas/limits.py``)."""
    parser.add_argument(
        "--limit",
        metavar="NAME=VALUE",
        action="append",
        default=[],
        help=f"a cap on received messages (repeatable; {', '.join(NAMES)}; e.g. "
        "max_payload_bytes=32MiB); defaults fit a D435i + VLP-16 robot many times over",
    )


def limits_from_args(args: argparse.Namespace) -> Limits:
    """The limits given by ``--limit`` flags over the defaults (ConfigError when wrong)."""
    return parse_limit(args.limit)


class RateMeter:
    """Events per second over the last ``window_s`` seconds (bounded memory)."""

    def __init__(self, window_s: float = 2.0, maxlen: int = 4096):
        self._t: deque[float] = deque(maxlen=maxlen)
        self._window = window_s
        self._lock = threading.Lock()

    def mark(self, now: float | None = None) -> None:
        with self._lock:
            self._t.append(time.monotonic() if now is None else now)

    def rate(self) -> float:
        now = time.monotonic()
        with self._lock:
            recent = [t for t in self._t if now - t <= self._window]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)


class LatencyMeter:
    """The last ``maxlen`` latency samples (ms) and their median / p99 / max."""

    def __init__(self, maxlen: int = 512):
        self._v: deque[float] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, ms: float) -> None:
        with self._lock:
            self._v.append(float(ms))

    def summary(self) -> LatencySummary:
        with self._lock:
            v = np.fromiter(self._v, float) if self._v else np.zeros(0)
        if v.size == 0:
            return LatencySummary(n=0, median_ms=0.0, p99_ms=0.0, max_ms=0.0)
        return LatencySummary(
            n=int(v.size),
            median_ms=float(np.median(v)),
            p99_ms=float(np.percentile(v, 99)),
            max_ms=float(v.max()),
        )


class ServiceRuntime:
    """Stop event, counters, meters, status publication and liveliness of one service process."""

    def __init__(
        self,
        transport: Transport,
        *,
        service: str,
        robot: str,
        instance: str,
        status_period_s: float = 1.0,
        logger: logging.Logger | None = None,
        limits: Limits = DEFAULT_LIMITS,
        heartbeat: Heartbeat | None = None,
    ):
        self.transport = transport
        self.service = service
        self.robot = robot
        self.status_robot = SHARED_ROBOT if robot == keys.ANY else robot
        self.instance = keys.check_name(instance, "instance")
        self.log = logger or logging.getLogger(f"wastedepth.{service}")
        self.stop = threading.Event()
        self.heartbeat = heartbeat or Heartbeat()
        self.heartbeat.stops_with(self.stop.is_set)
        self.limits = limits
        self.rejects = Rejects(self.log, limits)
        self.counters: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.rates: dict[str, RateMeter] = {}
        self.latencies: dict[str, LatencyMeter] = {}
        self.info: dict[str, str] = {}
        self.model_id: str | None = None
        self.extra_dropped: Callable[[], dict[str, int]] = dict
        self.extra_counters: Callable[[], dict[str, int]] = dict
        # refused queries of another process (fusion's query process), beside the transport's
        self.extra_refused: Callable[[], dict[str, int]] = dict
        self._lock = threading.Lock()
        self._started = time.monotonic()
        self._period = status_period_s
        self._status_pub = transport.publisher(
            keys.status(self.status_robot, self.instance), express=False
        )
        self._thread = threading.Thread(target=self._status_loop, name="status", daemon=True)

    # meters ---------------------------------------------------------------------------------
    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] += n

    def drop(self, reason: str, n: int = 1) -> None:
        with self._lock:
            self.dropped[reason] += n

    def tick(self, name: str) -> None:
        meter = self.rates.get(name)
        if meter is None:
            meter = self.rates.setdefault(name, RateMeter())
        meter.mark()

    def latency(self, name: str, ms: float) -> None:
        meter = self.latencies.get(name)
        if meter is None:
            meter = self.latencies.setdefault(name, LatencyMeter())
        meter.add(ms)

    def beat(self) -> None:
        """The work loop made progress (once a round): the heartbeat that tells a supervisor,
        and the status, that this service is not stuck (``wastedepth/lifeline.py``)."""
        self.heartbeat.progress()

    # status ---------------------------------------------------------------------------------
    def status_message(self, state: str = "running") -> ServiceStatus:
        with self._lock:
            counters, dropped = dict(self.counters), dict(self.dropped)
        for k, v in self.extra_dropped().items():
            dropped[k] = dropped.get(k, 0) + v
        # Large payloads this service's publishers dropped (transport's LargeSender).
        lost = sum(getattr(self.transport, "dropped_payloads", {}).values())
        if lost:
            dropped["payload_dropped"] = lost
        counters.update(self.extra_counters())
        refused = Counter(getattr(self.transport, "refused_queries", {}))
        refused.update(self.extra_refused())
        return ServiceStatus(
            robot=self.status_robot,
            service=self.service,
            instance=self.instance,
            host=socket.gethostname(),
            pid=os.getpid(),
            model_id=self.model_id,
            state=state,
            stamp_ns=time.time_ns(),
            uptime_s=time.monotonic() - self._started,
            rates_hz={k: round(m.rate(), 3) for k, m in list(self.rates.items())},
            latencies_ms={k: m.summary() for k, m in list(self.latencies.items())},
            counters=counters,
            dropped=dropped,
            rejected=self.rejects.snapshot(),
            refused_queries=dict(refused),
            last_rejection=self.rejects.last,
            info=dict(self.info),
        )

    def publish_status(self, state: str = "running") -> None:
        self._status_pub.put(self.status_message(state))

    def _status_loop(self) -> None:
        # A thread of its own: it goes on while the work loop is stuck, and says so.
        while not self.stop.wait(self._period):
            self.publish_status("stuck" if self.heartbeat.stuck() else "running")

    def start(self) -> None:
        """Declare the liveliness token, install signal handlers, start publishing status."""
        install_signal_handlers(self.stop)
        self.transport.alive_token(keys.alive(self.status_robot, self.instance))
        self.publish_status("starting")
        self._thread.start()
        self.log.info(
            "%s %s running for robot %s (zenoh id %s)",
            self.service,
            self.instance,
            self.robot,
            self.transport.zid,
        )

    def shutdown(self) -> None:
        """Publish a last 'stopping' status; the caller then closes the transport."""
        self.stop.set()
        try:
            self.publish_status("stopping")
        except Exception as e:  # the session may already be gone; shutting down regardless
            self.log.debug("last status not sent: %s", e)
        self.log.info("%s %s stopped", self.service, self.instance)


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` (the main loop then winds down and closes the session)."""

    def handler(signum, _frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def open_transport(
    args: argparse.Namespace, log: logging.Logger, max_period_s: float = 5.0
) -> Transport:
    """The service's Zenoh session, waiting for its router or peers to become reachable.

    A client (e.g. a detector on a GPU host) may start before the robot's router: Zenoh then
    refuses to open ("Unable to connect"), and the service retries with a growing period (0.5 s
    up to ``max_period_s``), logging each failure, until it connects or is interrupted. Any other
    error (a bad endpoint, an invalid config) is raised at once. The memory start-up freed is
    given back first (:func:`wastedepth.memory.release_free_memory`), and a spare
    (``--standby``) waits to take over (:func:`await_takeover`).
    """
    from wastedepth.transport import config_from_args

    release_free_memory()  # what start-up made and dropped (wastedepth/memory.py)
    await_takeover(args, log)
    period, attempt = 0.5, 0
    while True:
        try:
            t = Transport.open(config_from_args(args))
        except WastedepthError as e:
            if "unable to connect" not in str(e).lower():
                raise
            attempt += 1
            log.warning("%s; retrying in %.1f s (attempt %d)", e, period, attempt)
            time.sleep(period)
            period = min(period * 2, max_period_s)
            continue
        if attempt:
            log.info("connected after %d failed attempts", attempt)
        log.info("start-up: zenoh session open %.2f s after the process started", process_age_s())
        return t


def setup_logging(verbose: int) -> None:
    level = (logging.INFO, logging.DEBUG)[min(verbose, 1)]
    logging.basicConfig(
        force=True,  # the CLI configured logging for its own (quieter) default already
        level=level,
        stream=sys.stderr,
        # The pid tells a service's lines from its spare's, which share its log (supervise.py).
        format="%(asctime)s %(name)s[%(process)d] %(levelname)s %(message)s",
    )


def run_main(
    build_parser: Callable[[], argparse.ArgumentParser],
    run: Callable[[argparse.Namespace], int],
    argv: list[str] | None = None,
) -> int:
    """Parse flags, set up logging, run; a WastedepthError at start-up exits 2 with its message."""
    parser = build_parser()
    args = parser.parse_args(argv)
    bind_to_supervisor()  # ends with `wastedepth up`, kill -9 included (spares too)
    setup_logging(args.verbose)
    if args.print_config:
        from wastedepth.transport import config_from_args, config_text

        print(config_text(config_from_args(args)))
        return 0
    # Debug: before the flags are checked, so at the default level a refusal stays one line.
    logging.getLogger(f"wastedepth.{parser.prog.removeprefix('wastedepth-')}").debug(
        "start-up: imports done %.2f s after the process started", process_age_s()
    )
    try:
        if not args.stuck_after > 0:
            raise ConfigError(f"--stuck-after: expected seconds > 0, got {args.stuck_after}")
        args.heartbeat = Heartbeat.from_environment(args.stuck_after)
        return int(run(args) or 0)
    except WastedepthError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
