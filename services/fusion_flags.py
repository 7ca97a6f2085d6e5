"""The fusion service's flags and their start-up checks (``up`` parses and checks them with these
before it starts anything).
"""

from __future__ import annotations

import argparse
import json
import math

from wastedepth.schemas import keys
from wastedepth.services import ros2_out
from wastedepth.services.common import add_limit_arguments, add_service_arguments, limits_from_args

from wastedepth.errors import ConfigError
from wastedepth.fusion_options import add_fusion_arguments, config_from_args
from wastedepth.scan_wait import DEFAULT_GAIN


def add_output_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """What fusion computes and where it also publishes: the estimate (``--method``,
    ``--shrink``), the fusion config (:func:`~wastedepth.fusion_options.add_fusion_arguments`)
    and the ROS 2 output; ``up`` forwards these to its fusion."""
    from wastedepth.estimate import DEFAULT_METHOD, DEFAULT_SHRINK

    estimate = [
        p.add_argument(
            "--method", default=DEFAULT_METHOD, help=f"depth method (default {DEFAULT_METHOD})"
        ),
        p.add_argument(
            "--shrink",
            type=float,
            default=DEFAULT_SHRINK,
            help=f"box shrink fraction (default {DEFAULT_SHRINK})",
        ),
    ]
    return estimate + add_fusion_arguments(p) + ros2_out.add_arguments(p)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, instance_default="fusion")
    add_output_arguments(p)
    add_fusing_arguments(p)
    add_defence_arguments(p)
    add_query_arguments(p)
    add_track_arguments(p)
    add_limit_arguments(p)


def add_fusing_arguments(p: argparse.ArgumentParser) -> None:
    """Which detections are fused with which frame and scan, and when objects go stale."""
    p.add_argument(
        "--detectors",
        default="*",
        help="detector ids in order of preference, comma-separated, or * (default)",
    )
    p.add_argument(
        "--history",
        type=int,
        default=45,
        metavar="N",
        help="camera frames kept for late detections (default 45 = 3 s at 15 FPS)",
    )
    p.add_argument(
        "--lidar-tolerance",
        type=float,
        default=0.1,
        metavar="S",
        help="max |scan stamp - frame stamp| for a scan to be fused (default 0.1 s)",
    )
    p.add_argument(
        "--scan-wait-ms",
        type=float,
        default=100.0,
        metavar="MS",
        help="hold a frame until it is this old for a nearer scan than those received, when one "
        "is due (default 100 = a 10 Hz LiDAR's period; 0 = fuse with what there is at once)",
    )
    p.add_argument(
        "--scan-gain",
        type=float,
        default=DEFAULT_GAIN,
        metavar="PERIODS",
        help="a frame with a scan within tolerance waits only for one nearer by more than this "
        f"many LiDAR periods (default {DEFAULT_GAIN}; 0 = for any nearer one)",
    )
    p.add_argument(
        "--stale-after",
        type=float,
        default=0.5,
        metavar="S",
        help="detections older than this mark objects stale (> 0; default 0.5 s)",
    )
    p.add_argument(
        "--max-boxes",
        type=int,
        default=100,
        metavar="N",
        help="fuse at most the N best-scored boxes of a detection message (and at most 4 "
        "images' pixels of boxes); the rest are dropped and counted (boxes_capped): a frame's "
        "cost stays bounded (default 100)",
    )


def add_defence_arguments(p: argparse.ArgumentParser) -> None:
    """What fusion keeps and takes from a network it does not trust."""
    p.add_argument(
        "--history-mb",
        type=float,
        default=256.0,
        metavar="MB",
        help="at most this many MiB kept alive by the frame history (default 256; 45 D435i "
        "848x480 depth frames are 37)",
    )
    p.add_argument(
        "--max-stamp-ahead",
        type=float,
        default=1.0,
        metavar="S",
        help="refuse frames, scans and detections stamped more than S s ahead of this host's "
        "clock (default 1)",
    )
    p.add_argument(
        "--max-stamp-behind",
        type=float,
        default=10.0,
        metavar="S",
        help="refuse those stamped more than S s behind it (default 10)",
    )
    p.add_argument(
        "--calib-min-period",
        type=float,
        default=1.0,
        metavar="S",
        help="take a new calibration at most every S s (default 1)",
    )


