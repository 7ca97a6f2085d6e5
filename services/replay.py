"""The replay service: a wastedepth recording's sensor messages published again, at recorded timing.

Reads an MCAP file written by ``wastedepth record`` and publishes, on their keys, the messages the
sensors' side published (camera frames, RGB, calibration, LiDAR scans, simulator ground truth),
paced by their recorded receive times (x ``--rate``; ``--loop`` starts over at the end), so that a
detector and fusion started for that robot recompute their answers from the same inputs; the
recorded detections, objects and statuses are not published. Stamps are moved onto the host clock
(fusion compares them with it) keeping their recorded spacing, and ``--robot`` replays the run as
another robot: see :mod:`wastedepth.recording.core` for how each message is rewritten. Like
ingest, it answers calibration queries (the latest calibration replayed) and, like ingest on start,
publishes each robot's first calibration at once. A payload that does not decode is counted in the
status and skipped, a damaged chunk ends the pass (counted); the service ends after the last
message unless ``--loop``. See ``docs/record.md``.

    python -m wastedepth.services.replay --connect tcp/127.0.0.1:7447 --bag run.mcap --rate 0.5
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections import Counter
from typing import TYPE_CHECKING

from wastedepth.schemas import keys
from wastedepth.schemas.codec import BY_TYPE, encode
from wastedepth.services.common import (
    ServiceRuntime,
    add_service_arguments,
    open_transport,
    run_main,
)

from wastedepth.errors import ConfigError
from wastedepth.recording.core import SENSOR_TYPES, RecordingError, Rewrite, rewrite
from wastedepth.sources.pacing import PaceClock, loop_period_ns
from wastedepth.transport import Transport

if TYPE_CHECKING:
    from wastedepth.recording.mcap_file import Recording

# Message types published without Zenoh's express batching (low-rate, wanted by every reader).
_NOT_EXPRESS = frozenset({"CameraCalibration", "GroundTruth"})
# A message published this much after it was due counts as ``late`` in the status.
LATE_NS = 50_000_000


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-replay", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, instance_default="replay")
    p.set_defaults(robot=None)
    p.add_argument("--bag", required=True, metavar="FILE", help="a wastedepth record MCAP file")
    p.add_argument(
        "--rate",
        type=float,
        default=1.0,
        help="replay speed (default 1 = recorded timing; 0 = as fast as possible)",
    )
    p.add_argument("--loop", action="store_true", help="start over at the end, until stopped")


def counter_name(key: str) -> str:
    """The status counter of a key: ``wastedepth/r1/camera/frame`` -> ``camera_frame``."""
    return "_".join(str(key).split("/")[2:])


class Replayer:
    """Paces and publishes one recording's sensor-side messages (see the module docstring).

    ``robot`` None keeps the recorded robot (or robots); a name rewrites every message to it,
    which needs a recording of one robot. Raises ConfigError for a bad rate or robot and
    :class:`RecordingError` for a recording without sensor messages.
    """

    def __init__(
        self,
        recording: Recording,
        *,
        robot: str | None = None,
        rate: float = 1.0,
        loop: bool = False,
    ):
        if not (math.isfinite(rate) and rate >= 0):
            raise ConfigError(f"--rate: expected a finite number >= 0, got {rate}")
        if robot is not None:
            keys.check_name(robot, "robot")
            if len(recording.robots) > 1:
                raise ConfigError(
                    f"{recording.path}: holds robots {', '.join(recording.robots)}; replaying it "
                    f"as robot {robot!r} would mix them (leave --robot out)"
                )
        if not any(c.message_type in SENSOR_TYPES for c in recording.channels):
            found = ", ".join(sorted({c.message_type for c in recording.channels})) or "nothing"
            raise RecordingError(
                f"{recording.path}: no sensor messages to replay (it holds {found})"
            )
        self.recording = recording
        self.robot = robot
        self.rate = float(rate)
        self.loop = loop
        self.passes = 0
        self.published: Counter[str] = Counter()
        self._calib: dict[str, bytes] = {}
        self._lock = threading.Lock()

    @property
    def status_robot(self) -> str:
        """The robot under which the service reports itself (``*`` when it replays several)."""
        if self.robot is not None:
            return self.robot
        robots = self.recording.robots
        return robots[0] if len(robots) == 1 else keys.ANY

    def target_key(self, key: str) -> str:
        return key if self.robot is None else keys.with_robot(key, self.robot)

    def calibration_reply(self, robot: str) -> list[tuple[str, bytes, str]]:
        """The calibration queryable's answer: the latest calibration replayed for ``robot``
        (none before the first)."""
        key = keys.camera_calibration(robot)
        with self._lock:
            payload = self._calib.get(key)
        return [] if payload is None else [(key, payload, "")]

    def run(self, t: Transport, rt: ServiceRuntime) -> None:
        """Publish pass after pass (one without ``loop``) until the end or ``rt.stop``."""
        pubs: dict[str, object] = {}
        for robot in [self.robot] if self.robot else self.recording.robots:
            t.queryable(
                keys.camera_calibration(robot), lambda _req, r=robot: self.calibration_reply(r)
            )
        seq_span = 0
        while not rt.stop.is_set():
            seq_span = max(seq_span, self._one_pass(t, rt, pubs, seq_span))
            self.passes += 1
            rt.info["passes"] = str(self.passes)
            if not self.loop:
                break

    def _one_pass(self, t: Transport, rt: ServiceRuntime, pubs: dict, seq_span: int) -> int:
        """One pass over the recording; returns the largest sequence number seen + 1. A corrupt
        chunk ends the pass (counted as rejected ``corrupt``), never the service."""
        paced = self.rate > 0
        clock = PaceClock.starting_now(self.recording.start_ns, self.rate if paced else 1.0)
        how = Rewrite(clock, self.robot, self.passes, seq_span)
        top = 0
        try:
            self._prime_calibration(t, rt, pubs, how)
            for rec in self.recording.messages(SENSOR_TYPES):
                late_ns = clock.wait(rec.log_time_ns, rt.stop) if paced else 0
                if late_ns is None or rt.stop.is_set():
                    break
                if late_ns > LATE_NS:
                    rt.count("late")
                top = max(top, self._publish(t, rt, pubs, rec, how))
        except RecordingError as e:
            rt.rejects.count("corrupt", str(e))
        if paced and self.loop:  # the next pass begins one mean message interval after the last
            rec = self.recording
            period = loop_period_ns(rec.end_ns - rec.start_ns, rec.message_count)
            clock.wait(rec.start_ns + period, rt.stop)
        return top

    def _prime_calibration(self, t: Transport, rt: ServiceRuntime, pubs: dict, how) -> None:
        """Publish each robot's first recorded calibration at once (counted as
        ``calibration_primed``), as ingest does on start: a recording begun mid-run may hold
        frames before its first periodic calibration, which fusion could not fuse."""
        wanted = {c.topic for c in self.recording.channels if c.message_type == "CameraCalibration"}
        for rec in self.recording.messages({"CameraCalibration"}):
            if rec.key in wanted:
                wanted.discard(rec.key)
                self._publish(t, rt, pubs, rec, how, counter="calibration_primed")
            if not wanted:
                break

    def _publish(self, t, rt, pubs: dict, rec, how, counter: str | None = None) -> int:
        """Decode, rewrite and publish one recorded message; returns its sequence number + 1
        (0 without one, or when it does not decode: counted as rejected)."""
        msg = rt.rejects.decode(rec.payload, BY_TYPE[rec.message_type], rec.key)
        if msg is None:
            return 0
        key = self.target_key(rec.key)
        payload = encode(rewrite(msg, how, time.time_ns()))
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = t.publisher(key, express=rec.message_type not in _NOT_EXPRESS)
        pub.put(payload)
        if rec.message_type == "CameraCalibration":
            with self._lock:
                self._calib[key] = payload
        name = counter or counter_name(key)
        rt.count(name)
        rt.tick(name)
        self.published[key] += 1
        return getattr(msg, "seq", -1) + 1


def run(args: argparse.Namespace) -> int:
    from wastedepth.recording.mcap_file import open_recording  # mcap: the record extra

    recording = open_recording(args.bag, salvage=True)
    replayer = Replayer(recording, robot=args.robot, rate=args.rate, loop=args.loop)
    log = logging.getLogger("wastedepth.replay")
    if recording.salvaged is not None:
        log.warning("%s", recording.salvaged)
    with open_transport(args, log) as t:
        rt = ServiceRuntime(
            t,
            service="replay",
            robot=replayer.status_robot,
            instance=args.instance,
            status_period_s=args.status_period,
            heartbeat=args.heartbeat,
        )
        rt.info.update(source=f"replay:{recording.path}", rate=str(args.rate))
        rt.start()
        try:
            replayer.run(t, rt)
        finally:
            rt.shutdown()
    total = sum(replayer.published.values())
    log.info("replayed %d messages in %d pass(es) from %s", total, replayer.passes, args.bag)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
