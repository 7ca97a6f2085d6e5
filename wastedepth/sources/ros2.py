"""``--ros2``: a ROS 2 robot's sensor topics, live over rmw_zenoh, with no ROS installed.

The robot's nodes (realsense2_camera, a Velodyne driver, robot_state_publisher) run with
``RMW_IMPLEMENTATION=rmw_zenoh_cpp``; this source joins their Zenoh network (the ingest's own
``--connect``/``--config``), finds their publishers from rmw_zenoh's liveliness tokens and
subscribes their data keys (:mod:`wastedepth.ros2.wire`). Payloads are CDR, deserialized by
rosbags' typestore (:mod:`wastedepth.ros2.types`) and converted exactly as ``--bag`` converts a
bag's messages (:mod:`wastedepth.sources.rosmsg`, the bag source's scan conversion and colour-depth
pairing): one decoder for both.

Topics: the realsense2_camera and velodyne driver defaults when the robot publishes them
(:data:`DEFAULT_TOPICS`), else the one publisher of the role's type (images named ``depth`` are
depth, ``infra`` ones are left out), else a topic flag (``--rgb-topic`` ...); two candidates for
one role is an error listing them, and so is a flag naming a topic nobody publishes (with what
was seen). CameraInfo and ``/tf_static`` (transient local: its publisher's cache answers late
subscribers) are awaited at construction, up to ``wait_s``.

Live: events carry their arrival time, so ingest maps the robot's header stamps to this host's
clock as for the other live sources. A sample that cannot be used is counted in :meth:`stats`
and dropped, never raised: no or a malformed attachment (``bad_attachment``, which rmw_zenoh
drops too), a type hash other than ours (``type_hash_mismatch``; Humble's
``TypeHashNotSupported`` is accepted), CDR that does not deserialize (a sequence length past the
payload included) or a message that does not convert (``decode_errors``), and samples that
arrived faster than they decode (``queue_drops``).
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Iterator

from wastedepth.errors import InputError, WastedepthError
from wastedepth.ros2 import types as rt
from wastedepth.ros2 import wire
from wastedepth.sensors import VLP16
from wastedepth.sources import rosmsg
from wastedepth.sources.bag import message_to_scan
from wastedepth.sources.bag_pairing import decided_events, pairer_stats
from wastedepth.sources.bag_topics import camera_namespace
from wastedepth.sources.base import CalibParts, CameraEvent, Event, ScanEvent, Source
from wastedepth.sources.pairing import ColorDepthPairer
from wastedepth.sources.ros2_pose import TopicsPose

#: realsense2_camera (namespace ``camera``, node ``camera``, aligned depth on) and the velodyne
#: driver's default topics, in order of preference per role.
DEFAULT_TOPICS = {
    "rgb": ("/camera/camera/color/image_raw", "/camera/color/image_raw"),
    "depth": (
        "/camera/camera/aligned_depth_to_color/image_raw",
        "/camera/aligned_depth_to_color/image_raw",
    ),
    "info": ("/camera/camera/color/camera_info", "/camera/color/camera_info"),
    "lidar": ("/velodyne_points", "/velodyne_packets"),
}
ROLE_TYPES = {
    "rgb": (rt.IMAGE, rt.COMPRESSED),
    "depth": (rt.IMAGE, rt.COMPRESSED),
    "info": (rt.CAMERA_INFO,),
    "lidar": (rt.POINTCLOUD2, rt.VELODYNE_SCAN),
}
TF_STATIC = "/tf_static"
QUEUE_SIZE = 64  # samples waiting to decode: ~2 s of camera + LiDAR
STALE_AT_START_NS = 500_000_000  # samples that waited longer than this for the first read
_MAX_TF_MESSAGES = 256  # /tf_static messages kept: one per static publisher, and repeats
_ROLE_NAMES = {"rgb": "colour image", "depth": "depth image", "info": "CameraInfo",
               "lidar": "LiDAR"}  # fmt: skip


def domain_from_env() -> int:
    """``$ROS_DOMAIN_ID`` as ROS reads it (0 when unset)."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    return int(text) if text.isdigit() else 0


def publishers(token_keys: list[str], domain: int) -> dict[str, tuple[str, str]]:
    """``{topic: (ros type, hash)}`` of the publisher (``MP``) tokens among ``token_keys``."""
    out = {}
    for key in token_keys:
        try:
            e = wire.parse_token(key)
        except wire.WireError:
            continue
        if e.kind == wire.PUBLISHER and e.domain == domain:
            out[wire.topic_name(e.topic)] = (e.msgtype, e.type_hash)
    return out


