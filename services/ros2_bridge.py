"""The DDS bridge: a ROS 2 robot on DDS feeds wastedepth and gets its objects back, via rclpy.

``wastedepth serve ros2-bridge`` (and ``wastedepth up --ros2-bridge``, where it runs in place of
ingest) is a real rclpy node, ``wastedepth_bridge_<robot>``, in the robot's ROS domain (extra
``ros2-dds``; :mod:`wastedepth.transport.dds` says what rclpy needs and checks it). In: the
robot's colour and depth images, CameraInfo, PointCloud2 (and /tf_static where tf2_msgs can be
imported), chosen and decoded as ``--ros2`` does (:mod:`wastedepth.sources.ros2_dds`), and
published into wastedepth exactly as ingest publishes any source (the same keys, clock mapping,
counters and publishing flags; status reports it as the robot's ``ingest`` instance). Out: the
objects fusion publishes for the robot, as ROS 2 messages on the same node, under
``/wastedepth/<robot>/``:

- ``markers``: visualization_msgs/msg/MarkerArray (RViz boxes labelled with their depth);
- ``poses``: geometry_msgs/msg/PoseArray (each object's centre, camera optical frame, metres).

vision_msgs has no Python wheel, so its arrays are rmw_zenoh's only (``--ros2-out``). Bad input
never ends the bridge: an image in an encoding this package does not convert is counted
(``ros2-dds.unsupported_encoding``), CDR that does not parse too (``decode_errors``).

    wastedepth serve ros2-bridge --connect tcp/127.0.0.1:7447 --robot r1 --calib calib.json
"""

from __future__ import annotations

import argparse
import logging

from wastedepth.services import ingest
from wastedepth.services.common import add_service_arguments, await_takeover, run_main

from wastedepth.errors import ConfigError
from wastedepth.sources.options import add_source_arguments, check_source_arguments

#: what the bridge publishes back: ``/wastedepth/<robot>/<name>``
TOPICS = {"markers": "visualization_msgs/msg/MarkerArray",
          "poses": "geometry_msgs/msg/PoseArray"}  # fmt: skip
#: the source flags that apply to the bridge (the rest are ingest's other sources')
FLAGS = ("ros_domain", "ros_wait", "rgb_topic", "depth_topic", "info_topic", "lidar_topic",
         "camera_frame", "lidar_frame", "lidar_model", "lidar_calib", "calib")  # fmt: skip
SERVICE = "ros2_bridge"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wastedepth-ros2-bridge", description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, instance_default="ingest")
    for action in add_source_arguments(p):  # parsed, so that up forwards them alike; refused
        if action.dest not in FLAGS:
            action.help = argparse.SUPPRESS
    for group in p._action_groups:  # ingest's group, of which only the ROS 2 flags show
        if group.title == "sources":
            group.title, group.description = "the robot's topics (as --ros2 chooses them)", None
    ingest.add_publish_arguments(p)
    p.add_argument(
        "--ros2-depth",
        type=int,
        default=10,
        metavar="N",
        help="keep-last QoS depth of the MarkerArray and PoseArray publishers (10)",
    )


def check_arguments(args: argparse.Namespace) -> None:
    """The flags, and that rclpy can run here (one line saying what to install or set)."""
    from wastedepth.transport.dds import check_environment

    defaults = build_parser()
    for a in defaults._actions:
        if a.dest in FLAGS or not a.option_strings or a.help != argparse.SUPPRESS:
            continue
        if getattr(args, a.dest, a.default) != a.default:
            raise ConfigError(f"{a.option_strings[0]}: not for the DDS bridge (it reads the "
                              "robot's topics)")  # fmt: skip
    if not 1 <= args.ros2_depth <= 1000:
        raise ConfigError(f"--ros2-depth: expected 1-1000, got {args.ros2_depth}")
    ingest.check_publish_arguments(args)
    as_ros2 = argparse.Namespace(**{**vars(args), "ros2": True})  # the --ros2 flag rules
    check_source_arguments(as_ros2)
    check_environment()


def run(args: argparse.Namespace) -> int:
    from wastedepth.schemas import keys
    from wastedepth.services.ros2_out import Ros2Out

    from wastedepth.sources.options import calibrated
    from wastedepth.sources.ros2 import domain_from_env
    from wastedepth.sources.ros2_dds import DdsSource
    from wastedepth.transport.dds import DdsNode

    keys.check_name(args.robot, "robot")
    check_arguments(args)
    log = logging.getLogger("wastedepth.ros2_bridge")
    await_takeover(args, log)  # a spare subscribes nothing while it waits
    domain = domain_from_env() if args.ros_domain is None else args.ros_domain
    node = DdsNode(f"wastedepth_bridge_{args.robot}", domain)
    try:
        topics = {n: getattr(args, n) for n in FLAGS[2:-1]}  # the topic, frame, LiDAR flags
        source = DdsSource(node, domain=domain, wait_s=args.ros_wait, **topics)
        sources = calibrated([source], args)
        log.info("ros2-bridge: DDS domain %d, %s", domain, source.topics)

        def publish_back(t, rt) -> None:
            out = Ros2Out(t, args.robot, domain, args.ros2_depth, rt.rejects,
                          make_publisher=node.publisher, topics=TOPICS)  # fmt: skip
            with out.lock:  # announced now: `ros2 topic list` shows them at once
                out.publishers(args.robot)
            counters = rt.extra_counters
            rt.extra_counters = lambda: {**counters(), **out.counters}
            log.info("ros2-bridge: objects back on %s", ", ".join(
                f"/wastedepth/{args.robot}/{n}" for n in TOPICS))  # fmt: skip

        return ingest._serve(args, sources, log, on_open=publish_back, service=SERVICE)
    finally:
        node.close()


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
