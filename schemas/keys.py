"""Every Zenoh key expression of wastedepth, built by one function each.

All keys live under ``wastedepth/<robot>/``; ``<robot>`` may be ``*`` in subscriptions and
queries (one chunk wildcard), so that one client sees every robot. Names (robot, detector id,
service instance) are single key chunks: letters, digits, ``_ . -``.
"""

from __future__ import annotations

import re

from wastedepth.errors import ConfigError

ROOT = "wastedepth"
ANY = "*"

_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")


def check_name(name: str, what: str = "name", wildcard: bool = False) -> str:
    """``name`` if it is one valid key chunk (``*`` allowed when ``wildcard``), else ConfigError."""
    if wildcard and name == ANY:
        return name
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"{what} {name!r}: expected 1-128 characters of letters, digits, '_', '.', '-'"
            + (" (or '*')" if wildcard else "")
        )
    return name


def _robot(robot: str) -> str:
    return f"{ROOT}/{check_name(robot, 'robot', wildcard=True)}"


def camera_frame(robot: str) -> str:
    """CameraFrame with depth (and raw RGB when ingest is told to): stays on the robot."""
    return f"{_robot(robot)}/camera/frame"


def camera_rgb(robot: str) -> str:
    """CameraFrame with RGB only (raw or JPEG): what detectors subscribe to, possibly remote."""
    return f"{_robot(robot)}/camera/rgb"


def camera_calibration(robot: str) -> str:
    """CameraCalibration: published periodically, and a queryable on the same key."""
    return f"{_robot(robot)}/camera/calibration"


def lidar_scan(robot: str) -> str:
    """LidarScan."""
    return f"{_robot(robot)}/lidar/scan"


def detections(robot: str, detector_id: str = ANY) -> str:
    """Detections of one detector (``*`` = any detector)."""
    return f"{_robot(robot)}/detections/{check_name(detector_id, 'detector id', wildcard=True)}"


def objects(robot: str) -> str:
    """ObjectDepths, one message per fused frame (and stale re-publications)."""
    return f"{_robot(robot)}/objects"


def query_objects(robot: str) -> str:
    """The query endpoint (queryable) returning the latest ObjectDepths."""
    return f"{_robot(robot)}/query/objects"


def query_map(robot: str) -> str:
    """The waste map endpoint (queryable) returning the robot's WasteMap."""
    return f"{_robot(robot)}/query/map"


def map_remove(robot: str) -> str:
    """The endpoint (queryable) that removes one entry from the robot's waste map."""
    return f"{_robot(robot)}/map/remove"


def status(robot: str, instance: str = ANY) -> str:
    """ServiceStatus of one service instance (``*`` = all)."""
    return f"{_robot(robot)}/status/{check_name(instance, 'service instance', wildcard=True)}"


def alive(robot: str, instance: str = ANY) -> str:
    """Liveliness token of one service instance (``*`` = all)."""
    return f"{_robot(robot)}/alive/{check_name(instance, 'service instance', wildcard=True)}"


def detector_replica(detector_id: str, replica: str = ANY) -> str:
    """Liveliness token of one replica of a detector (``*`` = all): the replicas serving a fleet
    under one detector id split its robots among the tokens alive."""
    return (
        f"{ROOT}/_replicas/{check_name(detector_id, 'detector id')}/"
        f"{check_name(replica, 'replica', wildcard=True)}"
    )


def sim_truth(robot: str) -> str:
    """GroundTruth per camera frame, published by ingest with the simulator source only."""
    return f"{_robot(robot)}/sim/truth"


def everything(robot: str) -> str:
    """Every key of one robot (``*`` = of every robot): what ``wastedepth record`` subscribes to."""
    return f"{_robot(robot)}/**"


def with_robot(key: str, robot: str) -> str:
    """``key`` with its robot chunk replaced by ``robot`` (a recording replayed as another one)."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not a wastedepth key: {key!r}")
    return "/".join([ROOT, check_name(robot, "robot"), *parts[2:]])


def robot_of(key: str) -> str:
    """The robot chunk of a concrete wastedepth key (``wastedepth/r1/objects`` -> ``r1``)."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not a wastedepth key: {key!r}")
    return parts[1]


def last_chunk(key: str) -> str:
    """The last chunk of a key (a detections key's detector id, a status key's instance)."""
    return str(key).rsplit("/", 1)[-1]