def choose_topics(seen: dict[str, tuple[str, str]], asked: dict[str, str | None]) -> dict:
    """The topic of each role (rgb, depth, info, lidar; None where there is none) from the
    publishers ``seen`` and the flags ``asked``; InputError for a flag nobody publishes, a topic
    of the wrong type or two candidates (listed)."""
    chosen: dict[str, str | None] = {}
    for role in ("rgb", "depth", "lidar", "info"):
        of_type = sorted(t for t, (ty, _) in seen.items() if ty in ROLE_TYPES[role])
        flag = f"--{role}-topic"
        if asked.get(role) is not None:
            topic = wire.topic_name(asked[role])
            if topic not in seen:
                raise InputError(f"{flag} {topic}: no publisher of it seen ({_listing(seen)})")
            if seen[topic][0] not in ROLE_TYPES[role]:
                raise InputError(f"{flag} {topic}: is {seen[topic][0]}, not a {_ROLE_NAMES[role]}")
            chosen[role] = topic
            continue
        candidates = _candidates(role, of_type, chosen)
        default = next((t for t in DEFAULT_TOPICS[role] if t in candidates), None)
        if default is not None:
            chosen[role] = default
        elif len(candidates) > 1:
            raise InputError(
                f"{len(candidates)} {_ROLE_NAMES[role]} topics: {', '.join(candidates)}; "
                f"choose one with {flag}"
            )
        else:
            chosen[role] = candidates[0] if candidates else None
    return chosen


def _candidates(role: str, of_type: list[str], chosen: dict) -> list[str]:
    if role in ("rgb", "depth"):
        images = [t for t in of_type if "infra" not in t and "/ir/" not in t]
        is_depth = [t for t in images if "depth" in t]
        return is_depth if role == "depth" else [t for t in images if t not in is_depth]
    if role == "info" and chosen.get("rgb"):
        sibling = camera_namespace(chosen["rgb"]) + "/camera_info"
        if sibling in of_type:
            return [sibling]
    return of_type


def _listing(seen: dict[str, tuple[str, str]]) -> str:
    return "publishers seen: " + (", ".join(f"{t} ({ty})" for t, (ty, _) in sorted(seen.items()))
                                  or "none")  # fmt: skip


