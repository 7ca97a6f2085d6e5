"""The robot's pose from its odometry: ``/tf`` (``odom`` -> ``base_link``) or a
``nav_msgs/Odometry`` topic, turned into the camera's pose at each frame's stamp.

A :class:`PoseTrack` keeps the last ``keep`` stamped poses ``T_odom_base`` and answers the pose
at any stamp between two of them no more than ``max_gap_ns`` apart (translation linear, rotation
by slerp), or at a stamp beyond the newest by at most ``max_hold_ns`` (the newest, held: odometry
at 20-50 Hz lags a live camera frame by a period); otherwise None (the frame then has no pose,
and fusion's map says so). The camera's pose is ``T_odom_cam = T_odom_base(t) @ T_base_cam``,
the second from ``/tf_static``.

Pure: messages in (as rosbags deserialises them, the same for a bag and a ROS 2 robot), arrays
out.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wastedepth.sources import rosmsg

ODOMETRY = "nav_msgs/msg/Odometry"
TF_TOPIC = "/tf"
DEFAULT_ODOM_FRAME = "odom"
DEFAULT_BASE_FRAME = "base_link"


def _matrix(translation: Any, rotation: Any) -> np.ndarray:
    """(4, 4) of a ROS translation and quaternion; RosMessageError if not finite."""
    T = np.eye(4)
    T[:3, :3] = rosmsg.quaternion_to_matrix(rotation.x, rotation.y, rotation.z, rotation.w)
    T[:3, 3] = (translation.x, translation.y, translation.z)
    if not np.all(np.isfinite(T)):
        raise rosmsg.RosMessageError("a pose that is not finite")
    return T


def tf_poses(msg: Any, odom_frame: str, base_frame: str) -> Iterator[tuple[int, np.ndarray]]:
    """``(stamp_ns, T_odom_base)`` of each transform ``odom_frame`` -> ``base_frame`` in one
    ``tf2_msgs/TFMessage`` (others, such as ``map`` -> ``odom``, are left out)."""
    for ts in msg.transforms:
        parent = rosmsg.frame_name(ts.header.frame_id)
        if parent == odom_frame and rosmsg.frame_name(ts.child_frame_id) == base_frame:
            tr = ts.transform
            yield rosmsg.header_stamp_ns(ts), _matrix(tr.translation, tr.rotation)


def odometry_pose(msg: Any) -> tuple[int, np.ndarray]:
    """``(stamp_ns, T_odom_base)`` of a ``nav_msgs/Odometry`` (its ``pose.pose``: the child
    frame's pose in ``header.frame_id``)."""
    p = msg.pose.pose
    return rosmsg.header_stamp_ns(msg), _matrix(p.position, p.orientation)


def _slerp(R0: np.ndarray, R1: np.ndarray, a: float) -> np.ndarray:
    """The rotation a fraction ``a`` of the way from ``R0`` to ``R1`` (both (3, 3))."""
    R = R0.T @ R1
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return R0.copy()
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-12:  # a half turn: the axis from the symmetric part
        w, v = np.linalg.eigh(R + R.T)
        axis = v[:, -1]
    else:
        axis = axis / n
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = a * angle
    return R0 @ (np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k)


@dataclass(eq=False)
class PoseTrack:
    """Stamped ``T_odom_base`` samples (see the module docstring), oldest first.

    Attributes:
        keep: samples kept (the oldest goes first).
        max_gap_ns: widest gap between two samples interpolated across.
        max_hold_ns: the furthest a stamp may lie beyond the newest sample (or before the
            oldest) and take it.
    """

    keep: int = 4096
    max_gap_ns: int = 200_000_000
    max_hold_ns: int = 50_000_000
    stamps: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)

    def add(self, stamp_ns: int, T_odom_base: np.ndarray) -> None:
        """One sample; one older than the newest is put in its place (a bag's /tf and /odom
        interleave)."""
        i = bisect.bisect_right(self.stamps, stamp_ns)
        if i and self.stamps[i - 1] == stamp_ns:
            self.poses[i - 1] = T_odom_base
            return
        self.stamps.insert(i, int(stamp_ns))
        self.poses.insert(i, T_odom_base)
        if len(self.stamps) > self.keep:
            del self.stamps[0], self.poses[0]

    def extend(self, samples: Iterable[tuple[int, np.ndarray]]) -> None:
        for s, T in samples:
            self.add(s, T)

    def at(self, stamp_ns: int) -> np.ndarray | None:
        """(4, 4) ``T_odom_base`` at ``stamp_ns``, or None (no sample near enough)."""
        s = self.stamps
        if not s:
            return None
        i = bisect.bisect_left(s, stamp_ns)
        if i < len(s) and s[i] == stamp_ns:
            return self.poses[i].copy()
        if i == 0:
            return self.poses[0].copy() if s[0] - stamp_ns <= self.max_hold_ns else None
        if i == len(s):
            return self.poses[-1].copy() if stamp_ns - s[-1] <= self.max_hold_ns else None
        if s[i] - s[i - 1] > self.max_gap_ns:
            return None
        a = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
        T0, T1 = self.poses[i - 1], self.poses[i]
        T = np.eye(4)
        T[:3, :3] = _slerp(T0[:3, :3], T1[:3, :3], a)
        T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
        return T

    def camera_at(self, stamp_ns: int, T_base_cam: np.ndarray) -> np.ndarray | None:
        """(4, 4) ``T_odom_cam`` at ``stamp_ns`` (camera optical frame -> odom), or None."""
        T = self.at(stamp_ns)
        return None if T is None else T @ T_base_cam
