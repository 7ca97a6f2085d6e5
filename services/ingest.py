"""The ingest service: publishes camera frames, calibration and LiDAR scans from its sources.

Sources (see ``--help`` and :mod:`wastedepth.sources.options`): the simulator (``--scenario``,
the default), a folder recorded by ``wastedepth simulate`` (``--recording DIR``), a RealSense
camera or recording (``--realsense [SERIAL|FILE]``), Velodyne packets live or from a capture
(``--velodyne-udp HOST:PORT``, ``--pcap FILE``), or a ROS bag / MCAP file (``--bag PATH``). A
``wastedepth record`` MCAP given to ``--bag`` is replayed as it was on the wire
(:mod:`wastedepth.services.replay`).
Each source's clock is mapped to this host's (the offset is estimated continuously and shown in
status), frames get ingest's ids, and events that arrive out of order are counted and dropped.
Publishes, under ``wastedepth/<robot>/``:

- ``camera/frame``: CameraFrame with the z16 (or ``--depth-png``) depth, plus raw RGB with
  ``--frame-rgb``: for fusion, stays on the robot;
- ``camera/rgb``: CameraFrame with RGB only, raw or JPEG (``--rgb-jpeg QUALITY``): for detectors,
  possibly on another host;
- ``camera/calibration``: CameraCalibration every ``--calib-period`` s, and on request (queryable);
- ``lidar/scan``: LidarScan;
- ``sim/truth``: GroundTruth per frame (simulator sources only).

    python -m wastedepth.services.ingest --connect tcp/127.0.0.1:7447 --robot r1 \\
        --realsense --velodyne-udp 0.0.0.0:2368 --calib calib.json
"""

from __future__ import annotations

import argparse
import logging
import secrets
import threading
import time

import numpy as np
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import encode
from wastedepth.schemas.convert import calibration_to_msg, camera_pose, scan_to_msg
from wastedepth.schemas.messages import CameraFrame, GroundTruth, TruthObject
from wastedepth.services.common import (
    ServiceRuntime,
    add_service_arguments,
    await_takeover,
    open_transport,
    process_age_s,
    run_main,
)

from wastedepth.errors import ConfigError
from wastedepth.sources.base import (
    CAMERA,
    LIDAR,
    CameraEvent,
    Pacer,
    ReplayClock,
    ScanEvent,
    Source,
)
from wastedepth.sources.clock import ClockMapper, StreamMonitor
from wastedepth.sources.options import (
    Sources,
    add_source_arguments,
    check_source_arguments,
    open_sources,
)
from wastedepth.sources.realsense import is_recording_path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-ingest", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, instance_default="ingest")
    add_source_arguments(p)
    add_publish_arguments(p)


def add_publish_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """How ingest publishes, whatever the source (``up`` forwards these too)."""
    g = p.add_argument_group("publishing")
    add = lambda *a, **k: g.add_argument(*a, **k)  # noqa: E731
    return [
        add(
            "--rgb-jpeg",
            type=int,
            metavar="QUALITY",
            help="JPEG-compress the RGB stream for detectors (1-100; default raw)",
        ),
        add(
            "--frame-rgb",
            action="store_true",
            help="also put the raw RGB into camera/frame (default: depth only)",
        ),
        add("--depth-png", action="store_true", help="send depth as 16-bit PNG (lossless)"),
        add(
            "--no-shm",
            action="store_true",
            help="send camera frames and scans as plain bytes (default: through Zenoh shared "
            "memory, which a subscriber on another host receives over the network anyway)",
        ),
        add("--no-lidar", action="store_true", help="do not publish LiDAR scans"),
        add("--no-depth", action="store_true", help="do not publish camera depth"),
        add("--no-truth", action="store_true", help="do not publish simulator ground truth"),
        add(
            "--stop-lidar-after",
            type=float,
            metavar="S",
            help="(testing) stop the LiDAR stream after S seconds",
        ),
        add(
            "--stop-depth-after",
            type=float,
            metavar="S",
            help="(testing) stop the camera depth after S seconds",
        ),
        add("--frames", type=int, metavar="N", help="stop after N camera frames"),
        add(
            "--calib-period",
            type=float,
            default=1.0,
            metavar="S",
            help="seconds between calibration publications (default 1)",
        ),
    ]


