"""A stand-in ROS 2 robot on rmw_zenoh for the tests: a node that announces its tokens and
publishes CDR messages with rmw_zenoh's attachments (``wastedepth.transport.rmw``), and the
messages of the real data (a KITTI frame from ``test_bag.kitti_messages``, the real VLP-16
packets as a VelodyneScan)."""

from __future__ import annotations

import threading
import time

import numpy as np
from test_bag import kitti_messages

from wastedepth.ros2 import types as rt
from wastedepth.transport import Transport, make_config
from wastedepth.transport.rmw import RmwNode

LATCHED = ("/tf_static",)


def open_peer(endpoint: str) -> Transport:
    """A peer session as rmw_zenoh opens one (timestamping on: transient-local caches need it)."""
    return Transport.open(make_config(mode="peer", connect=[endpoint], multicast_scouting=False,
                                      cfg=["timestamping/enabled:true"]))  # fmt: skip


class Robot:
    """One rmw_zenoh node publishing ``(topic, msg)`` pairs; ``/tf_static`` transient local."""

    def __init__(self, endpoint: str, domain: int = 0, name: str = "player"):
        self.t = open_peer(endpoint)
        self.store = rt.typestore()
        self.node = RmwNode(self.t, domain, name)
        self.pubs: dict = {}

    def publisher(self, topic: str, msgtype: str):
        if topic not in self.pubs:
            h = rt.type_hash(self.store, msgtype)
            self.pubs[topic] = self.node.publisher(topic, msgtype, h, latched=topic in LATCHED)
        return self.pubs[topic]

    def cdr(self, msg) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    def put(self, topic: str, msg) -> None:
        self.publisher(topic, msg.__msgtype__).publish(self.cdr(msg))

    def close(self) -> None:
        self.t.close()


def restamped(msg, stamp_ns: int):
    """``msg`` with its header stamp set to ``stamp_ns`` (rosbags messages are dataclasses)."""
    from dataclasses import replace

    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = replace(msg.header.stamp, sec=sec, nanosec=nsec)
    return replace(msg, header=replace(msg.header, stamp=stamp))


def kitti_frame(kitti) -> tuple[list, list]:
    """The first KITTI frame as ROS 2 messages: ``(latched, stream)`` lists of (topic, msg):
    /tf_static and CameraInfo, then the image and the cloud."""
    msgs = kitti_messages("ros2", kitti)[:4]
    latched = [(t, m) for t, _, m in msgs if t in ("/tf_static", "/kitti/camera/camera_info")]
    stream = [(t, m) for t, _, m in msgs if t not in ("/tf_static", "/kitti/camera/camera_info")]
    return latched, stream


class Streamer:
    """Publishes ``stream`` again and again (fresh header stamps, ``period_s`` apart) from a
    thread, as a live robot does, until closed; the latched messages once first."""

    def __init__(self, robot: Robot, latched, stream, period_s: float = 0.1):
        self.robot, self.stream, self.period = robot, stream, period_s
        for topic, msg in stream:  # every publisher announced before anything is sent
            robot.publisher(topic, msg.__msgtype__)
        for topic, msg in latched:
            robot.put(topic, msg)
        self.info = [(t, m) for t, m in latched if t != "/tf_static"]
        self.stop = threading.Event()
        self.sent = 0
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            now = time.time_ns()
            for topic, msg in [*self.info, *self.stream]:
                self.robot.put(topic, restamped(msg, now))
            self.sent += 1
            self.stop.wait(self.period)

    def close(self) -> None:
        self.stop.set()
        self.th.join(5)


def velodyne_scan(store, packets: list[bytes], stamps_ns: list[int], stamp_ns: int,
                  frame: str = "velodyne"):  # fmt: skip
    """A velodyne_msgs/VelodyneScan of raw 1206-byte packets."""
    T = store.types["builtin_interfaces/msg/Time"]
    H = store.types["std_msgs/msg/Header"]
    P = store.types["velodyne_msgs/msg/VelodynePacket"]
    S = store.types["velodyne_msgs/msg/VelodyneScan"]

    def t(ns):
        return T(sec=int(ns) // 10**9, nanosec=int(ns) % 10**9)

    return S(
        header=H(stamp=t(stamp_ns), frame_id=frame),
        packets=[
            P(stamp=t(s), data=np.frombuffer(p, np.uint8))
            for p, s in zip(packets, stamps_ns, strict=True)
        ],
    )