class TopicsSource(TopicsPose, Source):
    """Camera and LiDAR events from a ROS 2 robot's topics, whatever carries them: what the
    rmw_zenoh source (:class:`Ros2Source`) and the DDS bridge's
    (:class:`wastedepth.sources.ros2_dds.DdsSource`) share. A subclass finds the publishers
    (``_discover``: ``{topic: (ros type, hash or "")}``) and subscribes (``_subscribe``), then
    hands each sample's CDR to :meth:`_take` (streams) or :meth:`_take_latched` (CameraInfo,
    ``/tf_static``), from any thread; decoding, pairing and calibration are here.

    Args:
        domain: the ROS domain id (``ROS_DOMAIN_ID``).
        rgb_topic, depth_topic, info_topic, lidar_topic: topics; None = chosen as the module
            docstring says.
        camera_frame, lidar_frame: tf frames of ``T_cam_lidar`` (as for ``--bag``).
        lidar_model, lidar_calib: VelodyneScan decoding (as for ``--bag``).
        wait_s: how long to look for publishers, the CameraInfo and ``/tf_static``.
        pose_topic, odom_frame, base_frame: the robot's odometry, as for ``--bag``: ``/tf``
            when published, else the one ``nav_msgs/Odometry`` publisher; ``""``: none
            (:mod:`wastedepth.sources.ros2_pose`).

    Raises:
        InputError: no publisher at all, a topic flag nobody publishes, an ambiguous choice, or
            no CameraInfo within ``wait_s`` (one line naming what was seen).
    """

    live = True
    QUEUE_SIZE = QUEUE_SIZE  # samples waiting to decode; past it they are dropped (queue_drops)
    STATS = ("decode_errors", "unsupported_encoding", "queue_drops", "rgb_without_depth",
             "unpaired_depth", "frames_without_pose")  # fmt: skip

    def __init__(self, *, domain: int = 0, rgb_topic=None, depth_topic=None,
                 info_topic=None, lidar_topic=None, camera_frame=None, lidar_frame=None,
                 lidar_model=None, lidar_calib=None, wait_s: float = 5.0, pose_topic=None,
                 odom_frame=None, base_frame=None):  # fmt: skip
        self.domain = int(domain)
        self.store = rt.typestore()
        self._lidar_model, self._lidar_calib = lidar_model, lidar_calib
        self._closed = threading.Event()
        self._queue: queue.Queue = queue.Queue(self.QUEUE_SIZE)
        self._stats = dict.fromkeys(self.STATS, 0)
        self._pairer: ColorDepthPairer | None = None
        self._lock = threading.Lock()
        self._first: dict[str, object] = {}  # the first CameraInfo
        self._tf_msgs: list = []  # every /tf_static message (one per publishing node)
        self._got = threading.Condition(self._lock)
        asked = dict(rgb=rgb_topic, depth=depth_topic, info=info_topic, lidar=lidar_topic)
        seen = self._discover(asked, wait_s)
        self.topics = choose_topics(seen, asked)
        self.types = {t: seen[t][0] for t in self.topics.values() if t}
        if not (self.topics["rgb"] or self.topics["lidar"]):
            raise InputError(
                f"ROS 2 domain {self.domain}: no colour image or LiDAR publisher ({_listing(seen)})"
            )
        self.name = f"{self.KIND}:" + "+".join(t for t in self.topics.values() if t)
        self.kinds = frozenset(k for k, r in (("camera", "rgb"), ("lidar", "lidar"))
                               if self.topics[r])  # fmt: skip
        self._decoder = None
        if self.types.get(self.topics["lidar"]) == rt.VELODYNE_SCAN:
            from wastedepth.sources.velodyne_packets import PacketDecoder

            self._decoder = PacketDecoder(model=lidar_model, calib_file=lidar_calib)
        for topic in (self.topics["rgb"], self.topics["depth"], self.topics["lidar"]):
            if topic:
                self._subscribe(topic, latched=False)
        self._pose_choose(seen, pose_topic, odom_frame, base_frame)
        want = [self.topics["info"]] if self.topics["info"] else []
        tf_for = (self.topics["rgb"] and self.topics["lidar"]) or self.pose_topic
        if tf_for and TF_STATIC in seen and self._can_subscribe_tf():
            want.append(TF_STATIC)  # T_cam_lidar, and base_link -> camera for the pose
            self.types[TF_STATIC] = rt.TF_MESSAGE
        for topic in want:
            self._subscribe(topic, latched=True)
        self._frames = (camera_frame, lidar_frame)
        self._await_first(want, wait_s)
        self._camera = self._intrinsics()
        self._T, self.camera_frame, self.lidar_frame = self._tf(camera_frame, lidar_frame)
        self._tolerance_ns = 1_000_000_000 // 30 if self.topics["depth"] else None

    # ---- what a transport provides ---------------------------------------------------------

    KIND = "ros2"  # the source's name prefix (ingest's status counters)

    def _discover(self, asked: dict, wait_s: float) -> dict[str, tuple[str, str]]:
        raise NotImplementedError

    def _subscribe(self, topic: str, latched: bool) -> None:
        raise NotImplementedError

    def _can_subscribe_tf(self) -> bool:
        """Whether ``/tf_static`` can be read here (the DDS side needs tf2_msgs' type support)."""
        return True

    def _close_transport(self) -> None:
        raise NotImplementedError

    def _take(self, topic: str, payload: bytes, arrival_ns: int) -> None:
        """A stream sample's CDR (any thread): queued for :meth:`events` to decode (an odometry
        sample is read at once, so that a frame decoded later finds the poses around it)."""
        if self._closed.is_set():
            return
        if topic == self.pose_topic:
            msg = self._deserialize(topic, payload)
            if msg is not None:
                self._pose_sample(msg)
            return
        try:
            self._queue.put_nowait((topic, payload, arrival_ns))
        except queue.Full:
            self._count("queue_drops")

    def _take_latched(self, topic: str, payload: bytes) -> None:
        """A CameraInfo or ``/tf_static`` sample's CDR (any thread)."""
        msg = self._deserialize(topic, payload)
        if msg is not None:
            with self._got:
                if topic == TF_STATIC:
                    if len(self._tf_msgs) < _MAX_TF_MESSAGES:  # a volatile /tf_static repeats
                        self._tf_msgs.append(msg)
                else:
                    self._first.setdefault(topic, msg)
                self._got.notify_all()

    # ---- construction ----------------------------------------------------------------------

    def _await_first(self, topics: list[str], wait_s: float) -> None:
        """Wait for the first CameraInfo and, with ``/tf_static`` in ``topics``, for its
        messages (one per publishing node) to connect the camera and LiDAR frames."""
        deadline = time.monotonic() + wait_s

        def ready() -> bool:
            info = self.topics["info"]
            if info in topics and info not in self._first:
                return False
            return TF_STATIC not in topics or self._tf_path() is not None

        with self._got:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._got.wait(left)
        if self.topics["info"] and self.topics["info"] not in self._first:
            raise InputError(
                f"{self.topics['info']}: no CameraInfo received within {wait_s:g} s "
                "(--ros-wait to wait longer, --info-topic to name another)"
            )

    def _frame_names(self) -> tuple[str, str]:
        """The camera and LiDAR frames: the flags, else the CameraInfo's frame_id, else the
        driver defaults."""
        cam, lid = self._frames
        info = self._first.get(self.topics["info"]) if self.topics["info"] else None
        seen = rosmsg.frame_name(info.header.frame_id) if info is not None else ""
        cam = rosmsg.frame_name(cam) if cam is not None else seen or rosmsg.DEFAULT_CAMERA_FRAME
        lid = rosmsg.frame_name(lid) if lid is not None else rosmsg.DEFAULT_LIDAR_FRAME
        return cam, lid

    def _tf_path(self):
        """T_cam_lidar from the /tf_static messages so far, None while they do not connect."""
        if not self._tf_msgs:
            return None
        try:
            return rosmsg.transform_between(rosmsg.tf_edges(self._tf_msgs), *self._frame_names())
        except (WastedepthError, ValueError, ArithmeticError):
            return None

    def _intrinsics(self):
        msg = self._first.get(self.topics["info"]) if self.topics["info"] else None
        if msg is None:
            return None
        try:
            return rosmsg.camera_info_to_intrinsics(msg)
        except (WastedepthError, ValueError, ArithmeticError) as e:
            raise InputError(f"{self.topics['info']}: {e}") from None

    def _tf(self, cam_frame, lid_frame):
        """(T_cam_lidar, camera frame, LiDAR frame); T None without a path in /tf_static. A
        frame flag naming a frame /tf_static lacks is an InputError listing its frames."""
        with self._lock:
            msgs = list(self._tf_msgs)
        if not msgs:
            return None, None, None
        try:
            edges = rosmsg.tf_edges(msgs)
        except (WastedepthError, ValueError, ArithmeticError) as e:
            raise InputError(f"{TF_STATIC}: {e}") from None
        frames = rosmsg.tf_frames(edges)
        for flag, given in (("--camera-frame", cam_frame), ("--lidar-frame", lid_frame)):
            if given is not None and rosmsg.frame_name(given) not in frames:
                raise InputError(f"{flag} {given}: no such frame in {TF_STATIC} "
                                 f"(frames: {', '.join(sorted(frames))})")  # fmt: skip
        cam, lid = self._frame_names()
        return rosmsg.transform_between(edges, cam, lid), cam, lid

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._stats[name] += n

    def _deserialize(self, topic: str, payload: bytes):
        """The message, or None (counted) when its CDR does not deserialize."""
        try:
            return self.store.deserialize_cdr(payload, self.types[topic])
        except Exception:  # rosbags raises SerdeError, struct.error, ValueError, IndexError...
            self._count("decode_errors")
            return None

    # ---- streaming ---------------------------------------------------------------------------

    def calib_parts(self) -> CalibParts:
        """Intrinsics from the CameraInfo, T_cam_lidar from /tf_static (each None when the robot
        publishes none), the VelodyneScan packets' model once known, depth in millimetres."""
        forced = (self._lidar_model or "").replace("-", "").lower() == "vlp16"
        lidar = self._decoder.lidar_model if self._decoder is not None else None
        return CalibParts(
            camera=self._camera,
            T_cam_lidar=None if self._T is None else self._T.copy(),
            lidar=VLP16 if forced else lidar,
            depth_scale_m=rosmsg.DEPTH_SCALE_M if self.topics["depth"] else None,
            image_size=None if self._camera is None else self._camera.size,
        )

    def stats(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._stats)
        if self._pairer is not None:
            out.update(pairer_stats(self._pairer))
        if self._decoder is not None:
            out.update({f"velodyne_{k}": v for k, v in self._decoder.stats.items()})
        return out

    def close(self) -> None:
        if not self._closed.is_set():
            self._closed.set()
            self._close_transport()

    def events(self) -> Iterator[Event]:
        """Events as samples arrive and decode, until :meth:`close`. Samples queued more than
        :data:`STALE_AT_START_NS` before the first read (while the service opened its session:
        38 s for the DDS bridge at load 22) are dropped (``queue_drops``): published late, they
        would skew the clock mapping's first estimate by as much."""
        self._pairer = pairer = ColorDepthPairer(self._tolerance_ns)
        oldest = time.time_ns() - STALE_AT_START_NS
        while not self._closed.is_set():
            try:
                topic, payload, arrival = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if arrival < oldest:
                self._count("queue_drops")
                continue
            msg = self._deserialize(topic, payload)
            if msg is None:
                continue
            decided = []
            if topic == self.topics["lidar"]:
                event = self._scan(msg, arrival)
                if event is not None:
                    decided = pairer.push("other", None, event)
            elif topic == self.topics["depth"]:
                decided = pairer.push("depth", rosmsg.header_stamp_ns(msg), msg)
            else:
                stamp = rosmsg.header_stamp_ns(msg)
                decided = pairer.push("color", stamp, (stamp, msg))
            for ev in decided_events(decided, self._stats):
                yield self._posed(_arrived(ev, arrival))

    def _scan(self, msg, arrival: int) -> ScanEvent | None:
        try:
            scan = message_to_scan(msg, self._decoder)
            if self._decoder is not None and len(scan) == 0:
                raise rosmsg.RosMessageError("no packet of this VelodyneScan decodes")
        except (WastedepthError, ValueError, ArithmeticError, AttributeError, IndexError):
            self._count("decode_errors")
            return None
        return ScanEvent(scan, arrival_ns=arrival)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(domain={self.domain}, topics={self.topics})"


