"""``wastedepth view``: watch a robot live in the Foxglove app, over its WebSocket protocol.

Starts a foxglove-sdk WebSocket server (``--host 127.0.0.1 --port 8765`` by default: loopback;
``--host 0.0.0.0`` lets other hosts in) and logs the robot's camera image, the objects' boxes
with class, track id and depth, the LiDAR points, the camera <- LiDAR transform and the
services' statuses on it (:mod:`wastedepth.view_live`). Open ``ws://HOST:PORT`` in the Foxglove
app (subprotocol ``foxglove.sdk.v1``; viewers that speak only ``foxglove.websocket.v1`` are the
SDK's to accept). It subscribes like any client: a slow viewer drops frames, fusion never waits.
"""

from __future__ import annotations

import argparse
import threading

NAME = "view"
HELP = "live view of a robot in the Foxglove app (WebSocket server, loopback by default)"
ORDER = 44


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wastedepth.transport import add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("--robot", default="*", help="robot name, or * for all (default *)")
    parser.add_argument(
        "--host", default="127.0.0.1", help="address the viewer's server binds (default loopback)"
    )
    parser.add_argument("--port", type=int, default=8765, help="its TCP port (default 8765)")
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)"
    )


def run(args: argparse.Namespace) -> int:
    from wastedepth.commands.query import default_connect, open_client
    from wastedepth.errors import ConfigError
    from wastedepth.schemas import keys
    from wastedepth.view_live import serve_view

    try:
        import foxglove  # noqa: F401
    except ImportError:
        raise ConfigError(
            "wastedepth view needs foxglove-sdk: pip install 'wastedepth[view]'"
        ) from None
    if not 0 <= args.port < 65536:
        raise ConfigError(f"--port: expected 0-65535 (0: any free port), got {args.port}")
    keys.check_name(args.robot, "robot", wildcard=True)
    default_connect(args)
    t = open_client(args)
    if t is None:
        return 1
    stop = threading.Event()
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    try:
        with t:
            counts = serve_view(t, args.robot, args.host, args.port, stop)
    except KeyboardInterrupt:
        stop.set()
        return 130
    print(
        f"logged {counts['logged']} messages, dropped {counts['dropped']} (viewer behind), "
        f"{counts['bad']} bad"
    )
    return 0
