"""The pipeline graph that ``wastedepth up`` builds from its flags (pure: no process starts)."""

from __future__ import annotations

from wastedepth.cli import build_parser
from wastedepth.commands.up import FALLBACK_ID, graph


def specs_of(*argv: str) -> dict:
    return {s.name: s for s in graph(build_parser().parse_args(["up", *argv]))}


def flag(spec, name: str) -> str:
    args = list(spec.args)
    return args[args.index(name) + 1]


def test_fallback_prefers_the_remote_detector_under_the_id_it_publishes():
    default = specs_of("--fallback")
    assert flag(default["fusion"], "--detectors") == f"wastedet,{FALLBACK_ID}"
    assert flag(default["fallback"], "--fallback-for") == "wastedet"
    custom = specs_of("--fallback", "--detector-args", "--detector-id gpu-a")
    assert flag(custom["fusion"], "--detectors") == f"gpu-a,{FALLBACK_ID}"
    assert flag(custom["fallback"], "--fallback-for") == "gpu-a"
    fleet = specs_of("--robots", "2", "--fallback", "--detector-args=--detector-id=gpu-b")
    assert flag(fleet["fusion-r1"], "--detectors") == f"gpu-b,{FALLBACK_ID}"
    assert flag(fleet["fallback-r2"], "--fallback-for") == "gpu-b"


def _status(robot: str, service: str, instance: str, pid: int, state: str = "running"):
    import socket

    from wastedepth.schemas.messages import ServiceStatus

    return ServiceStatus(robot=robot, service=service, instance=instance, pid=pid, state=state,
                         host=socket.gethostname(), uptime_s=1.0, stamp_ns=1)  # fmt: skip


def test_the_table_says_stuck_for_a_status_or_a_stalled_heartbeat():
    from wastedepth.commands.up.live_table import Fleet, render

    view = Fleet()
    view.on_status("k", _status("r1", "fusion", "fusion", 10, state="stuck"))
    view.on_status("k", _status("r1", "ingest", "ingest", 11))
    view.on_status("k", _status("r1", "detector", "detector-wastedet", 12))
    for name in ("r1/fusion", "r1/ingest", "r1/detector-wastedet"):
        view.on_alive(f"wastedepth/{name.replace('/', '/alive/')}", True)
    lines = {ln.split()[0]: ln.split()[1] for ln in render(view, ["r1"], stuck={"r1/detector"})
             .split("services:\n")[1].splitlines()}  # fmt: skip
    assert lines == {"r1/detector-wastedet": "STUCK", "r1/fusion": "STUCK", "r1/ingest": "alive"}


def test_a_rival_is_an_ingest_or_fusion_of_its_robots_from_a_process_it_did_not_start():
    from wastedepth.commands.up.rivals import RivalWatch, guarded_instances

    specs = graph(build_parser().parse_args(["up", "--robots", "2", "--fusion-args",
                                             "--instance fz"]))  # fmt: skip
    guarded = guarded_instances(specs)
    assert guarded == {"r1": {"ingest", "fz"}, "r2": {"ingest", "fz"}}
    watch = RivalWatch(guarded, ours={100})
    watch.on_status("k", _status("r1", "fusion", "fz", 100))  # its own
    watch.on_status("k", _status("r1", "detector", "detector-x", 7))  # a remote detector
    watch.on_status("k", _status("r3", "fusion", "fz", 7))  # another robot
    assert watch.found == []
    watch.on_status("k", _status("r2", "ingest", "ingest", 7))
    watch.on_status("k", _status("r2", "ingest", "ingest", 7))
    assert len(watch.found) == 1 and watch.found[0].startswith("r2/ingest (pid 7 on ")
