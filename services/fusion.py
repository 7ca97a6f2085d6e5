"""The fusion service: camera depth + LiDAR + detections -> ObjectDepths, and the query endpoint.

Subscribes, under ``wastedepth/<robot>/``: ``camera/frame`` (kept in a bounded history of
``--history`` frames), ``lidar/scan`` (a bounded history of scans), ``camera/calibration`` and
``detections/*``. Each Detections message is fused with **its own frame**, found by frame id in
the history (a late detection from a remote GPU still meets its frame; one whose frame has left
the history is dropped and counted, never fused with another frame), and with the LiDAR scan
nearest that frame's stamp within ``--lidar-tolerance``. Without camera depth it fuses
LiDAR-only, without scans camera-only (flagged in the message). When detections stop for
``--stale-after`` s the last objects are republished with ``stale`` set.

Detector policy (``--detectors``): ``*`` (default) uses whichever detector currently delivers,
sticking to one while it stays fresh and moving to another when it goes stale; a comma-separated
list is an order of preference: the first fresh one in the list is used, others are ignored.

Query endpoint ``wastedepth/<robot>/query/objects`` (see ``schemas/README.md``): the latest
ObjectDepths; parameters ``method``, ``shrink`` (recomputed on the stored fused depth of the
latest frame), ``min_score``, ``max_age`` (s), ``format=json``.

    python -m wastedepth.services.fusion --connect tcp/127.0.0.1:7447 --robot r1
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np
from wastedepth.schemas import keys
from wastedepth.schemas.codec import encode, encode_json
from wastedepth.schemas.convert import msg_to_calibration, msg_to_detections, msg_to_scan
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    Detections,
    Latencies,
    LidarScan,
    ObjectDepth,
    ObjectDepths,
)
from wastedepth.services.common import ServiceRuntime, add_service_arguments, run_main

from wastedepth.errors import InputError, WastedepthError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-fusion", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    from wastedepth.estimate import DEFAULT_METHOD, DEFAULT_SHRINK

    add_service_arguments(p, instance_default="fusion")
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
        "--stale-after",
        type=float,
        default=0.5,
        metavar="S",
        help="detections older than this mark objects stale (default 0.5 s)",
    )
    p.add_argument(
        "--densify",
        type=int,
        default=None,
        metavar="FACTOR",
        help="LiDAR densification factor (default: the pipeline's)",
    )


# ------------------------------------------------------------------------------- state


@dataclass(eq=False)
class FrameEntry:
    """A camera frame kept for fusion: its depth (still as the wire image) and identity."""

    frame_id: str
    seq: int
    stamp_ns: int
    depth: object  # schemas.Image | None
    depth_scale_m: float


class FrameHistory:
    """The last ``size`` camera frames by frame id (bounded; oldest evicted first)."""

    def __init__(self, size: int):
        self._d: OrderedDict[str, FrameEntry] = OrderedDict()
        self._size = max(1, size)
        self._lock = threading.Lock()

    def add(self, e: FrameEntry) -> None:
        with self._lock:
            self._d[e.frame_id] = e
            while len(self._d) > self._size:
                self._d.popitem(last=False)

    def get(self, frame_id: str) -> FrameEntry | None:
        with self._lock:
            return self._d.get(frame_id)

    def newest_stamp(self) -> int:
        with self._lock:
            return next(reversed(self._d.values())).stamp_ns if self._d else 0


class ScanHistory:
    """The last ``size`` LiDAR scans; ``nearest(stamp)`` within a tolerance."""

    def __init__(self, size: int = 10):
        self._d: deque = deque(maxlen=size)
        self._lock = threading.Lock()

    def add(self, seq: int, scan) -> None:
        with self._lock:
            self._d.append((seq, scan))

    def nearest(self, stamp_ns: int, tol_ns: int):
        """(seq, scan) of the scan nearest ``stamp_ns``, or None when none is within ``tol_ns``."""
        with self._lock:
            best = min(self._d, key=lambda s: abs(s[1].stamp_ns - stamp_ns), default=None)
        if best is None or abs(best[1].stamp_ns - stamp_ns) > tol_ns:
            return None
        return best


class DetectorPolicy:
    """Which detector's detections to fuse (see the module docstring)."""

    def __init__(self, preferred: str, stale_after_s: float):
        self.preferred = [d for d in preferred.split(",") if d and d != "*"] or None
        self.stale_after = stale_after_s
        self.last_seen: dict[str, float] = {}
        self.current: str | None = None

    def accept(self, detector_id: str, now: float) -> bool:
        if self.preferred is not None and detector_id not in self.preferred:
            return False
        self.last_seen[detector_id] = now
        fresh = {d for d, t in self.last_seen.items() if now - t <= self.stale_after}
        if self.preferred is not None:
            self.current = next(d for d in self.preferred if d in fresh)
        elif self.current not in fresh:
            self.current = detector_id
        return detector_id == self.current


