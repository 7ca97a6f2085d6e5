"""What fusion takes in (a part of :class:`~wastedepth.services.fusion.FusionService`): frames,
scans and detections from their subscriptions (Zenoh threads), each refused and counted by
reason (another robot's key, a stamp out of the window, a duplicate, an invalid box) before it
is kept or queued for the worker.
"""

from __future__ import annotations

import time

from wastedepth.schemas import keys
from wastedepth.schemas.convert import msg_to_scan, pose_of
from wastedepth.schemas.messages import CameraFrame, DetectionsMsg, LidarScanMsg
from wastedepth.services.fusion_history import FrameEntry, detached, retained_bytes
from wastedepth.services.fusion_state import detections_problem

from wastedepth.errors import InputError


class Intake:
    """The subscription callbacks. Uses the service's ``rt``, ``robot``, ``frames``, ``scans``,
    ``policy``, ``window`` and ``queue``."""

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
        depth = detached(msg.depth)  # its own bytes, not the whole payload (fusion_history.py)
        entry = FrameEntry(
            msg.frame_id,
            msg.seq,
            msg.stamp_ns,
            depth,
            msg.depth_scale_m,
            nbytes=retained_bytes(depth),
            T_odom_cam=pose,
        )
        if not self.frames.add(entry):
            self.rt.rejects.count(
                "duplicate_frame", f"{key}: frame id {msg.frame_id!r} came before (the first wins)"
            )
            return
        self.rt.tick("frames")
        self.queue.frame_arrived(msg.frame_id)

    def on_scan(self, key: str, msg: LidarScanMsg) -> None:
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

    def on_detections(self, key: str, msg: DetectionsMsg) -> None:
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
