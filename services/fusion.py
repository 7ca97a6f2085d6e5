"""The fusion service: camera depth + LiDAR + detections -> ObjectDepths, and the query endpoint.

Subscribes, under ``wastedepth/<robot>/``: ``camera/frame`` (kept in a bounded history of
``--history`` frames), ``lidar/scan`` (a bounded history of scans), ``camera/calibration`` and
``detections/*``. Each Detections message is fused with **its own frame**, found by frame id in
the history (a late detection from a remote GPU still meets its frame; one whose frame has left
the history is dropped and counted, never fused with another frame; one that comes before its
frame waits for it, up to 0.3 s), and with the LiDAR scan nearest that frame's stamp within
``--lidar-tolerance``. When a nearer scan than those received may still come (scans lag; the
next one is due a LiDAR period after the newest), the detection is held until it does or until
the frame is ``--scan-wait-ms`` old, then fused once: with the nearest scan received, or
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

What it remembers (frames, scans, detectors) lives in :mod:`wastedepth.services.fusion_history`,
its decisions (fuse, hold, drop; the queue) in :mod:`wastedepth.services.fusion_state`, the
messages and the query's answers in :mod:`wastedepth.services.fusion_objects`; this module wires
them to Zenoh.

    python -m wastedepth.services.fusion --connect tcp/127.0.0.1:7447 --robot r1
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
import time

from wastedepth.schemas import keys
from wastedepth.schemas.convert import msg_to_calibration, msg_to_scan, pose_of
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    Detections,
    LidarScan,
    ObjectDepths,
)
from wastedepth.services import ros2_out
from wastedepth.services.common import (
    ServiceRuntime,
    add_limit_arguments,
    add_service_arguments,
    limits_from_args,
    open_transport,
    run_main,
)
from wastedepth.services.fusion_history import (
    DetectorPolicy,
    FrameEntry,
    FrameHistory,
    FusedCache,
    ScanHistory,
    retained_bytes,
)
from wastedepth.services.fusion_map import map_answer, remove_answer
from wastedepth.services.fusion_objects import (
    Latest,
    estimate_detections,
    objects_message,
    stale_copy,
    track_states,
)
from wastedepth.services.fusion_query import (
    BoundedWorker,
    HotParams,
    QueryEndpoint,
    Recomputer,
)
from wastedepth.services.fusion_state import (
    DetectionQueue,
    Drop,
    Fuse,
    Hold,
    Pending,
    StampWindow,
    WaitRules,
    choose_calibration,
    detections_problem,
    plan_all,
    same_calibration,
    scan_wait_met,
)
from wastedepth.services.query_process import QueryProcess

from wastedepth.errors import ConfigError, InputError, WastedepthError
from wastedepth.track import WasteMap, map_frame, new_tracker, valid_xyz


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-fusion", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    from wastedepth.estimate import DEFAULT_METHOD, DEFAULT_SHRINK

    add_service_arguments(p, instance_default="fusion")
    ros2_out.add_arguments(p)
    p.add_argument(
        "--method", default=DEFAULT_METHOD, help=f"depth method (default {DEFAULT_METHOD})"
    )
    p.add_argument(
        "--shrink",
        type=float,
        default=DEFAULT_SHRINK,
        help=f"box shrink fraction (default {DEFAULT_SHRINK})",
    )
    p.add_argument(
        "--detectors",
        default="*",
        help="detector ids in order of preference, comma-separated, or * (default)",
    )
    p.add_argument(
        "--history",
        type=int,
        default=45,
        metavar="N",
        help="camera frames kept for late detections (default 45 = 3 s at 15 FPS)",
    )
    p.add_argument(
        "--lidar-tolerance",
        type=float,
        default=0.1,
        metavar="S",
        help="max |scan stamp - frame stamp| for a scan to be fused (default 0.1 s)",
    )
    p.add_argument(
        "--scan-wait-ms",
        type=float,
        default=100.0,
        metavar="MS",
        help="hold a frame until it is this old for a nearer scan than those received, when one "
        "is due (default 100 = a 10 Hz LiDAR's period; 0 = fuse with what there is at once)",
    )
    p.add_argument(
        "--stale-after",
        type=float,
        default=0.5,
        metavar="S",
        help="detections older than this mark objects stale (> 0; default 0.5 s)",
    )
    p.add_argument(
        "--max-boxes",
        type=int,
        default=100,
        metavar="N",
        help="fuse at most the N best-scored boxes of a detection message (and at most 4 "
        "images' pixels of boxes); the rest are dropped and counted (boxes_capped): a frame's "
        "cost stays bounded (default 100)",
    )
    p.add_argument(
        "--densify",
        type=int,
        default=None,
        metavar="FACTOR",
        help="LiDAR densification factor (default: the pipeline's)",
    )
    p.add_argument(
        "--history-mb",
        type=float,
        default=256.0,
        metavar="MB",
        help="at most this many MiB kept alive by the frame history (default 256; 45 D435i "
        "848x480 depth frames are 37)",
    )
    p.add_argument(
        "--max-stamp-ahead",
        type=float,
        default=1.0,
        metavar="S",
        help="refuse frames, scans and detections stamped more than S s ahead of this host's "
        "clock (default 1)",
    )
    p.add_argument(
        "--max-stamp-behind",
        type=float,
        default=10.0,
        metavar="S",
        help="refuse those stamped more than S s behind it (default 10)",
    )
    p.add_argument(
        "--calib-min-period",
        type=float,
        default=1.0,
        metavar="S",
        help="take a new calibration at most every S s (default 1)",
    )
    p.add_argument(
        "--query-workers",
        type=int,
        default=1,
        metavar="N",
        help="threads recomputing queries with another method or shrink (default 1)",
    )
    p.add_argument(
        "--query-backlog",
        type=int,
        default=8,
        metavar="N",
        help="recomputing queries waiting for a worker; more are answered busy (default 8)",
    )
    p.add_argument(
        "--query-ahead",
        type=int,
        default=4,
        metavar="N",
        help="recompute the N parameter sets asked within the last 2 s for each new frame "
        "before they are asked again (default 4; 0: only when asked)",
    )
    p.add_argument(
        "--query-before",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="while a new frame's answer to a recomputing query is computed ahead, answer that "
        "query from the frame before (one frame older; its frame_id says which) instead of "
        "waiting (default; needs --query-ahead > 0; --no-query-before: always wait)",
    )
    p.add_argument(
        "--query-process",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="serve the query endpoint from a process of its own, so that queries never wait "
        "behind fusion's work for Python's lock (default; --no-query-process: in this one)",
    )
    p.add_argument(
        "--track",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="give every object a track_id kept while it is seen, with a smoothed depth "
        "(wastedepth.track; default; positions in the odometry frame when the frames carry the "
        "robot's pose, else the camera frame)",
    )
    p.add_argument(
        "--track-max-missed",
        type=float,
        default=1.0,
        metavar="S",
        help="a track unseen for longer than S seconds ends (default 1.0)",
    )
    add_limit_arguments(p)


# ------------------------------------------------------------------------------- service


class FusionService:
    """Subscriptions, the fusion worker and the queryable; the depth work is the pipeline's,
    the memory :mod:`fusion_history`'s, the decisions :mod:`fusion_state`'s, the messages
    :mod:`fusion_objects`'."""

    def __init__(self, rt: ServiceRuntime, args: argparse.Namespace):
        self.rt, self.args, self.robot = rt, args, args.robot
        self.frames = FrameHistory(args.history, max_bytes=int(args.history_mb * 2**20))
        self.scans = ScanHistory(max(4, int(math.ceil(args.history / 15 * 10)) + 2))
        self.policy = DetectorPolicy(args.detectors, args.stale_after)
        self.rules = WaitRules(
            lidar_tolerance_ns=int(args.lidar_tolerance * 1e9),
            scan_wait_ns=int(args.scan_wait_ms * 1e6),
        )
        self.window = StampWindow(int(args.max_stamp_ahead * 1e9), int(args.max_stamp_behind * 1e9))
        self.queue = DetectionQueue()
        self.pipeline = None
        self.calib_msg: CameraCalibration | None = None
        self.calib_source: str | None = None  # Zenoh id of the ingest that serves it
        self.calib_wanted = threading.Event()  # a published calibration differs: ask
        self.calib_unconfirmed = 0  # such publications since the last query
        # Without any calibration queryable: the last published one, since when, and how many
        # times it changed since the last query.
        self.calib_candidate: CameraCalibration | None = None
        self.candidate_since = 0.0
        self.candidate_changes = 0
        self.pipe_lock = threading.Lock()
        self.tracker = None  # a wastedepth.track.Tracker, made with the calibration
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

    # callbacks (zenoh threads) -----------------------------------------------------------
    def on_calibration(self, key: str, msg: CameraCalibration) -> None:
        """A published calibration: the same as the one in use costs nothing; another is not
        taken from whoever published it, but asks the robot's ingest (see
        :meth:`fetch_calibration`), at most once per ``--calib-min-period``."""
        if msg.robot != self.robot:
            self.rt.rejects.count("key_mismatch", f"{key}: robot {msg.robot!r}")
            return
        if same_calibration(msg, self.calib_msg):
            return
        with self.pipe_lock:
            if self.calib_msg is not None:  # before the first, a publication only says "ask now"
                self.calib_unconfirmed += 1
            if not same_calibration(msg, self.calib_candidate):
                self.calib_candidate, self.candidate_since = msg, time.monotonic()
                self.candidate_changes += 1
        self.calib_wanted.set()

    def calibration_loop(self) -> None:
        """Ask the robot's ingest for its calibration until one is taken, then whenever a
        different one is published, never more often than ``--calib-min-period``. Until the
        first is taken, an unanswered query is asked again sooner (0.05 s, doubling up to that
        period): a session just opened (a restart) may ask before the router routes its query
        to the ingest, and nothing is fused before the calibration."""
        period = self.args.calib_min_period
        retry = CALIB_FIRST_RETRY_S
        while not self.rt.stop.is_set():
            if self.pipeline is not None and not self.calib_wanted.wait(0.2):
                continue
            self.calib_wanted.clear()
            try:
                self.fetch_calibration()
            except Exception as e:  # a closing session, a bug: counted, the loop goes on
                if not self.rt.stop.is_set():
                    self.rt.rejects.count("internal", f"calibration query: {e!r}", exc_info=True)
            if self.pipeline is None:
                self.rt.stop.wait(retry)
                retry = min(2 * retry, period)
            else:
                self.rt.stop.wait(period)

    def fetch_calibration(self) -> None:
        """Query ``camera/calibration`` and take the answer of the ingest it is pinned to (the
        Zenoh id that first answered alone or in agreement); publications that differ from what
        it answers are counted as rejected ``calibration_unverified``, and answers that disagree
        with no pinned ingest among them as ``calibration_conflict``."""
        key = keys.camera_calibration(self.robot)
        answers = []
        for reply in self.transport.get(key, timeout=1.0):
            if reply.payload is None:
                continue
            msg = self.rt.rejects.decode(reply.payload, CameraCalibration, reply.key)
            if msg is not None and msg.robot == self.robot:
                answers.append((reply.replier, msg))
        chosen = choose_calibration(answers, self.calib_source)
        with self.pipe_lock:
            unconfirmed, self.calib_unconfirmed = self.calib_unconfirmed, 0
            candidate, since = self.calib_candidate, self.candidate_since
            changes, self.candidate_changes = self.candidate_changes, 0
        if not answers and self.calib_source in (None, PUBLISHED):
            # No queryable (a robot that only publishes): a published calibration is taken once
            # it has been the only one published for a period; one that keeps changing never.
            if candidate is not None and time.monotonic() - since >= self.args.calib_min_period:
                chosen = PUBLISHED, candidate
            elif changes > 1:
                self.rt.rejects.count(
                    "calibration_unverified",
                    f"{key}: {changes} different calibrations published, no queryable to ask",
                )
            unconfirmed = 0
        if chosen is None:
            if len({r for r, _ in answers}) > 1:
                self.rt.rejects.count(
                    "calibration_conflict",
                    f"{key}: {len(answers)} answers that disagree, none from the pinned ingest",
                )
            if unconfirmed:
                self.rt.rejects.count("calibration_unverified", f"{key}: {unconfirmed} unasked")
            return
        source, msg = chosen
        if source != self.calib_source:
            if self.calib_source is not None:
                self.rt.count("calibration_source_changes")
            self.rt.log.info("calibration from %s (zenoh id %s)", key, source)
            self.calib_source = source
        if unconfirmed and same_calibration(msg, self.calib_msg):
            self.rt.rejects.count(
                "calibration_unverified",
                f"{key}: {unconfirmed} published calibrations that the ingest does not serve",
            )
        self.apply_calibration(key, msg)

    def apply_calibration(self, key: str, msg: CameraCalibration) -> None:
        """Build the pipeline of ``msg`` (nothing to do when it is the one in use)."""
        if same_calibration(msg, self.calib_msg):
            return
        from wastedepth.pipeline import DepthPipeline

        try:
            calib, lidar = msg_to_calibration(msg)
            cfg = {} if self.args.densify is None else {"densify_factor": self.args.densify}
            pipe = DepthPipeline(calib, lidar, _pipeline_config(cfg))
        except WastedepthError as e:
            self.rt.rejects.count("calibration", f"{key}: {e}")
            return
        with self.pipe_lock:
            self.pipeline, self.calib_msg = pipe, msg
            self.fused_cache.reset(pipe)
        if self.args.track:
            cam = calib.camera
            self.tracker = new_tracker(self.tracker, cam.K, cam.size, self.args.track_max_missed)
        self.rt.count("calibrations")
        self.rt.log.info("calibration: %dx%d, LiDAR %s", msg.width, msg.height, msg.lidar.name)

    def on_frame(self, key: str, msg: CameraFrame) -> None:
        if msg.robot != self.robot:
            self.rt.rejects.count("key_mismatch", f"{key}: robot {msg.robot!r}")
            return
        if self.refuse_stamp(key, msg.stamp_ns):
            return
        if msg.depth is not None:
            try:  # a PNG bomb is refused here, never kept to be decoded later
                msg.depth.check_header()
            except ValueError as e:
                self.rt.rejects.count("image", f"{key}: frame {msg.frame_id!r}: {e}")
                return
        try:
            pose = pose_of(msg)
        except ValueError as e:
            self.rt.rejects.count("pose", f"{key}: frame {msg.frame_id!r}: {e}")
            return
        entry = FrameEntry(
            msg.frame_id,
            msg.seq,
            msg.stamp_ns,
            msg.depth,
            msg.depth_scale_m,
            nbytes=retained_bytes(msg.depth),
            T_odom_cam=pose,
        )
        if not self.frames.add(entry):
            self.rt.rejects.count(
                "duplicate_frame", f"{key}: frame id {msg.frame_id!r} came before (the first wins)"
            )
            return
        self.rt.tick("frames")
        self.queue.frame_arrived(msg.frame_id)

    def on_scan(self, key: str, msg: LidarScan) -> None:
        if msg.robot != self.robot:
            self.rt.rejects.count("key_mismatch", f"{key}: robot {msg.robot!r}")
            return
        if self.refuse_stamp(key, msg.stamp_ns):
            return
        try:
            self.scans.add(msg.seq, msg_to_scan(msg))
        except InputError as e:
            self.rt.rejects.count("invalid", f"{key}: {e}")
            return
        self.rt.tick("scans")
        self.rt.count("scans")
        self.queue.scan_arrived()

    def on_detections(self, key: str, msg: Detections) -> None:
        """Queue a detection, unless refused: another robot's or detector's key, a stamp out of
        the window, a stamp that is not its frame's, a second one of that detector and frame.
        The detector policy is applied here, so that detections of detectors not selected
        (a flood of made-up ids) never reach the queue."""
        rt = self.rt
        if msg.robot != self.robot or keys.last_chunk(key) != msg.detector_id:
            rt.rejects.count(
                "key_mismatch", f"{key}: robot {msg.robot!r}, detector {msg.detector_id!r}"
            )
            return
        if self.refuse_stamp(key, msg.stamp_ns):
            return
        # Fully checked before it takes its frame or its detector's freshness: found invalid
        # only when fused, it would have refused the real detections of that frame.
        try:
            why = detections_problem(
                msg.boxes.to_numpy(), msg.scores.to_numpy(), msg.image_width, msg.image_height
            )
        except ValueError as e:
            why = str(e)
        if why is not None:
            rt.rejects.count("invalid", f"{key}: frame {msg.frame_id!r}: {why}")
            return
        entry = self.frames.get(msg.frame_id)
        if entry is not None and entry.stamp_ns != msg.stamp_ns:
            rt.rejects.count(
                "frame_mismatch",
                f"{key}: stamp {msg.stamp_ns} is not frame {msg.frame_id!r}'s {entry.stamp_ns}",
            )
            return
        if not self.policy.accept(msg.detector_id, time.monotonic()):
            rt.drop("detector_not_selected")
            return
        rt.tick("detections")
        outcome = self.queue.put(msg, time.time_ns(), frame_known=entry is not None)
        if outcome == "duplicate":
            rt.rejects.count(
                "duplicate_detection",
                f"{key}: frame {msg.frame_id!r} was detected by {msg.detector_id!r} before",
            )
        elif outcome == "overwritten":
            rt.drop("detections_overwritten")

    def refuse_stamp(self, key: str, stamp_ns: int) -> bool:
        """Count and refuse a stamp outside the window of this host's clock."""
        why = self.window.refuse(stamp_ns, time.time_ns())
        if why is not None:
            self.rt.rejects.count("stamp_skew", f"{key}: {why}")
        return why is not None

    # worker ------------------------------------------------------------------------------
    def run(self) -> None:
        # The cap only bounds how late a stop or a staleness check is seen: held detections
        # are woken by their frame or scan, or at their deadline.
        cap = min(0.1, self.args.stale_after / 2)
        while not self.rt.stop.is_set():
            self.step(cap)

    def step(self, max_wait_s: float) -> None:
        """One round of the worker: take what there is to do, do it, check staleness. Nothing
        raised here ends the service: a bug or a failing publication is counted and logged
        (rejected ``internal``), and the next round goes on."""
        self.rt.beat()
        items = self.queue.take(max_wait_s)
        try:
            self.handle(items)
            self.check_stale(time.monotonic())
        except Exception as e:  # never one of one detection: handle() catches those itself
            self.rt.rejects.count("internal", f"fusion worker: {e!r}", exc_info=True)

    def handle(self, items: list[Pending]) -> None:
        """Plan new and held detections (oldest frame first) and fuse, hold or drop each."""
        rt = self.rt
        with self.pipe_lock:
            pipe = self.pipeline
        admitted = []
        for item in items:
            if pipe is None:
                self.drop(item, "no_calibration")
            else:
                admitted.append(item)
        latest, now_ns = self.latest, time.time_ns()
        published = None if latest is None else latest.msg.stamp_ns
        for item, todo in plan_all(
            admitted, now_ns, self.frames, self.scans, published, self.rules
        ):
            try:
                self.carry_out(pipe, item, todo, now_ns)
            except WastedepthError as e:  # e.g. non-finite boxes, sizes that disagree
                rt.rejects.count("invalid", f"detections of {item.det.frame_id}: {e}")
            except Exception as e:  # a bug, a numerical error, a failing publication
                rt.rejects.count(
                    "internal", f"detections of {item.det.frame_id}: {e!r}", exc_info=True
                )

    def carry_out(self, pipe, item: Pending, todo: Fuse | Hold | Drop, now_ns: int) -> None:
        """Hold, drop or fuse ``item`` as planned, counting scan waits so that ``scan_waits``
        = ``scan_waits_met`` + ``scan_waits_missed`` + those still held."""
        rt = self.rt
        if isinstance(todo, Hold):
            if item.waits_for != todo.reason:
                rt.count(f"{todo.reason}_waits")
            evicted = self.queue.hold(item, todo)
            if evicted is not None:
                self.drop(evicted, "held_overflow")
            return
        if isinstance(todo, Drop):
            self.drop(item, todo.reason)
            return
        if item.waits_for == "scan":
            rt.count("scan_waits_met" if scan_wait_met(item, todo) else "scan_waits_missed")
            rt.latency("scan_wait", (now_ns - item.held_since_ns) / 1e6)
        if todo.clock_jump:
            self.note_clock_jump(todo.entry)
        self.fuse_one(pipe, item.det, item.recv_ns, todo.entry, todo.scan)

    def drop(self, item: Pending, reason: str) -> None:
        """Drop ``item``, counted under ``reason``; one that waited for a scan missed it."""
        self.rt.drop(reason)
        if item.waits_for == "scan":
            self.rt.count("scan_waits_missed")

    def note_clock_jump(self, entry: FrameEntry) -> None:
        """Count and log a clock stepped back, once: publishing ``entry`` starts over from it
        (another detection of that frame in the same round is no second jump)."""
        latest = self.latest
        if latest is None or latest.msg.stamp_ns - entry.stamp_ns <= self.rules.clock_jump_ns:
            return
        self.rt.count("clock_jumps")
        self.rt.log.warning(
            "clock stepped back: frame %s is %.3f s older than the last published one (%s) yet "
            "the newest received; publishing from it on",
            entry.frame_id,
            (latest.msg.stamp_ns - entry.stamp_ns) / 1e9,
            latest.msg.frame_id,
        )

    def fuse_one(self, pipe, det: Detections, recv_ns: int, entry: FrameEntry, scan) -> None:
        t0 = time.perf_counter()
        fused, has_depth = self.fused_for(pipe, entry, scan)
        t1 = time.perf_counter()
        a = self.args
        est, dets, ids = estimate_detections(
            pipe, fused, det, max_boxes=a.max_boxes, method=a.method, shrink=a.shrink
        )
        if len(ids) < det.boxes.shape[0]:
            self.rt.count("boxes_capped", det.boxes.shape[0] - len(ids))
        tracks = self.track(entry, est, dets)
        t2 = time.perf_counter()
        times = (recv_ns, (t1 - t0) * 1e3, (t2 - t1) * 1e3)
        msg = objects_message(
            self.robot,
            det,
            entry,
            est,
            dets,
            camera_depth=has_depth,
            scan=scan,
            times=times,
            now_ns=time.time_ns(),
            ids=ids,
            tracks=tracks,
        )
        self.publish(msg, fused, dets)

    def track(self, entry: FrameEntry, est, dets):
        """The (track_id, TrackState) of each object of ``entry``, or None (``--no-track``, no
        calibration yet, or a frame older than the last tracked: counted)."""
        tracker = self.tracker
        if tracker is None:
            return None
        if tracker.last_ns is not None and entry.stamp_ns < tracker.last_ns:
            self.rt.count("untracked_out_of_order")
            return None
        t0 = time.perf_counter()
        T = entry.T_odom_cam
        tf = tracker.update(entry.stamp_ns, dets.xyxy, dets.class_id, valid_xyz(est), T)
        out = track_states(tf)
        names = dict(enumerate(dets.names))
        with self.map_lock:
            if self.waste_map.frame != map_frame(T):  # the pose came or went: a new map
                self.waste_map = WasteMap(frame=map_frame(T), next_id=self.waste_map.next_id)
                self.rt.count("map_frame_changes")
            self.waste_map.update(
                entry.stamp_ns,
                tf.track_id,
                dets.class_id,
                tf.xyz_ref,
                tf.cov_ref,
                tf.frames_seen,
                names,
            )
        self.rt.latency("track", (time.perf_counter() - t0) * 1e3)
        return out

    def on_map_query(self, req) -> list[tuple[str, bytes, str]]:
        """``query/map``: the waste map, filtered (:mod:`fusion_map`); bad input -> InputError."""
        with self.map_lock:
            payload, enc = map_answer(self.robot, self.waste_map, req.params, time.time_ns())
        self.rt.count("map_queries")
        return [(keys.query_map(self.robot), payload, enc)]

    def on_map_remove(self, req) -> list[tuple[str, bytes, str]]:
        """``map/remove?id=N``: forget entry N (picked up); answers the map left."""
        with self.map_lock:
            payload, enc = remove_answer(self.robot, self.waste_map, req.params, time.time_ns())
        self.rt.count("map_removed")
        return [(keys.map_remove(self.robot), payload, enc)]

    def fused_for(self, pipe, entry: FrameEntry, scan) -> tuple:
        """(fused depth, has camera depth) of ``entry`` with ``scan`` ((seq, scan) or None)."""
        key = (entry.frame_id, None if scan is None else scan[0])
        hit = self.fused_cache.get(pipe, key)
        if hit is not None:
            return hit
        depth = None
        if entry.depth is not None:
            try:
                depth = entry.depth.to_numpy()
            except ValueError as e:
                self.rt.rejects.count("image", f"frame {entry.frame_id}: {e}")
        # The pipeline's result views its reused buffers: keep a copy for later queries.
        fused = pipe.fuse(depth, entry.depth_scale_m, None if scan is None else scan[1]).copy()
        out = (fused, depth is not None)
        self.fused_cache.put(pipe, key, out)
        return out

    def publish(self, msg: ObjectDepths, fused, dets) -> None:
        self.pub.put(msg)
        self.last_accept = time.monotonic()  # objects are fresh while they are being published
        self.serve(Latest(msg, fused, dets, self.last_accept))
        rt = self.rt
        rt.tick("published")
        rt.count("published")
        rt.model_id = msg.model_id
        rt.info["detector"] = msg.detector_id
        if not msg.camera_depth:
            rt.count("without_camera_depth")
        if not msg.lidar:
            rt.count("without_lidar")
        rt.latency("total", msg.latency.total_ms)
        rt.latency("fusion", msg.latency.fusion_ms + msg.latency.estimate_ms)

    def check_stale(self, now: float) -> None:
        latest = self.latest
        if latest is None or latest.msg.stale or now - self.last_accept <= self.args.stale_after:
            return
        msg = stale_copy(latest.msg, time.time_ns())
        self.pub.put(msg)
        self.serve(Latest(msg, latest.fused, latest.dets, latest.published_mono))
        self.rt.count("stale_published")

    # query -------------------------------------------------------------------------------
    def serve(self, latest: Latest) -> None:
        """Queries are answered from ``latest`` from now on (by the query process, when there
        is one, once it has been handed over); the recomputations asked lately start for it at
        once (see :class:`fusion_query.Recomputer`)."""
        self.latest = latest
        self.endpoint.serve(latest)
        if self.query_process is not None:
            self.query_process.serve(latest)
        self.recompute.new_latest(latest)

    def on_query(self, req) -> list[tuple[str, bytes, str]] | None:
        """Answer a query in this process (``--no-query-process``): see
        :class:`fusion_query.QueryEndpoint`."""
        return self.endpoint.on_query(req)

    def start_query_process(self) -> None:
        """Serve the queryable from a process of its own (:mod:`query_process`), which this
        process hands every latest and does the recomputations for."""
        self.query_process = QueryProcess(
            self.args,
            recompute=self.recompute,
            answers=self.answers,
            latest=lambda: self.latest,
            count=self.rt.count,
            busy_text=self.busy_text(),
            answer_before=self.answer_before(),
            info=self.rt.info,
        )
        self.query_process.start()
        self.rt.rates["queries"] = self.query_process.rate

    def query_process_counters(self) -> dict[str, int]:
        """The query process's counters, added to this process's of the same name."""
        if self.query_process is None:
            return {}
        own = self.rt.counters
        return {k: v + own.get(k, 0) for k, v in self.query_process.counters().items()}

    def computed_ahead(self, latest: Latest, p: dict, replies: list) -> None:
        """An answer computed ahead for a new frame: the query process keeps it for its
        queries."""
        if self.query_process is not None:
            self.query_process.computed_ahead(latest, p, replies)

    def current_pipeline(self):
        with self.pipe_lock:
            return self.pipeline

    def count_query(self, name: str, n: int = 1) -> None:
        if name == "queries":
            self.rt.tick("queries")
        self.rt.count(name, n)

    def count_recompute(self, name: str, n: int = 1) -> None:
        """The Recomputer's counts; with a query process, the queries answered ``busy`` and
        those that joined a computation under way are counted there, one by one (here only the
        requests it forwarded are seen, some of them for no query waiting)."""
        if self.query_process is None or name not in ("queries_busy", "recompute_joined"):
            self.rt.count(name, n)

    def answer_before(self) -> float:
        """For how long (s) after a frame was replaced a recomputing query may get its answer
        while the newest one's is computed ahead (see :class:`fusion_query.QueryEndpoint`):
        ``--stale-after``, or 0 (never) with ``--no-query-before`` or ``--query-ahead 0``."""
        on = self.args.query_before and self.args.query_ahead > 0
        return self.args.stale_after if on else 0.0

    def busy_text(self) -> str:
        return (
            f"busy: {self.args.query_backlog} recomputing queries wait already; "
            "ask again, or without method/shrink"
        )

    def answer(self, latest: Latest, p: dict) -> list[tuple[str, bytes, str]]:
        return self.endpoint.answer(latest, p)


