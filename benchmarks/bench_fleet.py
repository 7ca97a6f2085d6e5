"""Benchmark of a fleet on one detector (issue 12). Prints numbers; asserts nothing.

0. In-process: the bundled model's session alone at batch 1, 2, 4 and 8 (ms an image, wall
   and CPU), then ``Detector.detect_batch`` of 8 frames one at a time, in one call of 8 and in
   the session calls ``tune_session_batch`` chose, with the pre / session / post split; all
   interleaved in one run.
1. Robots through one detector: 1, 2, 4, 8 simulated robots at 15 FPS into a detector process,
   batched (``--max-batch 8``, ``--session-batch auto``: the staged detector, ``--sessions``
   calls at once) against unbatched (``--max-batch 1``: one frame at a time, on onnxruntime's
   default threads); ``--detector-args`` go to both, ``--batched-args`` to the batched one.
   Both detectors run for the whole benchmark, each on robots of its own names, and the runs
   alternate between them (``--rounds`` pairs per fleet size), so that both see the same load.
   The frames come from one light feeder process that publishes pre-rendered frames for all
   robots of a run (stamped when sent), not from rendering ingest processes that would take
   the detector's CPU. Per run: detected frames/s, frames not detected (a robot's sequence
   numbers between its first and last detection in the window, less those detected), stamp ->
   detections received p50 / p99 (median / worst robot), and CPU: detector, feeder, this
   process (router + client), in cores and per detected frame.
2. The rest of the pipeline: one robot's simulator ingest (15 FPS camera, 10 Hz LiDAR) and its
   fusion, with a detector for it, CPU each: what 4 robots x 15 FPS take besides the detector.
3. Same-host hop of a 1.5 MB frame (640x480 RGB + z16 depth CameraFrame): publish -> decoded in
   a subscriber through Zenoh shared memory against the network path (a subscriber with shared
   memory off), through one router, interleaved, after a warm-up; median / p99, the ratio, and
   the Python-side copies both paths pay (encode, ``to_bytes``, decode) measured beside them.
4. Fallback switch: a remote detector and an onboard fallback (320x256 model) on one robot;
   the remote is killed (SIGKILL): kill -> first fallback detection; the remote restarted:
   its first detection -> the fallback's last one.

The machine's load average is printed with every number (the CPU is shared). The published
numbers are the ``result`` lines (see ``benchlib``): in-process batching, batched / unbatched
detections/s per fleet size, network / SHM hop. The detectors, services and the feeder are
watched subjects: if one exits, the benchmark stops at once, non-zero, with its last lines.
``--quick``: sections 0, 1 (one robot, one pair of 1 s runs) and 3 (20 hops), unless ``--only``.

    python benchmarks/bench_fleet.py --seconds 6 --rounds 2
    python benchmarks/bench_fleet.py --quick
    python benchmarks/bench_fleet.py --only robots --robots 4,8
    python benchmarks/bench_fleet.py --only robots --robots 8 --batched-args '--sessions 1'
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from benchlib import Subjects, add_quick, load, result, run_main
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.messages import CameraFrame, DetectionsMsg, ServiceStatus

import wastedepth
from wastedepth.simulate import SimRig, Simulator, random_scene
from wastedepth.transport import Rejects, Transport, make_config, open_router

SMALL = Path(wastedepth.__file__).resolve().parent / "models" / "wastedet_320x256.onnx"
FPS = 15.0


def pct(v, q) -> float:
    return float(np.percentile(np.asarray(v, float), q)) if len(v) else float("nan")


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pid: int | None = None) -> float:
    """user + sys CPU seconds of process ``pid`` (all its threads; None: this process)."""
    if pid is None:
        t = os.times()
        return t.user + t.system
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sim_rgbs(n: int) -> list[np.ndarray]:
    return [Simulator(random_scene(990000 + i), SimRig.default()).frame(0).rgb for i in range(n)]


class Bed:
    """A router in this process, a client session, service processes (watched subjects)."""

    def __init__(self, log_dir: Path):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = open_router([self.endpoint])
        self.client = Transport.open(make_config(connect=[self.endpoint], multicast_scouting=False))
        self.subjects = Subjects(log_dir)

    def service(self, name: str, robot: str, *args: str) -> subprocess.Popen:
        cmd = [
            sys.executable,
            "-m",
            f"wastedepth.services.{name}",
            "--connect",
            self.endpoint,
            "--no-multicast-scouting",
            "--robot",
            robot,
            *args,
        ]
        return self.subjects.start(name, cmd)

    def detector(self, robot: str, *args: str) -> subprocess.Popen:
        return self.service("detector", robot, *args)

    def feeder(self, robots: list[str]) -> subprocess.Popen:
        """This file as the light feeder process (see :func:`feed`) for ``robots``."""
        cmd = [sys.executable, __file__, "--feed", ",".join(robots), "--connect", self.endpoint]
        return self.subjects.start("feeder", cmd, stdout=subprocess.PIPE)

    def stop_feeder(self, feeder: subprocess.Popen) -> None:
        """End a feeder (SIGINT: it prints its counts and exits)."""
        self.subjects.release(feeder)
        feeder.send_signal(signal.SIGINT)
        feeder.communicate(timeout=20)

    def close(self) -> None:
        self.subjects.close()
        self.client.close()
        self.router.close()


class Arrivals:
    """(arrival s monotonic, arrival ns wall, Detections) of a key, thread-safe."""

    def __init__(self, t: Transport, key: str):
        self.items, self.lock = [], threading.Lock()
        t.subscribe(key, DetectionsMsg, self._on, Rejects())

    def _on(self, _k, m) -> None:
        with self.lock:
            self.items.append((time.monotonic(), time.time_ns(), m))

    def since(self, t0: float) -> list:
        with self.lock:
            return [x for x in self.items if x[0] >= t0]


def feed(robots: list[str], endpoint: str, fps: float) -> int:
    """The feeder process: robot k publishes pre-rendered frame k % 4 at ``fps``, stamped when
    sent, until SIGINT; then prints {"sent": n, "seconds": s} as JSON."""
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    images = [Image.rgb(x) for x in sim_rgbs(4)]
    with Transport.open(make_config(connect=[endpoint], multicast_scouting=False)) as t:
        pubs = {r: t.publisher(keys.camera_rgb(r)) for r in robots}
        n, t0 = 0, time.monotonic()
        nxt = t0
        while not stop.is_set():
            for k, r in enumerate(robots):
                now = time.time_ns()
                pubs[r].put(
                    CameraFrame(
                        robot=r,
                        frame_id=f"{r}-{n}",
                        seq=n,
                        stamp_ns=now,
                        rgb=images[k % 4],
                        published_ns=now,
                    )
                )
            n += 1
            nxt += 1.0 / fps
            stop.wait(max(0.0, nxt - time.monotonic()))
        print(json.dumps({"sent": n * len(robots), "seconds": time.monotonic() - t0}), flush=True)
    return 0


# ------------------------------------------------------------------------- 0. in process


def in_process(rgbs, rounds: int) -> None:
    from wastedepth.detect import Detector, default_model_path

    det = Detector.load(default_model_path())
    det.warmup(batch=8)
    x = np.zeros((8, 3, *det.input_size), np.float32)
    det.detect_batch((rgbs * 2)[:8])
    frames = (rgbs * 2)[:8]
    sess = {b: [] for b in (1, 2, 4, 8)}
    for _ in range(rounds):
        for b in sess:
            w0, c0 = time.perf_counter(), time.process_time()
            for i in range(0, 8, b):
                det._model.run(x[i : i + b])
            sess[b].append(((time.perf_counter() - w0) / 8e-3, (time.process_time() - c0) / 8e-3))
    print("  session alone, ms an image (8 images a round): batch  wall min/median  CPU min/median")
    for b, v in sess.items():
        w, c = [a for a, _ in v], [c for _, c in v]
        print(f"    {b}: {min(w):6.2f} {pct(w, 50):6.2f}   {min(c):6.2f} {pct(c, 50):6.2f}")
    chosen = det.tune_session_batch(8)
    modes = {
        "one at a time": (1, None),
        "one call of 8": (8, None),
        f"calls of {chosen}": (8, chosen),
    }
    res = {m: [] for m in modes}
    for _ in range(rounds):
        for m, (b, sb) in modes.items():
            det.session_batch = sb
            w0, c0 = time.perf_counter(), time.process_time()
            split = {"pre": 0.0, "infer": 0.0, "post": 0.0}
            for i in range(0, 8, b):
                det.detect_batch(frames[i : i + b])
                for k in split:
                    split[k] += det.last_timing_ms[k] / 8
            res[m].append(
                (8 / (time.perf_counter() - w0), (time.process_time() - c0) / 8e-3, split)
            )
    print("  detect_batch of 8 frames: images/s min/median, CPU ms an image, pre/session/post ms")
    for m, v in res.items():
        ips, cpu = [a for a, _, _ in v], [c for _, c, _ in v]
        sp = {k: pct([x[2][k] for x in v], 50) for k in ("pre", "infer", "post")}
        print(
            f"    {m:>14}: {min(ips):6.1f} {pct(ips, 50):6.1f}  CPU {pct(cpu, 50):5.2f}  "
            f"{sp['pre']:.2f} / {sp['infer']:.2f} / {sp['post']:.2f}"
        )
    base = pct([a for a, _, _ in res["one at a time"]], 50)
    for m in list(modes)[1:]:
        print(
            f"    {m} / one at a time, median images/s: "
            f"{pct([a for a, _, _ in res[m]], 50) / base:.2f}x"
        )
    print(f"  ({load()})")
    best = [a for a, _, _ in res[f"calls of {chosen}"]]
    result(
        "fleet_inprocess_batch",
        best,
        "images/s",
        pct(best, 50) / base,
        f"detect_batch of 8 in the session calls chosen ({chosen}) / one at a time, medians",
    )


# ---------------------------------------------------------------------- 1. robots


def robots_run(bed: Bed, det: subprocess.Popen, names: list[str], arr: Arrivals, seconds, warm):
    """One run: the feeder publishes ``names`` at 15 FPS to ``det``; measured after ``warm`` s
    (and a first detection)."""
    feeder = bed.feeder(names)
    t_start = time.monotonic()
    bed.subjects.wait_for(
        lambda: [x for x in arr.since(t_start) if x[2].robot in names],
        60,
        f"detections of {names}",
    )
    bed.subjects.sleep(warm)
    c0 = (cpu_s(det.pid), cpu_s(feeder.pid), cpu_s())
    t0 = time.monotonic()
    bed.subjects.sleep(seconds)
    t1 = time.monotonic()
    c1 = (cpu_s(det.pid), cpu_s(feeder.pid), cpu_s())
    bed.stop_feeder(feeder)
    got = [x for x in arr.since(t0) if x[0] < t1 and x[2].robot in names]
    missed = 0
    lat = {r: [] for r in names}
    for r in names:
        seqs = sorted(m.seq for _, _, m in got if m.robot == r)
        if seqs:
            missed += (seqs[-1] - seqs[0] + 1) - len(seqs)
        lat[r] = [(w - m.stamp_ns) / 1e6 for _, w, m in got if m.robot == r]
    cores = [(b - a) / (t1 - t0) for a, b in zip(c0, c1, strict=True)]
    bed.subjects.sleep(1.2)  # the detector forgets these robots (detector_state.ACTIVE_S)
    return {
        "fps": len(got) / (t1 - t0),
        "detected": len(got),
        "missed": missed,
        "lat": lat,
        "cores": cores,
        "ms_per_frame": cores[0] * (t1 - t0) / max(len(got), 1) * 1e3,
    }


def robots_section(
    bed: Bed,
    sizes: list[int],
    rounds: int,
    seconds: float,
    warm: float,
    extra: list[str],
    batched_extra: list[str],
) -> None:
    n_max = max(sizes)
    statuses: dict[str, ServiceStatus] = {}
    bed.client.subscribe(
        keys.status("*"), ServiceStatus, lambda _k, m: statuses.update({m.instance: m}), Rejects()
    )
    dets, arrs, names = {}, {}, {}
    for mode, mb, own in (("unbatched", "1", []), ("batched", "8", batched_extra)):
        names[mode] = [f"{mode[0]}{i}" for i in range(n_max)]
        arrs[mode] = Arrivals(bed.client, keys.detections("*", mode))
        dets[mode] = bed.detector(
            ",".join(names[mode]), "--detector-id", mode, "--max-batch", mb, *extra, *own
        )
    print(
        f"{'robots':>6} {'mode':>9} {'det/s':>6} {'missed':>6} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'detector cores':>14} {'ms/frame':>8} {'feeder':>6} {'router':>6}"
    )
    for n in sizes:
        res = {"unbatched": [], "batched": []}
        for k in range(rounds):
            for mode in ("unbatched", "batched") if k % 2 == 0 else ("batched", "unbatched"):
                r = robots_run(bed, dets[mode], names[mode][:n], arrs[mode], seconds, warm)
                res[mode].append(r)
                p50 = np.median([pct(v, 50) for v in r["lat"].values()])
                p99 = max(pct(v, 99) for v in r["lat"].values())
                print(
                    f"{n:>6} {mode:>9} {r['fps']:>6.1f} {r['missed']:>6} {p50:>7.0f} {p99:>7.0f} "
                    f"{r['cores'][0]:>14.2f} {r['ms_per_frame']:>8.1f} {r['cores'][1]:>6.2f} "
                    f"{r['cores'][2]:>6.2f}  {load()}",
                    flush=True,
                )
        pairs = [
            b["fps"] / max(u["fps"], 1e-9)
            for u, b in zip(res["unbatched"], res["batched"], strict=True)
        ]
        med = {m: pct([r["fps"] for r in v], 50) for m, v in res.items()}
        eff = {m: pct([r["ms_per_frame"] for r in v], 50) for m, v in res.items()}
        ratio = med["batched"] / max(med["unbatched"], 1e-9)
        st = statuses.get("detector-batched")
        info = st.info if st else {}
        sb = info.get("session_batch", "?")
        print(
            f"{n:>6} batched/unbatched det/s: median {ratio:.2f}x, "
            f"per pair {', '.join(f'{x:.2f}' for x in pairs)}; detector CPU per frame "
            f"unbatched {eff['unbatched']:.1f} ms, batched {eff['batched']:.1f} ms "
            f"(batched: session calls of {sb}, {info.get('sessions', '?')} at once on "
            f"{info.get('threads', '?')} threads each; flags for both {extra}, batched only "
            f"{batched_extra})",
            flush=True,
        )
        result(
            f"fleet_batched_{n}_robots",
            [r["fps"] for r in res["batched"]],
            "det/s",
            ratio,
            f"{n} robots at 15 FPS, batched / unbatched detector's detections/s, medians",
        )


# ------------------------------------------------------------------- 2. the pipeline's CPU


def pipeline_section(bed: Bed, seconds: float) -> None:
    r = "pipe0"
    arr = Arrivals(bed.client, keys.detections(r, "wastedet"))
    procs = {
        "detector": bed.detector(r, "--detector-id", "wastedet", "--max-batch", "1"),
        "fusion": bed.service("fusion", r),
        "ingest": bed.service("ingest", r, "--scenario", "paper_exp1", "--camera-fps", "15"),
    }
    t_start = time.monotonic()
    bed.subjects.wait_for(lambda: arr.since(t_start), 90, "the pipeline's detections", 0.1)
    bed.subjects.sleep(2.0)
    c0, t0 = {k: cpu_s(p.pid) for k, p in procs.items()}, time.monotonic()
    bed.subjects.sleep(seconds)
    c1, t1 = {k: cpu_s(p.pid) for k, p in procs.items()}, time.monotonic()
    n = len([x for x in arr.since(t0) if x[0] < t1])
    cores = {k: (c1[k] - c0[k]) / (t1 - t0) for k in procs}
    for p in procs.values():
        bed.subjects.release(p)
        p.send_signal(signal.SIGINT)
    for p in procs.values():
        p.wait(20)
    print(
        f"  one robot, {n / (t1 - t0):.1f} detected frames/s: "
        + ", ".join(f"{k} {v:.2f} cores" for k, v in cores.items())
        + f"  ({load()})"
    )
    rest = cores["ingest"] + cores["fusion"]
    det60 = cores["detector"] * 60 / max(n / (t1 - t0), 1e-9)
    print(
        f"  4 robots x 15 FPS besides the detector (4 x ingest + fusion): {4 * rest:.2f} cores "
        f"of 2; the detector at 60 frames/s: {det60:.2f} "
        "cores at this robot's CPU per frame"
    )


# -------------------------------------------------------------------------- 3. SHM hop


def shm_hop(endpoint: str, n: int, warmup: int = 10) -> dict:
    """Publish -> decoded latency of a 1.5 MB CameraFrame to a same-host SHM subscriber and a
    network-path one, interleaved, after ``warmup`` discarded hops each."""
    rng = np.random.default_rng(0)
    rgb = Image.rgb(rng.integers(0, 255, (480, 640, 3), np.uint8))
    depth = Image.depth(rng.integers(0, 6000, (480, 640), np.uint16))
    pub_t = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    shm_sub = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
    no_shm = ["transport/shared_memory/enabled:false"]
    net_sub = Transport.open(make_config(connect=[endpoint], multicast_scouting=False, cfg=no_shm))
    out = {"shm": [], "net": []}
    ev = {"shm": threading.Event(), "net": threading.Event()}
    sent_at = {}

    def on(path):
        def cb(_k, payload: bytes) -> None:
            m = decode(payload, CameraFrame)
            out[path].append((time.perf_counter() - sent_at[m.frame_id]) * 1e3)
            ev[path].set()

        return cb

    shm_sub.subscribe_raw("bench/hop/shm", on("shm"))
    net_sub.subscribe_raw("bench/hop/net", on("net"))
    pubs = {
        "shm": pub_t.publisher("bench/hop/shm", shm=True),
        "net": pub_t.publisher("bench/hop/net"),
    }
    time.sleep(1.0)
    size, lost = 0, 0
    for i in range(warmup + n):
        if i == warmup:
            for v in out.values():
                v.clear()
        for path in ("shm", "net") if i % 2 else ("net", "shm"):
            fid = f"{path}-{i}"
            msg = CameraFrame(
                robot="h", frame_id=fid, seq=i, stamp_ns=1, rgb=rgb, depth=depth, published_ns=1
            )
            ev[path].clear()
            sent_at[fid] = time.perf_counter()
            size = pubs[path].put(msg)
            lost += not ev[path].wait(2.0)
    paths = (dict(shm_sub.paths), dict(net_sub.paths))
    full = pubs["shm"].shm_full
    for t in (pub_t, shm_sub, net_sub):
        t.close()
    # The copies both paths pay in Python, on the same message: encode, to_bytes, decode.
    import zenoh

    payload = encode(msg)
    z = zenoh.ZBytes(payload)
    fixed = {"encode": [], "to_bytes": [], "decode": []}
    for _ in range(50):
        for k, fn in (
            ("encode", lambda: encode(msg)),
            ("to_bytes", z.to_bytes),
            ("decode", lambda: decode(payload, CameraFrame)),
        ):
            t0 = time.perf_counter()
            fn()
            fixed[k].append((time.perf_counter() - t0) * 1e3)
    return {
        "out": out,
        "size": size,
        "paths": paths,
        "lost": lost,
        "shm_full": full,
        "fixed": {k: pct(v, 50) for k, v in fixed.items()},
    }


# ------------------------------------------------------------------------- 4. fallback


def fallback_run(bed: Bed, rounds: int) -> dict:
    r = "fbx"
    remote_d = Arrivals(bed.client, keys.detections(r, "remote"))
    onboard_d = Arrivals(bed.client, keys.detections(r, "onboard"))
    feeder = bed.feeder([r])
    bed.detector(
        r,
        "--detector-id",
        "onboard",
        "--model",
        str(SMALL),
        "--fallback-for",
        "remote",
        "--fallback-after-ms",
        "500",
    )
    takeover, handback = [], []
    sub = bed.subjects
    for _ in range(rounds):
        remote = bed.detector(r, "--detector-id", "remote")
        t_start = time.monotonic()
        sub.wait_for(lambda t=t_start: remote_d.since(t), 90, "the remote's detections", 0.01)
        first_remote = remote_d.since(t_start)[0][0]
        sub.sleep(1.5)
        last_fb = [x[0] for x in onboard_d.since(t_start)]
        handback.append(max(last_fb) - first_remote if last_fb else float("nan"))
        sub.release(remote)  # killed on purpose
        remote.kill()
        remote.wait()
        t_kill = time.monotonic()
        sub.wait_for(lambda t=t_kill: onboard_d.since(t), 30, "the fallback's detections", 0.01)
        takeover.append(onboard_d.since(t_kill)[0][0] - t_kill)
        sub.sleep(0.5)
    bed.stop_feeder(feeder)
    return {"takeover": takeover, "handback": handback}


SECTIONS = ("inprocess", "robots", "pipeline", "shm", "fallback")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="measured seconds per fleet run")
    ap.add_argument("--warm", type=float, default=2.0, help="seconds before measuring")
    ap.add_argument("--robots", default="1,2,4,8")
    ap.add_argument("--rounds", type=int, default=2, help="unbatched/batched pairs per fleet size")
    ap.add_argument("--hops", type=int, default=200)
    ap.add_argument("--inprocess-rounds", type=int, default=8, help="rounds of 8 images")
    ap.add_argument("--fallback-rounds", type=int, default=3)
    ap.add_argument(
        "--detector-args", default="", help="extra flags for both detectors, e.g. '--threads 1'"
    )
    ap.add_argument("--batched-args", default="", help="extra flags for the batched detector only")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"sections of {SECTIONS}")
    ap.add_argument("--feed", help=argparse.SUPPRESS)  # the feeder process: its robots
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    add_quick(ap)
    args = ap.parse_args()
    if args.feed:
        return feed(args.feed.split(","), args.connect, FPS)
    if args.quick:
        args.seconds, args.warm, args.robots, args.rounds = 1.0, 0.5, "1", 1
        args.hops, args.inprocess_rounds, args.fallback_rounds = 20, 2, 1
        if args.only == ",".join(SECTIONS):
            args.only = "inprocess,robots,shm"
    only = set(args.only.split(","))
    import onnxruntime as ort

    print(f"onnxruntime {ort.__version__}, providers {ort.get_available_providers()}; {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        bed = Bed(Path(tmp))
        try:
            if "inprocess" in only:
                print("\n0. in process, the bundled model (dynamic batch), 640x480 frames")
                in_process(sim_rgbs(4), args.inprocess_rounds)
            if "robots" in only:
                print("\n1. robots at 15 FPS through one detector (bundled model, CPU), one feeder")
                sizes = [int(x) for x in args.robots.split(",")]
                robots_section(
                    bed,
                    sizes,
                    args.rounds,
                    args.seconds,
                    args.warm,
                    args.detector_args.split(),
                    args.batched_args.split(),
                )
            if "pipeline" in only:
                print("\n2. the rest of the pipeline, one robot (simulator ingest + fusion)")
                pipeline_section(bed, args.seconds)
            if "shm" in only:
                print("\n3. same-host hop of a 1.5 MB CameraFrame (publish -> decoded), one router")
                h = shm_hop(bed.endpoint, args.hops)
                for path in ("shm", "net"):
                    v = h["out"][path]
                    print(
                        f"  {path}: n={len(v)} min {min(v):.2f} median {pct(v, 50):.2f} "
                        f"p99 {pct(v, 99):.2f} ms"
                    )
                ratio = pct(h["out"]["net"], 50) / pct(h["out"]["shm"], 50)
                floor = min(h["out"]["net"]) / min(h["out"]["shm"])
                fx = h["fixed"]
                print(
                    f"  payload {h['size']} bytes; network/SHM median {ratio:.2f}x "
                    f"(min {floor:.2f}x); lost {h['lost']}, SHM pool full {h['shm_full']}; "
                    f"paths seen {h['paths']}"
                )
                print(
                    f"  paid by both paths in Python (median ms): encode {fx['encode']:.3f}, "
                    f"to_bytes {fx['to_bytes']:.3f}, decode {fx['decode']:.3f}  ({load()})"
                )
                result(
                    "fleet_shm_hop",
                    h["out"]["shm"],
                    "ms",
                    ratio,
                    "same-host hop of a 1.5 MB CameraFrame, network path / shared memory, medians",
                )
            if "fallback" in only:
                print("\n4. fallback switch (remote killed, remote restarted), 15 FPS")
                f = fallback_run(bed, args.fallback_rounds)
                print(
                    "  kill -> first fallback detection: "
                    + ", ".join(f"{x * 1e3:.0f}" for x in f["takeover"])
                    + " ms"
                )
                print(
                    "  remote's first detection -> fallback's last: "
                    + ", ".join(f"{x * 1e3:.0f}" for x in f["handback"])
                    + " ms"
                )
        finally:
            bed.close()
    print(load())
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