def check_publish_arguments(args: argparse.Namespace) -> None:
    if args.rgb_jpeg is not None and not 1 <= args.rgb_jpeg <= 100:
        raise ConfigError(f"--rgb-jpeg: expected a quality in 1-100, got {args.rgb_jpeg}")
    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames: expected at least 1, got {args.frames}")
    if not (args.calib_period > 0 and np.isfinite(args.calib_period)):
        raise ConfigError(f"--calib-period: expected seconds > 0, got {args.calib_period}")


def _truth_msg(robot: str, frame: CameraFrame, truth: tuple) -> GroundTruth:
    objs = [
        TruthObject(
            id=int(o.id),
            class_id=int(o.class_id),
            class_name=str(o.class_name),
            box=tuple(float(v) for v in o.xyxy),
            depth_m=float(o.depth_m),
            center_cam=tuple(float(v) for v in o.center_cam),
            visible_fraction=float(o.visible_fraction),
        )
        for o in truth
    ]
    return GroundTruth(
        robot=robot, frame_id=frame.frame_id, seq=frame.seq, stamp_ns=frame.stamp_ns, objects=objs
    )


class Stream:
    """One sensor stream of one source: its clock mapping and its order checks."""

    def __init__(self, kind: str):
        self.kind = kind
        self.clock = ClockMapper()
        self.monitor = StreamMonitor()


