"""``wastedepth serve ingest|detector|fusion|replay|ros2-bridge ...``: run one service in this
process.

The same as ``python -m wastedepth.services.<name> ...`` (``ros2-bridge`` is ``ros2_bridge``);
each service's flags are its own (``wastedepth serve fusion --help``).
"""

from __future__ import annotations

import argparse
import importlib

NAME = "serve"
HELP = "run one service (ingest, detector, fusion, replay or ros2-bridge) as this process"
ORDER = 60
SERVICES = ("ingest", "detector", "fusion", "replay", "ros2-bridge")


def module_name(service: str) -> str:
    return f"wastedepth.services.{service.replace('-', '_')}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="service", metavar="SERVICE", required=True)
    for name in SERVICES:
        mod = importlib.import_module(module_name(name))
        p = sub.add_parser(
            name, help=mod.__doc__.splitlines()[0], description=mod.__doc__.splitlines()[0]
        )
        mod.add_arguments(p)


def run(args: argparse.Namespace) -> int:
    from wastedepth.services.common import setup_logging
    from wastedepth.transport import config_from_args, config_text

    mod = importlib.import_module(module_name(args.service))
    setup_logging(args.verbose)
    if args.print_config:
        print(config_text(config_from_args(args)))
        return 0
    return mod.run(args)
