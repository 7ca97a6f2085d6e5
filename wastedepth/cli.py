"""The ``wastedepth`` command line: one entry point, one subcommand per command module.

A command module defines ``NAME`` (its module's name), ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``. Only the module of the command being run is imported (the others' imports,
zenoh, onnxruntime, cv2, cost 0.3 s of CPU at every start); ``wastedepth --help`` and a command
that does not exist import them all, to list them.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import wastedepth.commands as commands_pkg
from wastedepth import __version__
from wastedepth.errors import WastedepthError


def _command_modules(only: str | None = None):
    """The command modules in the order of ``--help``; just the one named ``only`` if it exists."""
    names = [m.name for m in pkgutil.iter_modules(commands_pkg.__path__)]
    if only in names:
        names = [only]
    mods = [importlib.import_module(f"{commands_pkg.__name__}.{n}") for n in names]
    return sorted(
        (m for m in mods if hasattr(m, "NAME")), key=lambda m: (getattr(m, "ORDER", 50), m.NAME)
    )


def _command_in(argv: list[str]) -> str | None:
    """The command word of ``argv``: its first word after the top-level ``-v`` flags, if any."""
    for a in argv:
        if a == "--verbose" or (a.startswith("-v") and set(a[1:]) == {"v"}):
            continue
        return None if a.startswith("-") else a
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or of the command ``only`` alone when it is one."""
    parser = argparse.ArgumentParser(
        prog="wastedepth",
        description="Depth of domestic waste from RGB-D camera + LiDAR fusion, over Eclipse Zenoh.",
    )
    parser.add_argument("--version", action="version", version=f"wastedepth {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _command_modules(only):
        p = sub.add_parser(
            mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP)
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:  # Ctrl-C while the commands' modules are still importing is a Ctrl-C too
        argv = sys.argv[1:] if argv is None else argv
        args = build_parser(_command_in(argv)).parse_args(argv)
    except KeyboardInterrupt:
        return 130
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args._run(args) or 0)
    except WastedepthError as e:
        print(f"wastedepth {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
