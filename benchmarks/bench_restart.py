"""Benchmark of ``kill -9`` under ``wastedepth up`` (issue 11): the restart timeline of each
service, step by step. Prints numbers only; asserts nothing.

Each round starts ``wastedepth up`` afresh (the simulator on paper_exp1, the bundled detector,
fusion; so that every kill is that service's first failure, as one crash in the field is), waits
for objects, then kills each service in turn with SIGKILL, waiting for objects of frames captured
after the kill before the next. For every kill it records, in seconds after the kill:

- ``started``: the new process's start (``/proc/<pid>/stat``; the supervisor's backoff before);
- the steps the service logs as it starts (``imports``, ``sources`` = the scene rendered,
  ``model`` = the ONNX session made, ``session`` = Zenoh open, ``running`` = subscribed and its
  liveliness token declared, ``calibration`` = fusion's pipeline built), from its log's stamps;
- ``alive``: its liveliness token seen by a client of the router;
- ``output``: its first output seen by that client (ingest's frames, by their ground truth;
  the detector's detections; fusion's objects);
- ``objects``: the first non-stale objects of a frame captured after the kill: the goal of
  issue 11 is 3 s.

Min / median / max over the rounds per service and step; the machine's load average before and
after. ``--python`` runs ``up`` with another interpreter (another checkout's venv), and
``--baseline PYTHON`` alternates rounds between that one and this one, so that a change is
measured against its baseline in the same run and load. The published numbers (``result``
lines, see ``benchlib``): kill -> objects per service, and its ratio to the gap between objects
before the kill, measured in the same rounds (the frame period: how many frames the kill cost).

``up`` is the benchmark's subject: if it exits, or a round does not get what it waits for, the
benchmark stops at once with a non-zero status and up's last lines. ``--quick``: one round,
fusion killed only, 0.5 s of settling.

    python benchmarks/bench_restart.py --rounds 5
    python benchmarks/bench_restart.py --rounds 4 --baseline /work/main/.venv/bin/python
    python benchmarks/bench_restart.py --quick
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
from benchlib import Subjects, TimedOut, add_quick, result, run_main
from wastedepth.schemas import keys
from wastedepth.schemas.messages import DetectionsMsg, GroundTruth, ObjectDepthsMsg

from wastedepth.transport import Rejects, Transport, make_config

ROBOT = "r1"
SERVICES = ("detector", "fusion", "ingest")
INSTANCE = {"ingest": "ingest", "detector": "detector-wastedet", "fusion": "fusion"}
# Log lines that mark a start-up step, by service: (step, pattern). Both this checkout's lines and
# older ones (a --baseline's) are recognised.
STEPS = {
    "ingest": [
        ("ready", r"standby: ready"),
        ("take over", r"standby: taking over"),
        ("imports", r"start-up: imports done"),
        ("session", r"start-up: zenoh session open"),
        ("sources", r"start-up: sources open|LiDAR: .* rings"),
        ("running", r"ingest \S+ running for robot"),
    ],
    "detector": [
        ("ready", r"standby: ready"),
        ("take over", r"standby: taking over"),
        ("imports", r"start-up: imports done"),
        ("session", r"start-up: zenoh session open"),
        ("model", r"provider \S+ExecutionProvider"),
        ("running", r"detector \S+ running for robot"),
    ],
    "fusion": [
        ("ready", r"standby: ready"),
        ("take over", r"standby: taking over"),
        ("imports", r"start-up: imports done"),
        ("session", r"start-up: zenoh session open"),
        ("running", r"fusion \S+ running for robot"),
        ("calibration", r"calibration: \d+x\d+"),
    ],
}
ORDER = ["started", "take over", "imports", "session", "model", "sources", "running",
         "calibration", "alive", "output", "objects"]  # fmt: skip
# A service's log line: stamp, logger[pid] (older checkouts: no pid), level, message.
LOG_LINE = re.compile(
    r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) [^\s\[]+(?:\[(\d+)\])? \w+ (.*)$", re.M
)
CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def children(pid: int, spares: bool = False) -> dict[int, str]:
    """The child processes of ``pid``: pid -> the service module it runs; those started as
    spares (``--standby``) only when ``spares`` (and then only they)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and (b"--standby" in cmd) == spares:
            mod = next((c.decode() for c in cmd if c.startswith(b"wastedepth.services.")), "")
            out[int(d.name)] = mod.rsplit(".", 1)[-1]
    return out


