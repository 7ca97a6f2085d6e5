"""The flags that choose a :class:`~wastedepth.fusion.FusionConfig`, declared once for
``wastedepth fuse`` and the fusion service, with FusionConfig's own defaults, and the config
they build (:func:`~wastedepth.fusion.fusion_config`)."""

from __future__ import annotations

import argparse

from wastedepth.errors import ConfigError
from wastedepth.fusion import FusionConfig, fusion_config


def add_fusion_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """``--densify``, ``--camera-range``, ``--lidar-min``; returns their actions."""
    d = FusionConfig()
    return [
        p.add_argument(
            "--densify",
            type=int,
            default=d.densify_factor,
            metavar="FACTOR",
            help=f"LiDAR densification factor between beams (1 = none; default {d.densify_factor})",
        ),
        p.add_argument(
            "--camera-range",
            type=float,
            nargs=2,
            default=(d.camera_min_m, d.camera_max_m),
            metavar=("MIN", "MAX"),
            help=f"metres where the camera depth is trusted (default {d.camera_min_m:g} "
            f"{d.camera_max_m:g})",
        ),
        p.add_argument(
            "--lidar-min",
            type=float,
            default=d.lidar_min_m,
            metavar="M",
            help=f"metres from which the LiDAR is trusted (default {d.lidar_min_m:g})",
        ),
    ]


def config_from_args(args: argparse.Namespace) -> FusionConfig:
    """The FusionConfig of the flags of :func:`add_fusion_arguments`.

    Raises:
        ConfigError: one line naming the flag (``--densify 0``, a camera range upside down).
    """
    if args.densify < 1:
        raise ConfigError(f"--densify: expected a factor >= 1, got {args.densify}")
    cmin, cmax = args.camera_range
    if not 0 <= cmin <= cmax:
        raise ConfigError(f"--camera-range: expected 0 <= MIN <= MAX, got {cmin:g} {cmax:g}")
    if not args.lidar_min >= 0:
        raise ConfigError(f"--lidar-min: expected metres >= 0, got {args.lidar_min:g}")
    return fusion_config(
        densify=args.densify, camera_range=(cmin, cmax), lidar_min_m=args.lidar_min
    )
