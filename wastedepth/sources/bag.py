"""``--bag PATH``: a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or mcap storage) or a bare
``.mcap`` of ROS messages, read with rosbags (extra ``bags``) and turned into camera and LiDAR
events. The conversions themselves are :mod:`wastedepth.sources.rosmsg`; this module streams the
events,
its siblings do the rest: reading the bag (:mod:`~wastedepth.sources.bag_reader`), picking the
topics and reading the calibration the bag carries (:mod:`~wastedepth.sources.bag_topics`), and
pairing colour with depth (:mod:`~wastedepth.sources.bag_pairing`).

Topics: colour and depth ``sensor_msgs/Image`` or ``CompressedImage``, ``CameraInfo``, LiDAR
``PointCloud2`` or ``velodyne_msgs/VelodyneScan``, ``tf2_msgs/TFMessage`` on ``/tf_static``, and
the robot's odometry: ``/tf`` (``odom`` -> ``base_link``) or a ``nav_msgs/Odometry`` topic, which
with ``/tf_static``'s ``base_link`` -> camera gives each colour frame the camera's pose
(:mod:`wastedepth.sources.bag_pose`, :mod:`wastedepth.sources.pose`; ``T_odom_cam`` of its event).
Without a topic flag the topic is picked by message type (and, for images, by the encoding of
its first message); two candidates for one role is an error listing them, and so is a flag
naming a topic the bag does not have.

Colour and depth are paired by header stamp: each colour frame takes the depth frame nearest
in stamp if it lies within half the colour frame period (measured from the bag's first colour
stamps; 1/30 s, half a 15 FPS period, when there is only one frame). Half a period is the widest
window in which no depth frame can be nearest to two colour frames; the RealSense driver stamps
a frameset's colour and aligned depth alike, so they pair exactly. A colour frame without depth
in its window is still an event (``depth_raw`` None), counted in ``rgb_without_depth``. The
pairing is :class:`wastedepth.sources.pairing.ColorDepthPairer`, the live sources' rule.

Events leave in header-stamp order: a bag is in recording order, and a LiDAR message is logged
at the end of its revolution, up to 0.1 s after its stamp (at 10 Hz), after camera frames that
are stamped later. Events are held in a reorder window of 0.5 s of stamps (five revolutions) and
released oldest first, so that the pacer sees non-decreasing stamps; an event older than one
already released still leaves (the pacer counts it).

A ``wastedepth record`` MCAP (msgpack channels named by wastedepth keys) is not a ROS bag: it is
refused with :class:`WireRecordingError`, which says to replay it as a wire recording.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

from wastedepth.errors import InputError, WastedepthError
from wastedepth.sensors import VLP16
from wastedepth.sources import pose as odometry
from wastedepth.sources import rosmsg
from wastedepth.sources.bag_pairing import StampOrder, decided_events, pairer_stats
from wastedepth.sources.bag_pose import BagPose
from wastedepth.sources.bag_reader import Bag, describe_error, is_wire_recording, reader_errors
from wastedepth.sources.bag_topics import TopicChoice
from wastedepth.sources.base import CalibParts, Event, ScanEvent, Source
from wastedepth.sources.pairing import ColorDepthPairer
from wastedepth.sources.rosbag_types import VELODYNE_SCAN
from wastedepth.types import LidarScan

_REORDER_WINDOW_NS = 500_000_000


class WireRecordingError(InputError):
    """The file is a ``wastedepth record`` MCAP of wire messages, not a ROS bag."""


class BagSource(TopicChoice, BagPose, Source):
    """Camera and LiDAR events from a ROS bag, in stamp order, unpaced (``live`` False).

    Args:
        path: a ROS 1 ``.bag``, a ROS 2 bag folder or its ``.db3`` / ``.mcap`` file.
        rgb_topic, depth_topic, info_topic, lidar_topic: the topics to read; None = picked by
            message type (see the module docstring).
        camera_frame, lidar_frame: the tf frames of ``T_cam_lidar``; None = the frame_id the
            colour images (the clouds) carry, else the driver defaults
            ``camera_color_optical_frame`` and ``velodyne``.
        lidar_model: ``"vlp16"`` forces VLP-16 decoding of VelodyneScan packets (and gives the
            calibration VLP-16's beam model); None = from the packets' factory byte.
        lidar_calib: a velodyne-decoder calibration YAML for the VelodyneScan packets (None =
            the model's own). There is no cut azimuth: a VelodyneScan is a revolution the
            recording driver already cut, and a PointCloud2 is already points.
        pose_topic: ``/tf`` or a ``nav_msgs/Odometry`` topic for the robot's pose; None = ``/tf``
            when the bag has it, else its one Odometry topic; ``""``: no pose.
        odom_frame, base_frame: the frames of the odometry on ``/tf`` and of the robot's base in
            ``/tf_static`` (the camera's mount); None = ``odom`` and ``base_link``.

    Raises:
        InputError: one line naming the file and the problem: a missing path, a file rosbags
            cannot read, a topic flag the bag lacks (with the candidates), an ambiguous choice,
            a first message that does not convert (a PointCloud2 without x), a CameraInfo or
            depth image whose size disagrees with the colour image.
        WireRecordingError: the file is a ``wastedepth record`` MCAP.
    """

    live = False

    def __init__(
        self,
        path: str | Path,
        *,
        rgb_topic: str | None = None,
        depth_topic: str | None = None,
        info_topic: str | None = None,
        lidar_topic: str | None = None,
        camera_frame: str | None = None,
        lidar_frame: str | None = None,
        lidar_model: str | None = None,
        lidar_calib: str | None = None,
        pose_topic: str | None = None,
        odom_frame: str | None = None,
        base_frame: str | None = None,
    ):
        self.path = Path(path)
        self._pose_asked = (pose_topic, odom_frame, base_frame)
        self.name = f"bag:{self.path.name}"
        self._lidar_model = lidar_model
        self._lidar_calib = lidar_calib
        self._closed = threading.Event()
        self._run_decoder = None
        self._pairer: ColorDepthPairer | None = None  # the pass under way's
        self.camera_frame = self.lidar_frame = None  # the tf frames T_cam_lidar was sought between
        self._stats = {
            "decode_errors": 0,
            "read_errors": 0,
            "rgb_without_depth": 0,
            "unpaired_depth": 0,
            "unsupported_encoding": 0,
            "frames_without_pose": 0,
        }
        if not self.path.exists():
            raise InputError(f"{self.path}: no such file or folder")
        if is_wire_recording(self.path):
            raise WireRecordingError(
                f"{self.path}: a wastedepth wire recording (written by `wastedepth record`), not "
                "a ROS bag; replay it as a wire recording (`wastedepth up --bag` dispatches it)"
            )
        if lidar_calib is not None:
            self._new_decoder()  # a missing or malformed calibration file fails here, at once
        bag = self._open()
        try:
            self._inspect(
                bag, rgb_topic, depth_topic, info_topic, lidar_topic, camera_frame, lidar_frame
            )
        except InputError:
            raise
        except reader_errors() as e:
            raise InputError(f"{self.path}: cannot read the bag: {describe_error(e)}") from None
        finally:
            bag.close()

    # ---- construction ------------------------------------------------------------------

    def _open(self) -> Bag:
        try:
            return Bag(self.path)
        except reader_errors() as e:
            raise InputError(f"{self.path}: not a readable ROS bag: {describe_error(e)}") from None

    # ---- streaming ---------------------------------------------------------------------

    def calib_parts(self) -> CalibParts:
        """Intrinsics from the CameraInfo topic, T_cam_lidar from /tf_static, each None when the
        bag lacks it; VLP-16's beam model when ``lidar_model`` names it, else the model that
        the VelodyneScan packets name (None for PointCloud2); depth in millimetres; the first
        colour image's size."""
        forced_vlp16 = (self._lidar_model or "").replace("-", "").lower() == "vlp16"
        return CalibParts(
            camera=self._camera,
            T_cam_lidar=None if self._T is None else self._T.copy(),
            lidar=VLP16 if forced_vlp16 else self._lidar,
            depth_scale_m=rosmsg.DEPTH_SCALE_M if self.depth_topic else None,
            image_size=self._image_size,
        )

    def stats(self) -> dict[str, int]:
        """Counters: messages that did not convert (``decode_errors``), damage that ended a read
        (``read_errors``), colour frames without depth, depth frames left unpaired, and for
        VelodyneScan the packet decoder's counters of the current pass (``velodyne_*``)."""
        out = dict(self._stats)
        pairer = self._pairer
        if pairer is not None:  # a pass under way
            for k, v in pairer_stats(pairer).items():
                out[k] += v
        if self._run_decoder is not None:
            out.update({f"velodyne_{k}": v for k, v in self._run_decoder.stats.items()})
        return out

    def close(self) -> None:
        self._closed.set()

    @staticmethod
    def _to_scan(msg, decoder):
        """A PointCloud2, or a VelodyneScan's packets decoded by ``decoder``, as a LidarScan.

        The packets' firing times are the LiDAR's own clock (microseconds past its hour), not
        the bag's: a revolution is stamped with the ROS stamp of the packet that carried its
        first firing (the host clock the camera messages are stamped in too), else the
        message's header stamp; the firing times stay relative to it."""
        if decoder is None:
            return rosmsg.pointcloud2_to_scan(msg)
        payloads, stamps = rosmsg.velodyne_packets(msg)
        scan = decoder.decode_packets(payloads, stamps)
        host = decoder.arrival_ns_of(scan.stamp_ns) if len(scan) else None
        if host is None:
            host = rosmsg.header_stamp_ns(msg)
        return LidarScan(scan.xyz, scan.intensity, scan.ring, scan.time_s, int(host))

    def _new_decoder(self):
        """A packet decoder (one per pass over the bag: it tracks the packet clock)."""
        from wastedepth.sources.velodyne_packets import PacketDecoder

        return PacketDecoder(model=self._lidar_model, calib_file=self._lidar_calib)

    def events(self) -> Iterator[Event]:
        """The bag's events in stamp order, as fast as they convert; restartable (each call
        reads the bag from its start). Ends at the end of the bag or on :meth:`close`, after which
        it yields nothing."""
        try:
            bag = Bag(self.path)
        except reader_errors():
            self._stats["read_errors"] += 1
            return
        errors = reader_errors()
        self._pairer = pairer = ColorDepthPairer(self._tolerance_ns)
        order = StampOrder(_REORDER_WINDOW_NS)
        velodyne = bag.types.get(self.lidar_topic) == VELODYNE_SCAN
        self._run_decoder = decoder = self._new_decoder() if velodyne else None
        topics = [t for t in (self.rgb_topic, self.depth_topic, self.lidar_topic) if t]
        topics += [self.pose_topic] if self.pose_topic else []
        conns = [c for t in topics for c in bag.connections(t)]
        poses = odometry.PoseTrack()
        try:
            stream = bag.reader.messages(conns)
            while not self._closed.is_set():
                try:
                    conn, _, raw = next(stream)
                except StopIteration:
                    break
                except errors:  # a damaged chunk: nothing after it can be read
                    self._stats["read_errors"] += 1
                    break
                if conn.topic == self.pose_topic:
                    self._pose_message(bag, conn, raw, poses, errors)
                    continue
                item = self._message(bag, conn, raw, decoder, errors)
                if item is None:
                    continue
                if conn.topic == self.lidar_topic:
                    decided = pairer.push("other", None, item)
                elif conn.topic == self.depth_topic:
                    decided = pairer.push("depth", *item)
                else:
                    decided = pairer.push("color", item[0], item)
                for ev in decided_events(decided, self._stats):
                    order.push(ev)
                yield from self._until_closed(self._posed(order.ready(), poses))
            if not self._closed.is_set():
                for ev in decided_events(pairer.flush(), self._stats):
                    order.push(ev)
                yield from self._until_closed(self._posed(order.flush(), poses))
        finally:
            bag.close()
            self._pairer = None
            for k, v in pairer_stats(pairer).items():  # this pass's counts join the earlier ones'
                self._stats[k] += v

    def _until_closed(self, events: Iterator[Event]) -> Iterator[Event]:
        for ev in events:
            if self._closed.is_set():
                return
            yield ev

    def _message(self, bag, conn, raw, decoder, errors):
        """One bag message converted: a ScanEvent, or (stamp, msg) of an image kept for pairing;
        None (counted) when it does not deserialize or convert, or no packet of a VelodyneScan
        decodes (the decoder counts why)."""
        try:
            msg = bag.reader.deserialize(raw, conn.msgtype)
            if conn.topic == self.lidar_topic:
                scan = self._to_scan(msg, decoder)
                if decoder is not None and len(scan) == 0:
                    raise rosmsg.RosMessageError("no packet of this VelodyneScan decodes")
                return ScanEvent(scan)
            return rosmsg.header_stamp_ns(msg), msg
        except (*errors, WastedepthError, ArithmeticError, AttributeError):
            self._stats["decode_errors"] += 1
            return None

    def __repr__(self) -> str:
        return f"BagSource({str(self.path)!r}, kinds={sorted(self.kinds)})"


# The conversion of a LiDAR message that the live ROS 2 source (:mod:`wastedepth.sources.ros2`)
# shares with the bag source, so that a message converts the same way whichever way it came.
message_to_scan = BagSource._to_scan
