"""Detector swap mid-stream: stop detector A, start detector B; ingest and fusion keep running.

A is YOLOX-nano, B NanoDet-m (two real models, so two model ids). After A stops the last
objects are republished as stale; once B is alive its detections are fused within 2 s.
"""

from __future__ import annotations

import time

import pytest
from harness import (
    NANODET,
    NANODET_NAMES,
    YOLOX,
    YOLOX_NAMES,
    Collector,
    Pipeline,
    scaled,
    wait_for,
)
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import ObjectDepthsMsg

pytestmark = pytest.mark.timeout(180)


def test_swap_detector_mid_stream(tmp_path, shared_data):
    p = Pipeline(tmp_path, query_process=True)
    try:
        objects = Collector(p.client, keys.objects("sw"), ObjectDepthsMsg)
        alive: dict[str, float] = {}
        p.client.on_alive(
            keys.alive("sw"),
            lambda k, up: alive.__setitem__(k, time.monotonic()) if up else alive.pop(k, None),
        )
        fusion = p.start("fusion", "sw", "--stale-after", "0.5")
        ingest = p.start("ingest", "sw", "--camera-fps", "10")
        a = p.start(
            "detector",
            "sw",
            "--model",
            YOLOX,
            "--names",
            YOLOX_NAMES,
            "--detector-id",
            "a",
            "--conf",
            "0.2",
            "--threads",
            "1",
        )
        first = objects.wait(
            lambda items: [m for _, m in items if m.detector_id == "a"],
            60,
            "objects from detector A",
            p.logs,
        )[0]
        model_a = first.model_id
        assert model_a.startswith("yolox_nano@")

        # Fusion republishes the objects as stale --stale-after s after A's last detection, which
        # can come before A's process has finished exiting on a busy machine: the clock starts
        # before the stop, and the wait is for the stale copy to be the latest message (A may
        # have stalled and recovered while shutting down), woken by each arrival.
        t_stop = time.monotonic()
        assert a.stop() == 0
        stale = objects.wait(
            lambda items: [m for t, m in items[-1:] if t >= t_stop and m.stale],
            15,
            "stale objects after A stopped",
            p.logs,
        )[0]
        assert stale.detector_id == "a" and all(o.stale for o in stale.objects)
        (reply,) = p.client.get(keys.query_objects("sw"))
        assert decode(reply.payload, ObjectDepthsMsg).stale

        b = p.start(
            "detector",
            "sw",
            "--model",
            NANODET,
            "--names",
            NANODET_NAMES,
            "--detector-id",
            "b",
            "--conf",
            "0.2",
            "--threads",
            "1",
        )
        key_b = keys.alive("sw", "detector-b")
        t_alive = wait_for(lambda: alive.get(key_b), 60, "detector B's liveliness", p.logs)
        got = objects.wait(
            lambda items: [(t, m) for t, m in items if m.detector_id == "b" and not m.stale],
            10,
            "objects from detector B",
            p.logs,
        )
        t_first_b, msg_b = got[0]
        # B's first detection is fused within 2 s of its liveliness (on an idle machine; the
        # bound stretches with the load, as every deadline here).
        took = t_first_b - t_alive
        assert took <= scaled(2.0), f"B's objects came {took:.2f} s after B"
        assert msg_b.model_id.startswith("nanodet_m_320@") and msg_b.model_id != model_a
        # The robot side never restarted.
        assert fusion.alive() and ingest.alive()
        assert b.alive()
    finally:
        codes = p.close()
    assert all(c == 0 for c in codes.values()), codes
