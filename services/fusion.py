"""The fusion service: camera depth + LiDAR + detections -> ObjectDepths, and the query endpoint.

Subscribes, under ``wastedepth/<robot>/``: ``camera/frame`` (kept in a bounded history of
``--history`` frames), ``lidar/scan`` (a bounded history of scans), ``camera/calibration`` and
``detections/*``. Each Detections message is fused with **its own frame**, found by frame id in
the history (a late detection from a remote GPU still meets its frame; one whose frame has left
the history is dropped and counted, never fused with another frame; one that comes before its
frame waits for it, up to 0.3 s), and with the LiDAR scan nearest that frame's stamp within
``--lidar-tolerance``. When a nearer scan than those received may still come (scans lag; the
next one is due a LiDAR period after the newest), nearer by over ``--scan-gain`` periods for a
frame that has one within tolerance (:mod:`wastedepth.scan_wait`), the detection is held until
it does or until the frame is ``--scan-wait-ms`` old, then fused once: with the nearest scan
received, or
camera-only. Without camera depth it fuses LiDAR-only, without scans camera-only (flagged in the
message): with no LiDAR at all, or one that went silent, nothing waits. Published objects never
go back in time, unless the clock does (a step back of over a second is counted in
``clock_jumps`` and publication starts over). When detections stop for ``--stale-after`` s the
last objects are republished with ``stale`` set.

Detector policy (``--detectors``): ``*`` (default) uses whichever detector currently delivers,
sticking to one while it stays fresh and moving to another when it goes stale; a comma-separated
list is an order of preference: the first fresh one in the list is used, others are ignored.

Query endpoint ``wastedepth/<robot>/query/objects`` (see ``schemas/README.md``): the latest
ObjectDepths; parameters ``method``, ``shrink`` (recomputed on the stored fused depth of the
latest frame, on a bounded worker: ``busy`` when it is full), ``min_score``, ``max_age`` (s),
``format=json``; a NaN, negative or out-of-range value is refused (see :mod:`fusion_query`).
The parameter sets asked lately are computed ahead for each new frame (``--query-ahead``);
while that is under way, their queries get the answer for an earlier frame (``--query-before``).
The queryable is served by a process of its own (:mod:`query_process`, ``--query-process``):
queries never wait for Python's lock behind this process's frame work and recomputations;
``--no-query-process`` serves it from this process.

On a network it does not trust (issue 11): what a message may cost is capped before it is paid
(``--limit NAME=VALUE``, see ``schemas/limits.py``; the frame history in bytes too,
``--history-mb``); a frame id is taken once (the first wins: ``duplicate_frame``), so is a
detector's detection of one frame (``duplicate_detection``); a stamp outside
``--max-stamp-ahead`` / ``--max-stamp-behind`` of this host's clock is refused (``stamp_skew``);
a detection naming a frame it does not match is refused (``frame_mismatch``), one with a
non-finite, empty or outside box or a score outside [0, 1] is refused before it takes its frame
(``invalid``), and of one message at most ``--max-boxes`` boxes are fused, the best scored (the
rest counted in ``boxes_capped``); a calibration is
taken only from the calibration queryable of the robot's ingest (pinned by its Zenoh id), at
most once per ``--calib-min-period``: a published one that differs only prompts that query
(a robot with no calibration queryable: a published calibration once it has been the only one
published for that period; one that keeps changing is never taken).
Each refusal is counted by reason in the status (``rejected``).

Its jobs live in one module each: the flags (:mod:`fusion_flags`), which calibration it trusts
(:mod:`fusion_calibration`), what it takes in (:mod:`fusion_intake`), the worker
(:mod:`fusion_worker`), its side of the queries (:mod:`fusion_serving`). What it remembers
(frames, scans, detectors) lives in :mod:`wastedepth.services.fusion_history`, its decisions
(fuse, hold, drop; the queue) in :mod:`wastedepth.services.fusion_state`, the messages and the
query's answers in :mod:`wastedepth.services.fusion_objects`; this module holds the state and
wires it to Zenoh.

    python -m wastedepth.services.fusion --connect tcp/127.0.0.1:7447 --robot r1
"""

from __future__ import annotations

import argparse
import logging
import math
import threading

import cv2  # noqa: F401  (the library imports it at its first frame: a spare has it before then)
from wastedepth.schemas import keys
from wastedepth.schemas.messages import CameraCalibration, CameraFrame, DetectionsMsg, LidarScanMsg
from wastedepth.services import ros2_out
from wastedepth.services.common import ServiceRuntime, limits_from_args, open_transport, run_main
from wastedepth.services.fusion_calibration import CalibrationTrust
from wastedepth.services.fusion_flags import add_arguments, check_arguments, connects_somewhere
from wastedepth.services.fusion_history import DetectorPolicy, FrameHistory, FusedCache, ScanHistory
from wastedepth.services.fusion_intake import Intake
from wastedepth.services.fusion_objects import Latest
from wastedepth.services.fusion_query import BoundedWorker, HotParams, QueryEndpoint, Recomputer
from wastedepth.services.fusion_serving import Serving
from wastedepth.services.fusion_state import DetectionQueue, StampWindow, WaitRules
from wastedepth.services.fusion_worker import Worker