def spare_ready(up_pid: int, service: str, log: Path) -> bool:
    """Whether ``service`` has a spare that has logged that it is ready."""
    spares = [p for p, m in children(up_pid, spares=True).items() if m == service]
    if not spares:
        return False
    text = log.read_text(errors="replace")
    return "ready" in log_steps(text, service, started_at(spares[0]) - 0.05, spares[0])


def started_at(pid: int) -> float:
    """Wall-clock time (s) at which process ``pid`` started (to the kernel's 10 ms tick)."""
    ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    return time.time() - (uptime - ticks / CLK_TCK)


class Watch:
    """A client of up's router: arrival times (wall s) of objects, frames, detections and
    liveliness tokens."""

    def __init__(self, endpoint: str):
        self.t = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
        self.lock = threading.Condition()
        self.objects: list[tuple[float, int, bool]] = []  # arrival, stamp_ns, fresh with objects
        self.outputs: dict[str, list[float]] = {s: [] for s in SERVICES}
        self.alive: dict[str, list[float]] = {s: [] for s in SERVICES}
        rejects = Rejects()
        self.t.subscribe(keys.objects(ROBOT), ObjectDepthsMsg, self._on_objects, rejects)
        self.t.subscribe(keys.sim_truth(ROBOT), GroundTruth, self._on("ingest"), rejects)
        self.t.subscribe(keys.detections(ROBOT), DetectionsMsg, self._on("detector"), rejects)
        self.t.on_alive(keys.alive(ROBOT), self._on_alive)

    def _on_objects(self, _key, msg: ObjectDepthsMsg) -> None:
        now = time.time()
        with self.lock:
            self.objects.append((now, msg.stamp_ns, bool(msg.objects) and not msg.stale))
            self.outputs["fusion"].append(now)
            self.lock.notify_all()

    def _on(self, service: str):
        def on(_key, _msg) -> None:
            with self.lock:
                self.outputs[service].append(time.time())

        return on

    def _on_alive(self, key: str, alive: bool) -> None:
        service = next((s for s, i in INSTANCE.items() if key.endswith("/" + i)), None)
        if alive and service is not None:
            with self.lock:
                self.alive[service].append(time.time())

    def objects_after(self, t_kill: float) -> float | None:
        """Arrival of the first fresh objects of a frame captured after ``t_kill``, if any yet."""
        k = int(t_kill * 1e9)
        with self.lock:
            return next((a for a, stamp, ok in self.objects if ok and stamp > k), None)

    def gap_before(self, t: float, window_s: float = 2.0) -> float | None:
        """Median gap (s) between fresh objects that arrived in the ``window_s`` before ``t``."""
        with self.lock:
            a = [x for x, _, ok in self.objects if ok and t - window_s <= x <= t]
        return float(np.median(np.diff(a))) if len(a) > 2 else None

    def first(self, series: list[float], after: float) -> float | None:
        with self.lock:
            return next((t for t in series if t > after), None)

    def close(self) -> None:
        self.t.close()


def log_steps(text: str, service: str, after: float, pid: int | None = None) -> dict[str, float]:
    """The start-up steps a service logged after wall time ``after`` (by process ``pid`` only,
    when given and the lines name it): step -> wall time."""
    out: dict[str, float] = {}
    for stamp, line_pid, line in LOG_LINE.findall(text):
        t = datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()
        if t < after - 0.001 or (pid is not None and line_pid and int(line_pid) != pid):
            continue
        for step, pattern in STEPS[service]:
            if step not in out and re.search(pattern, line):
                out[step] = t
    return out


