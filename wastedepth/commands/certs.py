"""``wastedepth certs``: the CA and certificates of a mutually authenticated TLS deployment.

``certs init DIR`` creates the CA (``DIR/ca.pem``, ``DIR/ca.key``); ``certs issue DIR --role
router|robot|ingest|fusion|detector|client|recorder --name NAME [--host H ...]`` issues
``DIR/NAME.pem`` and ``DIR/NAME.key`` (``DIR/ROLE-NAME.*`` for ingest and fusion, named for
their robot) for that role and name (hosts for a router only: the one role that serves
TLS); ``certs config DIR --role R --name N [--router] [--endpoint EP]`` prints the Zenoh JSON5
config of that node over TLS (for the router, with the access control of every certificate in
DIR), to save and pass as ``--config``. No file is ever overwritten.
"""

from __future__ import annotations

import argparse
import json
import sys

NAME = "certs"
HELP = "create a CA, issue TLS certificates per role, print mTLS zenoh configs"
ORDER = 60


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wastedepth.trust.tls_defaults import (
        CA_DAYS,
        CERT_DAYS,
        DEFAULT_HOSTS,
        DEFAULT_TLS_ENDPOINT,
        ROLES,
    )

    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("init", help="create the CA: DIR/ca.pem and DIR/ca.key")
    p.add_argument("dir", metavar="DIR", help="certificate folder (created if missing)")
    p.add_argument("--days", type=int, default=CA_DAYS, help=f"validity (default {CA_DAYS})")

    def identity(q: argparse.ArgumentParser) -> None:
        q.add_argument("dir", metavar="DIR", help="certificate folder holding ca.pem and ca.key")
        q.add_argument("--role", required=True, choices=ROLES, help="what the holder may do")
        q.add_argument(
            "--name",
            required=True,
            help="robot name (also of ingest and fusion), detector id or client",
        )
        q.add_argument(
            "--host",
            action="append",
            metavar="H",
            help="a host name or IP address the router is reached at (repeatable; default "
            + " and ".join(DEFAULT_HOSTS)
            + "; a router's certificate only: no other serves TLS)",
        )

    p = sub.add_parser("issue", help="issue DIR/NAME.pem and DIR/NAME.key for a role and name")
    identity(p)
    p.add_argument("--days", type=int, default=CERT_DAYS, help=f"validity (default {CERT_DAYS})")
    p = sub.add_parser("config", help="print a node's zenoh JSON5 config over mutual TLS")
    identity(p)
    p.add_argument("--router", action="store_true", help="the router's config (with the ACL)")
    p.add_argument(
        "--ros2",
        action="append",
        metavar="ROBOT:DOMAIN",
        help="--router: robot ROBOT is a ROS 2 robot on rmw_zenoh in ROS domain DOMAIN (--ros2 in, "
        "--ros2-out out): its certificate also gets that domain's sensor and output keys "
        "(repeatable)",
    )
    p.add_argument(
        "--endpoint",
        default=DEFAULT_TLS_ENDPOINT,
        help=f"where the router listens / nodes connect (default {DEFAULT_TLS_ENDPOINT})",
    )


def nest(overrides: dict[str, object]) -> dict:
    """``{"a/b/c": v}`` -> ``{"a": {"b": {"c": v}}}`` (a zenoh config file from its paths)."""
    out: dict = {}
    for path, value in overrides.items():
        *parents, leaf = path.split("/")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def ros2_domains(given: list[str], router: bool) -> dict[str, list[int]]:
    """``--ros2 ROBOT:DOMAIN`` flags as ``{robot: [domains]}`` (a ConfigError when malformed)."""
    from wastedepth.errors import ConfigError

    if given and not router:
        raise ConfigError("--ros2: only with --router (the ACL is the router's)")
    out: dict[str, list[int]] = {}
    for g in given:
        robot, _, dom = g.rpartition(":")
        if not robot or not dom.isdigit() or not 0 <= int(dom) <= 232:
            raise ConfigError(f"--ros2 {g}: expected ROBOT:DOMAIN, a ROS domain id 0-232")
        out.setdefault(robot, []).append(int(dom))
    return out


def run(args: argparse.Namespace) -> int:
    try:
        from wastedepth.trust import certs
    except ImportError as e:  # the optional `secure` extra
        from wastedepth.errors import ConfigError

        raise ConfigError(f"{e}; install it with: pip install 'wastedepth[secure]'") from None
    if getattr(args, "days", 1) < 1:
        raise certs.CertificateError(f"--days {args.days}: expected at least 1")
    hosts = getattr(args, "host", None)
    if args.action == "init":
        path = certs.init_ca(args.dir, days=args.days)
        print(f"created the CA: {path} and {path.with_suffix('.key')} (keep the key private)")
    elif args.action == "issue":
        files = certs.issue(args.dir, args.role, args.name, hosts, days=args.days)
        named = certs.hosts_of(certs.load_cert(files.cert))
        print(
            f"issued {files.cert} and {files.key} for {files.identity.common_name} "
            + (f"(hosts {', '.join(named)})" if named else "(client authentication only)")
        )
    else:
        from wastedepth.trust.secure import tls_overrides

        overrides = tls_overrides(
            args.dir,
            args.role,
            args.name,
            router=args.router,
            endpoint=args.endpoint,
            hosts=hosts,
            ros2_domains=ros2_domains(args.ros2 or [], args.router),
        )
        what = "router" if args.router else f"{args.role} {args.name}"
        sys.stdout.write(
            f"// zenoh config of the {what} over mutual TLS, by wastedepth certs config\n"
            + json.dumps(nest(overrides), indent=2)
            + "\n"
        )
    return 0
