"""The source flags of ``serve ingest`` and ``up``: a flag of a kind of source given without one
is a mistake named in one line, not a no-op (pure: argparse and the checks, no source opens)."""

from __future__ import annotations

import argparse

import pytest

from wastedepth.errors import WastedepthError
from wastedepth.sources.options import add_source_arguments, check_source_arguments


def checked(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_source_arguments(p)
    args = p.parse_args(argv)
    check_source_arguments(args)
    return args


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rgb-topic", "/c"], "--rgb-topic /c: only for --bag"),
        (["--cut-azimuth", "10"], "--cut-azimuth: only with a Velodyne source"),
        (["--lidar-model", "vlp16"], "--lidar-model: only with a Velodyne source"),
        (["--pcap-port", "2369"], "--pcap-port: only with --pcap"),
        (["--bag", "{bag}", "--cut-azimuth", "10"], "--cut-azimuth: only for --velodyne-udp"),
        (["--bag", "{bag}", "--camera-fps", "5"], "--camera-fps: only for the simulator"),
        (["--loop"], "--rate and --loop: only for recordings"),
    ],
)
def test_a_flag_without_its_kind_of_source_is_one_line(tmp_path, argv, message):
    bag = tmp_path / "run.bag"
    bag.write_bytes(b"")
    with pytest.raises(WastedepthError) as e:
        checked(*(a.replace("{bag}", str(bag)) for a in argv))
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_the_flags_that_apply_are_accepted(tmp_path):
    bag = tmp_path / "run.bag"
    bag.write_bytes(b"")
    checked("--bag", str(bag), "--lidar-model", "vlp16", "--rgb-topic", "/c", "--loop")
    checked("--velodyne-udp", "127.0.0.1:2368", "--cut-azimuth", "10")
    checked("--camera-fps", "5")
