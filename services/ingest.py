"""The ingest service: publishes camera frames, calibration and LiDAR scans from a source.

Sources: the simulator (``--scenario``, default ``paper_exp1``), live at the sensors' real rates
(camera 15 FPS, LiDAR 10 Hz unless told otherwise), or a folder recorded by
``wastedepth simulate --out`` (``--recording DIR``). Publishes, under ``wastedepth/<robot>/``:

- ``camera/frame``: CameraFrame with the z16 (or ``--depth-png``) depth, plus raw RGB with
  ``--frame-rgb``: for fusion, stays on the robot;
- ``camera/rgb``: CameraFrame with RGB only, raw or JPEG (``--rgb-jpeg QUALITY``): for detectors,
  possibly on another host;
- ``camera/calibration``: CameraCalibration every ``--calib-period`` s, and on request (queryable);
- ``lidar/scan``: LidarScan;
- ``sim/truth``: GroundTruth per frame (simulator source only).

    python -m wastedepth.services.ingest --connect tcp/127.0.0.1:7447 --robot r1 \
        --scenario paper_exp1
"""

from __future__ import annotations

import argparse
import logging
import secrets
import time

import numpy as np
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.convert import calibration_to_msg, scan_to_msg
from wastedepth.schemas.messages import CameraFrame, GroundTruth, TruthObject
from wastedepth.services.common import (
    ServiceRuntime,
    add_service_arguments,
    open_transport,
    run_main,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-ingest", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, instance_default="ingest")
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--scenario",
        default="paper_exp1",
        help="simulator scenario: a shipped name, a TOML/JSON file, or random:SEED "
        "(default: paper_exp1)",
    )
    src.add_argument("--recording", metavar="DIR", help="a folder written by wastedepth simulate")
    p.add_argument("--camera-fps", type=float, help="camera rate (default: the source's, 15)")
    p.add_argument("--lidar-hz", type=float, help="LiDAR rate (default: the source's, 10)")
    p.add_argument(
        "--rgb-jpeg",
        type=int,
        metavar="QUALITY",
        help="JPEG-compress the RGB stream for detectors (1-100; default raw)",
    )
    p.add_argument(
        "--frame-rgb",
        action="store_true",
        help="also put the raw RGB into camera/frame (default: depth only)",
    )
    p.add_argument("--depth-png", action="store_true", help="send depth as 16-bit PNG (lossless)")
    p.add_argument("--no-lidar", action="store_true", help="do not publish LiDAR scans")
    p.add_argument("--no-depth", action="store_true", help="do not publish camera depth")
    p.add_argument("--no-truth", action="store_true", help="do not publish simulator ground truth")
    p.add_argument(
        "--stop-lidar-after",
        type=float,
        metavar="S",
        help="(testing) stop the LiDAR stream after S seconds",
    )
    p.add_argument(
        "--stop-depth-after",
        type=float,
        metavar="S",
        help="(testing) stop the camera depth after S seconds",
    )
    p.add_argument("--frames", type=int, metavar="N", help="stop after N camera frames")
    p.add_argument(
        "--calib-period",
        type=float,
        default=1.0,
        metavar="S",
        help="seconds between calibration publications (default 1)",
    )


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


