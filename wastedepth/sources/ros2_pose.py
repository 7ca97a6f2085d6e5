"""The robot's pose from a ROS 2 robot's topics, for a
:class:`~wastedepth.sources.ros2.TopicsSource` (a part of it, whatever transport carries the
samples): ``/tf`` (``odom`` -> ``base_link``) or the one ``nav_msgs/Odometry`` publisher, read
into a :class:`~wastedepth.sources.pose.PoseTrack` in the order the samples come, and each colour
frame given the camera's pose with ``/tf_static``'s ``base_link`` -> camera (as
:mod:`wastedepth.sources.bag_pose` does for a bag)."""

from __future__ import annotations

from dataclasses import replace

from wastedepth.errors import InputError, WastedepthError
from wastedepth.ros2 import types as rt
from wastedepth.ros2 import wire
from wastedepth.sources import pose as odometry
from wastedepth.sources import rosmsg
from wastedepth.sources.base import CameraEvent, Event

TF_STATIC = "/tf_static"


class TopicsPose:
    """The pose part of a TopicsSource (its ``topics``, ``types``, ``_subscribe``,
    ``_can_subscribe_tf``, ``_tf_msgs``, ``_lock``, ``camera_frame``, ``_frame_names`` and
    ``_count``); sets ``pose_topic``, ``odom_frame``, ``base_frame`` and ``poses``."""

    def _pose_choose(self, seen: dict, topic, odom_frame, base_frame) -> None:
        """Choose the odometry topic (``topic``: a flag, None = ``/tf`` when published, else the
        one Odometry publisher; ``""`` = none) and subscribe it. A flag naming a topic nobody
        publishes, one of another type, or one this transport cannot read is an InputError."""
        self.odom_frame = rosmsg.frame_name(odom_frame or odometry.DEFAULT_ODOM_FRAME)
        self.base_frame = rosmsg.frame_name(base_frame or odometry.DEFAULT_BASE_FRAME)
        self.poses = odometry.PoseTrack()
        self._T_base_cam = None
        self.pose_topic = None
        kinds = (rt.TF_MESSAGE, odometry.ODOMETRY)
        if topic:
            topic = wire.topic_name(topic)
            if topic not in seen:
                raise InputError(f"--pose-topic {topic}: nobody publishes it")
            if seen[topic][0] not in kinds:
                raise InputError(f"--pose-topic {topic}: {seen[topic][0]} is no TFMessage or "
                                 "Odometry")  # fmt: skip
            if not self._can_subscribe_tf():
                raise InputError(f"--pose-topic {topic}: not readable over this transport")
        elif topic is None and self.topics["rgb"] and self._can_subscribe_tf():
            odoms = [t for t, (ty, _) in seen.items() if ty == odometry.ODOMETRY]
            tf = odometry.TF_TOPIC if odometry.TF_TOPIC in seen else None
            topic = tf or (odoms[0] if len(odoms) == 1 else None)
        if not topic:
            return
        self.pose_topic = topic
        self.types[topic] = seen[topic][0]
        self._subscribe(topic, latched=False)

    def _pose_sample(self, msg) -> None:
        """One /tf or Odometry message into :attr:`poses` (any thread; one that does not convert:
        counted)."""
        try:
            if self.types[self.pose_topic] == rt.TF_MESSAGE:
                samples = list(odometry.tf_poses(msg, self.odom_frame, self.base_frame))
            else:
                samples = [odometry.odometry_pose(msg)]
        except (WastedepthError, ValueError, ArithmeticError, AttributeError):
            self._count("decode_errors")
            return
        with self._lock:
            self.poses.extend(samples)

    def _posed(self, ev: Event) -> Event:
        """``ev`` with the camera's pose at its stamp, when the odometry and /tf_static tell."""
        if self.pose_topic is None or not isinstance(ev, CameraEvent):
            return ev
        with self._lock:
            if self._T_base_cam is None and self._tf_msgs:
                try:
                    edges = rosmsg.tf_edges(self._tf_msgs)
                    cam = self.camera_frame or self._frame_names()[0]
                    self._T_base_cam = rosmsg.transform_between(edges, self.base_frame, cam)
                except (WastedepthError, ValueError, ArithmeticError):
                    self._T_base_cam = None
            T_base_cam = self._T_base_cam
            T = None if T_base_cam is None else self.poses.camera_at(ev.stamp_ns, T_base_cam)
        if T is None:
            self._count("frames_without_pose")
            return ev
        return replace(ev, T_odom_cam=T)
