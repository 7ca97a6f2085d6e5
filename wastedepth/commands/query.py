"""``wastedepth query``: ask the fusion services for the latest objects and their depths.

Queries ``wastedepth/<robot>/query/objects`` (``--robot '*'``, the default, asks every robot) with
the selector parameters ``method``, ``shrink``, ``min_score``, ``max_age``, ``track_id``, or with
``--map`` the waste map ``wastedepth/<robot>/query/map``, and prints one table
per robot, or JSON (one ObjectDepths object per line) with ``--json``. ``--watch`` repeats.

It tells apart a router it cannot reach ("router not reachable at X") from a router with no
fusion behind it ("no fusion answered"), warns when two different Zenoh sessions answer for one
robot (one of them is not that robot's fusion: a forged queryable) and exits 1 then, and ends
quietly when its reader goes away (``query --watch | head``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections import defaultdict

NAME = "query"
HELP = "print the latest objects and depths from the query endpoint"
ORDER = 40


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wastedepth.transport import add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("--robot", default="*", help="robot name, or * for all (default *)")
    parser.add_argument("--method", help="depth method to recompute with")
    parser.add_argument("--shrink", type=float, help="box shrink to recompute with")
    parser.add_argument("--min-score", type=float, help="only objects scoring at least this")
    parser.add_argument("--max-age", type=float, metavar="S", help="only frames younger than S s")
    parser.add_argument("--track-id", type=int, help="only the object of this track id")
    parser.add_argument(
        "--map",
        action="store_true",
        help="ask query/map: every piece of waste seen (id, class, position +- sigma, "
        "observations, last seen); filters --near X,Y,Z --radius M, --class, --max-age, --id",
    )
    parser.add_argument(
        "--fleet",
        action="store_true",
        help="with --map: every robot's map (--robot, default *) merged into one: the same "
        "class at the same place is one entry (robots whose poses share one frame)",
    )
    parser.add_argument("--near", metavar="X,Y,Z", help="with --map: centre of --radius (m)")
    parser.add_argument("--radius", type=float, help="with --map: only entries within M metres")
    parser.add_argument("--class", dest="class_name", help="with --map: only this class")
    parser.add_argument("--id", type=int, dest="map_id", help="with --map: only this entry")
    parser.add_argument("--json", action="store_true", help="JSON lines instead of tables")
    parser.add_argument(
        "--watch",
        type=float,
        nargs="?",
        const=1.0,
        metavar="PERIOD",
        help="repeat every PERIOD s (default 1) until Ctrl-C",
    )
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for replies")


def default_connect(args: argparse.Namespace) -> None:
    """Clients with no endpoint and no config connect to the local ``wastedepth up`` router."""
    import os

    from wastedepth.transport import CONFIG_ENV, DEFAULT_ROUTER

    if not args.connect and not args.config and not os.environ.get(CONFIG_ENV):
        args.connect = [DEFAULT_ROUTER]


def endpoints_text(args: argparse.Namespace) -> str:
    """The endpoints a client was told to connect to, for messages."""
    if args.connect:
        return ", ".join(args.connect)
    return f"the endpoints of {args.config or os.environ.get('WASTEDEPTH_ZENOH_CONFIG')}"


def open_client(args: argparse.Namespace):
    """The client session of ``args``; None (after printing "router not reachable at X") when
    it cannot reach any router or peer there."""
    from wastedepth.errors import WastedepthError
    from wastedepth.transport import Transport, config_from_args

    try:
        t = Transport.open(config_from_args(args))
    except WastedepthError as e:
        if "unable to connect" not in str(e).lower():
            raise
        t = None
    if t is not None and not t.connected():
        t.close()
        t = None
    if t is None:
        print(f"router not reachable at {endpoints_text(args)}", file=sys.stderr)
    return t


@contextlib.contextmanager
def quiet_broken_pipe():
    """End quietly when stdout's reader goes away (``| head``): Python's recipe, stdout sent
    to /dev/null so that the interpreter's last flush does not fail again."""
    try:
        yield
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def two_instances(replies) -> list[str]:
    """A warning per robot answered by more than one Zenoh session (a forged queryable, or
    two fusions: either way the client cannot tell which objects are that robot's)."""
    from wastedepth.schemas import keys

    by_robot: dict[str, set] = defaultdict(set)
    for r in replies:
        try:
            by_robot[keys.robot_of(r.key)].add(r.replier)
        except ValueError:
            continue
    return [
        f"warning: {len(ids)} different instances answer for robot {robot} (zenoh ids "
        f"{', '.join(sorted(map(str, ids)))}): one is not its fusion"
        for robot, ids in sorted(by_robot.items())
        if len(ids) > 1
    ]