class Ros2Source(TopicsSource):
    """Camera and LiDAR events from a ROS 2 robot over rmw_zenoh (live).

    Args:
        transport: an open :class:`wastedepth.transport.Transport` on the robot's Zenoh network
            (the source closes it).
        **topics: :class:`TopicsSource`'s.
    """

    STATS = (*TopicsSource.STATS, "type_hash_mismatch", "bad_attachment")

    def __init__(self, transport, **topics):
        self._t = transport
        self._hashes: dict[str, str] = {}
        super().__init__(**topics)

    def _discover(self, asked: dict, wait_s: float) -> dict[str, tuple[str, str]]:
        """The publishers seen, polled until every asked topic (or, without flags, some sensor
        topic) is there and one more look finds nothing new, or ``wait_s`` passes."""
        deadline = time.monotonic() + wait_s
        prefix = f"{wire.ADMIN_SPACE}/{self.domain}/**"
        wanted = [wire.topic_name(t) for t in asked.values() if t]
        last = None
        while True:
            seen = publishers(self._t.alive_keys(prefix, timeout=1.0), self.domain)
            if wanted:
                done = all(t in seen for t in wanted)
            else:
                done = any(ty in rt.SENSOR_TYPES for ty, _ in seen.values()) and seen == last
            if done or time.monotonic() >= deadline:
                return seen
            last = seen
            self._closed.wait(0.2)

    def _subscribe(self, topic: str, latched: bool) -> None:
        from wastedepth.transport import rmw

        self._hashes[topic] = rt.type_hash(self.store, self.types[topic])
        key = wire.topic_key_any_hash(self.domain, topic, self.types[topic])
        if latched:
            rmw.subscribe_with_history(self._t, key, self._on_latched)
        else:
            rmw.subscribe(self._t, key, self._on_stream)

    def _close_transport(self) -> None:
        self._t.close()

    # ---- zenoh's threads ---------------------------------------------------------------------

    def _admit(self, key: str, attachment: bytes | None) -> str | None:
        """The topic of a sample worth decoding; None (counted) otherwise."""
        try:
            _, topic, _, hash_ = wire.split_topic_key(key)
        except wire.WireError:
            return None
        if attachment is None:
            self._count("bad_attachment")
            return None
        try:
            wire.Attachment.from_bytes(attachment)
        except wire.WireError:
            self._count("bad_attachment")
            return None
        if hash_ not in (self._hashes.get(topic), wire.HASH_NOT_SUPPORTED):
            self._count("type_hash_mismatch")
            return None
        return topic

    def _on_stream(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        arrival = time.time_ns()
        topic = self._admit(key, attachment)
        if topic is not None:
            self._take(topic, payload, arrival)

    def _on_latched(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        topic = self._admit(key, attachment)
        if topic is not None:
            self._take_latched(topic, payload)


def _arrived(ev: Event, arrival: int) -> Event:
    """``ev`` with its host arrival time (a colour frame leaves once its depth is in)."""
    if ev.arrival_ns is not None:
        return ev
    if isinstance(ev, CameraEvent):
        from dataclasses import replace

        return replace(ev, arrival_ns=int(arrival))
    return ev
