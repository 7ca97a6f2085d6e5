"""``wastedepth router``: a Zenoh router in this process (zenoh-python, no external zenohd).

What ``wastedepth up`` starts inside itself, on its own: for the robot of a two-machine layout
(``deploy/router.json5``). Listens on ``tcp/127.0.0.1:7447`` unless ``--listen`` or ``--config``
say otherwise (``--listen tcp/0.0.0.0:7447`` lets other hosts in). Runs until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import threading

from wastedepth.transport import (
    DEFAULT_ROUTER,
    Transport,
    add_config_arguments,
    config_from_args,
    config_text,
    raise_open_file_limit,
)

NAME = "router"
HELP = "run a Zenoh router (for robots and multi-host layouts)"
DESCRIPTION = __doc__
ORDER = 55


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, mode_choices=("router",))
    parser.add_argument("--print-config", action="store_true", help="print the config and exit")


def run(args: argparse.Namespace) -> int:
    args.mode = "router"
    if not args.listen and not args.config:
        args.listen = [DEFAULT_ROUTER]
    conf = config_from_args(args)
    if args.print_config:
        print(config_text(conf))
        return 0
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    raise_open_file_limit()  # a pending link holds a descriptor (see transport/limits.py)
    with Transport.open(conf) as t:
        print(
            f"wastedepth router {t.zid} listening on {args.listen or 'the config endpoints'}",
            flush=True,
        )
        stop.wait()
    return 0
