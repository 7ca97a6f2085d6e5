"""``wastedepth up``: the whole pipeline on this machine, on embedded defaults.

Starts a Zenoh router inside this process (zenoh-python in router mode, ``tcp/127.0.0.1:7447``
unless ``--listen``), then the three services as separate processes (``python -m
wastedepth.services.<name>``, connected to that router): ingest on the simulator (scenario
``paper_exp1``), the detector on the bundled model, fusion. It prints a live table of the
objects (class, depth, error against the simulator's ground truth, stale flag, latency),
refreshed in place on a terminal and as log lines otherwise (``--no-tty``). Ctrl-C, or
``--duration S``, stops everything cleanly (SIGINT to each service, then the router).
"""

from __future__ import annotations

import argparse
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

NAME = "up"
HELP = "run router + ingest + detector + fusion here and show the objects live"
ORDER = 10


@dataclass(frozen=True)
class ServiceSpec:
    """One node of the pipeline graph: which service module, with which flags."""

    name: str
    args: tuple[str, ...] = ()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint(s) (default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--robot", default="r1", help="robot name (default r1)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument(
        "--scenario", default="paper_exp1", help="simulator scenario (default paper_exp1)"
    )
    src.add_argument(
        "--recording", metavar="DIR", help="replay a folder written by wastedepth simulate"
    )
    parser.add_argument("--model", help="detector ONNX model (default: the bundled wastedet.onnx)")
    parser.add_argument("--names", help="class names for --model (file or comma list)")
    parser.add_argument("--method", help="depth method (default: fusion's)")
    parser.add_argument("--shrink", type=float, help="box shrink (default: fusion's)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--no-tty", action="store_true", help="plain log lines, no live table")
    parser.add_argument("--period", type=float, default=0.5, help="table refresh period (s)")
    parser.add_argument("--ingest-args", default="", help="extra flags for ingest (one string)")
    parser.add_argument("--detector-args", default="", help="extra flags for the detector")
    parser.add_argument("--fusion-args", default="", help="extra flags for fusion")
    parser.add_argument("--log-dir", type=Path, help="where service logs go (default: a temp dir)")


def graph(args: argparse.Namespace) -> list[ServiceSpec]:
    """The pipeline graph as data: ingest -> detector -> fusion, with the user's flags."""
    ingest = ["--recording", args.recording] if args.recording else ["--scenario", args.scenario]
    detector = []
    if args.model:
        detector += ["--model", args.model]
    if args.names:
        detector += ["--names", args.names]
    fusion = []
    if args.method:
        fusion += ["--method", args.method]
    if args.shrink is not None:
        fusion += ["--shrink", str(args.shrink)]
    return [
        ServiceSpec("ingest", (*ingest, *shlex.split(args.ingest_args))),
        ServiceSpec("detector", (*detector, *shlex.split(args.detector_args))),
        ServiceSpec("fusion", (*fusion, *shlex.split(args.fusion_args))),
    ]


def connect_endpoint(listen: str) -> str:
    """Where a local process connects to reach a router listening on ``listen``."""
    proto, _, addr = listen.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


class Processes:
    """The service processes: start, watch, and stop with SIGINT (then SIGKILL after a grace)."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, spec: ServiceSpec, common: list[str]) -> None:
        log = self.log_dir / f"{spec.name}.log"
        cmd = [sys.executable, "-m", f"wastedepth.services.{spec.name}", *common, *spec.args]
        with open(log, "wb") as f:
            self.procs[spec.name] = subprocess.Popen(
                cmd,
                stdout=f,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        self.logs[spec.name] = log

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def tail(self, name: str, n: int = 15) -> str:
        try:
            return "\n".join(self.logs[name].read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def stop(self, grace_s: float = 5.0) -> dict[str, int]:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace_s
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        return codes


@dataclass
class View:
    """What the table shows: latest objects, ground truth by frame, statuses, liveliness."""

    objects: object = None
    truth: OrderedDict = field(default_factory=OrderedDict)
    status: dict = field(default_factory=dict)
    alive: set = field(default_factory=set)
    errors: list = field(default_factory=list)
    frames: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_objects(self, key, msg) -> None:
        with self.lock:
            self.objects = msg
            if not msg.stale:
                self.frames += 1
                for o, t in match_truth(msg, self.truth.get(msg.frame_id)):
                    if t is not None and o.depth_m is not None:
                        self.errors.append(o.depth_m - t.depth_m)
                del self.errors[:-5000]

    def on_truth(self, key, msg) -> None:
        with self.lock:
            self.truth[msg.frame_id] = msg
            while len(self.truth) > 90:
                self.truth.popitem(last=False)

    def on_status(self, key, msg) -> None:
        with self.lock:
            self.status[msg.instance] = msg

    def on_alive(self, key, alive: bool) -> None:
        with self.lock:
            name = key.rsplit("/", 1)[-1]
            (self.alive.add if alive else self.alive.discard)(name)


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def match_truth(msg, truth, min_iou: float = 0.3):
    """Pairs (object, truth object or None): greedy by box IoU against the frame's ground truth."""
    if truth is None:
        return [(o, None) for o in msg.objects]
    pairs = sorted(
        (
            (_iou(o.box, t.box), i, j)
            for i, o in enumerate(msg.objects)
            for j, t in enumerate(truth.objects)
        ),
        reverse=True,
    )
    got: dict[int, object] = {}
    used = set()
    for iou, i, j in pairs:
        if iou < min_iou or i in got or j in used:
            continue
        got[i] = truth.objects[j]
        used.add(j)
    return [(o, got.get(i)) for i, o in enumerate(msg.objects)]


def render(view: View, robot: str) -> str:
    import numpy as np

    with view.lock:
        msg, truth = view.objects, None
        if msg is not None:
            truth = view.truth.get(msg.frame_id)
        statuses = dict(view.status)
        alive = set(view.alive)
        errs = np.abs(np.array(view.errors[-2000:])) if view.errors else None
        frames = view.frames
    lines = []
    for name, s in sorted(statuses.items()):
        rates = " ".join(f"{k} {v:.1f}/s" for k, v in sorted(s.rates_hz.items()))
        bad = sum(s.rejected.values())
        drops = sum(s.dropped.values())
        lines.append(
            f"  {name:<22} {'alive' if name in alive else 'GONE ':<5} {rates}"
            f"  drops {drops}  rejected {bad}"
        )
    if msg is None:
        return "\n".join([f"wastedepth up: robot {robot}: waiting for objects...", *lines])
    age_ms = (time.time_ns() - msg.stamp_ns) / 1e6
    head = (
        f"wastedepth up  robot {msg.robot}  frame {msg.seq}  detector {msg.detector_id} "
        f"({msg.model_id})  method {msg.method} shrink {msg.shrink:g}\n"
        f"latency capture->objects {msg.latency.total_ms:.1f} ms (inference "
        f"{msg.latency.inference_ms:.1f}, fusion {msg.latency.fusion_ms:.1f}, estimate "
        f"{msg.latency.estimate_ms:.1f})  age {age_ms:.0f} ms"
        + ("  STALE" if msg.stale else "")
        + ("" if msg.camera_depth else "  [no camera depth]")
        + ("" if msg.lidar else "  [no LiDAR]")
    )
    rows = [
        f"{'id':>3} {'class':<10} {'score':>5} {'depth m':>8} {'truth':<10} {'truth m':>8} "
        f"{'error m':>8} {'cam%':>5} {'lid%':>5} {'points':>7} stale"
    ]
    pairs = match_truth(msg, truth)
    for o, t in pairs:
        d = "none" if o.depth_m is None else f"{o.depth_m:.3f}"
        tc = "-" if t is None else t.class_name + ("" if t.class_name == o.class_name else "!")
        tt = "" if t is None else f"{t.depth_m:.3f}"
        e = "" if (t is None or o.depth_m is None) else f"{o.depth_m - t.depth_m:+.3f}"
        rows.append(
            f"{o.id:>3} {o.class_name:<10.10} {o.score:>5.2f} {d:>8} {tc:<10.10} {tt:>8} {e:>8} "
            f"{o.frac_camera * 100:>5.0f} {o.frac_lidar * 100:>5.0f} {o.n_points:>7} "
            f"{'yes' if o.stale else ''}"
        )
    if truth is not None:
        found = {id(t) for _, t in pairs if t is not None}
        missed = [t for t in truth.objects if id(t) not in found]
        for t in missed:
            rows.append(
                f"{'-':>3} {'(missed)':<10} {'':>5} {'':>8} {t.class_name:<10.10} {t.depth_m:>8.3f}"
            )
        rows.append(
            f"ground truth: {len(truth.objects)} objects in this frame, "
            f"{len(truth.objects) - len(missed)} detected ('!' marks a wrong class)"
        )
    if errs is not None and errs.size:
        rows.append(
            f"|error| over {frames} frames: median {np.median(errs):.3f} m, "
            f"p90 {np.percentile(errs, 90):.3f} m"
        )
    return "\n".join([head, *rows, "services:", *lines])


def run(args: argparse.Namespace) -> int:
    from wastedepth.schemas import keys
    from wastedepth.schemas.messages import GroundTruth, ObjectDepths, ServiceStatus
    from wastedepth.transport import DEFAULT_ROUTER, Rejects, Transport, make_config, open_router

    keys.check_name(args.robot, "robot")
    if not args.model:
        from wastedepth.detect import default_model_path

        default_model_path()  # fail fast, with how to get one, when the bundled model is missing
    listen = args.listen or [DEFAULT_ROUTER]
    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix="wastedepth-up-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    tty = sys.stdout.isatty() and not args.no_tty
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    router = open_router(listen)
    endpoint = connect_endpoint(listen[0])
    common = ["--connect", endpoint, "--no-multicast-scouting", "--robot", args.robot]
    procs = Processes(log_dir)
    print(f"wastedepth up: router on {', '.join(listen)}; service logs in {log_dir}", flush=True)
    view = View()
    code = 0
    try:
        for spec in graph(args):
            procs.start(spec, common)
        client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
        rejects = Rejects()
        client.subscribe(keys.objects(args.robot), ObjectDepths, view.on_objects, rejects)
        client.subscribe(keys.sim_truth(args.robot), GroundTruth, view.on_truth, rejects)
        client.subscribe(keys.status(args.robot), ServiceStatus, view.on_status, rejects)
        client.on_alive(keys.alive(args.robot), view.on_alive)
        start = time.monotonic()
        last_lines = 0
        while not stop.is_set():
            if args.duration is not None and time.monotonic() - start >= args.duration:
                break
            dead = procs.dead()
            if dead:
                for name in dead:
                    print(
                        f"\nwastedepth up: service {name} exited "
                        f"({procs.procs[name].returncode}); last log lines:\n{procs.tail(name)}",
                        file=sys.stderr,
                    )
                code = 1
                break
            text = render(view, args.robot)
            if tty:
                sys.stdout.write(
                    (f"\x1b[{last_lines}F" if last_lines else "") + "\x1b[J" + text + "\n"
                )
                last_lines = text.count("\n") + 1
            else:
                sys.stdout.write(text + "\n\n")
            sys.stdout.flush()
            stop.wait(args.period if tty else max(args.period, 2.0))
        client.close()
    finally:
        codes = procs.stop()
        router.close()
    final = render(view, args.robot)
    print(("\n" if tty else "") + "final:\n" + final)
    bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
    if bad and code == 0:
        print(f"wastedepth up: services exited with {bad}; logs in {log_dir}", file=sys.stderr)
        code = 1
    print(f"wastedepth up: stopped ({', '.join(f'{n} {c}' for n, c in codes.items())})")
    return code