@dataclass(eq=False)
class Latest:
    """What the query endpoint serves: the last published message, its inputs and encodings."""

    msg: ObjectDepths
    fused: object  # FusedDepth
    dets: object  # types.Detections
    published_mono: float
    payload: dict[str, bytes] = field(default_factory=dict)

    def encoded(self, fmt: str) -> bytes:
        p = self.payload.get(fmt)
        if p is None:
            p = self.payload[fmt] = encode_json(self.msg) if fmt == "json" else encode(self.msg)
        return p


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def objects_from_estimate(est, dets, stale: bool = False) -> list[ObjectDepth]:
    """One ObjectDepth per detection from the pipeline's ObjectDepths (NaN -> None)."""
    labels = dets.labels
    valid = np.asarray(est.valid)
    out = []
    for i in range(len(dets)):
        ok = bool(valid[i])
        xyz = est.xyz_m[i]
        out.append(
            ObjectDepth(
                id=i,
                class_id=int(dets.class_id[i]),
                class_name=labels[i],
                score=round(float(dets.score[i]), 4),
                box=tuple(float(v) for v in dets.xyxy[i]),
                depth_m=_num(est.depth_m[i]) if ok else None,
                xyz_m=tuple(float(v) for v in xyz) if ok and np.all(np.isfinite(xyz)) else None,
                method=est.method,
                n_points=int(est.n_points[i]),
                spread_m=_num(est.spread_m[i]),
                frac_camera=_num(est.frac_camera[i]) or 0.0,
                frac_lidar=_num(est.frac_lidar[i]) or 0.0,
                stale=stale,
            )
        )
    return out


def _params(req_params: dict[str, str]) -> dict:
    """Parse and check query parameters; InputError (-> reply error) on a bad one."""
    from wastedepth.estimate import canonical_method

    out: dict = {}
    for k, v in req_params.items():
        try:
            if k == "method":
                out[k] = canonical_method(v)
            elif k == "shrink":
                out[k] = float(v)
                if not 0 <= out[k] < 1:
                    raise ValueError("must be in [0, 1)")
            elif k in ("min_score", "max_age"):
                out[k] = float(v)
            elif k == "format":
                if v not in ("json", "msgpack"):
                    raise ValueError("expected json or msgpack")
                out[k] = v
            else:
                raise ValueError(
                    "unknown parameter (known: method, shrink, min_score, max_age, format)"
                )
        except ValueError as e:
            raise InputError(f"query parameter {k}={v!r}: {e}") from None
    return out


# ------------------------------------------------------------------------------- service


