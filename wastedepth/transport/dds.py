"""A ROS 2 node on DDS through rclpy: the only module that imports rclpy (extra ``ros2-dds``).

The DDS bridge (:mod:`wastedepth.services.ros2_bridge`) is a real rclpy node: it sees the
robot's topics through DDS discovery, subscribes them *raw* (the CDR bytes of each sample, which
:mod:`wastedepth.sources.ros2` deserializes with rosbags exactly as for rmw_zenoh) and publishes
CDR bytes that rosbags serialized (:mod:`wastedepth.ros2.vision`): one decoder and one message
builder for both ROS 2 worlds, and a message type needs only its rclpy type support here (the
``ros-<distro>-*-msgs`` wheels, or a ROS install), not a converter.

What rclpy needs, checked by :func:`check_environment` before it is imported (rcl *exits the
process* at import when ``RMW_IMPLEMENTATION`` names a middleware that is not installed):

- rclpy and an RMW implementation (``ros-kilted-rclpy``, ``ros-kilted-rmw-fastrtps-cpp``);
- their shared libraries on ``LD_LIBRARY_PATH``: the wheels' ``ros_wheels_bootstrapper`` sets
  it when the venv's interpreter starts (it re-executes itself once); a ROS install's
  ``setup.bash`` sets it for ``/opt/ros``;
- ``RMW_IMPLEMENTATION`` unset (the one installed is used) or naming an installed one;
- ``AMENT_PREFIX_PATH`` is not needed for the wheels (their ament index is under the venv).

Discovery reaches as far as ROS's own variables say (``ROS_DOMAIN_ID`` is the ``domain``
argument; ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` keeps it on this host, as the tests do).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from wastedepth.errors import ConfigError

EXTRA = "pip install 'wastedepth[ros2-dds]'"
TF_STATIC = "/tf_static"
SENSOR_DEPTH = 5  # keep-last depth of the subscriptions: the newest frames, never a backlog


def ament_prefixes(env=os.environ) -> list[Path]:
    """Where ament indexes live: ``$AMENT_PREFIX_PATH``, then this interpreter's prefix (the
    wheels install theirs under the venv)."""
    given = [Path(p) for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [*given, Path(sys.prefix)]


def rmw_implementations(env=os.environ) -> list[str]:
    """The RMW implementations installed (ament's ``rmw_typesupport`` resources, as
    ``ros2 doctor`` lists them), sorted."""
    found = set()
    for prefix in ament_prefixes(env):
        index = prefix / "share/ament_index/resource_index/rmw_typesupport"
        if index.is_dir():
            found.update(p.name for p in index.iterdir() if p.name != "rmw_implementation")
    return sorted(found)


def check_environment(env=os.environ) -> str:
    """The RMW implementation rclpy will use; ConfigError (one line saying what to do) when
    rclpy is missing, no middleware is installed, ``RMW_IMPLEMENTATION`` names one that is not,
    or rclpy's libraries do not load. Imports rclpy on success."""
    if importlib.util.find_spec("rclpy") is None:
        raise ConfigError(f"the DDS bridge needs rclpy and the ROS 2 message wheels: {EXTRA}")
    found = rmw_implementations(env)
    asked = env.get("RMW_IMPLEMENTATION", "").strip()
    if not found:
        raise ConfigError(f"rclpy is installed but no RMW implementation is: {EXTRA} "
                          "(ros-kilted-rmw-fastrtps-cpp)")  # fmt: skip
    if asked and asked not in found:
        hint = "; an rmw_zenoh robot needs no bridge: --ros2" if "zenoh" in asked else ""
        raise ConfigError(
            f"RMW_IMPLEMENTATION={asked}: not installed here (installed: "
            f"{', '.join(found)}); unset it or install that middleware{hint}"
        )
    try:
        import rclpy  # noqa: F401
    except ImportError as e:
        raise ConfigError(
            f"rclpy does not load ({e}): its libraries are not on LD_LIBRARY_PATH; run the "
            "venv's own python (the wheels' bootstrapper sets it) or source ROS's setup.bash"
        ) from None
    return asked or found[0]


def message_class(type_name: str):
    """The rclpy class of ``pkg/msg/Name``, None when its type support is not installed."""
    pkg, _, name = type_name.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError, ValueError):
        return None


class DdsNode:
    """One rclpy node in its own context, spun by a thread of its own.

    Args:
        name: the node name (``ros2 node list`` shows it).
        domain: the ROS domain id.
    """

    def __init__(self, name: str, domain: int):
        check_environment()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.domain = int(domain)
        self.context = rclpy.Context()
        # the service's own signal handling stays: rclpy installs none
        rclpy.init(context=self.context, domain_id=self.domain,
                   signal_handler_options=SignalHandlerOptions.NO)  # fmt: skip
        self.node = rclpy.create_node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="rclpy", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self._executor.spin_once(timeout_sec=0.1)

    def topics(self) -> dict[str, list[str]]:
        """``{topic: [type names]}`` that DDS discovery has seen so far (any node's)."""
        return dict(self.node.get_topic_names_and_types())

    def subscribe(self, topic: str, type_name: str, callback: Callable[[bytes], None]) -> None:
        """``callback(cdr bytes)`` for each sample of ``topic`` (the rclpy thread). Reliable
        where every publisher seen is (a lost fragment of a large image is sent again; measured:
        a best-effort reader on loopback got 2 of 50 KITTI frames under load), else best effort,
        as ``ros2 topic echo`` adapts; volatile; ``/tf_static`` reliable and transient local
        (its publishers' caches answer this late subscriber). ConfigError when ``type_name`` has
        no type support here."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        cls = message_class(type_name)
        if cls is None:
            raise ConfigError(
                f"{topic}: {type_name} has no Python type support installed here "
                f"(no wheel of {type_name.split('/')[0]}; a ROS install has it)"
            )
        if topic == TF_STATIC:
            qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip
        else:
            pubs = self.node.get_publishers_info_by_topic(topic)
            reliable = bool(pubs) and all(
                p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs
            )
            qos = QoSProfile(depth=SENSOR_DEPTH, reliability=ReliabilityPolicy.RELIABLE
                             if reliable else ReliabilityPolicy.BEST_EFFORT)  # fmt: skip
        self.node.create_subscription(cls, topic, callback, qos, raw=True)

    def publisher(self, topic: str, type_name: str, depth: int = 10):
        """A publisher whose ``publish(cdr bytes)`` sends serialized messages: reliable,
        volatile, keep last ``depth``."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        cls = message_class(type_name)
        if cls is None:
            raise ConfigError(f"{topic}: {type_name} has no Python type support installed here")
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        return self.node.create_publisher(cls, topic, qos)

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self.context.ok():
            self.context.shutdown()
