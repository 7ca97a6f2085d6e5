"""The fusion worker (a part of :class:`~wastedepth.services.fusion.FusionService`): takes the
queued detections, plans each (:mod:`fusion_state`: fuse, hold or drop), fuses a frame with its
scan, estimates and tracks the objects, publishes them, and republishes them ``stale`` when
detections stop.
"""

from __future__ import annotations

import time

from wastedepth.schemas.messages import DetectionsMsg, ObjectDepthsMsg
from wastedepth.services.fusion_history import FrameEntry
from wastedepth.services.fusion_objects import (
    Latest,
    estimate_detections,
    objects_message,
    stale_copy,
    track_states,
)
from wastedepth.services.fusion_state import Drop, Fuse, Hold, Pending, plan_all, scan_wait_met

from wastedepth.errors import WastedepthError
from wastedepth.track import WasteMap, map_frame, valid_xyz


class Worker:
    """The worker thread's rounds. Uses the service's ``rt``, ``args``, ``robot``, ``frames``,
    ``scans``, ``rules``, ``queue``, the calibration's ``pipeline``/``tracker`` and ``pub``."""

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

    def fuse_one(self, pipe, det: DetectionsMsg, recv_ns: int, entry: FrameEntry, scan) -> None:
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

    def publish(self, msg: ObjectDepthsMsg, fused, dets) -> None:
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