class FusionService:
    """Subscriptions, the fusion worker and the queryable; the depth work is the pipeline's."""

    def __init__(self, rt: ServiceRuntime, args: argparse.Namespace):
        self.rt, self.args, self.robot = rt, args, args.robot
        self.frames = FrameHistory(args.history)
        self.scans = ScanHistory(max(4, int(math.ceil(args.history / 15 * 10)) + 2))
        self.policy = DetectorPolicy(args.detectors, args.stale_after)
        self.pending: dict[str, tuple[Detections, int]] = {}
        self.waiting: deque[tuple[Detections, int]] = deque(maxlen=16)
        self.cond = threading.Condition()
        self.pipeline = None
        self.calib_msg: CameraCalibration | None = None
        self.pipe_lock = threading.Lock()
        self.latest: Latest | None = None
        self.last_accept = 0.0
        self.fused_cache: OrderedDict[str, tuple] = OrderedDict()

    # callbacks (zenoh threads) -----------------------------------------------------------
    def on_calibration(self, key: str, msg: CameraCalibration) -> None:
        if self.calib_msg is not None and msg.model_copy(
            update={"stamp_ns": 0}
        ) == self.calib_msg.model_copy(update={"stamp_ns": 0}):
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
            self.fused_cache.clear()
        self.rt.log.info("calibration: %dx%d, LiDAR %s", msg.width, msg.height, msg.lidar.name)

    def on_frame(self, key: str, msg: CameraFrame) -> None:
        if msg.robot != self.robot:
            self.rt.rejects.count("key_mismatch", f"{key}: robot {msg.robot!r}")
            return
        self.frames.add(
            FrameEntry(msg.frame_id, msg.seq, msg.stamp_ns, msg.depth, msg.depth_scale_m)
        )
        self.rt.tick("frames")
        with self.cond:
            if self.waiting:
                self.cond.notify()

    def on_scan(self, key: str, msg: LidarScan) -> None:
        if msg.robot != self.robot:
            self.rt.rejects.count("key_mismatch", f"{key}: robot {msg.robot!r}")
            return
        try:
            self.scans.add(msg.seq, msg_to_scan(msg))
        except InputError as e:
            self.rt.rejects.count("invalid", f"{key}: {e}")
            return
        self.rt.tick("scans")

    def on_detections(self, key: str, msg: Detections) -> None:
        if msg.robot != self.robot or keys.last_chunk(key) != msg.detector_id:
            self.rt.rejects.count(
                "key_mismatch", f"{key}: robot {msg.robot!r}, detector {msg.detector_id!r}"
            )
            return
        self.rt.tick("detections")
        with self.cond:
            if msg.detector_id in self.pending:
                self.rt.drop("detections_overwritten")
            self.pending[msg.detector_id] = (msg, time.time_ns())
            self.cond.notify()

    # worker ------------------------------------------------------------------------------
    def run(self) -> None:
        while not self.rt.stop.is_set():
            with self.cond:
                self.cond.wait_for(
                    lambda: self.pending or self.rt.stop.is_set(),
                    timeout=min(0.1, self.args.stale_after / 2),
                )
                batch = list(self.pending.values()) + list(self.waiting)
                self.pending.clear()
                self.waiting.clear()
            now = time.monotonic()
            for msg, recv_ns in sorted(batch, key=lambda b: b[0].stamp_ns):
                if self.policy.accept(msg.detector_id, now):
                    try:
                        self.fuse_one(msg, recv_ns)
                    except WastedepthError as e:  # e.g. non-finite boxes, sizes that disagree
                        self.rt.rejects.count("invalid", f"detections of {msg.frame_id}: {e}")
                else:
                    self.rt.drop("detector_not_selected")
            self.check_stale(now)

    def fuse_one(self, det: Detections, recv_ns: int) -> None:
        rt = self.rt
        with self.pipe_lock:
            pipe = self.pipeline
        if pipe is None:
            rt.drop("no_calibration")
            return
        entry = self.frames.get(det.frame_id)
        if entry is None:
            if det.stamp_ns > self.frames.newest_stamp() and time.time_ns() - recv_ns < 0.3e9:
                self.waiting.append((det, recv_ns))  # its frame is still on the way
            else:
                rt.drop("frame_not_in_history")
            return
        latest = self.latest
        if latest is not None and entry.stamp_ns < latest.msg.stamp_ns:
            rt.drop("older_than_published")  # published objects never go back in time
            return
        t0 = time.perf_counter()
        fused, has_depth, scan = self.fused_for(pipe, entry)
        t1 = time.perf_counter()
        dets = msg_to_detections(det)
        est = pipe.estimate(
            fused, dets, masks=dets.masks, method=self.args.method, shrink=self.args.shrink
        )
        t2 = time.perf_counter()
        self.publish(
            det, entry, fused, dets, est, has_depth, scan, recv_ns, (t1 - t0) * 1e3, (t2 - t1) * 1e3
        )

    def fused_for(self, pipe, entry: FrameEntry):
        """The fused depth of ``entry`` (cached for the last few frames)."""
        with self.pipe_lock:
            hit = self.fused_cache.get(entry.frame_id)
        if hit is not None:
            return hit
        depth = None
        if entry.depth is not None:
            try:
                depth = entry.depth.to_numpy()
            except ValueError as e:
                self.rt.rejects.count("image", f"frame {entry.frame_id}: {e}")
        scan = self.scans.nearest(entry.stamp_ns, int(self.args.lidar_tolerance * 1e9))
        # The pipeline's result views its reused buffers: keep a copy for later queries.
        fused = pipe.fuse(depth, entry.depth_scale_m, None if scan is None else scan[1]).copy()
        out = (fused, depth is not None, scan)
        with self.pipe_lock:  # not if a new calibration replaced the pipeline meanwhile
            if self.pipeline is pipe:
                self.fused_cache[entry.frame_id] = out
                while len(self.fused_cache) > 4:
                    self.fused_cache.popitem(last=False)
        return out

    def publish(self, det, entry, fused, dets, est, has_depth, scan, recv_ns, fuse_ms, est_ms):
        now = time.time_ns()
        msg = ObjectDepths(
            robot=self.robot,
            frame_id=entry.frame_id,
            seq=entry.seq,
            stamp_ns=entry.stamp_ns,
            detector_id=det.detector_id,
            model_id=det.model_id,
            method=est.method,
            shrink=float(est.shrink),
            objects=objects_from_estimate(est, dets),
            camera_depth=has_depth,
            lidar=scan is not None,
            lidar_seq=None if scan is None else scan[0],
            lidar_offset_ms=None if scan is None else (scan[1].stamp_ns - entry.stamp_ns) / 1e6,
            latency=Latencies(
                inference_ms=det.inference_ms,
                detection_ms=(recv_ns - entry.stamp_ns) / 1e6,
                fusion_ms=fuse_ms,
                estimate_ms=est_ms,
                total_ms=(now - entry.stamp_ns) / 1e6,
            ),
            published_ns=now,
        )
        self.pub.put(msg)
        self.last_accept = time.monotonic()  # objects are fresh while they are being published
        self.latest = Latest(msg, fused, dets, self.last_accept)
        rt = self.rt
        rt.tick("published")
        rt.count("published")
        rt.model_id = det.model_id
        rt.info["detector"] = det.detector_id
        if not has_depth:
            rt.count("without_camera_depth")
        if scan is None:
            rt.count("without_lidar")
        rt.latency("total", msg.latency.total_ms)
        rt.latency("fusion", fuse_ms + est_ms)

    def check_stale(self, now: float) -> None:
        latest = self.latest
        if latest is None or latest.msg.stale or now - self.last_accept <= self.args.stale_after:
            return
        objs = [o.model_copy(update={"stale": True}) for o in latest.msg.objects]
        msg = latest.msg.model_copy(
            update={"stale": True, "objects": objs, "published_ns": time.time_ns()}
        )
        self.pub.put(msg)
        self.latest = Latest(msg, latest.fused, latest.dets, latest.published_mono)
        self.rt.count("stale_published")

    # query -------------------------------------------------------------------------------
    def on_query(self, req) -> list[tuple[str, bytes, str]]:
        p = _params(req.params)
        latest = self.latest
        if latest is None:
            raise InputError(f"{self.robot}: no objects yet")
        self.rt.tick("queries")
        fmt = p.get("format", "msgpack")
        enc = "application/json" if fmt == "json" else "application/msgpack"
        key = keys.query_objects(self.robot)
        msg = latest.msg
        method = p.get("method", msg.method)
        shrink = p.get("shrink", msg.shrink)
        if (
            "min_score" not in p
            and "max_age" not in p
            and method == msg.method
            and shrink == msg.shrink
        ):
            return [(key, latest.encoded(fmt), enc)]
        if method != msg.method or shrink != msg.shrink:
            with self.pipe_lock:
                pipe = self.pipeline
            est = pipe.estimate(
                latest.fused, latest.dets, masks=latest.dets.masks, method=method, shrink=shrink
            )
            msg = msg.model_copy(
                update={
                    "method": est.method,
                    "shrink": float(shrink),
                    "objects": objects_from_estimate(est, latest.dets, stale=msg.stale),
                }
            )
        objs = msg.objects
        if "min_score" in p:
            objs = [o for o in objs if o.score >= p["min_score"]]
        if "max_age" in p and (time.time_ns() - msg.stamp_ns) / 1e9 > p["max_age"]:
            objs = []
        msg = msg.model_copy(update={"objects": objs})
        return [(key, encode_json(msg) if fmt == "json" else encode(msg), enc)]


