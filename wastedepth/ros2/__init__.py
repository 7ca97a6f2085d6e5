"""ROS 2 interop without ROS installed: rmw_zenoh's wire format and the ROS 2 message types.

- :mod:`~wastedepth.ros2.wire`: rmw_zenoh's key expressions, liveliness tokens, QoS string,
  publisher GID and sample attachment (pure: strings and bytes, no session).
- :mod:`~wastedepth.ros2.types`: the rosbags typestore the ``--ros2`` source and the
  ``--ros2-out`` publisher share (velodyne_msgs and vision_msgs registered), DDS type names and
  RIHS01 hashes.
- :mod:`~wastedepth.ros2.vision`: fusion's ObjectDepths -> vision_msgs Detection3DArray /
  Detection2DArray and visualization_msgs MarkerArray (pure).

The Zenoh side (subscribing with attachments, publishing with them, tokens) is
:mod:`wastedepth.transport.rmw`; the source is :mod:`wastedepth.sources.ros2`, the publisher
:mod:`wastedepth.services.ros2_out`.
"""
