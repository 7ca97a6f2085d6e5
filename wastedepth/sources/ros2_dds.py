"""A DDS robot's sensor topics through a real rclpy node: the DDS bridge's source.

:class:`DdsSource` is :class:`wastedepth.sources.ros2.TopicsSource` over
:class:`wastedepth.transport.dds.DdsNode`: the publishers are those DDS discovery reports
(``ros2 topic list -t``), chosen by the same rules and flags as ``--ros2`` (the
realsense2_camera and velodyne driver defaults, else by type, else ``--rgb-topic`` ...); each
sample's CDR is deserialized by rosbags and converted as ``--bag`` converts it.

A topic can only be subscribed where its message type has Python type support: sensor_msgs
comes as a wheel, velodyne_msgs and tf2_msgs have none (a ROS install brings both). Without
tf2_msgs, ``/tf_static`` is not read and ``T_cam_lidar`` comes from ``--calib`` (said once in
the log); a chosen topic whose type cannot be subscribed is one line naming it.
"""

from __future__ import annotations

import logging
import time

from wastedepth.errors import ConfigError, InputError
from wastedepth.ros2 import types as rt
from wastedepth.ros2 import wire
from wastedepth.sources.ros2 import TF_STATIC, TopicsSource

log = logging.getLogger("wastedepth.ros2_dds")


_EVERY_NODES = ("/rosout", "/parameter_events")  # every rclpy node's, this bridge's too


def seen_publishers(topic_types: dict[str, list[str]]) -> dict[str, tuple[str, str]]:
    """``{topic: (type, "")}`` from DDS's ``{topic: [types]}`` (DDS carries no RIHS01 hash; a
    topic of several types keeps its first sensor type), every node's own topics left out.

    >>> seen_publishers({"/a": ["sensor_msgs/msg/Image"], "/rosout": ["rcl_interfaces/msg/Log"]})
    {'/a': ('sensor_msgs/msg/Image', '')}
    """
    out = {}
    for topic, types in topic_types.items():
        if topic in _EVERY_NODES or not types:
            continue
        sensor = [t for t in types if t in rt.SENSOR_TYPES]
        out[topic] = ((sensor or types)[0], "")
    return out


class DdsSource(TopicsSource):
    """Camera and LiDAR events from a ROS 2 robot on DDS (live), through ``node``.

    Args:
        node: an open :class:`wastedepth.transport.dds.DdsNode` (its owner closes it).
        **topics: :class:`TopicsSource`'s.
    """

    KIND = "ros2-dds"
    # rclpy hands over every sample at once (its reader's history does not hold them back): a
    # short queue, so that a bridge slower than the robot drops samples rather than lag behind
    QUEUE_SIZE = 12

    def __init__(self, node, **topics):
        self._node = node
        super().__init__(**topics)

    def _discover(self, asked: dict, wait_s: float) -> dict[str, tuple[str, str]]:
        """The sensor publishers seen, polled until every asked topic (or, without flags, some
        sensor topic) is there and one more look finds nothing new, or ``wait_s`` passes."""
        deadline = time.monotonic() + wait_s
        wanted = [wire.topic_name(t) for t in asked.values() if t]
        last = None
        while True:
            seen = seen_publishers(self._node.topics())
            if wanted:
                done = all(t in seen for t in wanted)
            else:
                sensors = any(ty in rt.SENSOR_TYPES for ty, _ in seen.values())
                done = sensors and seen == last
            if done or time.monotonic() >= deadline:
                return seen
            last = seen
            self._closed.wait(0.25)

    def _subscribe(self, topic: str, latched: bool) -> None:
        if latched:
            callback = lambda cdr: self._take_latched(topic, cdr)  # noqa: E731
        else:
            callback = lambda cdr: self._take(topic, cdr, time.time_ns())  # noqa: E731
        try:
            self._node.subscribe(topic, self.types[topic], callback)
        except ConfigError as e:
            raise InputError(str(e)) from None

    def _can_subscribe_tf(self) -> bool:
        from wastedepth.transport.dds import message_class

        if message_class(rt.TF_MESSAGE) is not None:
            return True
        log.info("%s: not read (tf2_msgs has no Python type support here); T_cam_lidar from "
                 "--calib", TF_STATIC)  # fmt: skip
        return False

    def _close_transport(self) -> None:
        """Nothing: the node is its owner's (the bridge publishes on it too)."""
