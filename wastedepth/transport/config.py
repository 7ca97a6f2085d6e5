"""Zenoh session configuration, laid out as in zenoh-python's examples.

A JSON5 file (``--config``, or the ``WASTEDEPTH_ZENOH_CONFIG`` environment variable) first, then
flags over it (``--mode``, ``--connect``, ``--listen``, ``--multicast-scouting``,
``--cfg KEY:VALUE`` with a JSON5 value): file < environment < flags, in one place.

A process listens only where it is told, and on loopback by default: what neither the file nor
a flag sets, zenoh would default to every interface (``tcp/[::]:7447`` for a router,
``tcp/[::]:0`` for a peer) and to multicast scouting on; here a router listens on
``tcp/127.0.0.1:7447``, a peer on ``tcp/127.0.0.1:0`` (its links to peers on the same host), a
client nowhere, and multicast scouting is off unless asked (``--multicast-scouting``, or
``scouting/multicast/enabled: true`` in the file).

Zenoh's own shared memory for the messages of more than 3 KB that a session sends to a process
on its host (``transport/shared_memory/transport_optimization``: a JPEG to the detector, what a
router forwards) is a pool of :data:`SHM_OPTIMIZATION_POOL_BYTES` unless the file or a flag sets
``pool_size``: zenoh's 16 MB ends up touched whole, in the RSS of its session and of every
process that maps it (48 MB of one robot's ``up``); the frames and scans, the big messages, have
a pool of their own (``session.SHM_POOL_BYTES``).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterable

import zenoh

from wastedepth.errors import ConfigError
from wastedepth.transport.limits import ROUTER_LIMITS, SESSION_LIMITS

CONFIG_ENV = "WASTEDEPTH_ZENOH_CONFIG"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
# Where a session listens when nothing says, by mode: loopback only, a client nowhere.
DEFAULT_LISTEN = {"router": [DEFAULT_ROUTER], "peer": ["tcp/127.0.0.1:0"], "client": []}
SHM_OPTIMIZATION_POOL = "transport/shared_memory/transport_optimization/pool_size"
SHM_OPTIMIZATION_POOL_BYTES = 4 * 1024 * 1024  # 40 JPEG frames of 100 KB


def add_config_arguments(parser: argparse.ArgumentParser, mode_choices=("peer", "client")) -> None:
    """The Zenoh flags every wastedepth process takes (zenoh-python's common example flags)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", choices=mode_choices, help="the zenoh session mode")
    g.add_argument(
        "--connect",
        "-e",
        metavar="ENDPOINT",
        action="append",
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        "-l",
        metavar="ENDPOINT",
        action="append",
        help="endpoint to listen on, e.g. tcp/192.168.1.10:7447 (repeatable; default: "
        "loopback only, tcp/127.0.0.1:7447 for a router, none for a client)",
    )
    g.add_argument(
        "--config",
        "-c",
        metavar="FILE",
        help=f"a zenoh JSON5 configuration file (default: ${CONFIG_ENV})",
    )
    g.add_argument(
        "--cfg",
        metavar="KEY:VALUE",
        action="append",
        help="a config change, KEY a config path, VALUE JSON5, "
        "e.g. --cfg='transport/unicast/max_links:2' (repeatable)",
    )
    scouting = g.add_mutually_exclusive_group()
    scouting.add_argument(
        "--multicast-scouting",
        action="store_true",
        help="find peers by UDP multicast too (off by default: only through --connect)",
    )
    scouting.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="no multicast scouting (the default; kept for scripts that say it)",
    )


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The session config given by :func:`add_config_arguments` flags."""
    return make_config(
        mode=args.mode,
        connect=args.connect or (),
        listen=args.listen or (),
        config_file=args.config,
        cfg=args.cfg or (),
        multicast_scouting=True if args.multicast_scouting else None,
    )


def make_config(
    *,
    mode: str | None = None,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    config_file: str | os.PathLike | None = None,
    cfg: Iterable[str] = (),
    multicast_scouting: bool | None = None,
) -> zenoh.Config:
    """A zenoh.Config: the JSON5 file (or ``$WASTEDEPTH_ZENOH_CONFIG``), then the given overrides,
    then loopback listeners and no multicast scouting where none of them said otherwise.

    Raises ConfigError naming the file or the ``--cfg`` entry that is wrong.
    """
    path = config_file or os.environ.get(CONFIG_ENV) or None
    try:
        conf = zenoh.Config.from_file(str(path)) if path else zenoh.Config()
    except (zenoh.ZError, OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a valid zenoh JSON5 config ({e})") from None
    overrides: list[tuple[str, str]] = []
    if mode:
        overrides.append(("mode", json.dumps(mode)))
    connect, listen = list(connect), list(listen)
    if connect:
        overrides.append(("connect/endpoints", json.dumps(connect)))
    if listen:
        overrides.append(("listen/endpoints", json.dumps(listen)))
    if multicast_scouting is not None:
        overrides.append(("scouting/multicast/enabled", json.dumps(bool(multicast_scouting))))
    for item in cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--cfg {item!r}: expected KEY:VALUE, e.g. 'mode:\"client\"'")
        overrides.append((key, value))
    for key, value in overrides:
        try:
            conf.insert_json5(key, value)
        except (zenoh.ZError, ValueError) as e:
            raise ConfigError(f"zenoh config {key}={value}: {e}") from None
    _listen_only_where_told(conf)
    if conf.get_json(SHM_OPTIMIZATION_POOL) == zenoh.Config().get_json(SHM_OPTIMIZATION_POOL):
        conf.insert_json5(SHM_OPTIMIZATION_POOL, str(SHM_OPTIMIZATION_POOL_BYTES))
    _router_limits_where_untold(conf)
    return conf


def _listen_only_where_told(conf: zenoh.Config) -> None:
    """Replace zenoh's all-interface defaults that nothing overrode by loopback ones (in place).

    A value still equal to ``zenoh.Config()``'s was set by no one (a file that spells out
    zenoh's own defaults counts as not setting them).
    """
    default = zenoh.Config()
    mode = json.loads(conf.get_json("mode")) or "peer"
    if conf.get_json("listen/endpoints") == default.get_json("listen/endpoints"):
        conf.insert_json5("listen/endpoints", json.dumps(DEFAULT_LISTEN.get(mode, [])))
    if conf.get_json("scouting/multicast/enabled") == default.get_json(
        "scouting/multicast/enabled"
    ):
        conf.insert_json5("scouting/multicast/enabled", "false")


def _router_limits_where_untold(conf: zenoh.Config) -> None:
    """The message-size limit of every session and a router's connection limits
    (:mod:`wastedepth.transport.limits`) where its file and flags left zenoh's defaults (in
    place)."""
    limits = dict(SESSION_LIMITS)
    if json.loads(conf.get_json("mode")) == "router":
        limits.update(ROUTER_LIMITS)
    default = zenoh.Config()
    for key, value in limits.items():
        if conf.get_json(key) == default.get_json(key):
            conf.insert_json5(key, json.dumps(value))


def config_text(conf: zenoh.Config) -> str:
    """The effective configuration as JSON (for ``--print-config`` and logs)."""
    return str(conf)
