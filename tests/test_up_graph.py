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
