"""The latency tail of stamp -> objects: fusion's scan wait rule against the former one, at once.

Two simulated robots stream side by side through one router (camera 15 FPS, LiDAR 10 Hz, each
its own ingest, detector and fusion, all separate processes): one fusion runs with the default
``--scan-gain`` (a frame waits only for a scan nearer by over half a period), the baseline with
``--scan-gain 0`` (the former rule: any nearer scan is waited for). Both see the same machine
at the same moments, so their ratio means something on a loaded one. Prints, for each, stamp ->
objects published (fusion's ``latency.total_ms``) and the share of frames fused with LiDAR.
``--busy`` adds a process spinning on one core (the issue's "under load").

The ``result`` line (see ``benchlib``): stamp -> objects of the default, ratio its p99 / the
baseline's p99. ``--quick``: 6 s.

    python benchmarks/bench_tail.py --seconds 60
    python benchmarks/bench_tail.py --seconds 60 --busy
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from bench_services import free_port, start_services, stats
from benchlib import BenchFailed, Subjects, add_quick, load, result, run_main
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ObjectDepthsMsg

from wastedepth.transport import Rejects, Transport, make_config, open_router

RUNS = {"default": [], "gain0": ["--scan-gain=0"]}  # robot name -> fusion flags


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="measuring time")
    p.add_argument("--scenario", default="paper_exp1")
    p.add_argument("--busy", action="store_true", help="spin one core meanwhile")
    add_quick(p)
    args = p.parse_args()
    if args.quick:
        args.seconds = 6.0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    log_dir = Path(tempfile.mkdtemp(prefix="bench-tail-"))
    got: dict[str, list[tuple[float, bool]]] = {r: [] for r in RUNS}
    print(f"router {endpoint}; logs in {log_dir}; {load()}", flush=True)
    with Subjects(log_dir) as subjects:
        for robot, flags in RUNS.items():
            ns = argparse.Namespace(
                model=None,
                names=None,
                scenario=args.scenario,
                query_ahead=4,
                query_process=True,
                fusion_flag=flags,
            )
            start_services(endpoint, robot, ns, subjects)
        client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))

        def on_objects(key, msg: ObjectDepthsMsg) -> None:
            if not msg.stale and msg.robot in got:
                got[msg.robot].append((msg.latency.total_ms, msg.lidar))

        try:
            client.subscribe(keys.objects("*"), ObjectDepthsMsg, on_objects, Rejects())
            subjects.wait_for(lambda: all(got.values()), 180, "both robots' objects", 0.2)
            subjects.sleep(2.0)  # past start-up
            for v in got.values():
                v.clear()
            if args.busy:  # ended with the other subjects
                subjects.start("busy", [sys.executable, "-c", "while 1: pass"])
            load_before = load()
            subjects.sleep(args.seconds)
            samples = {r: list(v) for r, v in got.items()}
        finally:
            client.close()
    router.close()
    busy = " with one core spinning" if args.busy else ""
    print(f"measured {args.seconds:.0f} s{busy}; {load_before} at the start, {load()} at the end")
    for robot, s in samples.items():
        if not s:
            raise BenchFailed(f"no objects from robot {robot} (logs in {log_dir})")
        lat = [t for t, _ in s]
        lidar = np.mean([x for _, x in s])
        p90, p95 = np.percentile(lat, [90, 95])
        print(f"{stats(f'{robot} {RUNS[robot]}: stamp -> objects', lat)}  LiDAR in {lidar:.1%}")
        print(f"    p90 {p90:.2f} p95 {p95:.2f} ms")
    new, base = ([t for t, _ in samples[r]] for r in RUNS)
    result(
        "tail_stamp_to_objects",
        new,
        "ms",
        float(np.percentile(new, 99) / np.percentile(base, 99)),
        "stamp -> objects, default --scan-gain / --scan-gain 0 beside it, p99s",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
