"""Benchmark of the services over Zenoh, all as separate processes. Prints numbers; asserts nothing.

1. Pipeline: sensor stamp -> objects published (fusion's ``latency.total_ms``) and -> objects
   received by a client, median / p99, at the camera's 15 FPS and the LiDAR's 10 Hz with the
   bundled model (or ``--model``); backlog check: the latency of the last third of the run
   against the first third, and the frames the detector skipped (latest frame wins).
2. One hop: a 640x480 RGB + z16 depth frame through the services' transport (message built from
   the arrays, msgpack, validation on receipt, numpy views) against a bare zenoh-python
   publisher / subscriber moving the same payload bytes, interleaved in the same run.
3. Query endpoint: queries/s and latency p99 from ``--query-threads`` client threads while the
   pipeline streams.
4. Query endpoint at a fixed rate (``--query-rate``, 2,000/s by default; open loop: queries are
   sent on schedule whatever the answers do), ``--recompute`` of them (20 %) asking for another
   method and shrink: latency p99 of the answered, and the unanswered counted apart from the
   ``busy`` answers (the bounded recomputing worker refusing at once) and other errors; the
   same rate with no recomputing query as the baseline, in the same run. Latencies run from
   when a query was sent; how late the generator sent them is reported apart. The floor, in
   the same moments: a bare queryable in its own process answering fusion's payload, asked
   every 10th slot beside fusion by the same clients. ``--no-query-process`` (fusion answers
   queries itself) and ``--fusion-flag=--no-query-before`` compare with the earlier paths.

The published numbers are its ``result`` lines (see ``benchlib``): the pipeline's stamp ->
objects published (ratio: p99 / median, its tail), the hop against bare zenoh-python, and with
``--query-rate-only`` the answered queries against the floor's. The services are watched
subjects: if one exits, the benchmark stops at once, non-zero, with its last log lines.
``--quick``: 4 s of pipeline, 1 s of queries, 20 hops (part 4: 1 s at 200/s).

    python benchmarks/bench_services.py --minutes 5
    python benchmarks/bench_services.py --seconds 30      # a short run
    python benchmarks/bench_services.py --query-rate-only --query-seconds 10
    python benchmarks/bench_services.py --quick
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from benchlib import BenchFailed, SubjectExited, Subjects, add_quick, load, result, run_main, tail
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import CameraFrame, ObjectDepthsMsg

from wastedepth.transport import Rejects, Transport, make_config, open_router


def stats(name: str, v, unit: str = "ms") -> str:
    v = np.asarray(v, float)
    if v.size == 0:
        return f"{name}: no samples"
    return (
        f"{name}: n={v.size} min {v.min():.2f} median {np.median(v):.2f} "
        f"p99 {np.percentile(v, 99):.2f} max {v.max():.2f} {unit}"
    )


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_services(endpoint: str, robot: str, args, subjects: Subjects) -> None:
    common = ["--connect", endpoint, "--no-multicast-scouting", "--robot", robot]
    det = ["--model", args.model] if args.model else []
    if args.names:
        det += ["--names", args.names]
    for name, extra in (
        (
            "fusion",
            [
                "--query-ahead",
                str(args.query_ahead),
                "--query-process" if args.query_process else "--no-query-process",
                *args.fusion_flag,
            ],
        ),
        ("detector", det),
        ("ingest", ["--scenario", args.scenario]),
    ):
        subjects.start(name, [sys.executable, "-m", f"wastedepth.services.{name}", *common, *extra])


def hop_benchmark(endpoint: str, n: int, rate_hz: float) -> dict[str, list[float]]:
    """Per-hop latency (ms) of one 640x480 RGB + depth frame: services' transport vs bare zenoh.

    Both start from the numpy arrays and end with numpy views at the receiver: the bare variant
    puts ``rgb.tobytes() + depth.tobytes()`` and views ``to_bytes()``; a third variant puts
    prebuilt bytes (the floor: no serialisation at all). Over the network (``ours``, ``bare``,
    ``floor``) and through shared memory (``ours_shm``: the publisher as ingest declares
    ``camera/frame``; ``bare_shm``: the two arrays copied into a buffer of zenoh-python's SHM
    provider and put), interleaved. Returns the latencies by variant, and ``ours_wire``: the
    publish -> receive part of ``ours``.
    """
    import zenoh

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), np.uint8)
    depth = rng.integers(0, 6000, (480, 640), np.uint16)
    bare_payload = rgb.tobytes() + depth.tobytes()
    tx = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    rx = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    done = threading.Event()
    t_sent = [0]
    lat: dict[str, list[float]] = collections.defaultdict(list)
    current = ["bare"]

    def on_msg(key, msg: CameraFrame) -> None:
        msg.rgb.to_numpy()
        msg.depth.to_numpy()
        lat[current[0]].append((time.perf_counter_ns() - t_sent[0]) / 1e6)
        if current[0] == "ours":
            lat["ours_wire"].append((time.time_ns() - msg.published_ns) / 1e6)
        done.set()

    def on_bare(sample) -> None:
        b = sample.payload.to_bytes()
        np.frombuffer(b, np.uint8, rgb.nbytes).reshape(rgb.shape)
        np.frombuffer(b, np.uint16, offset=rgb.nbytes).reshape(depth.shape)
        lat[current[0]].append((time.perf_counter_ns() - t_sent[0]) / 1e6)
        done.set()

    for k in ("ours", "ours_shm"):
        rx.subscribe(f"bench/hop/{k}", CameraFrame, on_msg, Rejects())
    rx.session.declare_subscriber("bench/hop/bare", on_bare)
    pubs = {k: tx.publisher(f"bench/hop/{k}", shm=k == "ours_shm") for k in ("ours", "ours_shm")}
    bare_pub = tx.session.declare_publisher(
        "bench/hop/bare", congestion_control=zenoh.CongestionControl.DROP, express=True
    )
    provider = zenoh.shm.ShmProvider.default_backend(64 * 1024 * 1024)

    def bare_shm() -> None:
        buf = provider.alloc(len(bare_payload), policy=zenoh.shm.GarbageCollect())
        buf[0 : rgb.nbytes] = rgb.tobytes()
        buf[rgb.nbytes : len(bare_payload)] = depth.tobytes()
        bare_pub.put(zenoh.ZBytes(buf))

    def frame(i: int) -> CameraFrame:
        return CameraFrame(
            robot="bench",
            frame_id=f"b-{i}",
            seq=i,
            stamp_ns=time.time_ns(),
            rgb=Image.rgb(rgb),
            depth=Image.depth(depth),
            published_ns=time.time_ns(),
        )

    send = {
        "ours": lambda i: pubs["ours"].put(frame(i)),
        "bare": lambda i: bare_pub.put(rgb.tobytes() + depth.tobytes()),
        "floor": lambda i: bare_pub.put(bare_payload),
        "ours_shm": lambda i: pubs["ours_shm"].put(frame(i)),
        "bare_shm": lambda i: bare_shm(),
    }
    time.sleep(1.0)
    for i in range(n + 10):
        if i == 10:
            lat.clear()
        for variant, put in send.items():
            current[0] = variant
            done.clear()
            t_sent[0] = time.perf_counter_ns()
            put(i)
            done.wait(1.0)
            time.sleep(1.0 / rate_hz)
    tx.close()
    rx.close()
    return dict(lat)


def print_hop(lat: dict[str, list[float]]) -> None:
    print("\n== 2. one hop, 640x480 RGB + z16 depth (1.5 MB), through the router, interleaved")
    for label, k in (
        ("services' transport (arrays -> message -> msgpack -> validated views)", "ours"),
        ("   of which publish -> receive (published_ns stamp)", "ours_wire"),
        ("bare zenoh-python: put(rgb.tobytes() + depth.tobytes()) -> views", "bare"),
        ("bare zenoh-python, prebuilt bytes (floor)", "floor"),
        ("services' transport, shared memory (as ingest's camera/frame)", "ours_shm"),
        ("bare zenoh-python, shared memory (the arrays copied into an SHM buffer)", "bare_shm"),
    ):
        print(stats(label, lat.get(k, [])))
    med = {k: float(np.median(v)) if v else float("nan") for k, v in lat.items()}
    if lat.get("ours") and lat.get("bare"):
        print(
            f"latency ratio vs bare (median) {med['ours'] / med['bare']:.2f}  "
            f"(p99) {np.percentile(lat['ours'], 99) / np.percentile(lat['bare'], 99):.2f}"
            "   (target <= 1.25)"
        )
        print(f"latency ratio vs floor (median) {med['ours'] / med['floor']:.2f}")
    result(
        "services_hop",
        lat.get("ours", []),
        "ms",
        med.get("ours", float("nan")) / med.get("bare", float("nan")),
        "one hop of a 640x480 RGB + z16 frame, services' transport / bare zenoh-python, medians",
    )
    result(
        "services_hop_shm",
        lat.get("ours_shm", []),
        "ms",
        med.get("ours_shm", float("nan")) / med.get("bare_shm", float("nan")),
        "the same through shared memory (ingest's camera/frame) / bare zenoh-python's SHM, medians",
    )


def query_benchmark(
    endpoint: str, robot: str, seconds: float, threads: int
) -> tuple[list, collections.Counter]:
    """Hammer the query endpoint from ``threads`` threads; latencies of good replies, and the
    failures counted by reason (no reply within 1 s, an error reply with its text, or several)."""
    client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    key = keys.query_objects(robot)
    lat: list[float] = []
    errors: collections.Counter = collections.Counter()
    stop = time.monotonic() + seconds
    lock = threading.Lock()

    def worker():
        mine = []
        while time.monotonic() < stop:
            t0 = time.perf_counter_ns()
            replies = client.get(key, timeout=1.0)
            dt = (time.perf_counter_ns() - t0) / 1e6
            if len(replies) == 1 and replies[0].payload is not None:
                mine.append(dt)
                continue
            if not replies:
                why = f"no reply within 1 s (waited {dt:.0f} ms)"
            elif len(replies) > 1:
                why = f"{len(replies)} replies"
            else:
                why = f"error reply: {replies[0].error}"
            with lock:
                errors[why.split(" (")[0]] += 1
                if errors.total() <= 5:
                    print(f"  query failed: {why}", flush=True)
        with lock:
            lat.extend(mine)

    ts = [threading.Thread(target=worker) for _ in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    client.close()
    return lat, errors


RECOMPUTE = (("median", 0.3), ("average", 0.4), ("centre", 0.2), ("trimmed", 0.4))
# Part 4's floor: a bare queryable in its own process, answering the same payload as fusion
# without any work, asked every FLOOR_EVERY-th query slot beside fusion (same clients, same
# router, same moment): what the transport, Python and the machine's load cost a query.
FLOOR_ROBOT = "bench-floor"
FLOOR_EVERY = 10


def serve_floor(endpoint: str, robot: str) -> None:
    """The floor's queryable (``--_floor``): fusion's plain answer, fetched once, replied to
    every query on ``keys.query_objects(FLOOR_ROBOT)`` through the same :class:`Transport`
    wrapper, until stdin closes or SIGINT."""
    t = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    deadline = time.monotonic() + 30
    replies = []
    while not replies and time.monotonic() < deadline:
        replies = [r for r in t.get(keys.query_objects(robot), timeout=1.0) if r.payload]
    if not replies:
        raise SystemExit("floor: fusion never answered")
    answer = [(keys.query_objects(FLOOR_ROBOT), replies[0].payload, replies[0].encoding)]
    t.queryable(keys.query_objects(FLOOR_ROBOT), lambda req: answer)
    print("ready", flush=True)
    try:
        sys.stdin.read()
    except KeyboardInterrupt:  # the benchmark stops its processes with SIGINT
        pass
    t.close()


def query_rate_benchmark(
    endpoint: str, robot: str, seconds: float, rate: float, recompute: float, seed: int = 0
):
    """Open-loop queries at ``rate``/s for ``seconds``; a ``recompute`` fraction of them ask for
    another method and shrink (a few combinations, as clients with their own preference would;
    each client process draws its own with ``seed``).

    A query's latency runs from when it was sent to its first reply (the clock read first in
    the reply callback); a query the generator sends late (its own CPU, the machine's load) is
    measured from when it was sent, and how late it was is returned apart (``late_ms``), with
    the generator's own CPU time. Returns (latencies ms of ok answers by kind ``plain`` /
    ``recompute``, Counter of outcomes: ok, busy, error, unanswered, ..., lateness ms of each
    query sent)."""
    import zenoh

    client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    key = keys.query_objects(robot)
    lock = threading.Lock()
    lat: dict[str, list[float]] = {"plain": [], "recompute": [], "floor": []}
    outcome: collections.Counter = collections.Counter()
    pending: dict[object, tuple[float, str]] = {}
    rng = np.random.default_rng(seed)

    def start(i: object, selector: str, kind: str) -> None:
        first = [True]

        def on_reply(reply) -> None:
            t = time.perf_counter()
            with lock:
                if not first[0]:
                    outcome["extra_reply"] += 1
                    return
                first[0] = False
                t0, _ = pending.pop(i, (None, kind))
                if t0 is None:  # answered after its timeout was counted
                    outcome["late_reply"] += 1
                elif kind == "floor":
                    if reply.ok is not None:
                        lat[kind].append((t - t0) * 1e3)
                    else:
                        outcome["floor_error"] += 1
                elif reply.ok is not None:
                    outcome["ok"] += 1
                    lat[kind].append((t - t0) * 1e3)
                elif (text := reply.err.payload.to_string()).startswith("busy"):
                    outcome["busy"] += 1
                else:  # by its text: a router's "Timeout" is an unanswered query too
                    outcome[f"error {text[:40]!r}"] += 1

        def on_end() -> None:
            with lock:
                if pending.pop(i, None) is not None:
                    outcome["floor_unanswered" if kind == "floor" else "unanswered"] += 1

        with lock:
            pending[i] = (time.perf_counter(), kind)
        client.session.get(
            selector,
            zenoh.handlers.Callback(on_reply, on_end),
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=1.0,
        )

    floor_key = keys.query_objects(FLOOR_ROBOT)
    n = int(seconds * rate)
    late_ms = np.zeros(n)
    cpu0 = os.times()
    t_start = time.perf_counter()
    for i in range(n):
        due = t_start + i / rate
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        sel, kind = key, "plain"
        if rng.random() < recompute:
            m, sh = RECOMPUTE[rng.integers(len(RECOMPUTE))]
            sel, kind = f"{key}?method={m};shrink={sh}", "recompute"
        late_ms[i] = max(0.0, time.perf_counter() - due) * 1e3
        start(i, sel, kind)
        if i % FLOOR_EVERY == 0:
            start(("floor", i), floor_key, "floor")
    sent_s = time.perf_counter() - t_start
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        with lock:
            if not pending:
                break
        time.sleep(0.05)
    cpu1 = os.times()
    wall = time.perf_counter() - t_start
    with lock:
        outcome["unanswered"] += sum(kind != "floor" for _, kind in pending.values())
        outcome["sent"] = n
        outcome["sent_late_10ms"] = int(np.count_nonzero(late_ms > 10))
        outcome["achieved_rate"] = int(n / sent_s)
        outcome["cpu_ms"] = int((cpu1.user + cpu1.system - cpu0.user - cpu0.system) * 1e3)
        outcome["wall_ms"] = int(wall * 1e3)
        lat = {k: list(v) for k, v in lat.items()}
    client.close()
    return lat, outcome, late_ms.tolist()


def query_rate_procs(endpoint, robot, seconds, rate, recompute, procs: int, subjects: Subjects):
    """:func:`query_rate_benchmark` from ``procs`` client processes at ``rate / procs`` each
    (one Python client cannot send 2,000 queries/s on a loaded 2-core machine); merged. A
    client that fails raises :class:`benchlib.SubjectExited`."""
    import json

    cmd = [sys.executable, __file__, "--_query-worker", endpoint, robot, str(seconds)]
    each = str(rate / procs)
    ps = [
        subjects.start("query-client", [*cmd, each, str(recompute), str(i)], stdout=subprocess.PIPE)
        for i in range(procs)
    ]
    for pr in ps:
        subjects.release(pr)  # they end by themselves; their status is checked below
    lat: dict[str, list[float]] = {"plain": [], "recompute": [], "floor": []}
    outcome: collections.Counter = collections.Counter()
    late: list[float] = []
    rates, walls = [], []
    for pr in ps:
        out, _ = pr.communicate(timeout=seconds + 60)
        if pr.returncode != 0 or not out.strip():
            raise SubjectExited("a query client", pr.returncode, tail(subjects.log_of(pr)))
        got = json.loads(out.decode().strip().splitlines()[-1])
        for k, v in got["lat"].items():
            lat[k] += v
        rates.append(got["outcome"].pop("achieved_rate"))
        walls.append(got["outcome"].pop("wall_ms"))
        outcome.update(got["outcome"])
        late += got["late_ms"]
    outcome["achieved_rate"] = sum(rates)
    outcome["wall_ms"] = max(walls)
    return lat, outcome, late


def print_query_rate(name: str, lat: dict, outcome, late_ms, procs: int) -> None:
    o = dict(outcome)
    late = np.asarray(late_ms, float)
    cpu = o.pop("cpu_ms") / max(1, o.pop("wall_ms"))
    print(
        f"{name}: sent {o.pop('sent')} at {o.pop('achieved_rate')}/s; "
        + ", ".join(f"{k} {v}" for k, v in o.items() if k != "sent_late_10ms")
    )
    print(
        f"  generator: sent late by median {np.median(late):.1f} p99 "
        f"{np.percentile(late, 99):.1f} max {late.max():.1f} ms "
        f"({o['sent_late_10ms']} > 10 ms; not in the latencies), "
        f"its {procs} processes' CPU {cpu:.0%} of a core"
    )
    every = [*lat["plain"], *lat["recompute"]]
    print(
        "  " + stats("latency of answered queries", every) + "   (target p99 <= 20, no unanswered)"
    )
    for kind in ("plain", "recompute"):
        if lat[kind]:
            print("    " + stats(kind, lat[kind]))
    print(
        "  "
        + stats(f"floor (a bare queryable, every {FLOOR_EVERY}th slot, same clients)", lat["floor"])
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=None, help="pipeline run length (default 5)")
    p.add_argument("--seconds", type=float, default=None, help="pipeline run length in seconds")
    p.add_argument("--model", help="detector model (default: the bundled wastedet.onnx)")
    p.add_argument("--names", help="class names for --model")
    p.add_argument("--scenario", default="paper_exp1")
    p.add_argument("--hop-frames", type=int, default=200)
    p.add_argument("--query-seconds", type=float, default=5.0)
    p.add_argument("--query-threads", type=int, default=4)
    p.add_argument(
        "--hop-only", action="store_true", help="only the one-hop benchmark (no model needed)"
    )
    p.add_argument("--query-rate", type=float, default=2000.0, help="queries/s of part 4")
    p.add_argument("--recompute", type=float, default=0.2, help="recomputing fraction of part 4")
    p.add_argument(
        "--query-rate-only",
        action="store_true",
        help="only part 4 (the pipeline streams meanwhile), for --query-seconds",
    )
    p.add_argument("--query-procs", type=int, default=4, help="client processes of part 4")
    p.add_argument(
        "--query-ahead",
        type=int,
        default=4,
        help="fusion's --query-ahead (0: recompute only when asked, to compare)",
    )
    p.add_argument(
        "--query-process",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fusion's --query-process (default) or --no-query-process, to compare",
    )
    p.add_argument(
        "--fusion-flag",
        action="append",
        default=[],
        metavar="FLAG",
        help="a flag passed on to fusion (repeatable), e.g. --fusion-flag=--no-query-before",
    )
    p.add_argument("--_query-worker", nargs=6, help=argparse.SUPPRESS)
    p.add_argument("--_floor", nargs=2, help=argparse.SUPPRESS)
    add_quick(p)
    args = p.parse_args()
    if args.quick:
        args.seconds, args.hop_frames, args.query_seconds = 4.0, 20, 1.0
        args.query_rate, args.query_procs = 200.0, 1
    if args._query_worker:
        import json

        ep, robot, secs, rate, frac, seed = args._query_worker
        lat, outcome, late = query_rate_benchmark(
            ep, robot, float(secs), float(rate), float(frac), int(seed)
        )
        print(json.dumps({"lat": lat, "outcome": dict(outcome), "late_ms": late}))
        return 0
    if args._floor:
        serve_floor(*args._floor)
        return 0
    if args.hop_only:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = open_router([endpoint])
        try:
            print_hop(hop_benchmark(endpoint, args.hop_frames, 30.0))
            print(load())
        finally:
            router.close()
        return 0
    run_s = args.seconds if args.seconds is not None else 60 * (args.minutes or 5)

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    log_dir = Path(tempfile.mkdtemp(prefix="bench-services-"))
    robot = "bench"
    print(f"router {endpoint}; logs in {log_dir}; {os.cpu_count()} CPUs; {load()}", flush=True)
    subjects = Subjects(log_dir)
    start_services(endpoint, robot, args, subjects)
    client = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    got: list[tuple[float, float, float]] = []  # (mono, total_ms, received_ms)

    def on_objects(key, msg: ObjectDepthsMsg) -> None:
        if not msg.stale:
            got.append(
                (time.monotonic(), msg.latency.total_ms, (time.time_ns() - msg.stamp_ns) / 1e6)
            )

    client.subscribe(keys.objects(robot), ObjectDepthsMsg, on_objects, Rejects())
    try:
        subjects.wait_for(lambda: got, 120, "the pipeline's first objects", period=0.2)
        got.clear()
        if args.query_rate_only:
            floor = subjects.start(
                "floor",
                [sys.executable, __file__, "--_floor", endpoint, robot],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
            )
            if floor.stdout.readline().strip() != b"ready":
                subjects.wait_for(lambda: False, 10, "the floor's exit after no 'ready'")
            floor_lat, answered = [], []
            for name, frac in (
                ("baseline, no recomputing", 0.0),
                (f"{args.recompute:.0%} recomputing", args.recompute),
            ):
                lat, outcome, late = query_rate_procs(
                    endpoint,
                    robot,
                    args.query_seconds,
                    args.query_rate,
                    frac,
                    args.query_procs,
                    subjects,
                )
                subjects.check()
                floor_lat += lat["floor"]
                answered = [*lat["plain"], *lat["recompute"]]
                print_query_rate(
                    f"== 4. query endpoint at {args.query_rate:.0f}/s, {name}",
                    lat,
                    outcome,
                    late,
                    args.query_procs,
                )
                print(f"  load average {os.getloadavg()[0]:.1f}", flush=True)
            status_raw: dict = {}
            client.subscribe_raw(keys.status(robot), lambda k, pl: status_raw.__setitem__(k, pl))
            time.sleep(1.5)
            from wastedepth.schemas.messages import ServiceStatus

            for _k, pl in sorted(status_raw.items()):
                st = decode(pl, ServiceStatus)
                if st.service == "fusion":
                    c = {
                        k: st.counters.get(k, 0)
                        for k in (
                            "queries",
                            "queries_busy",
                            "recompute_cached",
                            "recompute_joined",
                            "recompute_queued",
                            "precomputed",
                            "precompute_skipped",
                            "recompute_before",
                            "recompute_forwarded",
                            "query_process_restarts",
                        )
                    }
                    qp = " ".join(
                        ["--query-process" if args.query_process else "--no-query-process"]
                        + args.fusion_flag
                    )
                    print(
                        f"  fusion (--query-ahead {args.query_ahead} {qp}): {c}, "
                        f"rejected {st.rejected}"
                    )
            result(
                "services_query_rate",
                answered,
                "ms",
                float(np.median(answered) / np.median(floor_lat)) if answered else float("nan"),
                f"answered queries at {args.query_rate:.0f}/s, {args.recompute:.0%} recomputing "
                "/ a bare queryable asked beside them, medians",
            )
            return 0
        print(f"pipeline streaming; measuring for {run_s:.0f} s", flush=True)
        start = time.monotonic()
        # Half-way through, the query endpoint is hammered while the pipeline streams.
        subjects.sleep(max(0.0, run_s / 2 - args.query_seconds / 2))
        q_lat, q_err = query_benchmark(endpoint, robot, args.query_seconds, args.query_threads)
        subjects.sleep(max(0.0, start + run_s - time.monotonic()))
        samples = list(got)
        status_raw: dict = {}
        client.subscribe_raw(keys.status(robot), lambda k, pl: status_raw.__setitem__(k, pl))
        subjects.sleep(1.5)
        hop = hop_benchmark(endpoint, args.hop_frames, 30.0)
        subjects.check()
    finally:
        client.close()
        subjects.close(10)
        router.close()

    total = [s[1] for s in samples]
    recv = [s[2] for s in samples]
    t_end = samples[-1][0] if samples else 0
    third = (t_end - start) / 3
    first = [s[1] for s in samples if s[0] - start < third]
    last = [s[1] for s in samples if s[0] - start >= 2 * third]
    print("\n== 1. pipeline (all services separate processes; camera 15 FPS, LiDAR 10 Hz)")
    print(f"objects published: {len(samples)} in {run_s:.0f} s = {len(samples) / run_s:.1f}/s")
    print(stats("sensor stamp -> objects published", total) + "   (target median <= 40, p99 <= 80)")
    print(stats("sensor stamp -> objects at a client", recv))
    if first and last:
        print(
            f"backlog: median first third {np.median(first):.2f} ms, last third "
            f"{np.median(last):.2f} ms (growth {np.median(last) - np.median(first):+.2f} ms)"
        )
    from wastedepth.schemas.messages import ServiceStatus

    for _key, pl in sorted(status_raw.items()):
        s = decode(pl, ServiceStatus)
        lat = ", ".join(f"{n} {v.median_ms:.1f}/{v.p99_ms:.1f}" for n, v in s.latencies_ms.items())
        print(
            f"  {s.instance}: dropped {dict(s.dropped) or '{}'} rejected {dict(s.rejected) or '{}'}"
            f"  latency median/p99 ms: {lat}"
        )
    print_hop(hop)
    print(
        f"\n== 3. query endpoint while streaming ({args.query_threads} client threads, "
        f"{args.query_seconds:.0f} s)"
    )
    print(
        f"throughput {len(q_lat) / args.query_seconds:.0f} queries/s, "
        f"failed {q_err.total()} {dict(q_err) or ''}"
        "   (target >= 1000)"
    )
    print(stats("query latency", q_lat) + "   (target p99 <= 10)")
    print()
    if not total:
        raise BenchFailed(f"no objects while measuring (logs in {log_dir})")
    result(
        "services_stamp_to_objects",
        total,
        "ms",
        float(np.percentile(total, 99) / np.median(total)),
        "sensor stamp -> objects published, p99 / median (the tail); targets median 40, p99 80",
    )
    print(load())
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
