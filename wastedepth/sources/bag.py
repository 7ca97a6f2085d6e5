"""``--bag PATH``: a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or mcap storage) or a bare
``.mcap`` of ROS messages, read with rosbags (extra ``bags``) and turned into camera and LiDAR
events. The conversions themselves are :mod:`wastedepth.rosmsg`; this module picks the topics,
pairs colour with depth, reads the calibration the bag carries and streams the events.

Topics: colour and depth ``sensor_msgs/Image`` or ``CompressedImage``, ``CameraInfo``, LiDAR
``PointCloud2`` or ``velodyne_msgs/VelodyneScan``, ``tf2_msgs/TFMessage`` on ``/tf_static``, and
the robot's odometry: ``/tf`` (``odom`` -> ``base_link``) or a ``nav_msgs/Odometry`` topic, which
with ``/tf_static``'s ``base_link`` -> camera gives each colour frame the camera's pose
(:mod:`wastedepth.sources.pose`; ``T_odom_cam`` of its event).
Without a topic flag the topic is picked by message type (and, for images, by the encoding of
its first message); two candidates for one role is an error listing them, and so is a flag
naming a topic the bag does not have.

Colour and depth are paired by header stamp: each colour frame takes the depth frame nearest
in stamp if it lies within half the colour frame period (measured from the bag's first colour
stamps; 1/30 s, half a 15 FPS period, when there is only one frame). Half a period is the widest
window in which no depth frame can be nearest to two colour frames; the RealSense driver stamps
a frameset's colour and aligned depth alike, so they pair exactly. A colour frame without depth
in its window is still an event (``depth_raw`` None), counted in ``rgb_without_depth``.

Events leave in header-stamp order: a bag is in recording order, and a LiDAR message is logged
at the end of its revolution, up to 0.1 s after its stamp (at 10 Hz), after camera frames that
are stamped later. Events are held in a reorder window of 0.5 s of stamps (five revolutions) and
released oldest first, so that the pacer sees non-decreasing stamps; an event older than one
already released still leaves (the pacer counts it).

A ``wastedepth record`` MCAP (msgpack channels named by wastedepth keys) is not a ROS bag: it is
refused with :class:`WireRecordingError`, which says to replay it as a wire recording.
"""

from __future__ import annotations

import heapq
import sqlite3
import struct
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from wastedepth import rosmsg
from wastedepth.errors import InputError, WastedepthError
from wastedepth.recording import MCAP_MAGIC, MESSAGE_ENCODING
from wastedepth.sensors import VLP16
from wastedepth.sources import pose as odometry
from wastedepth.sources.base import CalibParts, CameraEvent, Event, ScanEvent, Source
from wastedepth.sources.rosbag_types import VELODYNE_SCAN, register_velodyne_msgs
from wastedepth.types import LidarScan

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC_TOPIC = "/tf_static"

_TRANSPORTS = ("compressed", "compressedDepth", "theora", "zstd")
_DEFAULT_PAIR_TOLERANCE_NS = 1_000_000_000 // 30  # half a 15 FPS frame period
_PERIOD_SAMPLES = 8  # colour stamps read at construction to measure the frame period
_MAX_HELD_FRAMES = 8  # colour frames held waiting for depth before the depth counts as missing
_REORDER_WINDOW_NS = 500_000_000


class WireRecordingError(InputError):
    """The file is a ``wastedepth record`` MCAP of wire messages, not a ROS bag."""


def is_wire_recording(path: str | Path) -> bool:
    """True when ``path`` is an MCAP file of wastedepth wire messages, as ``wastedepth record``
    writes: one the wire replay takes (its metadata record), or whose channels carry msgpack
    messages or wastedepth keys."""
    path = Path(path)
    if not path.is_file():
        return False
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return False
    from wastedepth.recording_mcap import is_recording  # the wire replay's own test

    return is_recording(path) or any(
        enc == MESSAGE_ENCODING or topic.startswith("wastedepth/")
        for topic, enc in _mcap_channels(path)
    )