def _pipeline_config(overrides: dict):
    """The pipeline's config object with ``overrides`` (None when there are none)."""
    if not overrides:
        return None
    from wastedepth.fusion import FusionConfig

    return FusionConfig(**overrides)


def run(args: argparse.Namespace) -> int:
    from wastedepth.estimate import canonical_method
    from wastedepth.transport import Transport, config_from_args

    keys.check_name(args.robot, "robot")
    args.method = canonical_method(args.method)
    with Transport.open(config_from_args(args)) as t:
        rt = ServiceRuntime(
            t,
            service="fusion",
            robot=args.robot,
            instance=args.instance,
            status_period_s=args.status_period,
        )
        svc = FusionService(rt, args)
        svc.pub = t.publisher(keys.objects(args.robot))
        rt.info.update(method=args.method, shrink=str(args.shrink), detectors=args.detectors)
        r = args.robot
        t.subscribe(keys.camera_calibration(r), CameraCalibration, svc.on_calibration, rt.rejects)
        t.subscribe(keys.camera_frame(r), CameraFrame, svc.on_frame, rt.rejects)
        t.subscribe(keys.lidar_scan(r), LidarScan, svc.on_scan, rt.rejects)
        t.subscribe(keys.detections(r), Detections, svc.on_detections, rt.rejects)
        t.queryable(keys.query_objects(r), svc.on_query)
        rt.start()
        for reply in t.get(keys.camera_calibration(r), timeout=1.0):
            if reply.payload is not None:
                msg = rt.rejects.decode(reply.payload, CameraCalibration, reply.key)
                if msg is not None:
                    svc.on_calibration(reply.key, msg)
        try:
            svc.run()
        finally:
            rt.shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
