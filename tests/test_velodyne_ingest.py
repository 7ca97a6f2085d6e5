"""The ingest service on live Velodyne packets: the real capture replayed over loopback UDP."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from harness import Collector, Pipeline, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.convert import msg_to_scan
from wastedepth.schemas.messages import LidarScanMsg, ServiceStatus

pytest.importorskip("velodyne_decoder")

from wastedepth.sources.velodyne import PcapSource  # noqa: E402


def test_ingest_publishes_one_scan_per_revolution_of_replayed_packets(shared_data, tmp_path):
    packets = list(PcapSource(shared_data / "velodyne_vlp16_packets/velodyne_vlp16.pcap").packets())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    robot = "vlp"
    pipe = Pipeline(tmp_path)
    try:
        scans = Collector(pipe.client, keys.lidar_scan(robot), LidarScanMsg)
        status = Collector(pipe.client, keys.status(robot), ServiceStatus)
        ingest = pipe.start(
            "ingest", robot, "--velodyne-udp", f"127.0.0.1:{port}", "--lidar-model", "vlp16"
        )
        # Running (its status comes out) means its socket is bound.
        wait_for(lambda: status.snapshot(), 120, "ingest's status", pipe.logs)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(b"\x00" * 100, ("127.0.0.1", port))  # garbage first: counted, not fatal
        start, t0 = time.monotonic_ns(), packets[0][0]
        for t_ns, payload in packets:  # at the recorded timing
            delay = (start + t_ns - t0 - time.monotonic_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            tx.sendto(payload, ("127.0.0.1", port))
        tx.close()
        got = wait_for(lambda: scans.snapshot(), 60, "a LiDAR scan", pipe.logs)
        scan = msg_to_scan(got[0])
        assert len(got) == 1 and len(scan) == 18154  # one revolution, velodyne-decoder's count
        assert set(np.unique(scan.ring)) == set(range(16))
        wait_for(
            lambda: any(
                m.counters.get("velodyne-udp.decode_errors") == 1 for m in status.snapshot()
            ),
            30,
            "the garbage packet counted in ingest's status",
            pipe.logs,
        )
        assert ingest.alive(), pipe.logs()
    finally:
        codes = pipe.close()
    assert set(codes.values()) == {0}, codes