def _mcap_channels(path: Path) -> list[tuple[str, str]]:
    """(topic, message encoding) of the MCAP's channels, from its summary or, without one (a
    recorder killed before it finished, a truncated copy), from the channel records before the
    first message; what the mcap library cannot read is left for rosbags to report."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    # the mcap library reads with struct and slices; lz4 raises RuntimeError, zstandard ZstdError
    errors = (McapError, OSError, ValueError, struct.error, EOFError, KeyError, IndexError)
    errors += (RuntimeError, *_zstd_errors())
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None and summary.channels:
            return [(c.topic, c.message_encoding) for c in summary.channels.values()]
    except errors:
        pass
    found = []
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    found.append((record.topic, record.message_encoding))
                elif isinstance(record, Message):
                    break
    except errors:
        pass
    return found


def _zstd_errors() -> tuple[type[BaseException], ...]:
    try:
        from zstandard import ZstdError
    except ImportError:
        return ()
    return (ZstdError,)


def _reader_errors() -> tuple[type[BaseException], ...]:
    """What rosbags and the storage layers under it raise on a file that is not a readable bag."""
    import apsw  # rosbags' sqlite3 storage
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        TypesysError,
        apsw.Error,
        sqlite3.Error,
        struct.error,
        OSError,
        EOFError,
        KeyError,
        ValueError,
        IndexError,
    )


def _complete_typestore(reader: Any) -> None:
    """Register the types the bag uses but neither defines nor finds in the default store (a
    ROS 2 bag may define some of its types and not others): the distribution's standard messages
    and velodyne_msgs, which rosbags does not ship."""
    from rosbags.typesys import Stores, get_typestore

    have = reader.typestore.fielddefs
    needed = {c.msgtype for c in reader.connections} - set(have)
    if not needed:
        return
    store = get_typestore(Stores.ROS2_HUMBLE if reader.is2 else Stores.ROS1_NOETIC)
    if VELODYNE_SCAN in needed:
        register_velodyne_msgs(store)
    reader.typestore.register({k: v for k, v in store.fielddefs.items() if k not in have})


class _Bag:
    """An open rosbags reader with message access by topic (construction-time helper)."""

    def __init__(self, path: Path):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        # for ROS 2 bags that carry no message definitions (rosbag2 before Iron)
        self.reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        self.reader.open()
        _complete_typestore(self.reader)
        self.types = {c.topic: c.msgtype for c in self.reader.connections}
        self.counts: dict[str, int] = {}
        for c in self.reader.connections:
            self.counts[c.topic] = self.counts.get(c.topic, 0) + c.msgcount

    def connections(self, topic: str) -> list:
        return [c for c in self.reader.connections if c.topic == topic]

    def messages(self, topic: str, limit: int | None = None) -> Iterator[Any]:
        for n, (conn, _, raw) in enumerate(self.reader.messages(self.connections(topic))):
            if limit is not None and n >= limit:
                return
            yield self.reader.deserialize(raw, conn.msgtype)

    def first(self, topic: str) -> Any | None:
        return next(self.messages(topic, 1), None)

    def close(self) -> None:
        self.reader.close()


class BagSource(Source):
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
        self.camera_frame = self.lidar_frame = None  # the tf frames T_cam_lidar was sought between
        self._stats = {
            "decode_errors": 0,
            "read_errors": 0,
            "rgb_without_depth": 0,
            "unpaired_depth": 0,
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
        except _reader_errors() as e:
            raise InputError(f"{self.path}: cannot read the bag: {_describe(e)}") from None
        finally:
            bag.close()

    # ---- construction ------------------------------------------------------------------

    def _open(self) -> _Bag:
        try:
            return _Bag(self.path)
        except _reader_errors() as e:
            raise InputError(f"{self.path}: not a readable ROS bag: {_describe(e)}") from None

    def _fail(self, problem: str) -> InputError:
        return InputError(f"{self.path}: {problem}")

    def _inspect(self, bag, rgb_topic, depth_topic, info_topic, lidar_topic, cam_frame, lid_frame):
        rgb_frame = self._choose_camera(bag, rgb_topic, depth_topic, info_topic)
        scan_frame = self._choose_lidar(bag, lidar_topic)
        if not (self.rgb_topic or self.lidar_topic):
            raise self._fail(
                "no colour image or LiDAR topic (Image, CompressedImage, PointCloud2, "
                f"VelodyneScan); the bag has: {_listing(bag)}"
            )
        self.kinds = frozenset(
            k for k, t in (("camera", self.rgb_topic), ("lidar", self.lidar_topic)) if t
        )
        self._T = self._tf(bag, cam_frame, lid_frame, rgb_frame, scan_frame)
        self._pose_setup(bag, cam_frame or self.camera_frame or rgb_frame, *self._pose_asked)
        self._tolerance_ns = self._pair_tolerance(bag) if self.depth_topic else None

    def _choose_camera(self, bag, rgb_topic, depth_topic, info_topic) -> str:
        """Pick (and check the first messages of) the colour, depth and CameraInfo topics; read
        the intrinsics. Returns the colour images' frame_id ("" without a camera)."""
        images = [t for t, ty in bag.types.items() if ty in (IMAGE, COMPRESSED)]
        firsts = {t: m for t in images if (m := bag.first(t)) is not None}
        is_depth = {t: self._convert(t, rosmsg.image_is_depth, m) for t, m in firsts.items()}
        colour = [t for t in firsts if not is_depth[t]]
        depth = [t for t in firsts if is_depth[t]]
        # real colour streams before mono ones (a RealSense bag also records infra mono8)
        true_colour = [t for t in colour if not _is_mono(firsts[t])]
        self.rgb_topic = self._pick(
            bag, "colour image", rgb_topic, true_colour or colour, images, want=colour
        )
        self.depth_topic = self.info_topic = self._camera = self._image_size = None
        if self.rgb_topic is None:
            if depth_topic is not None:
                raise self._fail(f"--depth-topic {depth_topic} needs a colour image topic too")
            return ""
        rgb_msg = firsts[self.rgb_topic]
        rgb = self._convert(self.rgb_topic, rosmsg.to_rgb, rgb_msg)
        rgb_frame = rosmsg.frame_name(rgb_msg.header.frame_id)
        self._image_size = (rgb.shape[1], rgb.shape[0])

        # depth is aligned to colour: prefer the one that shares the colour image's frame
        same_frame = [t for t in depth if rosmsg.frame_name(firsts[t].header.frame_id) == rgb_frame]
        self.depth_topic = self._pick(
            bag, "depth image", depth_topic, same_frame or depth, images, want=depth
        )
        if self.depth_topic:
            d = self._convert(self.depth_topic, rosmsg.to_depth, firsts[self.depth_topic])
            if d.shape != rgb.shape[:2]:
                raise self._fail(
                    f"{self.depth_topic}: depth {d.shape[1]}x{d.shape[0]} is not aligned to the "
                    f"colour image {self.rgb_topic} ({rgb.shape[1]}x{rgb.shape[0]})"
                )

        # the CameraInfo of the colour camera's namespace, else the only one
        all_info = [t for t, ty in bag.types.items() if ty == CAMERA_INFO]
        infos = [t for t in all_info if bag.counts[t]]
        sibling = _camera_namespace(self.rgb_topic) + "/camera_info"
        auto = [sibling] if sibling in infos else infos
        self.info_topic = self._pick(bag, "CameraInfo", info_topic, auto, all_info)
        if self.info_topic:
            self._camera = self._camera_info(bag, rgb)
        return rgb_frame

    def _choose_lidar(self, bag, lidar_topic) -> str:
        """Pick the PointCloud2 / VelodyneScan topic and check that its first message converts.
        Returns the clouds' frame_id ("" without a LiDAR)."""
        clouds = [t for t, ty in bag.types.items() if ty in (POINTCLOUD2, VELODYNE_SCAN)]
        self.lidar_topic = self._pick(
            bag, "LiDAR", lidar_topic, [t for t in clouds if bag.counts[t]], clouds
        )
        self._lidar = None
        if self.lidar_topic is None:
            return ""
        first = bag.first(self.lidar_topic)
        decoder = self._new_decoder() if bag.types[self.lidar_topic] == VELODYNE_SCAN else None
        scan = self._convert(self.lidar_topic, lambda m: self._to_scan(m, decoder), first)
        if decoder is not None and len(scan) == 0:
            counts = {k: v for k, v in decoder.stats.items() if v and k != "packets"}
            raise self._fail(
                f"{self.lidar_topic}: no packet of the first VelodyneScan decodes ({counts})"
            )
        # the packets' model (their factory byte, or --lidar-model); a PointCloud2 tells none
        self._lidar = None if decoder is None else decoder.lidar_model
        return rosmsg.frame_name(first.header.frame_id)

    def _pick(self, bag, role, asked, candidates, of_type, want=None) -> str | None:
        """The topic for ``role``: ``asked`` if the bag has it (and it is of the right kind),
        else the one candidate; two candidates are an error that lists them."""
        if asked is not None:
            if asked not in bag.types:
                listing = ", ".join(sorted(of_type)) or "none"
                raise self._fail(f"no topic {asked} ({role} topics in the bag: {listing})")
            if asked not in (want if want is not None else of_type):
                raise self._fail(f"{asked} is not a {role} topic ({bag.types[asked]})")
            if not bag.counts.get(asked):
                raise self._fail(f"{asked} holds no messages")
            return asked
        if len(candidates) > 1:
            flag = {"colour image": "rgb", "depth image": "depth", "CameraInfo": "info"}
            name = flag.get(role, "lidar")
            raise self._fail(
                f"{len(candidates)} {role} topics: {', '.join(sorted(candidates))}; choose one "
                f"with --{name}-topic"
            )
        return candidates[0] if candidates else None

    def _convert(self, topic, fn, msg):
        """``fn(msg)``, a conversion error reported as one line naming the file and topic."""
        try:
            return fn(msg)
        except (WastedepthError, ValueError, ArithmeticError) as e:
            raise self._fail(f"{topic}: {e}") from None

    def _camera_info(self, bag, rgb):
        msg = bag.first(self.info_topic)
        # _convert names the topic: the conversion's own errors carry only the field.
        cam = self._convert(self.info_topic, rosmsg.camera_info_to_intrinsics, msg)
        size = (int(msg.width), int(msg.height))
        if size != (rgb.shape[1], rgb.shape[0]):
            raise self._fail(
                f"{self.info_topic}: CameraInfo is {size[0]}x{size[1]} but the colour image "
                f"{self.rgb_topic} is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        return cam

    def _tf(self, bag, cam_frame, lid_frame, rgb_frame, scan_frame) -> np.ndarray | None:
        """T_cam_lidar from /tf_static, or None when the bag has no path between the frames."""
        if not (self.rgb_topic and self.lidar_topic):
            return None
        topics = [t for t, ty in bag.types.items() if ty == TF_MESSAGE and t == TF_STATIC_TOPIC]
        if not topics:
            return None
        msgs = list(bag.messages(TF_STATIC_TOPIC))
        edges = self._convert(TF_STATIC_TOPIC, rosmsg.tf_edges, msgs)
        frames = rosmsg.tf_frames(edges)
        self.camera_frame = self._frame_of(
            "--camera-frame", cam_frame, rgb_frame, rosmsg.DEFAULT_CAMERA_FRAME, frames
        )
        self.lidar_frame = self._frame_of(
            "--lidar-frame", lid_frame, scan_frame, rosmsg.DEFAULT_LIDAR_FRAME, frames
        )
        return rosmsg.transform_between(edges, self.camera_frame, self.lidar_frame)

    def _pose_setup(self, bag, cam_frame, topic, odom_frame, base_frame) -> None:
        """Choose the odometry topic and read ``T_base_cam`` from /tf_static (see
        ``pose_topic``). An asked topic the bag lacks, or a pose without a path from the base
        to the camera in /tf_static, is an InputError; found by itself, it is left out."""
        self.pose_topic, self._T_base_cam = None, None
        self.odom_frame = rosmsg.frame_name(odom_frame or odometry.DEFAULT_ODOM_FRAME)
        self.base_frame = rosmsg.frame_name(base_frame or odometry.DEFAULT_BASE_FRAME)
        if topic == "" or not self.rgb_topic:
            return
        odoms = [t for t, ty in bag.types.items() if ty == odometry.ODOMETRY and bag.counts[t]]
        tf = bag.types.get(odometry.TF_TOPIC) == TF_MESSAGE and bag.counts[odometry.TF_TOPIC]
        if topic is not None:
            if topic not in bag.types or not bag.counts[topic]:
                raise self._fail(f"--pose-topic {topic}: no messages on it in the bag")
            if bag.types[topic] not in (TF_MESSAGE, odometry.ODOMETRY):
                raise self._fail(
                    f"--pose-topic {topic}: {bag.types[topic]} is no TFMessage or Odometry"
                )
        else:
            topic = odometry.TF_TOPIC if tf else (odoms[0] if len(odoms) == 1 else None)
            if topic is None:
                return
        statics = list(bag.messages(TF_STATIC_TOPIC)) if TF_STATIC_TOPIC in bag.types else []
        edges = self._convert(TF_STATIC_TOPIC, rosmsg.tf_edges, statics)
        cam = rosmsg.frame_name(cam_frame or rosmsg.DEFAULT_CAMERA_FRAME)
        T = rosmsg.transform_between(edges, self.base_frame, cam)
        if T is None:
            if self._pose_asked[0] is not None:
                raise self._fail(
                    f"--pose-topic {topic}: no transform {self.base_frame} -> {cam} in "
                    f"{TF_STATIC_TOPIC} (give --base-frame, --camera-frame)"
                )
            return
        self.pose_topic, self._T_base_cam = topic, T

    def _frame_of(self, flag: str, given, seen: str, default: str, frames: set[str]) -> str:
        """The frame a flag names (it must be in the tf tree), else the messages' frame_id when
        the tree has it, else the driver default."""
        if given is not None:
            if rosmsg.frame_name(given) not in frames:
                raise self._fail(
                    f"{flag} {given}: no such frame in {TF_STATIC_TOPIC} "
                    f"(frames: {', '.join(sorted(frames))})"
                )
            return rosmsg.frame_name(given)
        return seen if seen in frames else default

    def _pair_tolerance(self, bag) -> int:
        """Half the colour frame period, from the first colour header stamps."""
        stamps = [rosmsg.header_stamp_ns(m) for m in bag.messages(self.rgb_topic, _PERIOD_SAMPLES)]
        steps = np.diff(np.sort(stamps))
        steps = steps[steps > 0]
        return int(np.median(steps)) // 2 if steps.size else _DEFAULT_PAIR_TOLERANCE_NS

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
        from wastedepth.velodyne import PacketDecoder

        return PacketDecoder(model=self._lidar_model, calib_file=self._lidar_calib)

    def events(self) -> Iterator[Event]:
        """The bag's events in stamp order, as fast as they convert; restartable (each call
        reads the bag from its start). Ends at the end of the bag or on :meth:`close`, after which
        it yields nothing."""
        try:
            bag = _Bag(self.path)
        except _reader_errors():
            self._stats["read_errors"] += 1
            return
        errors = _reader_errors()
        pairer = _Pairer(self._tolerance_ns, self._stats)
        order = _StampOrder(_REORDER_WINDOW_NS)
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
                    pairer.push_other(item)
                elif conn.topic == self.depth_topic:
                    pairer.push_depth(*item)
                else:
                    pairer.push_colour(*item)
                for ev in pairer.ready():
                    order.push(ev)
                yield from self._until_closed(self._posed(order.ready(), poses))
            if not self._closed.is_set():
                for ev in pairer.flush():
                    order.push(ev)
                yield from self._until_closed(self._posed(order.flush(), poses))
        finally:
            bag.close()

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


class _Pairer:
    """Pairs colour with depth frames by header stamp, keeping the events in recorded order.

    Each colour frame takes the depth frame nearest in stamp within ``tolerance_ns``. A colour
    frame is decided once a depth stamp at or after its own has been seen (no later depth can be
    nearer, the depth stream being in stamp order), when ``_MAX_HELD_FRAMES`` colour frames wait
    (the depth stream stopped), or at the end. Events behind an undecided colour frame wait with
    it, so the output keeps the bag's order.
    """

    def __init__(self, tolerance_ns: int | None, stats: dict[str, int]):
        self.tol = tolerance_ns
        self.stats = stats
        self.depth: deque = deque()  # (stamp_ns, msg), stamp order
        self.out: deque = deque()  # [event or None, colour (stamp, msg) or None]
        self.latest_depth = None

    def push_other(self, event) -> None:
        self.out.append([event, None])

    def push_colour(self, stamp: int, msg) -> None:
        self.out.append([None, (stamp, msg)])

    def push_depth(self, stamp: int, msg) -> None:
        self.depth.append((stamp, msg))
        self.latest_depth = stamp if self.latest_depth is None else max(self.latest_depth, stamp)

    def _held(self) -> int:
        return sum(1 for _, c in self.out if c is not None)

    def _decide(self, slot, final: bool) -> bool:
        stamp, msg = slot[1]
        if self.tol is None:  # no depth topic
            return self._emit(slot, stamp, msg, None)
        seen_past = self.latest_depth is not None and self.latest_depth >= stamp
        if not (final or seen_past or self._held() > _MAX_HELD_FRAMES):
            return False
        while self.depth and self.depth[0][0] < stamp - self.tol:  # too old for any colour
            self.depth.popleft()
            self.stats["unpaired_depth"] += 1
        best = min(self.depth, key=lambda d: abs(d[0] - stamp), default=None)
        if best is not None and abs(best[0] - stamp) <= self.tol:
            while self.depth[0] is not best:
                self.depth.popleft()
                self.stats["unpaired_depth"] += 1
            self.depth.popleft()
            return self._emit(slot, stamp, msg, best[1])
        self.stats["rgb_without_depth"] += 1
        return self._emit(slot, stamp, msg, None)

    def _emit(self, slot, stamp, msg, depth_msg) -> bool:
        try:
            rgb = rosmsg.to_rgb(msg)
            depth = None if depth_msg is None else rosmsg.to_depth(depth_msg)
            if depth is not None and depth.shape != rgb.shape[:2]:
                raise rosmsg.RosMessageError(f"depth {depth.shape} does not match rgb {rgb.shape}")
        except (WastedepthError, ValueError, ArithmeticError):
            self.stats["decode_errors"] += 1
            slot[1] = None  # decided, nothing to emit
            return True
        seq = getattr(msg.header, "seq", None)
        event = CameraEvent(rgb, depth, rosmsg.DEPTH_SCALE_M, stamp, seq=seq)
        slot[0], slot[1] = event, None
        return True

    def ready(self, final: bool = False) -> Iterator[Event]:
        while self.out:
            slot = self.out[0]
            if slot[1] is not None and not self._decide(slot, final):
                return
            self.out.popleft()
            if slot[0] is not None:
                yield slot[0]

    def flush(self) -> Iterator[Event]:
        yield from self.ready(final=True)
        self.stats["unpaired_depth"] += len(self.depth)
        self.depth.clear()


class _StampOrder:
    """Events released in stamp order once the newest stamp seen is ``window_ns`` past them."""

    def __init__(self, window_ns: int):
        self.window = window_ns
        self.heap: list = []
        self.n = 0  # ties keep arrival order
        self.newest: int | None = None

    def push(self, event) -> None:
        t = int(event.stamp_ns)
        heapq.heappush(self.heap, (t, self.n, event))
        self.n += 1
        self.newest = t if self.newest is None else max(self.newest, t)

    def ready(self) -> Iterator[Event]:
        while self.heap and self.heap[0][0] <= self.newest - self.window:
            yield heapq.heappop(self.heap)[2]

    def flush(self) -> Iterator[Event]:
        while self.heap:
            yield heapq.heappop(self.heap)[2]


def _camera_namespace(image_topic: str) -> str:
    """The camera namespace of an image topic, where its CameraInfo lives:
    ``/camera/color/image_raw/compressed`` -> ``/camera/color`` (image_transport suffixes off)."""
    parts = image_topic.rstrip("/").split("/")
    if parts[-1] in _TRANSPORTS:
        parts.pop()
    return "/".join(parts[:-1])


def _is_mono(msg) -> bool:
    enc = getattr(msg, "encoding", None)
    return enc is not None and enc.lower() == "mono8"


def _describe(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    return " ".join(text.split())


def _listing(bag: _Bag) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(bag.types.items())) or "no topics"


# The pieces the live ROS 2 source (:mod:`wastedepth.sources.ros2`) shares with the bag source,
# so that a message converts the same way whichever way it came.
Pairer = _Pairer
camera_namespace = _camera_namespace
message_to_scan = BagSource._to_scan