def add_query_arguments(p: argparse.ArgumentParser) -> None:
    """How the query endpoint is served and recomputes."""
    p.add_argument(
        "--query-workers",
        type=int,
        default=1,
        metavar="N",
        help="threads recomputing queries with another method or shrink (default 1)",
    )
    p.add_argument(
        "--query-backlog",
        type=int,
        default=8,
        metavar="N",
        help="recomputing queries waiting for a worker; more are answered busy (default 8)",
    )
    p.add_argument(
        "--query-ahead",
        type=int,
        default=4,
        metavar="N",
        help="recompute the N parameter sets asked within the last 2 s for each new frame "
        "before they are asked again (default 4; 0: only when asked)",
    )
    p.add_argument(
        "--query-before",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="while a new frame's answer to a recomputing query is computed ahead, answer that "
        "query from the frame before (one frame older; its frame_id says which) instead of "
        "waiting (default; needs --query-ahead > 0; --no-query-before: always wait)",
    )
    p.add_argument(
        "--query-process",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="serve the query endpoint from a process of its own, so that queries never wait "
        "behind fusion's work for Python's lock (default; --no-query-process: in this one)",
    )


def add_track_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--track",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="give every object a track_id kept while it is seen, with a smoothed depth "
        "(wastedepth.track; default; positions in the odometry frame when the frames carry the "
        "robot's pose, else the camera frame)",
    )
    p.add_argument(
        "--track-max-missed",
        type=float,
        default=1.0,
        metavar="S",
        help="a track unseen for longer than S seconds ends (default 1.0)",
    )


def check_arguments(args: argparse.Namespace) -> None:
    """The start-up checks of fusion's flags (``up`` runs them before starting anything)."""
    from wastedepth.estimate import canonical_method

    keys.check_name(args.robot, "robot")
    config_from_args(args)
    args.method = canonical_method(args.method)
    if not (math.isfinite(args.shrink) and 0 <= args.shrink < 1):
        raise ConfigError(f"--shrink: expected a box fraction in [0, 1), got {args.shrink}")
    for flag, v in (
        ("--lidar-tolerance", args.lidar_tolerance),
        ("--scan-wait-ms", args.scan_wait_ms),
        ("--scan-gain", args.scan_gain),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{flag}: expected a finite number >= 0, got {v}")
    for flag, v in (
        ("--stale-after", args.stale_after),
        ("--history-mb", args.history_mb),
        ("--max-stamp-ahead", args.max_stamp_ahead),
        ("--max-stamp-behind", args.max_stamp_behind),
        ("--calib-min-period", args.calib_min_period),
    ):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{flag}: expected a finite number > 0, got {v}")
    for flag, n in (
        ("--history", args.history),
        ("--max-boxes", args.max_boxes),
        ("--query-workers", args.query_workers),
        ("--query-backlog", args.query_backlog),
    ):
        if n < 1:
            raise ConfigError(f"{flag}: expected an integer >= 1, got {n}")
    if args.query_ahead < 0:
        raise ConfigError(f"--query-ahead: expected an integer >= 0, got {args.query_ahead}")
    limits_from_args(args)


def connects_somewhere(args: argparse.Namespace) -> bool:
    """Whether fusion's session is told to connect to an endpoint (a router or a peer), which
    the query process, listening nowhere, connects to as well. A fusion that only listens
    (clients come to it) serves its queries itself."""
    from wastedepth.transport import config_from_args

    return json.loads(config_from_args(args).get_json("connect/endpoints") or "[]") != []
