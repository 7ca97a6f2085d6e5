"""Which calibration fusion trusts, and the pipeline built from it (a part of
:class:`~wastedepth.services.fusion.FusionService`).

A calibration is taken only from the calibration queryable of the robot's ingest (pinned by its
Zenoh id), at most once per ``--calib-min-period``: a published one that differs only prompts
that query (a robot with no calibration queryable: a published calibration once it has been the
only one published for that period; one that keeps changing is never taken).
"""

from __future__ import annotations

import threading
import time

from wastedepth.schemas import keys
from wastedepth.schemas.convert import msg_to_calibration
from wastedepth.schemas.messages import CameraCalibration
from wastedepth.services.fusion_state import choose_calibration, same_calibration

from wastedepth.errors import WastedepthError
from wastedepth.fusion_options import config_from_args
from wastedepth.track import new_tracker

# The calibration source of a robot that serves no calibration queryable: its publications.
PUBLISHED = "published"
CALIB_FIRST_RETRY_S = 0.05  # the first wait before asking again for a first calibration


class CalibrationTrust:
    """Fusion's calibration: what it was told, whom it trusts, the pipeline it built. Uses
    the service's ``rt``, ``args``, ``robot``, ``transport``, ``pipe_lock``, ``fused_cache``."""

    def init_calibration(self) -> None:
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
        self.tracker = None  # a wastedepth.track.Tracker, made with the calibration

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
            pipe = DepthPipeline(calib, lidar, config_from_args(self.args))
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