def format_table(msg, now_ns: int | None = None) -> str:
    """A text table of one ObjectDepths."""
    now_ns = now_ns or time.time_ns()
    age = (now_ns - msg.stamp_ns) / 1e6
    flags = [
        f
        for f, on in (
            ("stale", msg.stale),
            ("no-camera-depth", not msg.camera_depth),
            ("no-lidar", not msg.lidar),
        )
        if on
    ]
    lines = [
        f"robot {msg.robot}  frame {msg.seq}  detector {msg.detector_id} ({msg.model_id})  "
        f"method {msg.method} shrink {msg.shrink:g}  age {age:.0f} ms  "
        f"latency {msg.latency.total_ms:.1f} ms" + (f"  [{', '.join(flags)}]" if flags else ""),
        f"{'id':>3} {'track':>5} {'class':<12} {'score':>5} {'depth m':>8} {'x m':>7} {'y m':>7} "
        f"{'points':>7} {'cam%':>5} {'lid%':>5}",
    ]
    for o in msg.objects:
        d = "none" if o.depth_m is None else f"{o.depth_m:.3f}"
        x, y = ("", "") if o.xyz_m is None else (f"{o.xyz_m[0]:.2f}", f"{o.xyz_m[1]:.2f}")
        lines.append(
            f"{o.id:>3} {'-' if o.track_id is None else o.track_id:>5} {o.class_name:<12.12} "
            f"{o.score:>5.2f} {d:>8} {x:>7} {y:>7} "
            f"{o.n_points:>7} {o.frac_camera * 100:>5.0f} {o.frac_lidar * 100:>5.0f}"
            + ("  stale" if o.stale else "")
        )
    if not msg.objects:
        lines.append("    (no objects)")
    return "\n".join(lines)


def format_map(msg, now_ns: int | None = None) -> str:
    """A text table of one WasteMap."""
    now_ns = now_ns or time.time_ns()
    lines = [
        f"robot {msg.robot}  map frame {msg.frame}  {len(msg.entries)} entries",
        f"{'id':>4} {'class':<12} {'x m':>8} {'y m':>8} {'z m':>8} {'+- m':>6} {'seen':>6} "
        f"{'last s ago':>10}",
    ]
    for e in msg.entries:
        x, y, z = e.xyz_m
        lines.append(
            f"{e.id:>4} {e.class_name:<12.12} {x:>8.3f} {y:>8.3f} {z:>8.3f} {e.sigma_m:>6.3f} "
            f"{e.observations:>6} {(now_ns - e.last_seen_ns) / 1e9:>10.1f}"
        )
    if not msg.entries:
        lines.append("    (no entries)")
    return "\n".join(lines)


def format_fleet(merged, left_out, now_ns: int | None = None) -> str:
    """A text table of a fleet's merged map (:func:`wastedepth.track.fleet.merge_maps`)."""
    now_ns = now_ns or time.time_ns()
    robots = sorted({r for f in merged for r in f.robots})
    lines = [
        *left_out,
        f"fleet map of {len(robots)} robots ({', '.join(robots) or 'none'})  {len(merged)} entries",
        f"{'id':>4} {'class':<12} {'x m':>8} {'y m':>8} {'z m':>8} {'+- m':>6} {'seen':>6} "
        f"{'last s ago':>10}  robot:entry",
    ]
    for i, f in enumerate(merged, 1):
        x, y, z = f.xyz_m
        who = " ".join(f"{r}:{e}" for r, e in sorted(f.members))
        lines.append(
            f"{i:>4} {f.class_name:<12.12} {x:>8.3f} {y:>8.3f} {z:>8.3f} {f.sigma_m:>6.3f} "
            f"{f.observations:>6} {(now_ns - f.last_seen_ns) / 1e9:>10.1f}  {who}"
        )
    if not merged:
        lines.append("    (no entries)")
    return "\n".join(lines)


def fleet_json(merged, left_out) -> str:
    """The merged map as one JSON object: entries with the robots and entry ids they merge."""
    import json

    entries = [
        {"class_id": f.class_id, "class_name": f.class_name,
         "xyz_m": [float(v) for v in f.xyz_m], "sigma_m": f.sigma_m,
         "observations": f.observations, "first_seen_ns": f.first_seen_ns,
         "last_seen_ns": f.last_seen_ns,
         "members": [{"robot": r, "id": e} for r, e in sorted(f.members)]}
        for f in merged
    ]  # fmt: skip
    return json.dumps({"type": "FleetMap", "left_out": left_out, "entries": entries})


