"""Zero-copy on one host (issue 12 item 4): ingest publishes camera frames and LiDAR scans through
Zenoh shared memory; a subscriber on the same host maps them, one without shared memory (as on
another host) gets the same bytes over the network. Real processes, real Zenoh on loopback."""

from __future__ import annotations

import threading

from harness import Pipeline, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import CameraFrame, LidarScanMsg, ServiceStatus

from wastedepth.transport import Rejects, Transport, make_config

R = "shm1"


class Payloads:
    """Raw payloads per (key kind, message id) received by one session (thread-safe)."""

    def __init__(self, t: Transport):
        self.t, self.by_id, self.lock = t, {}, threading.Lock()
        t.subscribe_raw(keys.camera_frame(R), lambda k, b: self._on("frame", CameraFrame, b))
        t.subscribe_raw(keys.lidar_scan(R), lambda k, b: self._on("scan", LidarScanMsg, b))

    def _on(self, kind, model, payload: bytes) -> None:
        msg = decode(payload, model)
        ident = msg.frame_id if kind == "frame" else msg.seq
        with self.lock:
            self.by_id[(kind, ident)] = payload

    def ids(self) -> set:
        with self.lock:
            return set(self.by_id)


def test_frames_and_scans_go_through_shm_on_one_host_and_the_network_otherwise(tmp_path):
    p = Pipeline(tmp_path)
    net = Transport.open(
        make_config(
            connect=[p.endpoint],
            multicast_scouting=False,
            cfg=["transport/shared_memory/enabled:false"],  # as a subscriber on another host
        )
    )
    try:
        shm_side, net_side = Payloads(p.client), Payloads(net)
        statuses = []
        p.client.subscribe(
            keys.status(R), ServiceStatus, lambda k, m: statuses.append(m), Rejects()
        )
        p.start("fusion", R)
        p.start("ingest", R, "--scenario", "paper_exp1", "--no-truth")

        def both_have_frames_and_scans():
            common = shm_side.ids() & net_side.ids()
            kinds = {k for k, _ in common}
            return common if {"frame", "scan"} <= kinds and len(common) >= 6 else None

        common = wait_for(both_have_frames_and_scans, 60, "frames and scans on both", p.logs)
        for ident in common:
            assert shm_side.by_id[ident] == net_side.by_id[ident], f"{ident}: bytes differ"
        assert p.client.paths["shm"] >= len(common) and p.client.paths["net"] == 0
        assert net.paths["net"] >= len(common) and net.paths["shm"] == 0

        def fusion_counts():
            mine = [s for s in statuses if s.service == "fusion"]
            return mine and mine[-1].counters.get("shm_payloads", 0) > 0 and mine[-1]

        last = wait_for(fusion_counts, 30, "fusion receiving through shared memory", p.logs)
        assert last.counters.get("net_payloads", 0) == 0
    finally:
        net.close()
        p.close()