def one_round(
    python: str,
    extra: list[str],
    standby: bool,
    work: Path,
    settle_s: float,
    services: tuple[str, ...] = SERVICES,
) -> tuple[dict[str, dict[str, float]], list[float]]:
    """Start up, kill each of ``services`` once (after its spare is ready when ``standby``);
    return ({service: {step: s after its kill}}, [gap s between objects before each kill]).
    Raises :class:`benchlib.SubjectExited` if up exits, :class:`benchlib.TimedOut` if what a
    step waits for does not come."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = Path(tempfile.mkdtemp(dir=work))
    # -v for each service: its "imports done" step is logged at debug level. A value that
    # starts with "-" and has no space must be joined to its flag ("--ingest-args=-v"), or
    # argparse takes it for a flag of its own and up exits with "expected one argument".
    argv = [python, "-m", "wastedepth", "up", "--no-tty", "--listen", endpoint,
            "--log-dir", str(log_dir), "--detector-args=--threads 1 -v",
            "--ingest-args=-v", "--fusion-args=-v", *extra]  # fmt: skip
    subjects = Subjects(log_dir)
    # Run from the log folder: a checkout's folder as the working directory would put its
    # wastedepth package before the interpreter's own install.
    up = subjects.start("up", argv, cwd=log_dir, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    watch = Watch(endpoint)
    result: dict[str, dict[str, float]] = {}
    gaps: list[float] = []
    try:
        now = time.time()
        subjects.wait_for(lambda: watch.objects_after(now), 180, "up's first objects")
        for service in SERVICES:
            if service not in services:
                continue
            subjects.sleep(settle_s)  # let the last restart's start-up transients pass
            now = time.time()
            subjects.wait_for(
                lambda now=now: watch.objects_after(now), 30, f"objects before killing {service}"
            )
            log = log_dir / f"{service}.log"
            if standby:
                subjects.wait_for(
                    lambda log=log, service=service: spare_ready(up.pid, service, log),
                    90,
                    f"a ready spare of {service}",
                    period=0.2,
                )
            old = subjects.wait_for(
                lambda service=service: next(
                    (p for p, m in children(up.pid).items() if m == service), None
                ),
                30,
                f"up's {service} process",
            )
            t_kill = time.time()
            gap = watch.gap_before(t_kill)
            if gap is not None:
                gaps.append(gap)
            os.kill(old, signal.SIGKILL)
            try:
                t_objects = subjects.wait_for(
                    lambda t_kill=t_kill: watch.objects_after(t_kill), 60, "objects after the kill"
                )
            except TimedOut:
                t_objects = None  # reported as missing: "objects within 3 s: 0 of 1"
            # The process now serving: the spare that took over (the first started) or anew.
            new = sorted(
                (started_at(p), p) for p, m in children(up.pid, standby).items() if m == service
            )
            new = [p for _, p in new if p != old]
            steps: dict[str, float] = {}
            if new and started_at(new[0]) > t_kill:
                steps["started"] = started_at(new[0])
            text = log.read_text(errors="replace")
            steps.update(log_steps(text, service, t_kill, new[0] if new else None))
            after = steps.get("started", steps.get("take over", t_kill))  # not the dead one's
            for name, series in (("alive", watch.alive), ("output", watch.outputs)):
                t = watch.first(series[service], after)
                if t is not None:
                    steps[name] = t
            if t_objects is not None:
                steps["objects"] = t_objects
            result[service] = {k: v - t_kill for k, v in steps.items()}
    finally:
        watch.close()
        subjects.close(30)
    return result, gaps


def report(
    label: str, rounds: list[dict[str, dict[str, float]]], services: tuple[str, ...] = SERVICES
) -> None:
    print(f"\n{label}: seconds after kill -9, min / median / max over {len(rounds)} rounds")
    for service in services:
        print(f"  {service}")
        for step in ORDER:
            v = [r[service][step] for r in rounds if step in r.get(service, {})]
            if v:
                print(f"    {step:<12} {min(v):6.2f} {float(np.median(v)):6.2f} {max(v):6.2f}"
                      f"   (n={len(v)})")  # fmt: skip
        obj = [r[service].get("objects") for r in rounds if service in r]
        within = sum(1 for v in obj if v is not None and v <= 3.0)
        print(f"    objects within 3 s: {within} of {len(obj)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="fresh up runs (default 5)")
    ap.add_argument("--python", default=sys.executable, help="the interpreter that runs up")
    ap.add_argument("--baseline", metavar="PYTHON", help="alternate rounds with this interpreter")
    ap.add_argument("--cold", action="store_true",
                    help="also rounds of this checkout with up --no-standby")  # fmt: skip
    ap.add_argument("--settle", type=float, default=2.0, help="seconds between kills (default 2)")
    ap.add_argument(
        "--services",
        default=",".join(SERVICES),
        help=f"the services to kill, of {','.join(SERVICES)} (default all)",
    )
    ap.add_argument(
        "--up-flag",
        action="append",
        default=[],
        metavar="FLAG",
        help="a flag for every up run (repeatable; --up-flag=--x when it starts with -)",
    )
    ap.add_argument("-v", "--verbose", action="store_true", help="every kill's steps")
    add_quick(ap)
    args = ap.parse_args()
    if args.quick:
        args.rounds, args.settle, args.services = 1, 0.5, "fusion"
    services = tuple(s for s in SERVICES if s in args.services.split(","))
    # label -> (interpreter, up's extra flags, whether spares are waited for)
    runs = {"this": (args.python, ["--standby-after", "3", *args.up_flag], True)}
    if args.cold:
        runs["this, --no-standby"] = (args.python, ["--no-standby", *args.up_flag], False)
    if args.baseline:
        runs["baseline"] = (args.baseline, list(args.up_flag), False)
    results: dict[str, list] = {k: [] for k in runs}
    gaps: dict[str, list[float]] = {k: [] for k in runs}
    print(load())
    work = Path(tempfile.mkdtemp(prefix="bench-restart-"))
    for i in range(args.rounds):
        order = list(runs.items())
        k = i % len(order)  # each variant first in turn
        for label, (python, extra, standby) in order[k:] + order[:k]:
            r, g = one_round(python, extra, standby, work, args.settle, services)
            results[label].append(r)
            gaps[label] += g
            print(f"round {i + 1} {label}: " + "; ".join(
                f"{s} {r[s].get('objects', float('nan')):.2f} s" for s in SERVICES if s in r
            ) + f"  ({load()})", flush=True)  # fmt: skip
            if args.verbose:
                for s in SERVICES:
                    steps = sorted(r.get(s, {}).items(), key=lambda kv: kv[1])
                    print(f"    {s}: " + ", ".join(f"{k} {v:.2f}" for k, v in steps))
    for label, rounds in results.items():
        python, extra, _ = runs[label]
        report(f"{label} ({python} up {' '.join(extra)})", rounds, services)
    print()
    for label, rounds in results.items():
        gap = float(np.median(gaps[label])) if gaps[label] else float("nan")
        tag = re.sub(r"\W+", "_", label).strip("_")
        for s in services:
            v = [r[s]["objects"] for r in rounds if "objects" in r.get(s, {})]
            result(
                f"restart_{tag}_{s}",
                v,
                "s",
                float(np.median(v)) / gap if v else float("nan"),
                f"kill -9 of {s} -> objects / the gap between objects before the kill "
                f"({gap * 1e3:.0f} ms), medians over {len(rounds)} rounds",
            )
    print(f"\n{load()}\nlogs in {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
