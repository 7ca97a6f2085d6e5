"""Which sources an ingest process reads: the flags, their checks, and the merged calibration.

One ingest combines one camera source and one LiDAR source (either may be absent), or reads
both from a bag, or runs the simulator (the default) or a folder it recorded. The same flags work
on ``wastedepth serve ingest`` and ``wastedepth up`` (which passes them on to its ingest):

- camera: ``--realsense [SERIAL | FILE]``;
- LiDAR: ``--velodyne-udp HOST:PORT`` or ``--pcap FILE`` (``--lidar-model``, ``--lidar-calib``,
  ``--cut-azimuth``);
- both: ``--bag PATH`` (ROS 1 ``.bag``, ROS 2 bag folder, ``.mcap``; topics and frame names),
  ``--ros2`` (a ROS 2 robot's topics, live over rmw_zenoh: ``--ros-domain``, ``--ros-connect``,
  ``--ros-wait``, and the bag's topic and frame flags),
  ``--scenario`` (the simulator), ``--recording DIR``;
- recordings: ``--rate X`` (0 = as fast as possible) and ``--loop``;
- ``--calib FILE``: what the sources do not know (intrinsics, ``T_cam_lidar``).

:func:`open_sources` checks the flags, opens the sources (so a missing file or device fails
here, with one line, before any service starts) and merges their calibration with ``--calib``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wastedepth.calib import Calibration
from wastedepth.calib_io import detect_kind, load_calibration
from wastedepth.errors import CalibrationError, ConfigError, InputError
from wastedepth.sensors import VLP16, LidarModel
from wastedepth.sources.base import CAMERA, LIDAR, CalibParts, Source
from wastedepth.sources.realsense import is_recording_path

DEFAULT_SCENARIO = "paper_exp1"


def add_source_arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """Add the source flags to ``parser``; returns their actions (``up`` forwards them)."""
    g = parser.add_argument_group(
        "sources", "one camera and one LiDAR source, or a bag; default: the simulator"
    )
    add = lambda *a, **k: g.add_argument(*a, **k)  # noqa: E731
    return [
        add(
            "--scenario",
            help="simulator scenario: a shipped name, a TOML/JSON file, or random:SEED "
            f"(default, when no other source is given: {DEFAULT_SCENARIO})",
        ),
        add("--recording", metavar="DIR", help="a folder written by wastedepth simulate (loops)"),
        add(
            "--realsense",
            nargs="?",
            const="",
            metavar="SERIAL|FILE",
            help="RealSense camera: the only one connected, the one with this serial, or a "
            "recording (.db3, .bag) played back",
        ),
        add("--velodyne-udp", metavar="HOST:PORT", help="live Velodyne packets, e.g. 0.0.0.0:2368"),
        add("--pcap", metavar="FILE", help="Velodyne packets from a capture"),
        add("--pcap-port", type=int, default=2368, help="UDP port of the data packets (2368)"),
        add(
            "--lidar-model",
            metavar="MODEL",
            help="decode packets as this model (e.g. vlp16) whatever their factory byte says",
        ),
        add("--lidar-calib", metavar="YAML", help="Velodyne calibration (VLP16db.yaml layout)"),
        add(
            "--cut-azimuth",
            type=float,
            metavar="DEG",
            help="live/pcap LiDAR azimuth where revolutions are cut (default: opposite the camera)",
        ),
        add("--bag", metavar="PATH", help="ROS 1 .bag, ROS 2 bag folder, or .mcap file"),
        *_ros_arguments(add),
        add(
            "--rate",
            type=float,
            default=1.0,
            metavar="X",
            help="recordings: replay speed (1 = recorded timing, 0 = as fast as possible)",
        ),
        add("--loop", action="store_true", help="recordings: start again at the end"),
        add("--calib", metavar="FILE", help="calibration for what the sources do not provide"),
        add("--camera-fps", type=float, help="simulator, --recording: camera rate (default 15)"),
        add("--lidar-hz", type=float, help="simulator, --recording: LiDAR rate (default 10)"),
    ]


def _ros_arguments(add) -> list[argparse.Action]:
    """The flags of a live ROS 2 robot and of the topics and frames of a bag or a robot."""
    return [
        add(
            "--ros2",
            action="store_true",
            help="a ROS 2 robot's sensor topics, live over rmw_zenoh (no ROS needed here)",
        ),
        add(
            "--ros-domain",
            type=int,
            metavar="N",
            help="--ros2: the ROS domain id (default: $ROS_DOMAIN_ID, else 0)",
        ),
        add(
            "--ros-connect",
            metavar="ENDPOINT",
            action="append",
            help="--ros2: the robot's rmw_zenohd, e.g. tcp/127.0.0.1:7447 (repeatable; default: "
            "this service's own zenoh session settings)",
        ),
        add(
            "--ros-wait",
            type=float,
            default=5.0,
            metavar="S",
            help="--ros2: how long to look for publishers, CameraInfo and /tf_static (5)",
        ),
        add(
            "--rgb-topic",
            metavar="TOPIC",
            help="bag, ros2: colour image topic (default: by type)",
        ),
        add("--depth-topic", metavar="TOPIC", help="bag, ros2: depth image topic"),
        add("--info-topic", metavar="TOPIC", help="bag, ros2: CameraInfo topic"),
        add("--lidar-topic", metavar="TOPIC", help="bag, ros2: PointCloud2 or VelodyneScan topic"),
        add(
            "--camera-frame",
            metavar="FRAME",
            help="bag, ros2: tf frame of the colour camera (camera_color_optical_frame)",
        ),
        add("--lidar-frame", metavar="FRAME", help="bag, ros2: tf frame of the LiDAR (velodyne)"),
        add(
            "--pose-topic",
            metavar="TOPIC",
            help="bag, ros2: the robot's odometry, /tf or a nav_msgs/Odometry topic (default: /tf"
            " when there, else the one Odometry topic; '' for none): the map is in its frame",
        ),
        add("--odom-frame", metavar="FRAME", help="bag, ros2: odometry frame on /tf (odom)"),
        add(
            "--base-frame",
            metavar="FRAME",
            help="bag, ros2: the robot's base frame, on /tf and /tf_static (base_link)",
        ),
    ]


def forward_arguments(actions: list[argparse.Action], args: argparse.Namespace) -> list[str]:
    """The command-line flags that reproduce the values of ``actions`` in ``args`` (for ``up``,
    which parses its services' flags itself to check them, then hands them to each service)."""
    argv: list[str] = []
    for a in actions:
        v = getattr(args, a.dest)
        if v is None or v == a.default:
            continue
        flag = a.option_strings[0]
        if isinstance(a, argparse._StoreTrueAction):
            argv.append(flag)
        elif a.nargs == "?" and v == a.const:
            argv.append(flag)
        elif isinstance(a, argparse._AppendAction):
            argv += [f"{flag}={x}" for x in v]
        elif isinstance(a.nargs, int):  # --camera-range MIN MAX
            argv += [flag, *map(str, v)]
        else:
            argv.append(f"{flag}={v}")
    return argv


@dataclass
class Sources:
    """The opened sources of one ingest and the calibration they publish with."""

    sources: list[Source]
    calib: Calibration | None  # None: a LiDAR-only ingest that knows no camera
    lidar: LidarModel  # VLP-16 until a source tells (lidar_known False): live packets, clouds
    depth_scale_m: float
    real_camera: bool = False
    loops: bool = False
    notes: list[str] = field(default_factory=list)
    lidar_known: bool = True

    @property
    def name(self) -> str:
        return " + ".join(s.name for s in self.sources)

    @property
    def kinds(self) -> frozenset[str]:
        return frozenset().union(*(s.kinds for s in self.sources))

    @property
    def finite(self) -> bool:
        """Every source is a recording that ends (so ingest ends when they do)."""
        return all(not s.live for s in self.sources) and not self.loops

    def close(self) -> None:
        for s in self.sources:
            s.close()


def check_source_arguments(args: argparse.Namespace) -> None:
    """Flags that contradict each other or cannot be right, before anything is opened."""
    sim = [f for f in ("scenario", "recording") if getattr(args, f, None) is not None]
    real = [f for f in ("realsense", "velodyne_udp", "pcap", "bag") if getattr(args, f) is not None]
    if getattr(args, "ros2", False):
        real.append("ros2")
    flag = lambda d: "--" + d.replace("_", "-")  # noqa: E731
    if len(sim) > 1:
        raise ConfigError("--scenario and --recording: give one simulated source")
    if sim and real:
        raise ConfigError(f"{flag(sim[0])} and {flag(real[0])}: a simulated source runs alone")
    for whole in ("bag", "ros2"):
        if whole in real and len(real) > 1:
            others = ", ".join(flag(f) for f in real if f != whole)
            raise ConfigError(f"{flag(whole)} and {others}: it brings its own camera and LiDAR")
    _check_ros2_flags(args)
    if args.velodyne_udp is not None and args.pcap is not None:
        raise ConfigError("--velodyne-udp and --pcap: give one LiDAR source")
    if not (math.isfinite(args.rate) and args.rate >= 0):
        raise ConfigError(f"--rate: expected a finite number >= 0, got {args.rate}")
    for name in ("camera_fps", "lidar_hz"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and 0 < v <= 1000):
            raise ConfigError(f"{flag(name)}: expected a rate in (0, 1000] per second, got {v}")
    if args.cut_azimuth is not None and not (
        math.isfinite(args.cut_azimuth) and -360 <= args.cut_azimuth <= 360
    ):
        raise ConfigError(f"--cut-azimuth: expected degrees in [-360, 360], got {args.cut_azimuth}")
    _check_flags_apply(args, sim, real)
    if not 0 < args.pcap_port < 65536:
        raise ConfigError(f"--pcap-port: expected 1-65535, got {args.pcap_port}")
    if args.velodyne_udp is not None:
        parse_host_port(args.velodyne_udp)
    for name in ("calib", "lidar_calib", "pcap"):
        v = getattr(args, name)
        if v is not None and not Path(v).is_file():
            what = "not a file" if Path(v).exists() else "no such file"
            raise InputError(f"{flag(name)} {v}: {what}")
    if args.bag is not None and not Path(args.bag).exists():
        raise InputError(f"--bag {args.bag}: no such file or folder")


_BAG_ONLY = ("rgb_topic", "depth_topic", "info_topic", "lidar_topic", "camera_frame", "lidar_frame",
             "pose_topic", "odom_frame", "base_frame")  # fmt: skip
_PACKETS_ONLY = ("lidar_model", "lidar_calib", "cut_azimuth")


def _check_flags_apply(args: argparse.Namespace, sim: list[str], real: list[str]) -> None:
    """A flag of one kind of source given with none of that kind is a mistake, not a no-op."""
    flag = lambda d: "--" + d.replace("_", "-")  # noqa: E731
    given = lambda d: getattr(args, d) is not None  # noqa: E731
    ros2 = getattr(args, "ros2", False)
    for d in _BAG_ONLY:
        if given(d) and args.bag is None and not ros2:
            raise ConfigError(f"{flag(d)} {getattr(args, d)}: only for --bag and --ros2")
    for d in _PACKETS_ONLY:
        if given(d) and not (args.velodyne_udp or args.pcap or args.bag or ros2):
            raise ConfigError(f"{flag(d)}: only with a Velodyne source (--velodyne-udp, --pcap, "
                              "--bag)")  # fmt: skip
    if args.cut_azimuth is not None and (args.bag is not None or ros2):
        raise ConfigError("--cut-azimuth: only for --velodyne-udp and --pcap (a bag's VelodyneScan "
                          "messages are revolutions its driver already cut)")  # fmt: skip
    if args.pcap_port != 2368 and args.pcap is None:
        raise ConfigError("--pcap-port: only with --pcap")
    for d in ("camera_fps", "lidar_hz"):
        if given(d) and real:
            raise ConfigError(f"{flag(d)}: only for the simulator and --recording (a real source "
                              "runs at its own rate)")  # fmt: skip
    recorded = bool(args.recording or args.pcap or args.bag) or (
        bool(args.realsense) and is_recording_path(args.realsense)
    )
    if (args.rate != 1.0 or args.loop) and not recorded:
        raise ConfigError("--rate and --loop: only for recordings (--recording, --pcap, --bag, "
                          "--realsense FILE)")  # fmt: skip


def _check_ros2_flags(args: argparse.Namespace) -> None:
    """``--ros-*`` flags: only with ``--ros2``, and in range."""
    if not getattr(args, "ros2", False):
        for d in ("ros_domain", "ros_connect"):
            if getattr(args, d, None) is not None:
                raise ConfigError(f"--{d.replace('_', '-')}: only with --ros2")
        if getattr(args, "ros_wait", 5.0) != 5.0:
            raise ConfigError("--ros-wait: only with --ros2")
        return
    if args.ros_domain is not None and not 0 <= args.ros_domain <= 232:
        raise ConfigError(f"--ros-domain: expected a ROS domain id 0-232, got {args.ros_domain}")
    if not (math.isfinite(args.ros_wait) and 0 < args.ros_wait <= 600):
        raise ConfigError(f"--ros-wait: expected seconds in (0, 600], got {args.ros_wait}")


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` too) -> (host, port); ConfigError naming the flag value."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--velodyne-udp {text!r}: expected HOST:PORT, e.g. 0.0.0.0:2368")
    return host, int(port)


def open_sources(args: argparse.Namespace) -> Sources:
    """Check the flags, open the sources and merge their calibration with ``--calib``.

    Raises :class:`~wastedepth.errors.WastedepthError` (one line naming the flag, file or
    device) when anything is wrong; nothing has been started then.
    """
    check_source_arguments(args)
    # A KITTI file holds no image size: it is read once the sources are open, with the size of
    # their images (as `wastedepth fuse` reads it with its image's), so its T_cam_lidar cannot
    # set the default --cut-azimuth of a packet source.
    sized_later = args.calib is not None and detect_kind(args.calib) == "kitti"
    file_calib = read_calib_file(args.calib) if args.calib and not sized_later else None
    opened: list[Source] = []
    try:
        real = _open_real(args, opened, file_calib)
        if not real:
            opened.append(_open_sim(args))
        sources = calibrated(opened, args, file_calib)
        sources.real_camera = real and CAMERA in sources.kinds
        sources.loops = bool(args.loop) or args.recording is not None
        return sources
    except BaseException:
        for s in opened:
            s.close()
        raise


def calibrated(opened: list[Source], args, file_calib: CalibFile | None = None) -> Sources:
    """The open sources with their calibration merged with ``--calib`` (read here when not
    given: a KITTI file with the sources' image size). The DDS bridge's sources are opened
    elsewhere (:mod:`wastedepth.services.ros2_bridge`) and calibrated here too."""
    parts = [s.calib_parts() for s in opened]
    if args.calib and file_calib is None:
        kitti = detect_kind(args.calib) == "kitti"
        size = _image_size(args.calib, opened, parts) if kitti else None
        file_calib = read_calib_file(args.calib, size)
    return merge_calibration(opened, parts, file_calib, args)


def _open_sim(args) -> Source:
    from wastedepth.sources.sim import RecordingSource, SimSource

    if args.recording is not None:
        return RecordingSource(args.recording, camera_fps=args.camera_fps, lidar_hz=args.lidar_hz)
    return SimSource(
        args.scenario or DEFAULT_SCENARIO, camera_fps=args.camera_fps, lidar_hz=args.lidar_hz
    )


def _cut_azimuth(args, file_calib: CalibFile | None) -> float | None:
    """The cut azimuth the user gave, or opposite the camera's view in the calibration file
    (None, the decoder's own, when the file holds no ``T_cam_lidar``)."""
    if args.cut_azimuth is not None or file_calib is None or not file_calib.has_extrinsics:
        return args.cut_azimuth
    from wastedepth.sources.velodyne_packets import camera_azimuth_deg

    return (camera_azimuth_deg(file_calib.calib.T_cam_lidar) + 180.0) % 360.0


def _open_ros2(args) -> Source:
    """The ``--ros2`` source on its own Zenoh session: the robot's router (``--ros-connect``, in
    peer mode as rmw_zenoh's nodes are) or this service's own session settings."""
    from wastedepth.sources.ros2 import Ros2Source, domain_from_env
    from wastedepth.transport import Transport, config_from_args, make_config

    if args.ros_connect:
        # as rmw_zenoh's own sessions: timestamping on (transient-local caches need it)
        conf = make_config(mode="peer", connect=args.ros_connect, cfg=["timestamping/enabled:true"])
    else:
        conf = config_from_args(args)
    t = Transport.open(conf)
    try:
        return Ros2Source(
            t,
            domain=domain_from_env() if args.ros_domain is None else args.ros_domain,
            **_topic_arguments(args),
            wait_s=args.ros_wait,
        )
    except BaseException:
        t.close()
        raise


def _topic_arguments(args) -> dict:
    """The topic, frame and LiDAR flags that a bag and a ROS 2 robot are read with alike."""
    names = ("rgb_topic", "depth_topic", "info_topic", "lidar_topic", "camera_frame",
             "lidar_frame", "lidar_model", "lidar_calib", "pose_topic", "odom_frame",
             "base_frame")  # fmt: skip
    return {n: getattr(args, n) for n in names}


def _open_real(args, opened: list[Source], file_calib: CalibFile | None) -> bool:
    if getattr(args, "ros2", False):
        opened.append(_open_ros2(args))
        return True
    if args.bag is not None:
        from wastedepth.sources.bag import BagSource

        opened.append(
            BagSource(
                args.bag,
                **_topic_arguments(args),
            )
        )
        return True
    if args.realsense is not None:
        from wastedepth.sources.realsense import RealSenseSource

        opened.append(RealSenseSource(args.realsense or None))
    if args.velodyne_udp is not None or args.pcap is not None:
        from wastedepth.sources.velodyne import PcapSource, VelodyneUdpSource

        lidar = dict(
            model=args.lidar_model,
            calib_file=args.lidar_calib,
            cut_azimuth_deg=_cut_azimuth(args, file_calib),
        )
        if args.velodyne_udp is not None:
            host, port = parse_host_port(args.velodyne_udp)
            opened.append(VelodyneUdpSource(host, port, **lidar))
        else:
            opened.append(PcapSource(args.pcap, port=args.pcap_port, **lidar))
    return bool(opened)


@dataclass(frozen=True)
class CalibFile:
    """The ``--calib`` file, read once: its calibration, and whether it holds a LiDAR-to-camera
    transform (intrinsics-only formats give an identity ``T_cam_lidar`` that nothing may use)."""

    path: str
    calib: Calibration
    has_extrinsics: bool


def read_calib_file(path: str, image_size: tuple[int, int] | None = None) -> CalibFile:
    """The ``--calib`` file; ``image_size`` (width, height) for a format that holds none."""
    try:
        calib = load_calibration(path, image_size=image_size, require_extrinsics=True)
        return CalibFile(path, calib, True)
    except CalibrationError as e:
        if e.field != "T_cam_lidar":
            raise
    calib = load_calibration(path, image_size=image_size, require_extrinsics=False)
    return CalibFile(path, calib, False)


def _image_size(path: str, sources: list[Source], parts: list[CalibParts]) -> tuple[int, int]:
    """The colour images' (width, height) as the sources know it, for a ``--calib`` file that
    holds no image size; an InputError when none knows it."""
    for p in parts:
        size = p.camera.size if p.camera is not None else p.image_size
        if size is not None:
            return size
    names = " + ".join(s.name for s in sources)
    raise InputError(
        f"--calib {path}: a KITTI calib file holds no image size, and {names} gives no colour "
        "image to take it from"
    )


def merge_calibration(
    sources: list[Source],
    parts: list[CalibParts],
    file_calib: CalibFile | None,
    args: argparse.Namespace,
) -> Sources:
    """One calibration from the sources' parts and the ``--calib`` file.

    The sources win where they know (a device's intrinsics, a bag's CameraInfo and /tf_static):
    they describe the data as it was taken. ``--calib`` fills in the rest. Missing intrinsics
    with a camera, or a missing ``T_cam_lidar`` with both a camera and a LiDAR, is an error
    naming what to give.
    """
    kinds = frozenset().union(*(s.kinds for s in sources))
    names = " + ".join(s.name for s in sources)
    camera = next((p.camera for p in parts if p.camera is not None), None)
    T = next((p.T_cam_lidar for p in parts if p.T_cam_lidar is not None), None)
    lidar = next((p.lidar for p in parts if p.lidar is not None), None)
    scale = next((p.depth_scale_m for p in parts if p.depth_scale_m is not None), None)
    notes = []
    if file_calib is not None:
        fc = file_calib.calib
        if camera is None:
            camera = fc.camera
            notes.append(f"intrinsics from {file_calib.path}")
        elif camera.size != fc.camera.size:
            notes.append(
                f"{file_calib.path} is for {fc.camera.width}x{fc.camera.height}; "
                f"the camera's own {camera.width}x{camera.height} intrinsics are used"
            )
        if T is None and file_calib.has_extrinsics:
            T = fc.T_cam_lidar
            notes.append(f"T_cam_lidar from {file_calib.path}")
    if camera is None and CAMERA in kinds:
        raise InputError(
            f"{names}: no camera intrinsics (no CameraInfo or device intrinsics); give --calib FILE"
        )
    if T is None:
        if CAMERA in kinds and LIDAR in kinds:
            raise InputError(
                f"{names}: no LiDAR-to-camera transform (no /tf_static between the camera and "
                "LiDAR frames); give --calib FILE with T_cam_lidar (see docs/calibration.md)"
            )
        T = np.eye(4)
    return Sources(
        sources,
        None if camera is None else Calibration(camera=camera, T_cam_lidar=T),
        lidar or VLP16,
        float(scale or 0.001),
        notes=notes,
        lidar_known=lidar is not None,
    )