class Ingest:
    """Publishes the events of the sources: frames, RGB for detectors, scans, calibration."""

    def __init__(self, rt: ServiceRuntime, sources: Sources, args: argparse.Namespace):
        t = rt.transport
        self.rt, self.sources, self.args = rt, sources, args
        self.robot = args.robot
        self.run_id = secrets.token_hex(4)
        self.started = time.monotonic()
        self.frames = 0
        self.scans = 0
        self.lock = threading.Lock()  # frame and scan counters, from the sources' threads
        self.streams: dict[tuple[int, str], Stream] = {}
        self.replay_clock = ReplayClock()  # recordings of one run replayed in step
        self.pacers: dict[int, Pacer] = {}
        self.lidar_asked: set[int] = set()  # the sources asked, on their first scan, for a model
        shm = not args.no_shm  # frames and scans stay on the robot: same host as fusion
        self.pub_frame = t.publisher(keys.camera_frame(self.robot), shm=shm)
        self.pub_rgb = t.publisher(keys.camera_rgb(self.robot))
        self.pub_scan = t.publisher(keys.lidar_scan(self.robot), shm=shm)
        self.pub_calib = t.publisher(keys.camera_calibration(self.robot), express=False)
        self.pub_truth = t.publisher(keys.sim_truth(self.robot), express=False)
        if sources.calib is not None:
            key = keys.camera_calibration(self.robot)
            t.queryable(key, lambda req: [(key, encode(self.calibration_msg()), "")])

    def calibration_msg(self):
        s = self.sources
        return calibration_to_msg(self.robot, s.calib, s.lidar, time.time_ns(), s.depth_scale_m)

    def publish_calibration(self) -> None:
        if self.sources.calib is not None:
            self.pub_calib.put(self.calibration_msg())

    # events ---------------------------------------------------------------------------------
    def pump(self, index: int, source: Source) -> None:
        """Publish one source's events until it ends or the service stops (a thread)."""
        events = source.events()
        if not source.live:
            pacer = Pacer(
                source,
                rate=self.args.rate,
                loop=self.sources.loops,
                stop=self.rt.stop,
                clock=self.replay_clock,
            )
            self.pacers[index] = pacer
            events = pacer.events()
        try:
            for ev in events:
                if self.rt.stop.is_set():
                    break
                self.handle(index, ev)
        except Exception as e:  # a source's own failure ends that stream, never the service
            self.rt.rejects.count("internal", f"{source.name}: {e!r}", exc_info=True)
        finally:
            self.rt.log.info("%s: no more events", source.name)

    def handle(self, index: int, ev: CameraEvent | ScanEvent) -> None:
        stream = self.streams.get((index, ev.kind))
        if stream is None:
            stream = self.streams.setdefault((index, ev.kind), Stream(ev.kind))
        steps = stream.clock.steps
        stamp = stream.clock.map(ev.stamp_ns, ev.arrival_ns)
        if stream.clock.steps != steps:  # the sensor's clock jumped: its stream starts over
            stream.monitor.restart()
        if not stream.monitor.check(stamp, ev.arrival_ns, ev.seq):
            return
        elapsed = time.monotonic() - self.started
        if ev.kind == LIDAR and index not in self.lidar_asked:
            self.learn_lidar(index)
        if ev.kind == CAMERA:
            self.publish_capture(ev, stamp, elapsed)
        elif not self.args.no_lidar and (
            self.args.stop_lidar_after is None or elapsed < self.args.stop_lidar_after
        ):
            self.publish_scan(ev, stamp)

    def learn_lidar(self, index: int) -> None:
        """On a source's first scan: the LiDAR model its data named (live packets' factory byte),
        logged once and published from then on, where it was not known at start-up."""
        self.lidar_asked.add(index)
        if self.sources.lidar_known:
            return
        found = self.sources.sources[index].calib_parts().lidar
        if found is not None:
            self.sources.lidar, self.sources.lidar_known = found, True
            self.rt.log.info("LiDAR: %s, %d rings, found in its data", found.name, found.n_rings)

    def publish_scan(self, ev: ScanEvent, stamp: int) -> None:
        with self.lock:
            j = self.scans
            self.scans += 1
        msg = scan_to_msg(self.robot, j, ev.restamped(stamp).scan, published_ns=time.time_ns())
        self.pub_scan.put(msg)
        self.rt.tick("scans")
        self.rt.count("scans")

    def publish_capture(self, cap: CameraEvent, stamp: int, elapsed: float) -> None:
        args, rt = self.args, self.rt
        calib = self.sources.calib
        h, w = cap.rgb.shape[:2]
        if calib is not None and (w, h) != calib.camera.size:
            rt.rejects.count(
                "size_mismatch",
                f"a {w}x{h} capture, but the calibration is for "
                f"{calib.camera.width}x{calib.camera.height}",
            )
            return
        depth_on = not args.no_depth and (
            args.stop_depth_after is None or elapsed < args.stop_depth_after
        )
        depth = None
        if depth_on and cap.depth_raw is not None:
            if cap.depth_raw.shape != (h, w):
                rt.rejects.count(
                    "size_mismatch", f"depth {cap.depth_raw.shape} beside a {w}x{h} colour image"
                )
                return
            depth = Image.depth(np.asarray(cap.depth_raw), png=args.depth_png)
        with self.lock:
            i = self.frames
            self.frames += 1
        common = dict(
            robot=self.robot,
            frame_id=f"{self.run_id}-{i}",
            seq=i,
            stamp_ns=stamp,
            depth_scale_m=cap.depth_scale_m,
        )
        rgb_for_detector = Image.rgb(cap.rgb, jpeg_quality=args.rgb_jpeg)
        raw_rgb = rgb_for_detector if args.rgb_jpeg is None else Image.rgb(cap.rgb)
        frame = CameraFrame(
            **common,
            depth=depth,
            rgb=raw_rgb if args.frame_rgb else None,
            published_ns=time.time_ns(),
            pose=camera_pose(cap.T_odom_cam),
        )
        if cap.truth and not args.no_truth:
            self.pub_truth.put(_truth_msg(self.robot, frame, cap.truth))
        self.pub_frame.put(frame)
        self.pub_rgb.put(CameraFrame(**common, rgb=rgb_for_detector, published_ns=time.time_ns()))
        rt.tick("frames")
        rt.count("frames")
        rt.latency("publish", (time.time_ns() - stamp) / 1e6)
        if args.frames is not None and i + 1 >= args.frames:
            rt.stop.set()

    # status ---------------------------------------------------------------------------------
    def source_counters(self) -> dict[str, int]:
        """The sources' own counters (packets, decode errors, frames dropped by the device),
        prefixed with the source kind, for the status's ``counters``."""
        return {
            f"{_short(src)}.{k}": int(v)
            for src in self.sources.sources
            for k, v in src.stats().items()
        }

    def stream_drops(self) -> dict[str, int]:
        """What the streams' checks dropped or flagged (out of order, lost upstream, late)."""
        out: dict[str, int] = {}
        for index, pacer in list(self.pacers.items()):
            name = _short(self.sources.sources[index])
            for k, v in (("replay_late", pacer.late), ("replay_out_of_order", pacer.out_of_order)):
                if v:
                    out[f"{name}.{k}"] = v
        for (_, kind), stream in list(self.streams.items()):
            for k, v in stream.monitor.counts.items():
                out[f"{kind}_{k}"] = out.get(f"{kind}_{k}", 0) + v
        return out

    def update_info(self) -> None:
        unsynced = ", ".join(self.replay_clock.unsynced)
        if unsynced and self.rt.info.get("replay_not_in_step") != unsynced:
            self.rt.log.warning(
                "%s: recorded more than 10 min apart from the first recording, so not on one "
                "clock: replayed from now, not in step with it",
                unsynced,
            )
            self.rt.info["replay_not_in_step"] = unsynced
        for (index, kind), stream in list(self.streams.items()):
            if stream.clock.offset_ns is not None:
                name = f"{_short(self.sources.sources[index])}.{kind}"
                self.rt.info[f"clock_offset_ms.{name}"] = f"{stream.clock.offset_ns / 1e6:.3f}"
                self.rt.info[f"clock_steps.{name}"] = str(stream.clock.steps)