from wastedepth.track import WasteMap


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-fusion", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


# ------------------------------------------------------------------------------- service


class FusionService(CalibrationTrust, Intake, Worker, Serving):
    """Fusion's state, and its jobs in one module each: which calibration it trusts
    (:mod:`fusion_calibration`), what it takes in (:mod:`fusion_intake`), the worker that fuses
    and publishes (:mod:`fusion_worker`) and its side of the query endpoints
    (:mod:`fusion_serving`); the depth work is the pipeline's, the memory
    :mod:`fusion_history`'s, the decisions :mod:`fusion_state`'s, the messages
    :mod:`fusion_objects`'."""

    def __init__(self, rt: ServiceRuntime, args: argparse.Namespace):
        self.rt, self.args, self.robot = rt, args, args.robot
        self.frames = FrameHistory(args.history, max_bytes=int(args.history_mb * 2**20))
        self.scans = ScanHistory(max(4, int(math.ceil(args.history / 15 * 10)) + 2))
        self.policy = DetectorPolicy(args.detectors, args.stale_after)
        self.rules = WaitRules(
            lidar_tolerance_ns=int(args.lidar_tolerance * 1e9),
            scan_wait_ns=int(args.scan_wait_ms * 1e6),
            scan_gain=args.scan_gain,
        )
        self.window = StampWindow(int(args.max_stamp_ahead * 1e9), int(args.max_stamp_behind * 1e9))
        self.queue = DetectionQueue()
        self.pipe_lock = threading.Lock()
        self.init_calibration()  # the pipeline, the tracker and whom the calibration is from
        # The tracks' map (camera frame: fusion reads no pose), served on query/map.
        # The tracks' map, served on query/map: in the odometry frame while the frames carry
        # the camera's pose, else the camera frame (map_frame).
        self.waste_map = WasteMap(frame="camera")
        self.map_lock = threading.Lock()
        self.latest: Latest | None = None
        self.last_accept = 0.0
        self.fused_cache = FusedCache()
        self.endpoint = QueryEndpoint(
            self.robot,
            recompute=lambda req, latest, p: self.recompute.submit(req, latest, p),
            asked=lambda p: self.recompute.asked(p),
            count=self.count_query,
            busy_text=self.busy_text(),
            pipeline=self.current_pipeline,
            answer_before=self.answer_before(),
            stale_after=args.stale_after,
        )
        self.answers = self.endpoint.answers
        self.query_worker = BoundedWorker(
            "query", threads=args.query_workers, backlog=args.query_backlog
        )
        # Set by run() with --query-process: the child process that serves the queryable.
        self.query_process = None
        self.recompute = Recomputer(
            self.endpoint.answer,
            self.query_worker,
            busy_text=self.busy_text(),
            count=self.count_recompute,
            internal=lambda p, e: rt.rejects.count("internal", f"query {p}: {e!r}", exc_info=True),
            hot=HotParams(size=args.query_ahead),
            ahead=self.computed_ahead,
        )


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    ros2_out.check_arguments(args)
    limits = limits_from_args(args)
    with open_transport(args, logging.getLogger("wastedepth.fusion")) as t:
        rt = ServiceRuntime(
            t,
            service="fusion",
            robot=args.robot,
            instance=args.instance,
            status_period_s=args.status_period,
            limits=limits,
            heartbeat=args.heartbeat,
        )
        svc = FusionService(rt, args)
        svc.transport = t
        svc.pub = t.publisher(keys.objects(args.robot))
        rt.info.update(method=args.method, shrink=str(args.shrink), detectors=args.detectors)
        r = args.robot
        t.subscribe(keys.camera_calibration(r), CameraCalibration, svc.on_calibration, rt.rejects)
        t.subscribe(keys.camera_frame(r), CameraFrame, svc.on_frame, rt.rejects)
        t.subscribe(keys.lidar_scan(r), LidarScanMsg, svc.on_scan, rt.rejects)
        t.subscribe(keys.detections(r), DetectionsMsg, svc.on_detections, rt.rejects)
        if args.query_process and connects_somewhere(args):
            svc.start_query_process()
        else:
            if args.query_process:  # the process would reach nobody: it listens nowhere
                rt.log.info("no connect endpoint: the query endpoint is served by this process")
            t.queryable(keys.query_objects(r), svc.on_query)
        if args.track:
            # Small answers from a snapshot under a short lock: served by fusion itself.
            t.queryable(keys.query_map(r), svc.on_map_query)
            t.queryable(keys.map_remove(r), svc.on_map_remove)
        rt.extra_counters = lambda: {
            **{f"{k}_payloads": v for k, v in t.paths.items()},
            **svc.query_process_counters(),
        }
        rt.extra_refused = svc.query_process_refused
        if args.ros2_out:  # a subscriber of the objects above, on the same session
            out = ros2_out.start(t, args, rt.rejects)
            counters = rt.extra_counters
            rt.extra_counters = lambda: {**counters(), **out.counters}
        rt.start()
        calib = threading.Thread(target=svc.calibration_loop, name="calibration", daemon=True)
        calib.start()
        try:
            svc.run()
        finally:
            rt.shutdown()
            if svc.query_process is not None:
                svc.query_process.close()
            svc.query_worker.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