# The calibration source of a robot that serves no calibration queryable: its publications.
PUBLISHED = "published"
CALIB_FIRST_RETRY_S = 0.05  # the first wait before asking again for a first calibration


def _pipeline_config(overrides: dict):
    """The pipeline's config object with ``overrides`` (None when there are none)."""
    if not overrides:
        return None
    from wastedepth.fusion import FusionConfig

    return FusionConfig(**overrides)


def check_arguments(args: argparse.Namespace) -> None:
    """The start-up checks of fusion's flags (``up`` runs them before starting anything)."""
    from wastedepth.estimate import canonical_method

    keys.check_name(args.robot, "robot")
    args.method = canonical_method(args.method)
    if not (math.isfinite(args.shrink) and 0 <= args.shrink < 1):
        raise ConfigError(f"--shrink: expected a box fraction in [0, 1), got {args.shrink}")
    for flag, v in (
        ("--lidar-tolerance", args.lidar_tolerance),
        ("--scan-wait-ms", args.scan_wait_ms),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{flag}: expected a finite number >= 0, got {v}")
    for flag, v in (
        ("--stale-after", args.stale_after),
        ("--history-mb", args.history_mb),
        ("--max-stamp-ahead", args.max_stamp_ahead),
        ("--max-stamp-behind", args.max_stamp_behind),
        ("--calib-min-period", args.calib_min_period),
    ):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{flag}: expected a finite number > 0, got {v}")
    for flag, n in (
        ("--history", args.history),
        ("--max-boxes", args.max_boxes),
        ("--query-workers", args.query_workers),
        ("--query-backlog", args.query_backlog),
    ):
        if n < 1:
            raise ConfigError(f"{flag}: expected an integer >= 1, got {n}")
    if args.query_ahead < 0:
        raise ConfigError(f"--query-ahead: expected an integer >= 0, got {args.query_ahead}")
    limits_from_args(args)


def connects_somewhere(args: argparse.Namespace) -> bool:
    """Whether fusion's session is told to connect to an endpoint (a router or a peer), which
    the query process, listening nowhere, connects to as well. A fusion that only listens
    (clients come to it) serves its queries itself."""
    from wastedepth.transport import config_from_args

    return json.loads(config_from_args(args).get_json("connect/endpoints") or "[]") != []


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
        t.subscribe(keys.lidar_scan(r), LidarScan, svc.on_scan, rt.rejects)
        t.subscribe(keys.detections(r), Detections, svc.on_detections, rt.rejects)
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
