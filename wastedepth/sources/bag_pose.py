"""The robot's pose in a bag, for a :class:`~wastedepth.sources.bag.BagSource` (a part of it):
the odometry topic chosen (``/tf``'s ``odom`` -> ``base_link``, or a ``nav_msgs/Odometry``
topic), ``T_base_cam`` from ``/tf_static``, the odometry messages read into a
:class:`~wastedepth.sources.pose.PoseTrack` and each colour frame given the camera's pose
(``T_odom_cam`` of its event)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

from wastedepth.errors import WastedepthError
from wastedepth.sources import pose as odometry
from wastedepth.sources import rosmsg
from wastedepth.sources.bag_topics import TF_MESSAGE, TF_STATIC_TOPIC
from wastedepth.sources.base import CameraEvent, Event


class BagPose:
    """The pose part of a BagSource (its ``rgb_topic``, ``camera_frame``, ``_fail``, ``_convert``
    and ``_stats``); sets ``pose_topic``, ``odom_frame``, ``base_frame``."""

    def _pose_setup(self, bag, cam_frame, topic, odom_frame, base_frame) -> None:
        """Choose the odometry topic and read ``T_base_cam`` from /tf_static (see
        ``pose_topic``). An asked topic the bag lacks, or a pose without a path from the base
        to the camera in /tf_static, is an InputError; found by itself, it is left out."""
        self.pose_topic, self._T_base_cam = None, None
        self.odom_frame = rosmsg.frame_name(odom_frame or odometry.DEFAULT_ODOM_FRAME)
        self.base_frame = rosmsg.frame_name(base_frame or odometry.DEFAULT_BASE_FRAME)
        if topic == "" or not self.rgb_topic:
            return
        asked = topic is not None
        if asked:
            if topic not in bag.types or not bag.counts[topic]:
                raise self._fail(f"--pose-topic {topic}: no messages on it in the bag")
            if bag.types[topic] not in (TF_MESSAGE, odometry.ODOMETRY):
                raise self._fail(
                    f"--pose-topic {topic}: {bag.types[topic]} is no TFMessage or Odometry"
                )
        else:
            odoms = [t for t, ty in bag.types.items() if ty == odometry.ODOMETRY and bag.counts[t]]
            tf = bag.types.get(odometry.TF_TOPIC) == TF_MESSAGE and bag.counts[odometry.TF_TOPIC]
            topic = odometry.TF_TOPIC if tf else (odoms[0] if len(odoms) == 1 else None)
            if topic is None:
                return
        statics = list(bag.messages(TF_STATIC_TOPIC)) if TF_STATIC_TOPIC in bag.types else []
        edges = self._convert(TF_STATIC_TOPIC, rosmsg.tf_edges, statics)
        cam = rosmsg.frame_name(cam_frame or rosmsg.DEFAULT_CAMERA_FRAME)
        T = rosmsg.transform_between(edges, self.base_frame, cam)
        if T is None:
            if asked:
                raise self._fail(
                    f"--pose-topic {topic}: no transform {self.base_frame} -> {cam} in "
                    f"{TF_STATIC_TOPIC} (give --base-frame, --camera-frame)"
                )
            return
        self.pose_topic, self._T_base_cam = topic, T

    def _pose_message(self, bag, conn, raw, poses, errors) -> None:
        """One /tf or Odometry message into ``poses`` (one that does not convert: counted)."""
        try:
            msg = bag.reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == TF_MESSAGE:
                poses.extend(odometry.tf_poses(msg, self.odom_frame, self.base_frame))
            else:
                poses.add(*odometry.odometry_pose(msg))
        except (*errors, WastedepthError, ArithmeticError, AttributeError):
            self._stats["decode_errors"] += 1

    def _posed(self, events: Iterator[Event], poses) -> Iterator[Event]:
        """``events`` with each camera frame's pose (an event leaves the reorder window half a
        second after its stamp: the odometry around it has been read)."""
        for ev in events:
            if self.pose_topic and isinstance(ev, CameraEvent):
                T = poses.camera_at(ev.stamp_ns, self._T_base_cam)
                if T is None:
                    self._stats["frames_without_pose"] += 1
                else:
                    ev = replace(ev, T_odom_cam=T)
            yield ev