def _short(source: Source) -> str:
    return source.name.split(":", 1)[0]


def check_arguments(args: argparse.Namespace) -> None:
    """The start-up checks of ingest's flags that open nothing (``up`` runs them first)."""
    keys.check_name(args.robot, "robot")
    check_publish_arguments(args)
    check_source_arguments(args)


def wire_recording(args: argparse.Namespace) -> bool:
    """``--bag`` names a ``wastedepth record`` MCAP: replayed as it was on the wire."""
    if args.bag is None:
        return False
    try:
        from wastedepth.recording.mcap_file import is_recording
    except ImportError as e:  # mcap: the bags and record extras
        raise ConfigError(f"--bag: {e}; pip install 'wastedepth[bags]'") from None
    return is_recording(args.bag)


def opens_device(args: argparse.Namespace) -> bool:
    """Whether the sources open a device (a live RealSense, a Velodyne UDP port) rather than
    files or the simulator: a spare (``--standby``) opens those only once it takes over."""
    live_camera = (
        args.realsense == "" or bool(args.realsense) and not is_recording_path(args.realsense)
    )
    # --ros2 subscribes a robot's camera streams: a spare would decode them all while it waits
    return live_camera or args.velodyne_udp is not None or bool(getattr(args, "ros2", False))


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    if wire_recording(args):
        from wastedepth.services import replay

        return replay.run(args)
    log = logging.getLogger("wastedepth.ingest")
    if opens_device(args):  # a spare must not hold a camera or a UDP port: it waits before
        await_takeover(args, log)
    sources = open_sources(args)
    log.info("start-up: sources open %.2f s after the process started", process_age_s())
    try:
        return _serve(args, sources, log)
    finally:
        sources.close()


def _serve(
    args: argparse.Namespace, sources: Sources, log: logging.Logger, on_open=None,
    service: str = "ingest",
) -> int:  # fmt: skip
    """Publish ``sources`` until they end or the service stops, as ``service`` in status;
    ``on_open(transport, runtime)`` (the DDS bridge's publisher back to the robot) runs once
    the session is open."""
    for note in sources.notes:
        log.info("calibration: %s", note)
    if LIDAR in sources.kinds and sources.lidar_known:
        log.info(
            "LiDAR: %s, %d rings (--lidar-model to decode packets as another model)",
            sources.lidar.name,
            sources.lidar.n_rings,
        )
    elif LIDAR in sources.kinds:
        log.info("LiDAR: model not known before its first scan; %s assumed", sources.lidar.name)
    with open_transport(args, log) as t:
        rt = ServiceRuntime(
            t, service=service, robot=args.robot, instance=args.instance,
            status_period_s=args.status_period, heartbeat=args.heartbeat,
        )  # fmt: skip
        ingest = Ingest(rt, sources, args)
        rt.info.update(source=sources.name, run_id=ingest.run_id)
        rt.extra_dropped = ingest.stream_drops
        rt.extra_counters = ingest.source_counters
        if on_open is not None:
            on_open(t, rt)
        rt.start()
        log.info(
            "ingest: publishing %s for robot %s under %s",
            sources.name,
            args.robot,
            keys.camera_frame(args.robot).rsplit("/", 2)[0],
        )
        threads = [
            threading.Thread(target=ingest.pump, args=(i, s), name=f"source-{i}", daemon=True)
            for i, s in enumerate(sources.sources)
        ]
        for th in threads:
            th.start()
        next_calib = time.monotonic()
        try:
            while not rt.stop.is_set() and any(th.is_alive() for th in threads):
                rt.beat()
                now = time.monotonic()
                if now >= next_calib:
                    ingest.publish_calibration()
                    next_calib = now + args.calib_period
                ingest.update_info()
                rt.stop.wait(min(0.5, max(0.0, next_calib - time.monotonic())))
            if not rt.stop.is_set():
                log.info("ingest: every source ended (%d frames, %d scans)", ingest.frames,
                         ingest.scans)  # fmt: skip
        finally:
            rt.stop.set()
            sources.close()
            for th in threads:
                th.join(timeout=2.0)
            rt.shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
