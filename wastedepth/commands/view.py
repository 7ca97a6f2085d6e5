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
import sys
import time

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
    from wastedepth.schemas.codec import RejectedMessage, decode_any
    from wastedepth.transport import LatestSlot
    from wastedepth.view_live import LiveView

    try:
        import foxglove
    except ImportError:
        raise ConfigError(
            "wastedepth view needs foxglove-sdk: pip install 'wastedepth[view]'"
        ) from None
    if not 0 < args.port < 65536:
        raise ConfigError(f"--port: expected 1-65535, got {args.port}")
    keys.check_name(args.robot, "robot", wildcard=True)
    default_connect(args)
    t = open_client(args)
    if t is None:
        return 1
    server = foxglove.start_server(host=args.host, port=args.port, name="wastedepth")
    print(f"viewer on ws://{args.host}:{server.port} (Foxglove: open a WebSocket connection)")
    sys.stdout.flush()
    live = LiveView()
    slot = LatestSlot(max_keys=256)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        with t:
            t.subscribe_latest(keys.everything(args.robot), None, None, slot)
            while deadline is None or time.monotonic() < deadline:
                item = slot.take(timeout=0.2)
                if item is None:
                    continue
                try:
                    msg = decode_any(item.value)
                except RejectedMessage:
                    live.errors += 1
                    continue
                live.log(item.key, msg)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    logged = sum(live.logged.values())
    print(
        f"logged {logged} messages, dropped {slot.overwritten} (viewer behind), {live.errors} bad"
    )
    return 0
