"""``wastedepth status``: the running services, from their liveliness tokens and status messages.

Lists every liveliness token under ``wastedepth/*/alive/*`` and the last ServiceStatus heard on
``wastedepth/*/status/*`` within ``--wait`` seconds (services publish about once a second).
A router it cannot reach is said so ("router not reachable at X"), apart from a router with no
service behind it; it ends quietly when its reader goes away (``status --json | head -1``).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

NAME = "status"
HELP = "show the running services: liveliness, rates, latencies, drops, rejected messages"
ORDER = 45


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wastedepth.transport import add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("--robot", default="*", help="robot name, or * for all (default *)")
    parser.add_argument("--wait", type=float, default=1.5, help="seconds to listen (default 1.5)")
    parser.add_argument("--json", action="store_true", help="one ServiceStatus JSON per line")


def format_status(s, alive: bool) -> str:
    rates = " ".join(f"{k}={v:.1f}/s" for k, v in sorted(s.rates_hz.items()))
    lat = " ".join(
        f"{k}={v.median_ms:.1f}/{v.p99_ms:.1f}ms" for k, v in sorted(s.latencies_ms.items())
    )
    drops = " ".join(f"{k}={v}" for k, v in sorted(s.dropped.items()) if v) or "-"
    rej = " ".join(f"{k}={v}" for k, v in sorted(s.rejected.items())) or "-"
    ref = " ".join(f"{k}={v}" for k, v in sorted(s.refused_queries.items()))
    return (
        f"{s.robot}/{s.instance}  {s.service}  {'alive' if alive else 'GONE'}  {s.state}  "
        f"pid {s.pid}@{s.host}  up {s.uptime_s:.0f}s"
        + (f"  model {s.model_id}" if s.model_id else "")
        + f"\n    rates: {rates or '-'}\n    latency median/p99: {lat or '-'}"
        f"\n    dropped: {drops}\n    rejected: {rej}"
        + (f"\n    refused queries: {ref}" if ref else "")
    )


def run(args: argparse.Namespace) -> int:
    from wastedepth.commands.query import default_connect, quiet_broken_pipe

    default_connect(args)
    with quiet_broken_pipe():
        return _run(args)
    return 0  # stdout's reader went away: nothing more to say


def _run(args: argparse.Namespace) -> int:
    from wastedepth.commands.query import endpoints_text, open_client
    from wastedepth.schemas import keys
    from wastedepth.schemas.messages import ServiceStatus
    from wastedepth.transport import Rejects

    statuses: dict[str, ServiceStatus] = {}
    lock = threading.Lock()

    def on_status(key: str, msg: ServiceStatus) -> None:
        with lock:
            statuses[key.split("/", 1)[1].replace("/status/", "/")] = msg

    alive: set[str] = set()
    short = lambda key: key.split("/", 1)[1].replace("/alive/", "/")  # noqa: E731

    def on_alive(key: str, up: bool) -> None:
        with lock:
            (alive.add if up else alive.discard)(short(key))

    robots = (args.robot, "_shared") if args.robot != "*" else ("*",)
    t = open_client(args)
    if t is None:
        return 1
    with t:
        t.subscribe(keys.status(args.robot), ServiceStatus, on_status, Rejects())
        for r in robots:  # tokens alive now arrive as history, later ones as they appear
            t.on_alive(keys.alive(r), on_alive)
        time.sleep(args.wait)  # statuses come about once a second; routes settle meanwhile
        for r in robots:
            found = {short(k) for k in t.alive_keys(keys.alive(r), timeout=max(1.0, args.wait))}
            with lock:
                alive |= found
    with lock:
        names = sorted(set(statuses) | alive)
    if not names:
        print(
            f"no wastedepth services found (the router at {endpoints_text(args)} is reachable)",
            file=sys.stderr,
        )
        return 1
    for name in names:
        s = statuses.get(name)
        if s is None:
            print(f"{name}  alive (no status heard)")
        elif args.json:
            print(s.model_dump_json())
        else:
            print(format_status(s, name in alive))
    return 0
