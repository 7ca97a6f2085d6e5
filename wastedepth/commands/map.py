"""``wastedepth map``: the waste map of a robot's fusion, written out or edited.

``map export FILE.geojson|FILE.csv`` asks ``wastedepth/<robot>/query/map`` (filters as for
``query --map``) and writes the entries (:mod:`wastedepth.track.export`); ``map remove ID``
asks ``wastedepth/<robot>/map/remove?id=ID`` (a picked-up object) and prints what is left.
Errors of the endpoint (an unknown id, a bad filter) are printed and exit 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "map"
HELP = "export the waste map (GeoJSON, CSV) or remove an entry"
ORDER = 42


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wastedepth.transport import add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("--robot", default="robot1", help="robot name (default robot1)")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for replies")
    sub = parser.add_subparsers(dest="action", required=True)
    e = sub.add_parser("export", help="write the map to FILE (.geojson or .csv)")
    e.add_argument("file", type=Path)
    e.add_argument("--class", dest="class_name", help="only this class")
    e.add_argument("--max-age", type=float, metavar="S", help="only entries seen within S s")
    r = sub.add_parser("remove", help="remove entry ID (picked up)")
    r.add_argument("id", type=int)


def run(args: argparse.Namespace) -> int:
    from wastedepth.commands.query import ask, default_connect, open_client
    from wastedepth.errors import ConfigError
    from wastedepth.schemas import keys
    from wastedepth.schemas.codec import RejectedMessage, decode_json
    from wastedepth.schemas.messages import WasteMap
    from wastedepth.track.export import to_csv, to_geojson

    if args.action == "export" and args.file.suffix.lower() not in (".geojson", ".json", ".csv"):
        raise ConfigError(f"map export {args.file}: expected a .geojson or .csv file name")
    keys.check_name(args.robot, "robot")
    default_connect(args)
    t = open_client(args)
    if t is None:
        return 1
    with t:
        if args.action == "export":
            key = keys.query_map(args.robot)
            params = {"class": args.class_name, "max_age": args.max_age, "format": "json"}
        else:
            key, params = keys.map_remove(args.robot), {"id": args.id}
        replies = ask(t, key, params, args.timeout)
    if not replies:
        print(f"no fusion answered on {key} within {args.timeout:g} s", file=sys.stderr)
        return 1
    r = replies[0]
    if r.error is not None:
        print(f"{r.key}: error: {r.error}", file=sys.stderr)
        return 1
    try:
        msg = decode_json(bytes(r.payload), WasteMap)
    except RejectedMessage as e:
        print(f"{r.key}: bad reply: {e}", file=sys.stderr)
        return 1
    if args.action == "remove":
        print(f"removed entry {args.id}; {len(msg.entries)} entries left")
        return 0
    text = to_csv(msg) if args.file.suffix.lower() == ".csv" else to_geojson(msg)
    args.file.write_text(text)
    print(f"wrote {len(msg.entries)} entries ({msg.frame} frame) to {args.file}")
    return 0