def ask(t, key: str, params: dict, timeout: float) -> list:
    """Query ``key``, retrying while a just-opened session has not yet learned the routes.

    A wildcard key (``--fleet``) is asked again until an answer brings no key the answers
    before it did not: the first answer of a new session can miss queryables whose routes it
    has not learned yet (a fleet map of one robot in two, once at load 3). The answer kept is
    the one from the most keys.
    """
    deadline = time.monotonic() + timeout
    best: list = []
    while True:
        replies = t.get(key, params, timeout=max(0.1, deadline - time.monotonic()))
        if replies and "*" not in key:
            return replies
        if replies:
            keys, known = {r.key for r in replies}, {r.key for r in best}
            if known and keys <= known:
                return best
            if len(keys) >= len(known):
                best = replies
        if time.monotonic() >= deadline:
            return best
        time.sleep(0.1)


def run(args: argparse.Namespace) -> int:
    default_connect(args)
    with quiet_broken_pipe():
        return _run(args)
    return 0  # stdout's reader went away: nothing more to say


def print_fleet(maps: list, as_json: bool) -> None:
    """The robots' ``maps`` merged, as a table or JSON."""
    from wastedepth.track.fleet import merge_maps

    merged, left_out = merge_maps(maps)
    print(fleet_json(merged, left_out) if as_json else format_fleet(merged, left_out) + "\n")


def _reply_text(payload: bytes) -> str:
    """A JSON reply's text; RejectedMessage naming the first bad byte when it is not UTF-8."""
    from wastedepth.schemas.codec import RejectedMessage

    try:
        return bytes(payload).decode("utf-8")
    except UnicodeDecodeError as e:
        bad = bytes(payload)[e.start : e.start + 1].hex()
        raise RejectedMessage(
            "msgpack", f"not UTF-8 JSON: byte 0x{bad} at offset {e.start} of {len(payload)}"
        ) from None


def _run(args: argparse.Namespace) -> int:
    from wastedepth.schemas import keys
    from wastedepth.schemas.codec import RejectedMessage, decode_json
    from wastedepth.schemas.messages import ObjectDepthsMsg, WasteMap

    if args.fleet and not args.map:
        print("--fleet: only with --map", file=sys.stderr)
        return 2
    if args.map:
        params = {
            "near": args.near,
            "radius": args.radius,
            "class": args.class_name,
            "max_age": args.max_age,
            "id": args.map_id,
            "format": "json",
        }
        key, model, table = keys.query_map(args.robot), WasteMap, format_map
    else:
        params = {
            "method": args.method,
            "shrink": args.shrink,
            "min_score": args.min_score,
            "max_age": args.max_age,
            "track_id": args.track_id,
            "format": "json",
        }
        key, model, table = keys.query_objects(args.robot), ObjectDepthsMsg, format_table
    t = open_client(args)
    if t is None:
        return 1
    status, fleet = 0, []
    with t:
        while True:
            replies = ask(t, key, params, args.timeout)
            if not replies:
                print(
                    f"no fusion answered on {key} within "
                    f"{args.timeout:g} s (the router at {endpoints_text(args)} is reachable; "
                    "is fusion running?)",
                    file=sys.stderr,
                )
                status = 1
            for warning in two_instances(replies):
                print(warning, file=sys.stderr)
                status = 1
            for r in sorted(replies, key=lambda r: (r.key, str(r.replier))):
                if r.error is not None:
                    print(f"{r.key}: error: {r.error}", file=sys.stderr)
                    status = 1
                    continue
                try:
                    # Checked as the table is, so that --json never prints what is no
                    # ObjectDepths, nor fails on a reply that is not UTF-8 (a forged one).
                    text = _reply_text(r.payload)
                    msg = decode_json(text, model)
                except RejectedMessage as e:
                    print(f"{r.key}: bad reply: {e}", file=sys.stderr)
                    status = 1
                    continue
                if args.fleet:
                    fleet.append(msg)
                    continue
                print(text if args.json else table(msg) + "\n")
            if args.fleet:
                print_fleet(fleet, args.json)
                fleet.clear()
            sys.stdout.flush()
            if args.watch is None:
                return status
            time.sleep(args.watch)