def run(args: argparse.Namespace) -> int:
    from wastedepth.services.sources import RecordingSource, SimSource

    keys.check_name(args.robot, "robot")
    if args.recording:
        source = RecordingSource(args.recording)
    else:
        source = SimSource(args.scenario)
    cam_period = 1.0 / (args.camera_fps or source.camera_fps)
    lidar_period = 1.0 / (args.lidar_hz or source.lidar_hz)
    calib_msg = lambda: calibration_to_msg(  # noqa: E731
        args.robot, source.calibration, source.lidar_model, time.time_ns()
    )
    source.capture(0)  # render (or read) the first capture before announcing ourselves
    run_id = secrets.token_hex(4)
    robot = args.robot

    with open_transport(args, logging.getLogger("wastedepth.ingest")) as t:
        rt = ServiceRuntime(
            t,
            service="ingest",
            robot=robot,
            instance=args.instance,
            status_period_s=args.status_period,
        )
        rt.info.update(source=source.name, run_id=run_id)
        pub_frame = t.publisher(keys.camera_frame(robot))
        pub_rgb = t.publisher(keys.camera_rgb(robot))
        pub_scan = t.publisher(keys.lidar_scan(robot))
        pub_calib = t.publisher(keys.camera_calibration(robot), express=False)
        pub_truth = t.publisher(keys.sim_truth(robot), express=False)
        t.queryable(
            keys.camera_calibration(robot),
            lambda req: [(keys.camera_calibration(robot), _encode(calib_msg()), "")],
        )
        rt.start()
        start = time.monotonic()
        next_cam = next_scan = next_calib = start
        i = j = 0
        try:
            while not rt.stop.is_set() and (args.frames is None or i < args.frames):
                now = time.monotonic()
                elapsed = now - start
                if now >= next_calib:
                    pub_calib.put(calib_msg())
                    next_calib += args.calib_period
                if now >= next_cam:
                    depth_on = not args.no_depth and (
                        args.stop_depth_after is None or elapsed < args.stop_depth_after
                    )
                    _publish_capture(
                        rt, source, i, run_id, depth_on, args, pub_frame, pub_rgb, pub_truth
                    )
                    i += 1
                    next_cam = _advance(rt, "camera_late", next_cam, cam_period)
                lidar_on = not args.no_lidar and (
                    args.stop_lidar_after is None or elapsed < args.stop_lidar_after
                )
                if now >= next_scan:
                    if lidar_on:
                        scan = source.scan(j)
                        stamp = time.time_ns()
                        msg = scan_to_msg(robot, j, _restamp(scan, stamp), published_ns=stamp)
                        pub_scan.put(msg)
                        rt.tick("scans")
                        rt.count("scans")
                        j += 1
                    next_scan = _advance(rt, "lidar_late", next_scan, lidar_period)
                rt.stop.wait(max(0.0, min(next_cam, next_scan, next_calib) - time.monotonic()))
        finally:
            rt.shutdown()
    return 0


def _encode(msg) -> bytes:
    from wastedepth.schemas.codec import encode

    return encode(msg)


def _advance(rt: ServiceRuntime, late_reason: str, due: float, period: float) -> float:
    """The next due time; a source too slow for its rate skips ticks (counted), never bursts."""
    due += period
    now = time.monotonic()
    if due < now - period:
        missed = int((now - due) / period)
        rt.drop(late_reason, missed)
        due += missed * period
    return due


def _restamp(scan, stamp_ns: int):
    from wastedepth.types import LidarScan

    return LidarScan(scan.xyz, scan.intensity, scan.ring, scan.time_s, stamp_ns)


def _publish_capture(rt, source, i, run_id, depth_on, args, pub_frame, pub_rgb, pub_truth):
    cap = source.capture(i)
    stamp = time.time_ns()
    robot = args.robot
    common = dict(
        robot=robot,
        frame_id=f"{run_id}-{i}",
        seq=i,
        stamp_ns=stamp,
        depth_scale_m=cap.depth_scale_m,
    )
    depth = None
    if depth_on and cap.depth_raw is not None:
        depth = Image.depth(np.asarray(cap.depth_raw), png=args.depth_png)
    rgb_for_detector = Image.rgb(cap.rgb, jpeg_quality=args.rgb_jpeg)
    raw_rgb = rgb_for_detector if args.rgb_jpeg is None else Image.rgb(cap.rgb)
    frame = CameraFrame(
        **common, depth=depth, rgb=raw_rgb if args.frame_rgb else None, published_ns=time.time_ns()
    )
    if cap.truth and not args.no_truth:
        pub_truth.put(_truth_msg(robot, frame, cap.truth))
    pub_frame.put(frame)
    pub_rgb.put(CameraFrame(**common, rgb=rgb_for_detector, published_ns=time.time_ns()))
    rt.tick("frames")
    rt.count("frames")
    rt.latency("publish", (time.time_ns() - stamp) / 1e6)


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
