"""The ROS 2 message types of the ``--ros2`` source and the ``--ros2-out`` publisher, in one
rosbags typestore (extra ``bags``).

The store is rosbags' Jazzy one (its sensor_msgs, std_msgs, geometry_msgs, tf2_msgs and
visualization_msgs hashes are those of Jazzy and Kilted alike; ``tests/ros2`` checks the
sensor_msgs ones against the rosidl JSON of the ``ros-sensor-msgs`` wheel) plus the types rosbags
does not ship: velodyne_msgs (:mod:`wastedepth.sources.rosbag_types`, as the bag code registers
them) and vision_msgs, from the definitions of ros-perception/vision_msgs 4.x below.
"""

from __future__ import annotations

from typing import Any

from wastedepth.sources.rosbag_types import VELODYNE_SCAN, register_velodyne_msgs

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"
DETECTION2D_ARRAY = "vision_msgs/msg/Detection2DArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
SENSOR_TYPES = (IMAGE, COMPRESSED, CAMERA_INFO, POINTCLOUD2, VELODYNE_SCAN, TF_MESSAGE)

VISION_MSGS = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    DETECTION2D_ARRAY: "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
    DETECTION3D_ARRAY: "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}


def register_vision_msgs(typestore) -> None:
    """Add vision_msgs' detection types to a rosbags ``typestore``; a no-op for known ones."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    for name, text in VISION_MSGS.items():
        if name not in typestore.fielddefs:
            types.update(get_types_from_msg(text, name))
    if types:
        typestore.register(types)


def typestore() -> Any:
    """A fresh store with every type of this package (one per source or publisher: rosbags'
    stores are mutable, so none is shared at module level)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    register_velodyne_msgs(store)
    register_vision_msgs(store)
    return store


def type_hash(store, msgtype: str) -> str:
    """The RIHS01 hash of ``msgtype`` as rmw_zenoh puts it in keys (``RIHS01_<64 hex>``)."""
    return store.hash_rihs01(msgtype)
