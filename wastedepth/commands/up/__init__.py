"""``wastedepth up``: the whole pipeline on this machine, on embedded defaults.

Starts a Zenoh router inside this process (zenoh-python in router mode, ``tcp/127.0.0.1:7447``
unless ``--listen``), then the three services as separate processes (``python -m
wastedepth.services.<name>``, connected to that router) under supervision: ingest (the simulator on
scenario ``paper_exp1`` unless a sensor, recording or bag is named: the same source flags as
``wastedepth serve ingest``; with ``--ros2-bridge`` the DDS bridge,
:mod:`wastedepth.services.ros2_bridge`, in its place), the detector on the bundled model, fusion.
Every flag is checked, and the sources opened once, before anything starts. A service that dies is
restarted at once, then with backoff (``--restart on-failure``), by a prepared spare of it when it
has one (started ``--standby-after`` s after it; ``--no-standby``: none); one that dies 5 times in a
minute stops everything, with the reason. One whose heartbeat reports no progress for
``--stall-after`` s is reported stuck, killed and restarted the same way (``lifeline.py``); the
services end with this process, ``kill -9`` included. Ingest or fusion instances of its robots alive
from another run, before it starts or whenever they connect, make it stop with exit 2, naming them
(``rivals.py``). It prints a live table of the objects (class, depth, error against the simulator's
ground truth, stale flag, latency), refreshed in place on a terminal and as log lines otherwise
(``--no-tty``). Ctrl-C (exit 130), ``--duration S`` or the end of a recording stops everything
cleanly.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import re
import shlex
import shutil
import signal
import sys
import tempfile
import threading
import time
from contextlib import suppress
from pathlib import Path
from typing import NamedTuple

from wastedepth.errors import ConfigError, WastedepthError
from wastedepth.forked import call_forked
from wastedepth.services.common import SHARED_ROBOT
from wastedepth.supervise import RESTART_POLICIES, ServiceSpec, Supervisor

NAME = "up"
HELP = "run router + ingest + detector + fusion here and show the objects live"
ORDER = 10
SERVICES = ("ingest", "detector", "fusion")
EXIT_INTERRUPTED = 130  # a shell's code for a command ended by Ctrl-C (128 + SIGINT)
DRAIN_S = 2.0  # after a recording ends: how long to wait for its last objects
EXIT_RIVALS = 2  # another pipeline's services serve a robot of this run
INGESTS = ("ingest", "ros2_bridge")  # the service kinds whose end is the end of the sensors


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """up's own flags, and the services' flags it forwards, declared by the services' own
    functions (``add_source_arguments``, ``add_publish_arguments``, the detector's
    ``add_model_arguments``, fusion's ``add_output_arguments``): :func:`graph` hands each
    service the ones given (:func:`~wastedepth.sources.options.forward_arguments`)."""
    from wastedepth.services.detector import add_model_arguments
    from wastedepth.services.fusion_flags import add_output_arguments
    from wastedepth.services.ingest import add_publish_arguments
    from wastedepth.sources.options import add_source_arguments

    _add_network_arguments(parser)
    _add_fleet_arguments(parser)
    _add_run_arguments(parser)
    parser.set_defaults(
        _source_actions=add_source_arguments(parser),
        _publish_actions=add_publish_arguments(parser),
        _detector_actions=add_model_arguments(parser),
        _fusion_actions=add_output_arguments(parser),
    )


def _add_network_arguments(parser: argparse.ArgumentParser) -> None:
    """Where up's router listens, the robot, the live view and the mutual TLS."""
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint(s) (default tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--ros-router",
        metavar="ENDPOINT",
        help="a ROS 2 robot's rmw_zenohd, e.g. tcp/127.0.0.1:7447: up's router connects to it, "
        "so that --ros2 and --ros2-out reach the robot's nodes (give up another --listen port)",
    )
    parser.add_argument(
        "--ros2-bridge",
        action="store_true",
        help="a ROS 2 robot on DDS: the DDS bridge (a real rclpy node, extra ros2-dds) in place "
        "of ingest reads its topics (the --ros2 topic flags) and publishes the objects back as "
        "MarkerArray and PoseArray",
    )
    parser.add_argument("--robot", default="r1", help="robot name (default r1)")
    parser.add_argument(
        "--view",
        action="store_true",
        help="also serve the live view for the Foxglove app (wastedepth view) on "
        "ws://--view-host:--view-port",
    )
    parser.add_argument("--view-host", default="127.0.0.1", help="(default loopback)")
    parser.add_argument("--view-port", type=int, default=8765, help="(default 8765)")
    parser.add_argument(
        "--view-beyond-loopback",
        action="store_true",
        help="under --secure, let --view-host be other than loopback (the viewer's WebSocket "
        "is not behind the mutual TLS)",
    )
    parser.add_argument(
        "--secure",
        metavar="DIR",
        type=Path,
        help="mutual TLS on tls/127.0.0.1:7447 with access control by role; certificates in DIR "
        "(created where missing: the router's as DIR/router.pem + .key, each service's own, e.g. "
        "DIR/ingest-r1.pem, DIR/fusion-r1.pem, a client's as DIR/client.pem + .key, a recorder's "
        "as DIR/recorder.pem + .key); plain TCP is refused",
    )


def _add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    """How many robots and detectors, and the onboard fallback."""
    parser.add_argument(
        "--robots",
        type=int,
        default=1,
        metavar="N",
        help="N simulated robots (r1..rN, distinct scenes), each with its own ingest and fusion, "
        "sharing one detector",
    )
    parser.add_argument(
        "--detector-replicas",
        type=int,
        default=1,
        metavar="K",
        help="K detector processes sharing the robots (rendezvous hashing; default 1)",
    )
    parser.add_argument(
        "--fallback",
        action="store_true",
        help="an onboard fallback detector per robot, detecting while the shared one is silent",
    )
    parser.add_argument(
        "--fallback-model",
        help="the fallback's ONNX model (implies --fallback; default: the bundled model at "
        "320x256, wastedet_320x256.onnx)",
    )
    parser.add_argument(
        "--fallback-after-ms",
        type=float,
        default=500.0,
        metavar="MS",
        help="the fallback detects after this long without the shared detector (default 500)",
    )


def _add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """How long it runs, what it shows, how it supervises, the services' extra flags."""
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--no-tty", action="store_true", help="plain log lines, no live table")
    parser.add_argument("--period", type=float, default=0.5, help="table refresh period (s)")
    parser.add_argument(
        "--restart",
        choices=RESTART_POLICIES,
        default="on-failure",
        help="restart a service that dies (default on-failure; 5 deaths in a minute stop all)",
    )
    parser.add_argument(
        "--no-standby",
        action="store_true",
        help="no spare processes: a restart starts the service anew (slower; saves the memory "
        "of a prepared spare of each service: 290 MB of RSS for one robot, bench_memory.py)",
    )
    parser.add_argument(
        "--standby-after",
        type=float,
        default=10.0,
        metavar="S",
        help="start each service's spare once the service has run S s (default 10)",
    )
    parser.add_argument(
        "--stall-after",
        type=float,
        default=3.0,
        metavar="S",
        help="restart a service whose heartbeat reports no progress for S s: stopped "
        "(SIGSTOP) or stuck in its work (default 3; stretched by the load per core unless "
        "stopped; its status says 'stuck' after S/2; 0: never)",
    )
    parser.add_argument("--ingest-args", default="", help="extra flags for ingest (one string)")
    parser.add_argument("--detector-args", default="", help="extra flags for the detector")
    parser.add_argument("--fusion-args", default="", help="extra flags for fusion")
    parser.add_argument(
        "--log-dir", type=Path, help="where service logs go (default: a temp dir, removed after)"
    )


FLEET_SCENES = ("paper_exp2", "paper_exp3")  # robots 2 and 3 of a fleet; then random scenes


def robot_names(args: argparse.Namespace) -> list[str]:
    """``--robot`` alone, or ``r1 .. rN`` for ``--robots N``."""
    return [args.robot] if args.robots == 1 else [f"r{k}" for k in range(1, args.robots + 1)]


def fleet_scenario(args: argparse.Namespace, k: int) -> str:
    """The simulated scene of robot ``k`` (0-based) of a fleet: robot 1 runs ``--scenario``."""
    if k == 0:
        return args.scenario or "paper_exp1"
    return FLEET_SCENES[k - 1] if k - 1 < len(FLEET_SCENES) else f"random:{k}"


def graph(args: argparse.Namespace) -> list[ServiceSpec]:
    """The pipeline graph as data: per robot an ingest and a fusion, and one detector (serving
    every robot of a fleet), with the user's flags."""
    from wastedepth.sources.options import forward_arguments

    robots = robot_names(args)
    ingest = forward_arguments(args._source_actions + args._publish_actions, args)
    detector = forward_arguments(args._detector_actions, args)
    fusion = forward_arguments(args._fusion_actions, args)
    if args.ros2_out and args.ros2_domain is None and args.ros_domain is not None:
        fusion += [f"--ros2-domain={args.ros_domain}"]  # out in the domain the robot's topics are
    extra = lambda s: tuple(shlex.split(s))  # noqa: E731
    fallback = []
    if args.fallback or args.fallback_model:
        remote = detector_id_of(args)
        fusion += ["--detectors", f"{remote},{FALLBACK_ID}"]
        fallback = [
            "--detector-id", FALLBACK_ID, "--instance", f"detector-{FALLBACK_ID}",
            "--model", str(args.fallback_model or fallback_model_path()),
            "--fallback-for", remote, "--fallback-after-ms", str(args.fallback_after_ms),
        ]  # fmt: skip
    if len(robots) == 1:
        r = robots[0]
        sensors = "ros2_bridge" if args.ros2_bridge else None  # it runs in place of ingest
        return [
            ServiceSpec("ingest", (*ingest, *extra(args.ingest_args)), sensors, r),
            *detector_specs(args, detector, r),
            *([ServiceSpec("fallback", tuple(fallback), "detector", r)] if fallback else []),
            ServiceSpec("fusion", (*fusion, *extra(args.fusion_args)), robot=r),
        ]
    specs = []
    for k, r in enumerate(robots):
        scene = [a for a in ingest if not a.startswith("--scenario")]
        scene += [f"--scenario={fleet_scenario(args, k)}"]
        specs.append(ServiceSpec(f"ingest-{r}", (*scene, *extra(args.ingest_args)), "ingest", r))
    specs += detector_specs(args, detector, "*")
    if fallback:
        specs += [ServiceSpec(f"fallback-{r}", tuple(fallback), "detector", r) for r in robots]
    specs += [
        ServiceSpec(f"fusion-{r}", (*fusion, *extra(args.fusion_args)), "fusion", r) for r in robots
    ]
    return specs


FALLBACK_ID = "onboard"


def fallback_model_path() -> Path:
    """The bundled model at 320x256 (``wastedepth/models/wastedet_320x256.onnx``)."""
    from wastedepth.detect import default_model_path

    return default_model_path().with_name("wastedet_320x256.onnx")


def detector_specs(args: argparse.Namespace, detector: list[str], robot: str) -> list[ServiceSpec]:
    """The shared detector, or ``--detector-replicas`` K replicas of it (each its instance)."""
    flags = (*detector, *shlex.split(args.detector_args))
    if args.detector_replicas == 1:
        return [ServiceSpec("detector", flags, robot=robot)]
    replica = lambda k: (*flags, "--replicas", "--instance", f"detector-{k}")  # noqa: E731
    return [
        ServiceSpec(f"detector-{k}", replica(k), "detector", robot)
        for k in range(1, args.detector_replicas + 1)
    ]


class _Refused(Exception):
    pass


class _CheckingParser(argparse.ArgumentParser):
    """A service's own parser that raises instead of printing usage and exiting."""

    def error(self, message: str):
        raise _Refused(message)


def check_service(spec: ServiceSpec, common: list[str]) -> argparse.Namespace:
    """Parse a service's flags with that service's own parser and run its start-up checks
    (``check_arguments``), so that a bad flag is refused before anything starts."""
    mod = importlib.import_module(spec.module)
    parser = _CheckingParser(prog=f"{spec.name}", add_help=False)
    mod.add_arguments(parser)
    try:
        args = parser.parse_args([*common, *spec.command[3:]])
    except _Refused as e:
        raise ConfigError(f"{spec.name}: {e}") from None
    check = getattr(mod, "check_arguments", None)
    if check is not None:
        try:
            check(args)
        except WastedepthError as e:
            raise type(e)(f"{spec.name}: {e}") from None
    return args


def connect_endpoint(listen: str) -> str:
    """Where a local process connects to reach a router listening on ``listen``."""
    proto, _, addr = listen.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def preflight(args: argparse.Namespace, specs: list[ServiceSpec], common: list[str]):
    """Everything that can be wrong before a process starts: the up flags, every service's
    flags, the model, and the sources themselves (opened once and closed). Returns the opened
    sources' description (closed)."""
    from wastedepth.schemas import keys
    from wastedepth.sensors import VLP16
    from wastedepth.services.ingest import wire_recording
    from wastedepth.sources.options import Sources, open_sources

    keys.check_name(args.robot, "robot")
    if not 1 <= args.robots <= 64:
        raise ConfigError(f"--robots: expected 1-64 robots, got {args.robots}")
    if args.robots > 1:
        given = [
            a.option_strings[0]
            for a in args._source_actions
            if a.dest not in ("scenario", "camera_fps", "lidar_hz")
            and getattr(args, a.dest) != a.default
        ]
        if given:
            raise ConfigError(
                f"--robots {args.robots} and {given[0]}: a fleet of simulated "
                "robots takes --scenario (robot 1's) and no other source"
            )
    if args.ros2_bridge and (args.robots > 1 or args.ros2):
        other = f"--robots {args.robots}" if args.robots > 1 else "--ros2"
        raise ConfigError(f"--ros2-bridge and {other}: the bridge is one DDS robot's sensors")
    if not 1 <= args.detector_replicas <= 16:
        raise ConfigError(f"--detector-replicas: expected 1-16, got {args.detector_replicas}")
    if args.fallback_model is not None and not Path(args.fallback_model).is_file():
        raise ConfigError(f"--fallback-model: {args.fallback_model}: no such file")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration: expected seconds > 0, got {args.duration}")
    if not args.period > 0:
        raise ConfigError(f"--period: expected seconds > 0, got {args.period}")
    if not (math.isfinite(args.standby_after) and args.standby_after >= 0):
        raise ConfigError(f"--standby-after: expected seconds >= 0, got {args.standby_after}")
    if not (math.isfinite(args.stall_after) and args.stall_after >= 0):
        raise ConfigError(f"--stall-after: expected seconds >= 0, got {args.stall_after}")
    checked = {spec.name: check_service(spec, common) for spec in specs}
    from wastedepth.services.detector import load_detector

    for spec in specs:  # the model, its names and class map, opened once (a second or so)
        if (spec.kind or spec.name) == "detector":
            load_detector(checked[spec.name], threads=1)
    ingest_args = checked[specs[0].name]
    if args.ros2_bridge:  # its flags and rclpy checked above; the robot's topics once it runs
        return Sources([], None, VLP16, 0.001, notes=["ROS 2 topics over DDS (the bridge)"])
    if wire_recording(ingest_args):
        from wastedepth.recording.mcap_file import open_recording
        from wastedepth.services.replay import Replayer

        rec = open_recording(ingest_args.bag, salvage=True)
        Replayer(rec, robot=ingest_args.robot, rate=ingest_args.rate, loop=ingest_args.loop)
        if rec.salvaged is not None:
            print(f"wastedepth up: warning: {rec.salvaged}", file=sys.stderr)
        return Sources([], None, VLP16, 0.001, notes=[f"replay of {rec.path}"])
    if ingest_args.ros2 and not ingest_args.ros_connect:
        # the robot's topics are on up's own router, which is not started yet: ingest finds them
        from wastedepth.sources.options import check_source_arguments

        check_source_arguments(ingest_args)
        return Sources([], None, VLP16, 0.001, notes=["ROS 2 topics over rmw_zenoh"])
    sources = open_sources(ingest_args)
    sources.close()
    return sources


class SourcesSeen(NamedTuple):
    """What :func:`preflight` saw of the sources, for the table's first line."""

    name: str
    notes: tuple[str, ...]


def preflight_seen(args: argparse.Namespace, specs: list[ServiceSpec], common: list[str]):
    """:func:`preflight`, answering what it saw of the sources (picklable)."""
    sources = preflight(args, specs, common)
    return SourcesSeen(sources.name, tuple(sources.notes))


def detector_id_of(args: argparse.Namespace) -> str:
    """The id the detector will publish under: its ``--detector-id``, else its model's stem (the
    detector service's own rule)."""
    given = shlex.split(args.detector_args)
    for i, a in enumerate(given):
        if a == "--detector-id" and i + 1 < len(given):
            return given[i + 1]
        if a.startswith("--detector-id="):
            return a.split("=", 1)[1]
    stem = Path(args.model).stem if args.model else "wastedet"
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", stem)


def ros_domains_of(args: argparse.Namespace) -> list[int]:
    """The ROS domains of ``--ros2`` (``--ros-domain``) and ``--ros2-out`` (``--ros2-domain``,
    else ``--ros-domain``) under up, each else ``$ROS_DOMAIN_ID``, else 0: what ingest and
    fusion will use (an empty list without either flag)."""
    from wastedepth.sources.ros2 import domain_from_env

    of = lambda d: domain_from_env() if d is None else int(d)  # noqa: E731
    ros_in = getattr(args, "ros_domain", None)
    out: set[int] = set()
    if getattr(args, "ros2", False):
        out.add(of(ros_in))
    if getattr(args, "ros2_out", False):
        given = getattr(args, "ros2_domain", None)
        out.add(of(ros_in if given is None else given))
    return sorted(out)


def secure_setup(args: argparse.Namespace, specs: list[ServiceSpec]):
    """``--secure DIR``: the TLS endpoint, the router's config overrides (with the access control
    of every identity of this run), and the specs with each service's own certificate: ingest
    (or the DDS bridge in its place) ``ingest-R``, fusion ``fusion-R``, each detector its id's,
    so that no service can publish what another's role publishes (``wastedepth.trust.acl``).
    Creates in DIR what is missing, the client's and the recorder's certificates included; the
    robot's own (its picker's, ``map remove``) is in the access control but made only on demand
    (``wastedepth certs issue DIR --role robot --name R``)."""
    import json

    try:
        from wastedepth.trust.certs import Identity
        from wastedepth.trust.secure import DEFAULT_TLS_ENDPOINT, tls_endpoint_host, tls_overrides
    except ImportError as e:  # the optional `secure` extra
        raise ConfigError(
            f"--secure: {e}; install it with: pip install 'wastedepth[secure]'"
        ) from None

    endpoint = (args.listen or [DEFAULT_TLS_ENDPOINT])[0]
    if len(args.listen or []) > 1 or not endpoint.startswith("tls/"):
        raise ConfigError(f"--secure and --listen {endpoint}: a secure router listens on one tls/ "
                          "endpoint only")  # fmt: skip
    tls_endpoint_host(endpoint)
    det = detector_id_of(args)
    robots = robot_names(args)

    def identity(sp: ServiceSpec) -> Identity:
        kind = sp.kind or sp.name
        if kind == "detector":  # its own --detector-id (the fallback's), else the shared one's
            given = [a for i, a in enumerate(sp.args) if i and sp.args[i - 1] == "--detector-id"]
            return Identity("detector", given[-1] if given else det)
        return Identity("fusion" if kind == "fusion" else "ingest", sp.robot)

    own = {sp.name: identity(sp) for sp in specs}
    ids = sorted({*own.values(), *(Identity("robot", r) for r in robots),
                  Identity("client", "client"), Identity("recorder", "recorder")},
                 key=lambda i: (i.role, i.name))  # fmt: skip
    flags = lambda o: tuple(f"--cfg={k}:{json.dumps(v)}" for k, v in o.items())  # noqa: E731
    d = args.secure
    # the router's own certificate, the only one naming the endpoint's host (see certs.py)
    # a ROS 2 robot on rmw_zenoh (--ros2 in, --ros2-out out): its keys for the robot's certificate
    domains = ros_domains_of(args)
    ros2 = {r: domains for r in robots} if domains else {}
    router = [f"{k}:{json.dumps(v)}" for k, v in tls_overrides(
        d, "router", "router", router=True, endpoint=endpoint, acl=ids,
        ros2_domains=ros2).items()]  # fmt: skip
    cfg = {i: flags(tls_overrides(d, i.role, i.name, endpoint=endpoint)) for i in set(own.values())}
    tls_overrides(d, "client", "client", endpoint=endpoint)
    tls_overrides(d, "recorder", "recorder", endpoint=endpoint)
    secured = []
    for sp in specs:
        i = own[sp.name]
        extra = (*cfg[i], f"--detector-id={i.name}") if i.role == "detector" else cfg[i]
        secured.append(ServiceSpec(sp.name, (*sp.args, *extra), sp.kind, sp.robot))
    return endpoint, router, secured


def check_view(args: argparse.Namespace) -> None:
    """``--view``'s flags, before anything starts: foxglove-sdk installed, a port, and under
    ``--secure`` a loopback host unless ``--view-beyond-loopback`` says otherwise."""
    if not args.view:
        return
    from wastedepth.errors import ConfigError
    from wastedepth.view_live import is_loopback  # its foxglove views import OpenCV (15 MB)

    try:
        import foxglove  # noqa: F401
    except ImportError:
        raise ConfigError("--view needs foxglove-sdk: pip install 'wastedepth[view]'") from None
    if not 0 < args.view_port < 65536:
        raise ConfigError(f"--view-port: expected 1-65535, got {args.view_port}")
    if (
        args.secure is not None
        and not is_loopback(args.view_host)
        and not args.view_beyond_loopback
    ):
        raise ConfigError(
            f"--view-host {args.view_host}: under --secure the viewer binds loopback only (its "
            "WebSocket has no TLS); add --view-beyond-loopback to bind it anyway"
        )


def run(args: argparse.Namespace) -> int:
    from wastedepth.transport import DEFAULT_ROUTER

    check_view(args)
    specs = graph(args)
    router_cfg: list[str] = []
    if args.secure is not None:
        if args.ros_router is not None:
            raise ConfigError(
                f"--ros-router {args.ros_router} and --secure: up's router speaks TLS only; the "
                "robot's rmw_zenohd connects to it instead, with the robot's certificate "
                "(deploy/ros2-rmw-zenohd.json5)"
            )
        endpoint, router_cfg, specs = secure_setup(args, specs)
        listen = [endpoint]
        common = ["--connect", endpoint]
    else:
        listen = args.listen or [DEFAULT_ROUTER]
        endpoint = connect_endpoint(listen[0])
        common = ["--connect", endpoint, "--no-multicast-scouting"]
    if args.ros_router is not None:  # router to router: the robot's ROS graph joins up's
        if args.ros_router in listen:
            raise ConfigError(f"--ros-router {args.ros_router}: up listens there itself; give "
                              "up another --listen port")  # fmt: skip
        router_cfg = [*router_cfg, "connect/endpoints:" + json.dumps([args.ros_router])]
    if args.stall_after > 0:
        common += ["--stuck-after", f"{args.stall_after / 2:g}"]
    # In a child process: the model and scene it loads leave with it (wastedepth/forked.py).
    sources = call_forked(preflight_seen, args, specs, common)
    temp = args.log_dir is None
    log_dir = Path(tempfile.mkdtemp(prefix="wastedepth-up-")) if temp else args.log_dir
    log_dir.mkdir(parents=True, exist_ok=True)
    try:
        code = _Up(args, listen, router_cfg, common, specs, sources, log_dir).run()
    except BaseException:  # the router could not open (a port in use), a bug: no folder left
        if temp:
            shutil.rmtree(log_dir, ignore_errors=True)
        raise
    if temp and code in (0, EXIT_INTERRUPTED):
        shutil.rmtree(log_dir, ignore_errors=True)
    elif temp:
        print(f"wastedepth up: service logs kept in {log_dir}", file=sys.stderr)
    return code


class _Up:
    """One run of ``up``: router, supervised services, the client that watches them."""

    def __init__(self, args, listen, router_cfg, common, specs, sources, log_dir):
        self.args, self.listen, self.router_cfg = args, listen, router_cfg
        self.specs, self.sources, self.log_dir = specs, sources, log_dir
        self.sup = Supervisor(
            log_dir,
            common,
            policy=args.restart,
            standby=not args.no_standby,
            standby_after_s=args.standby_after,
            stall_after_s=args.stall_after or None,
        )
        self.stop = threading.Event()
        self.interrupted = False
        self.tty = sys.stdout.isatty() and not args.no_tty
        self.last_lines = 0

    def _on_signal(self, signum, _frame) -> None:
        self.interrupted = self.interrupted or signum == signal.SIGINT
        self.stop.set()

    def run(self) -> int:
        from wastedepth.commands.up.live_table import Fleet
        from wastedepth.commands.up.rivals import RivalWatch, alive_rivals, guarded_instances
        from wastedepth.schemas import keys
        from wastedepth.schemas.messages import GroundTruth, ObjectDepthsMsg, ServiceStatus
        from wastedepth.transport import Rejects, open_router

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        robots = robot_names(self.args)
        robot = robots[0] if len(robots) == 1 else keys.ANY
        router = open_router(self.listen, cfg=self.router_cfg)
        what = self.sources.name or "; ".join(self.sources.notes)
        self.say(f"router on {', '.join(self.listen)}; reading {what}")
        if self.args.secure is not None:
            d = self.args.secure
            self.say(f"mutual TLS with access control; certificates in {d}; a client: "
                     f"wastedepth certs config {d} --role client --name client > client.json5 && "
                     "wastedepth query --config client.json5; a recorder: wastedepth certs config "
                     f"{d} --role recorder --name recorder > recorder.json5 && wastedepth record "
                     "run.mcap --config recorder.json5")  # fmt: skip
        view = Fleet()
        code = 0
        # The table watches through the router's own session (in this process: no extra link,
        # and under --secure no access-control subject of its own).
        client = router
        guarded = guarded_instances(self.specs)
        self.rivals = RivalWatch(guarded, self.sup.spawned)
        try:
            rivals = alive_rivals(client, guarded, timeout_s=0.5)
            if rivals:
                self.refuse(rivals)
                return EXIT_RIVALS
            rejects = Rejects()
            client.subscribe(keys.status(robot), ServiceStatus, self.rivals.on_status, rejects)
            for spec in self.specs:
                self.sup.start(spec)
            client.subscribe(keys.objects(robot), ObjectDepthsMsg, view.on_objects, rejects)
            client.subscribe(keys.sim_truth(robot), GroundTruth, view.on_truth, rejects)
            client.subscribe(keys.status(robot), ServiceStatus, view.on_status, rejects)
            client.on_alive(keys.alive(robot), view.on_alive)
            if len(robots) > 1:  # the shared detector reports under its own robot segment
                shared = SHARED_ROBOT
                client.subscribe(keys.status(shared), ServiceStatus, view.on_status, rejects)
                client.on_alive(keys.alive(shared), view.on_alive)
            if self.args.view:
                from wastedepth.view_live import serve_view

                a = self.args
                threading.Thread(
                    target=serve_view,
                    args=(client, robot, a.view_host, a.view_port, self.stop, self.say),
                    name="view",
                    daemon=True,
                ).start()
            code = self.watch(view)
        finally:
            codes = self.sup.stop()
            router.close()
        self.show(view, final=True)
        # How the services ended once up stopped them is reported, not judged: one still
        # importing its model when the SIGINT came may end with an error; a failure before the
        # stop is the supervisor's (restarted, or up gave up with code 1).
        self.say(f"stopped ({', '.join(f'{n} {c}' for n, c in codes.items())})")
        return EXIT_INTERRUPTED if self.interrupted and code == 0 else code

    def watch(self, view) -> int:
        """Refresh the table and supervise until stopped; the exit code."""
        start = time.monotonic()
        drain_until = None
        while not self.stop.is_set():
            now = time.monotonic()
            if self.args.duration is not None and now - start >= self.args.duration:
                return 0
            for line in self.sup.poll(now):
                self.say(line, err=True)
            if self.rivals.found:
                self.refuse(self.rivals.found)
                return EXIT_RIVALS
            if self.sup.gave_up:
                name = self.sup.gave_up.split()[1]
                self.say(f"giving up: {self.sup.gave_up}; last log lines of {name}:", err=True)
                print(self.sup.tail(name), file=sys.stderr)
                return 1
            ingests = [sp.name for sp in self.specs if (sp.kind or sp.name) in INGESTS]
            if drain_until is None and all(self.sup.finished(n) for n in ingests):
                drain_until = now + DRAIN_S
                self.say("the recording ended; waiting for its last objects")
            if drain_until is not None and now >= drain_until:
                return 0
            self.show(view)
            self.stop.wait(self.args.period if self.tty else max(self.args.period, 2.0))
        return 0

    def refuse(self, rivals: list[str]) -> None:
        """Say which services of another pipeline serve this run's robots (rivals.py)."""
        self.say(f"not running a second pipeline: {', '.join(rivals)} alive already (another "
                 "up, or services started by hand); stop them first, or use another --robot",
                 err=True)  # fmt: skip

    def show(self, view, final: bool = False) -> None:
        from wastedepth.commands.up.live_table import render

        restarts = {
            f"{SHARED_ROBOT if spec.robot == '*' else spec.robot}/{spec.kind or spec.name}": n
            for spec, n in ((self.sup.services[name].spec, n) for name, n in
                            self.sup.restarts().items())
        }  # fmt: skip
        half = self.args.stall_after / 2
        stuck = {
            f"{SHARED_ROBOT if m.spec.robot == '*' else m.spec.robot}/{m.spec.kind or m.spec.name}"
            for name, m in self.sup.services.items()
            if half and self.sup.stalled_s(name) > half
        }
        text = render(view, robot_names(self.args), restarts, stuck)
        with suppress(BrokenPipeError):
            if final:
                print(("\n" if self.tty else "") + "final:\n" + text, flush=True)
            elif self.tty:
                up = f"\x1b[{self.last_lines}F" if self.last_lines else ""
                sys.stdout.write(up + "\x1b[J" + text + "\n")
                self.last_lines = text.count("\n") + 1
            else:
                sys.stdout.write(text + "\n\n")
            sys.stdout.flush()

    def say(self, line: str, err: bool = False) -> None:
        with suppress(BrokenPipeError):
            print(f"wastedepth up: {line}", file=sys.stderr if err else sys.stdout, flush=True)
