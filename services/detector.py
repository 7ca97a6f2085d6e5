"""The detector service: camera RGB in, Detections out, latest frame per robot wins.

Subscribes ``wastedepth/<robot>/camera/rgb`` (``--robot '*'`` serves every robot, ``r1,r2`` a
list), keeps the newest frame of each robot only (older unread frames are overwritten and
counted as ``frame_overwritten`` drops), runs the ONNX detector runtime on batches of robots'
frames (``--max-batch``, ``--max-wait-ms``; robots served in turn when there are more than a
batch holds, see :mod:`detector_state`) of ``--session-batch`` frames a session call (by
default the size that runs fastest an image, timed at start-up), and publishes each frame's
``wastedepth/<frame's robot>/detections/<detector_id>`` tagged with the frame's id, sequence and
stamp and the model id. Several detectors with different ids may run at once; each can be
stopped or replaced without touching the other services.

Batched (``--max-batch`` above 1), the detector runs in stages on threads of their own
(:mod:`wastedepth.detect.stages`): gathering and pre-processing the next session call's frames,
``--sessions`` session calls at once (by default for a fleet one per core, each on one intra-op
thread; for one robot one call on every core), and decoding and publishing the last ones, in the
order they were gathered. ``--max-batch 1`` detects one frame at a time on one thread (gather,
session, publish in turn).

Replicas (``--replicas``): several processes with one detector id share the robots by
rendezvous hashing over their liveliness tokens (``wastedepth/_replicas/<id>/<zenoh id>``);
when one joins or leaves, the robots it wins or held move as soon as its token's event
arrives. Onboard fallback (``--fallback-for IDS``): a detector on the robot that detects a
robot's frames only while none of those (remote) detectors delivered that robot's detections
for ``--fallback-after-ms``; fusion prefers the remote one (``--detectors remote,onboard``).

A received frame costs at most what ``--limit`` allows (``schemas/limits.py``: its payload size
checked before it is copied, its image size before it is decoded; a JPEG whose header is not
the announced size is refused, never decoded), and every refusal is counted in the status.

    python -m wastedepth.services.detector --connect tcp/127.0.0.1:7447 --robot r1 \
        --model wastedepth/models/wastedet.onnx --detector-id wastedet
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import time
from collections import deque

from wastedepth.schemas import keys
from wastedepth.schemas.convert import detections_to_msg
from wastedepth.schemas.messages import CameraFrame, DetectionsMsg
from wastedepth.services.common import (
    ServiceRuntime,
    add_limit_arguments,
    add_service_arguments,
    limits_from_args,
    open_transport,
    run_main,
)
from wastedepth.services.detector_state import BatchGatherer, FallbackGate, ReplicaSet

from wastedepth.detect.classmap import ClassMap
from wastedepth.detect.stages import StagedBatches
from wastedepth.errors import ConfigError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-detector", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_model_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """The model and its classes (``up`` forwards these to its detector)."""
    return [
        p.add_argument("--model", help="ONNX model (default: the bundled wastedet.onnx)"),
        p.add_argument("--names", help="class names file or comma-separated list"),
        p.add_argument(
            "--class-map",
            metavar="MAP",
            help="report the model's classes as others and drop the rest, e.g. "
            "'bottle=plastic,cup=carton,wine glass=glass' (a COCO model on real images)",
        ),
    ]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, instance_default="detector-<id>")
    add_model_arguments(p)
    p.add_argument("--family", default="auto", help="model family (default: auto)")
    p.add_argument("--conf", type=float, default=0.25, help="confidence threshold (default 0.25)")
    p.add_argument("--detector-id", help="id in the detections key (default: the model file stem)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads")
    p.add_argument(
        "--delay-frames",
        type=int,
        default=0,
        metavar="N",
        help="(testing) hold each result until N more frames were processed, "
        "as a slow remote link would",
    )
    p.add_argument(
        "--max-batch",
        type=int,
        default=8,
        metavar="N",
        help="most robots' frames per session call (default 8; 1 = one frame at a time, no stages)",
    )
    p.add_argument(
        "--session-batch",
        default="auto",
        metavar="N|auto",
        help="most frames of a batch per session call of a dynamic-batch model (default auto: "
        "the fastest an image, timed at start-up; on a CPU often fewer than --max-batch)",
    )
    p.add_argument(
        "--sessions",
        default="auto",
        metavar="N|auto",
        help="session calls at once in the batched detector (default auto: for one robot 1 on "
        "every core; for a fleet on a CPU one per core, each on --threads intra-op threads, "
        "default 1, and on a GPU 2); --max-batch 1 runs one call at a time on --threads threads",
    )
    p.add_argument(
        "--max-wait-ms",
        type=float,
        default=10.0,
        metavar="MS",
        help="longest a frame waits for the other robots' frames to join its batch (default 10)",
    )
    p.add_argument(
        "--replicas",
        action="store_true",
        help="share the robots with the other processes of this detector id that have it too "
        "(rendezvous hashing over their liveliness tokens)",
    )
    p.add_argument(
        "--fallback-for",
        metavar="IDS",
        help="onboard fallback: detect a robot's frames only while these detector ids "
        "(comma-separated, or *: any other) have not delivered its detections",
    )
    p.add_argument(
        "--fallback-after-ms",
        type=float,
        default=500.0,
        metavar="MS",
        help="with --fallback-for: how long without remote detections before detecting "
        "(default 500)",
    )
    add_limit_arguments(p)


def robots_of(value: str) -> list[str]:
    """``--robot``: ``*``, one name or a comma-separated list of names (checked)."""
    if value == keys.ANY:
        return [keys.ANY]
    names = [r.strip() for r in value.split(",")]
    for r in names:
        keys.check_name(r, "robot")
    return names


def _names(value: str | None):
    if value and "," in value:
        return [n.strip() for n in value.split(",")]
    return value


def check_arguments(args: argparse.Namespace) -> None:
    """The start-up checks of the detector's flags that need no model (``up`` runs them before
    starting anything)."""
    if not (math.isfinite(args.conf) and 0 <= args.conf <= 1):
        raise ConfigError(f"--conf: expected a confidence in [0, 1], got {args.conf}")
    if args.threads is not None and args.threads < 1:
        raise ConfigError(f"--threads: expected at least 1, got {args.threads}")
    if args.detector_id is not None:
        keys.check_name(args.detector_id, "detector id")
    if args.class_map is not None:
        ClassMap.parse(args.class_map)
    robots_of(args.robot)
    if args.max_batch < 1:
        raise ConfigError(f"--max-batch: expected at least 1, got {args.max_batch}")
    if args.session_batch != "auto" and not (
        args.session_batch.isdigit() and int(args.session_batch) >= 1
    ):
        raise ConfigError(f"--session-batch: expected auto or at least 1, got {args.session_batch}")
    if args.sessions != "auto" and not (args.sessions.isdigit() and int(args.sessions) >= 1):
        raise ConfigError(f"--sessions: expected auto or at least 1, got {args.sessions}")
    if not (math.isfinite(args.max_wait_ms) and 0 <= args.max_wait_ms <= 1000):
        raise ConfigError(f"--max-wait-ms: expected 0-1000 ms, got {args.max_wait_ms}")
    if not (math.isfinite(args.fallback_after_ms) and 0 < args.fallback_after_ms <= 60_000):
        raise ConfigError(f"--fallback-after-ms: expected 0-60000 ms, got {args.fallback_after_ms}")
    if args.fallback_for is not None:
        for d in args.fallback_for.split(","):
            keys.check_name(d.strip(), "--fallback-for detector id", wildcard=True)
        if args.replicas:
            raise ConfigError("--fallback-for and --replicas: an onboard fallback has no replicas")
    limits_from_args(args)


def load_detector(args: argparse.Namespace, threads: int | None = None):
    """The detector the flags ask for (a missing or wrong model, names file or class map
    raises here, with one line): ``up`` loads it once to check before anything starts."""
    from wastedepth.detect import Detector, default_model_path

    return Detector.load(
        args.model or default_model_path(),
        family=args.family,
        names=_names(args.names),
        conf_threshold=args.conf,
        intra_op_threads=threads or args.threads,
        class_map=args.class_map,
    )


def one_robot(robots: list[str]) -> bool:
    """Whether ``--robot`` names a single robot (not ``*`` nor a list): its frames come one at
    a time, so there is never a second frame to detect beside the one in the session."""
    return robots != [keys.ANY] and len(robots) == 1


def session_threads(args: argparse.Namespace, robots: list[str]) -> int | None:
    """The intra-op threads of each session: ``--threads``; else, in the batched detector of a
    fleet, 1 (see :func:`session_count`), and onnxruntime's own choice (every core) for the
    serial detector and for one robot, whose one frame at a time is detected soonest on every
    core (13.6-15.0 ms median inference against 17.8-18.6 ms on one thread of two sessions, one
    robot at 15 FPS, bench_services part 1)."""
    if args.threads is not None:
        return args.threads
    fleet = args.max_batch > 1 and not (one_robot(robots) and args.sessions == "auto")
    return 1 if fleet else None


def session_count(args: argparse.Namespace, provider: str, robots: list[str]) -> int:
    """How many session calls the batched detector runs at once (``--sessions``): on the CPU
    provider by default as many as the cores hold calls of ``--threads`` (default 1) intra-op
    threads, since on this 2-core machine two calls of one thread each detect more images a
    second than one call of two threads (that pays for its threads' waiting on each other,
    14.2 against 9.9 ms CPU an image); on a GPU provider 2 (one call's copies overlap the
    other's compute); for one robot 1 (:func:`session_threads`)."""
    if args.sessions != "auto":
        return int(args.sessions)
    if one_robot(robots):
        return 1
    if provider != "CPUExecutionProvider":
        return 2
    return max(1, len(os.sched_getaffinity(0)) // (args.threads or 1))


def _info(args, det, model_path, detector_id: str, threads, sessions: int) -> dict[str, str]:
    """What the status says of this detector: its model, provider, batching and threads."""
    return dict(
        detector_id=detector_id,
        provider=det.provider,
        family=det.family,
        model=str(model_path),
        batching=det.batching,
        max_batch=str(args.max_batch),
        session_batch=str(det.batch_size or min(det.session_batch or 1 << 30, args.max_batch)),
        input_size=f"{det.input_size[1]}x{det.input_size[0]}",
        threads=str(threads or "auto"),
        sessions=str(sessions),
    )


def run(args: argparse.Namespace) -> int:
    from wastedepth.detect import default_model_path

    check_arguments(args)
    limits = limits_from_args(args)
    robots = robots_of(args.robot)
    staged = args.max_batch > 1
    threads = session_threads(args, robots)
    det = load_detector(args, threads=threads)
    sessions = session_count(args, det.provider, robots) if staged else 1
    model_path = args.model or default_model_path()
    # One robot's frames come one at a time: its calls are of one frame, so neither a warm-up
    # at --max-batch nor timing the call sizes (1.45 s of CPU at start-up together) is needed.
    most = args.max_batch if not one_robot(robots) else 1
    det.warmup(batch=most)
    if args.session_batch == "auto":
        det.tune_session_batch(most)
    elif det.batch_size is None:
        det.session_batch = int(args.session_batch)
    if args.standby:  # a spare keeps its session, not the warm-up's activations (27 MB)
        det.release_memory()
    detector_id = args.detector_id or re.sub(r"[^A-Za-z0-9_.\-]", "_", det.model_id.split("@")[0])
    keys.check_name(detector_id, "detector id")
    instance = f"detector-{detector_id}" if args.instance == "detector-<id>" else args.instance

    with open_transport(args, logging.getLogger("wastedepth.detector")) as t:
        rt = ServiceRuntime(
            t,
            service="detector",
            robot=robots[0] if len(robots) == 1 else keys.ANY,
            instance=instance,
            status_period_s=args.status_period,
            limits=limits,
            heartbeat=args.heartbeat,
        )
        rt.model_id = det.model_id
        rt.info.update(_info(args, det, model_path, detector_id, threads, sessions))
        replicas = ReplicaSet(t.zid) if args.replicas else None
        gatherer = BatchGatherer(accept=None if replicas is None else replicas.owns)
        if replicas is not None:
            _join_replicas(t, rt, replicas, gatherer, detector_id)
        gates = None
        if args.fallback_for is not None:
            gates = _watch_remote(t, rt, robots, detector_id, args)
        for r in robots:
            t.subscribe_latest(keys.camera_rgb(r), CameraFrame, rt.rejects, slot=gatherer)
        rt.extra_dropped = lambda: {"frame_overwritten": gatherer.overwritten}
        rt.extra_counters = lambda: {"not_mine": gatherer.not_mine}
        deliver = _Deliver(t, rt, det.model_id, detector_id, args.delay_frames)
        rt.start()
        if replicas is not None:  # ready: the others may hand this replica its robots now
            t.alive_token(keys.detector_replica(detector_id, replicas.me))

        def gather(n: int) -> list[tuple]:
            rt.beat()  # each round of gathering, idle ones too (at most 0.2 s apart)
            items = gatherer.take_batch(n, args.max_wait_ms / 1e3, timeout=0.2)
            frames = _usable(rt, items, gates, replicas)
            rt.info["robots"] = ",".join(gatherer.active())
            if frames:
                rt.count("batches")
                rt.count("batched_frames", len(frames))
            return frames

        try:
            if not staged:
                _serve_serially(rt, det, gather, deliver)
            else:
                rt.info["stages"] = "gather+prepare | session | finish+publish"

                def source(n: int) -> list[tuple]:
                    return [((item, frame), rgb) for item, frame, rgb in gather(n)]

                StagedBatches(det, source, deliver, rt.stop, args.max_batch, sessions).run()
        finally:
            rt.shutdown()
    return 0


def _serve_serially(rt: ServiceRuntime, det, gather, deliver: _Deliver) -> None:
    """One frame at a time (``--max-batch 1``): gather, detect, publish, in turn, on this
    thread; the batched detector runs the same steps overlapped (:class:`StagedBatches`)."""
    while not rt.stop.is_set():
        frames = gather(1)
        if frames:
            dets = det.detect_batch([rgb for _item, _frame, rgb in frames])
            deliver([(item, frame) for item, frame, _rgb in frames], dets, det.last_timing_ms)


class _Deliver:
    """Publish each detected frame's ``Detections`` on its robot's key, as soon as its session
    call's results are decoded (after ``delay`` more frames, ``--delay-frames``), so a big batch
    adds no latency to its first frames. Called from one thread at a time."""

    def __init__(self, t, rt: ServiceRuntime, model_id: str, detector_id: str, delay: int):
        self.t, self.rt, self.delay = t, rt, delay
        self.model_id, self.detector_id = model_id, detector_id
        self.pubs: dict[str, object] = {}
        self.held: deque[DetectionsMsg] = deque()

    def __call__(self, tags: list[tuple], dets: list, timing_ms: dict[str, float]) -> None:
        """``tags``: (sample, CameraFrame) per frame; ``dets`` their detections; ``timing_ms``
        their session call's {"pre", "infer", "post"} ms (the detector's time on them)."""
        det_ms = sum(timing_ms.values())
        self.rt.latency("inference", det_ms)
        for (item, frame), d in zip(tags, dets, strict=True):
            self.held.append(
                detections_to_msg(
                    frame,
                    d,
                    detector_id=self.detector_id,
                    model_id=self.model_id,
                    inference_ms=det_ms,
                    received_ns=item.received_ns,
                )
            )
        while len(self.held) > self.delay:
            self._publish(self.held.popleft())

    def _publish(self, msg: DetectionsMsg) -> None:
        now = time.time_ns()
        msg = msg.model_copy(update={"published_ns": now})
        pub = self.pubs.get(msg.robot)
        if pub is None:
            pub = self.pubs[msg.robot] = self.t.publisher(
                keys.detections(msg.robot, self.detector_id)
            )
        pub.put(msg)
        self.rt.tick("published")
        self.rt.count("published")
        self.rt.latency("stamp_to_publish", (now - msg.stamp_ns) / 1e6)


def _usable(rt: ServiceRuntime, items: list, gates, replicas) -> list[tuple]:
    """The batch's samples that are to be detected, as (sample, frame, (H, W, 3) uint8 RGB);
    the others refused or counted by reason (key mismatch, no RGB, a bad image; a robot whose
    remote detector delivers, for a fallback; a robot handed to another replica meanwhile)."""
    out = []
    now = time.monotonic()
    for item in items:
        frame = item.value
        robot = keys.robot_of(item.key)
        if robot != frame.robot:
            rt.rejects.count("key_mismatch", f"{item.key}: robot {frame.robot!r}")
            continue
        if frame.rgb is None:
            rt.drop("no_rgb")
            continue
        if gates is not None and not gates.gate(robot, now).active(now):
            rt.count("standby_frames")
            continue
        if replicas is not None and not replicas.owns(robot):
            rt.count("handed_over")
            continue
        try:
            rgb = frame.rgb.to_numpy()
        except ValueError as e:
            rt.rejects.count("image", f"{item.key}: {e}")
            continue
        rt.tick("frames")
        out.append((item, frame, rgb))
    if gates is not None:
        states = sorted(
            (r, "active" if g.active(now) else "standby") for r, g in list(gates.items())
        )
        rt.info["fallback"] = ",".join(f"{r}={state}" for r, state in states)
    return out


def _join_replicas(t, rt: ServiceRuntime, replicas: ReplicaSet, gatherer, detector_id) -> None:
    """Follow the replicas' tokens (those alive now read at once): on each change of the member
    set, frames waiting for robots now another replica's are let go. This replica's own token is
    declared later, once it takes frames, so that no robot is handed to it before it can serve
    it."""

    def on_token(key: str, alive: bool) -> None:
        if replicas.update(keys.last_chunk(key), alive):
            released = gatherer.release()
            rt.count("handovers")
            rt.info["replicas"] = str(len(replicas.members()))
            rt.log.info(
                "replicas now %d (%s %s), %d waiting frames let go",
                len(replicas.members()),
                keys.last_chunk(key),
                "joined" if alive else "left",
                released,
            )

    t.on_alive(keys.detector_replica(detector_id), on_token)
    for key in t.alive_keys(keys.detector_replica(detector_id)):  # before the first frame
        replicas.update(keys.last_chunk(key), True)
    rt.info.update(replica=replicas.me, replicas=str(len(replicas.members())))


class _Gates(dict):
    """robot -> :class:`FallbackGate`, created on the robot's first frame."""

    def __init__(self, after_s: float):
        super().__init__()
        self.after_s = after_s

    def gate(self, robot: str, now: float) -> FallbackGate:
        g = self.get(robot)
        return g if g is not None else self.setdefault(robot, FallbackGate(self.after_s, now))


def _watch_remote(t, rt: ServiceRuntime, robots: list[str], detector_id: str, args) -> _Gates:
    """Follow the remote detectors' detections of ``robots`` into per-robot fallback gates."""
    gates = _Gates(args.fallback_after_ms / 1e3)
    now = time.monotonic()
    for r in robots:
        if r != keys.ANY:
            gates[r] = FallbackGate(gates.after_s, now)
    wanted = None if args.fallback_for.strip() == keys.ANY else set(args.fallback_for.split(","))

    def on_detections(key: str, msg: DetectionsMsg) -> None:
        d = keys.last_chunk(key)
        if d == detector_id or (wanted is not None and d not in wanted):
            return
        robot = keys.robot_of(key)
        if msg.robot != robot or msg.detector_id != d:
            rt.rejects.count("key_mismatch", f"{key}: robot {msg.robot!r}")
            return
        now = time.monotonic()
        gates.gate(robot, now).remote_delivered(now)

    for r in robots:
        t.subscribe(keys.detections(r), DetectionsMsg, on_detections, rt.rejects)
    rt.info["fallback_for"] = args.fallback_for
    return gates


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
