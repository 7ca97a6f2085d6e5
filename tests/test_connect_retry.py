"""A client service started before its router (a GPU host booted before the robot) waits for it.

Zenoh refuses to open a client session when no router answers; the service must retry, not exit,
and work normally once the router appears.
"""

from __future__ import annotations

import time

import pytest
from harness import Collector, Service, free_port, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ServiceStatus

from wastedepth.transport import Transport, make_config, open_router

pytestmark = pytest.mark.timeout(120)


def test_client_detector_waits_for_a_router_that_comes_later(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    det = Service(
        "detector",
        ["--connect", ep, "--no-multicast-scouting", "--mode", "client", "--robot", "r1"],
        tmp_path,
    )
    router = client = None
    try:
        wait_for(lambda: "retrying in" in det.output(), 60, "a retry in the detector's log")
        assert det.alive(), det.output()
        time.sleep(1.0)
        assert det.alive(), det.output()
        router = open_router([ep])
        client = Transport.open(make_config(connect=[ep], multicast_scouting=False))
        status = Collector(client, keys.status("*"), ServiceStatus)
        wait_for(status.snapshot, 30, "the detector's status once the router is up", det.output)
        assert "connected after" in det.output()
        assert det.stop() == 0
    finally:
        if det.alive():
            det.stop()
        if client is not None:
            client.close()
        if router is not None:
            router.close()
