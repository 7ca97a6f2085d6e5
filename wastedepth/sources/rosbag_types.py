"""ROS message types that rosbags does not ship, registered into a rosbags typestore.

``velodyne_msgs`` (the raw packets that the ROS velodyne driver and nebula record) is not in
rosbags' built-in stores; its two definitions below are those of ros-drivers/velodyne
(ROS 2 spelling). Bag readers call :func:`register_velodyne_msgs` on their typestore before
deserialising a ``velodyne_msgs/msg/VelodyneScan``; each packet's ``data`` then comes out as a
(1206,) uint8 array for :meth:`wastedepth.sources.velodyne_packets.PacketDecoder.decode_packets`.
"""

from __future__ import annotations

VELODYNE_PACKET = "velodyne_msgs/msg/VelodynePacket"
VELODYNE_SCAN = "velodyne_msgs/msg/VelodyneScan"

VELODYNE_MSGS = {
    VELODYNE_PACKET: "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    VELODYNE_SCAN: "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
}


def register_velodyne_msgs(typestore) -> None:
    """Add ``velodyne_msgs/msg/VelodynePacket`` and ``VelodyneScan`` to a rosbags ``typestore``
    (from ``rosbags.typesys.get_typestore``); a no-op for the types it already knows."""
    from rosbags.typesys import get_types_from_msg  # the optional bags extra: imported on use

    types = {}
    for name, text in VELODYNE_MSGS.items():
        if name not in typestore.fielddefs:
            types.update(get_types_from_msg(text, name))
    if types:
        typestore.register(types)
