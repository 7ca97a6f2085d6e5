"""Which topics of a bag a :class:`~wastedepth.sources.bag.BagSource` reads (a part of it): the
colour, depth, CameraInfo and LiDAR topics by flag or by message type, their first messages
checked, the intrinsics of the CameraInfo, ``T_cam_lidar`` from ``/tf_static`` and the pairing
tolerance from the colour stamps (see the module docstring of :mod:`wastedepth.sources.bag`)."""

from __future__ import annotations

import numpy as np

from wastedepth.errors import InputError, WastedepthError
from wastedepth.sources import rosmsg
from wastedepth.sources.bag_reader import listing
from wastedepth.sources.rosbag_types import VELODYNE_SCAN

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC_TOPIC = "/tf_static"

_TRANSPORTS = ("compressed", "compressedDepth", "theora", "zstd")
_DEFAULT_PAIR_TOLERANCE_NS = 1_000_000_000 // 30  # half a 15 FPS frame period
_PERIOD_SAMPLES = 8  # colour stamps read at construction to measure the frame period


class TopicChoice:
    """The topic choice of a BagSource (its ``path``, ``_lidar_model``/``_lidar_calib`` and
    ``_new_decoder``); sets ``rgb_topic``, ``depth_topic``, ``info_topic``, ``lidar_topic``,
    ``kinds``, the camera and LiDAR it finds and the tf frames."""

    def _fail(self, problem: str) -> InputError:
        return InputError(f"{self.path}: {problem}")

    def _inspect(self, bag, rgb_topic, depth_topic, info_topic, lidar_topic, cam_frame, lid_frame):
        rgb_frame = self._choose_camera(bag, rgb_topic, depth_topic, info_topic)
        scan_frame = self._choose_lidar(bag, lidar_topic)
        if not (self.rgb_topic or self.lidar_topic):
            raise self._fail(
                "no colour image or LiDAR topic (Image, CompressedImage, PointCloud2, "
                f"VelodyneScan); the bag has: {listing(bag)}"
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
        true_colour = [t for t in colour if not is_mono(firsts[t])]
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
        sibling = camera_namespace(self.rgb_topic) + "/camera_info"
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


def camera_namespace(image_topic: str) -> str:
    """The camera namespace of an image topic, where its CameraInfo lives:
    ``/camera/color/image_raw/compressed`` -> ``/camera/color`` (image_transport suffixes off)."""
    parts = image_topic.rstrip("/").split("/")
    if parts[-1] in _TRANSPORTS:
        parts.pop()
    return "/".join(parts[:-1])


def is_mono(msg) -> bool:
    enc = getattr(msg, "encoding", None)
    return enc is not None and enc.lower() == "mono8"
