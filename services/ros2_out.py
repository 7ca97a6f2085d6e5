"""``--ros2-out``: each robot's objects as ROS 2 messages on rmw_zenoh, for the robot's own
navigation and manipulation nodes (no ROS installed here).

Fusion (``wastedepth serve fusion --ros2-out``, ``wastedepth up --ros2-out``) starts it on its
own session: it receives the ObjectDepths fusion publishes on ``wastedepth/<robot>/objects``,
as any subscriber does, and republishes each as, under ``/wastedepth/<robot>/``:

- ``detections_3d``: vision_msgs/msg/Detection3DArray (camera optical frame, metres);
- ``detections_2d``: vision_msgs/msg/Detection2DArray (image pixels);
- ``markers``: visualization_msgs/msg/MarkerArray (RViz boxes with depth labels).

The messages are :mod:`wastedepth.ros2.vision`'s, CDR by rosbags, on rmw_zenoh keys with its
attachments, from a node ``wastedepth_<robot>`` whose node and publisher liveliness tokens make
them show in ``ros2 node list`` / ``ros2 topic list`` and ``ros2 topic echo`` on the robot
(:class:`wastedepth.transport.rmw.RmwNode`). QoS: reliable, volatile, keep last
``--ros2-depth``. The boxes' camera matrix and optical frame come from the robot's
CameraCalibration; objects that arrive before it are counted (``ros2_no_calibration``) and not
sent. Stale repeats of the last objects are not sent (they carry no new frame).
"""

from __future__ import annotations

import argparse
import logging
import threading

from wastedepth.schemas import keys
from wastedepth.schemas.messages import CameraCalibration, ObjectDepthsMsg

from wastedepth.errors import ConfigError
from wastedepth.ros2.vision import OUT_TOPICS, out_topic

log = logging.getLogger("wastedepth.ros2_out")
TOPICS = OUT_TOPICS


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """The ROS 2 output's flags (``up`` forwards these to its fusion); returns their actions."""
    g = p.add_argument_group("ROS 2 out (rmw_zenoh)")
    return [
        g.add_argument(
            "--ros2-out",
            action="store_true",
            help="also publish the objects as ROS 2 vision_msgs / visualization_msgs on rmw_zenoh",
        ),
        g.add_argument(
            "--ros2-domain",
            type=int,
            metavar="N",
            help="--ros2-out: ROS domain id (default: $ROS_DOMAIN_ID, else 0; under up, its "
            "--ros-domain)",
        ),
        g.add_argument(
            "--ros2-depth",
            type=int,
            default=10,
            metavar="N",
            help="--ros2-out: keep-last QoS depth of the publishers (10)",
        ),
    ]


def check_arguments(args: argparse.Namespace) -> None:
    if not args.ros2_out:
        if args.ros2_domain is not None or args.ros2_depth != 10:
            raise ConfigError("--ros2-domain, --ros2-depth: only with --ros2-out")
        return
    if args.ros2_domain is not None and not 0 <= args.ros2_domain <= 232:
        raise ConfigError(f"--ros2-domain: expected a ROS domain id 0-232, got {args.ros2_domain}")
    if not 1 <= args.ros2_depth <= 1000:
        raise ConfigError(f"--ros2-depth: expected 1-1000, got {args.ros2_depth}")
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ConfigError("--ros2-out needs rosbags: pip install 'wastedepth[bags]'") from None


topic = out_topic


class Ros2Out:
    """Republishes the ObjectDepths of ``robot`` (a name, or ``*``) received on a Transport
    ``t`` as the messages of ``topics`` (``{name: type}``), each by a publisher of
    ``make_publisher(topic, type, depth)`` whose ``publish`` takes CDR bytes: rmw_zenoh's
    (:class:`wastedepth.transport.rmw.RmwNode`, the default) or the DDS bridge's rclpy node."""

    def __init__(self, t, robot: str, domain: int, depth: int, rejects, *, make_publisher=None,
                 topics: dict[str, str] = TOPICS):  # fmt: skip
        from wastedepth.ros2 import types as rt

        self.t, self.depth, self.topics = t, depth, topics
        self.store = rt.typestore()
        if make_publisher is None:
            from wastedepth.transport.rmw import RmwNode

            hashes = {ty: rt.type_hash(self.store, ty) for ty in topics.values()}
            node = RmwNode(t, domain, "wastedepth_" + robot.replace("*", "all"))
            make_publisher = lambda topic, ty, depth: node.publisher(  # noqa: E731
                topic, ty, hashes[ty], depth=depth
            )
        self.make_publisher = make_publisher
        self.pubs: dict[str, dict] = {}
        self.calib: dict[str, CameraCalibration] = {}
        self.lock = threading.Lock()
        self.counters = {"ros2_published": 0, "ros2_no_calibration": 0, "ros2_errors": 0}
        t.subscribe(keys.camera_calibration(robot), CameraCalibration, self.on_calib, rejects)
        t.subscribe(keys.objects(robot), ObjectDepthsMsg, self.on_objects, rejects)

    def on_calib(self, key: str, msg: CameraCalibration) -> None:
        with self.lock:
            self.calib[msg.robot] = msg

    def publishers(self, robot: str) -> dict:
        if robot not in self.pubs:
            self.pubs[robot] = {
                ty: self.make_publisher(topic(robot, name), ty, self.depth)
                for name, ty in self.topics.items()
            }
        return self.pubs[robot]

    def on_objects(self, key: str, msg: ObjectDepthsMsg) -> None:
        from wastedepth.ros2 import vision

        if msg.stale:
            return
        with self.lock:
            cal = self.calib.get(msg.robot)
            if cal is None:
                self.counters["ros2_no_calibration"] += 1
                return
            try:
                built = vision.messages(self.store, msg, cal.sensor_frame, cal.K,
                                        types=tuple(self.topics.values()))  # fmt: skip
                pubs = self.publishers(msg.robot)
                for ty, m in built.items():
                    pubs[ty].publish(bytes(self.store.serialize_cdr(m, ty)))
                self.counters["ros2_published"] += 1
            except Exception:  # one bad message must not end the stream
                self.counters["ros2_errors"] += 1
                log.exception("ros2-out: %s frame %s not published", msg.robot, msg.frame_id)


def start(t, args: argparse.Namespace, rejects) -> Ros2Out:
    """The publisher for ``args.robot`` on fusion's session ``t``."""
    from wastedepth.sources.ros2 import domain_from_env

    domain = domain_from_env() if args.ros2_domain is None else args.ros2_domain
    out = Ros2Out(t, args.robot, domain, args.ros2_depth, rejects)
    log.info("ros2-out: %s on rmw_zenoh domain %d", ", ".join(
        topic(args.robot, n) for n in TOPICS), domain)  # fmt: skip
    return out
