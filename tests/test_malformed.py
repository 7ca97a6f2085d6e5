"""Malformed payloads on every key a service subscribes to never crash it and are counted.

Runs ingest (camera-only: ``--no-lidar``), a detector and fusion, then floods each subscribed
key with garbage: empty and random bytes, msgpack that is not a map, the wrong message type,
a future schema version, a message failing validation, an undecodable JPEG, and a
camera frame claiming another robot. Objects keep flowing and the status counts every rejection.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
from harness import YOLOX, YOLOX_NAMES, Collector, Pipeline, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.array import Array, Image
from wastedepth.schemas.codec import encode
from wastedepth.schemas.messages import (
    CameraFrame,
    DetectionsMsg,
    LidarScanMsg,
    ObjectDepthsMsg,
    ServiceStatus,
)

pytestmark = pytest.mark.timeout(180)
R = "bad"


def _garbage(msg_type: str) -> list[bytes]:
    ok_header = {"type": msg_type, "schema_version": 1}
    return [
        b"",
        b"\xc1\xff\x00 not msgpack",
        msgpack.packb([1, 2, 3]),
        msgpack.packb({"type": "Nope", "schema_version": 1}),
        msgpack.packb({"type": msg_type, "schema_version": 99}),
        msgpack.packb({**ok_header, "robot": R, "seq": -1}),
        msgpack.packb({1: 2}),
        np.random.default_rng(0).bytes(5000),
    ]


def test_malformed_payloads_are_counted_and_ignored(tmp_path, shared_data):
    p = Pipeline(tmp_path, query_process=True)
    try:
        objects = Collector(p.client, keys.objects(R), ObjectDepthsMsg)
        status = Collector(p.client, keys.status(R), ServiceStatus)
        services = [
            p.start("fusion", R),
            p.start("ingest", R, "--camera-fps", "10", "--no-lidar"),
            p.start(
                "detector",
                R,
                "--model",
                YOLOX,
                "--names",
                YOLOX_NAMES,
                "--detector-id",
                "yx",
                "--conf",
                "0.2",
                "--threads",
                "1",
            ),
        ]
        wait_for(lambda: [m for m in objects.snapshot() if m.objects], 60, "objects", p.logs)
        assert all(not m.lidar and m.camera_depth for m in objects.snapshot())  # camera-only

        targets = {  # key -> message type expected there
            keys.camera_frame(R): "CameraFrame",
            keys.camera_rgb(R): "CameraFrame",
            keys.lidar_scan(R): "LidarScan",
            keys.camera_calibration(R): "CameraCalibration",
            keys.detections(R, "yx"): "Detections",
            keys.detections(R, "evil"): "Detections",
        }
        sent = 0
        for key, mtype in targets.items():
            for payload in _garbage(mtype):
                p.client.put(key, payload)
                sent += 1
        # Well-formed but wrong in content: JPEG bytes that are no JPEG, a frame of another
        # robot, a scan whose arrays disagree (rejected by the schema).
        junk_jpeg = CameraFrame(
            robot=R,
            frame_id="x-1",
            seq=1,
            stamp_ns=time.time_ns(),
            rgb=Image(encoding="jpeg", width=640, height=480, data=b"junk"),
            published_ns=0,
        )
        for _ in range(5):  # latest frame wins: a real frame may overwrite one before it is read
            p.client.put(keys.camera_rgb(R), junk_jpeg)
            time.sleep(0.15)
        for _ in range(5):  # the same: a real frame may overwrite it before it is read
            p.client.put(keys.camera_rgb(R), junk_jpeg.model_copy(update={"robot": "other"}))
            time.sleep(0.15)
        scan = LidarScanMsg(
            robot=R,
            seq=0,
            stamp_ns=1,
            points=Array.from_numpy(np.zeros((3, 3), "<f4")),
            published_ns=0,
        )
        raw = msgpack.unpackb(encode(scan))
        raw["ring"] = {"dtype": "<u2", "shape": [5], "data": b"\x00" * 10}
        p.client.put(keys.lidar_scan(R), msgpack.packb(raw))

        # Detections that pass the schema but not the estimator: a non-finite box, sent as the
        # selected detector on the newest frames (older ones are dropped before estimation).
        frames = Collector(p.client, keys.camera_frame(R), CameraFrame)
        wait_for(lambda: frames.snapshot(), 10, "camera frames", p.logs)
        for _ in range(30):
            frame = frames.snapshot()[-1]
            nan_box = DetectionsMsg(
                robot=R,
                frame_id=frame.frame_id,
                seq=frame.seq,
                stamp_ns=frame.stamp_ns,
                detector_id="yx",
                model_id="evil@0",
                names=["x"],
                image_width=640,
                image_height=480,
                boxes=Array.from_numpy(np.array([[10, 10, np.nan, 50]], "<f4")),
                scores=Array.from_numpy(np.array([0.9], "<f4")),
                class_ids=Array.from_numpy(np.array([0], "<i4")),
                inference_ms=1.0,
                received_ns=0,
                published_ns=0,
            )
            p.client.put(keys.detections(R, "yx"), nan_box)
            time.sleep(0.05)

        t0 = time.monotonic()

        def counts():
            last = {s.instance: s for s in status.since(t0)}
            if {"fusion", "detector-yx"} - set(last):
                return None
            f, d = last["fusion"].rejected, last["detector-yx"].rejected
            if sum(f.values()) >= 5 * 8 + 2 and sum(d.values()) >= 8 + 2 and d.get("key_mismatch"):
                return last
            return None

        last = wait_for(counts, 30, "rejections counted in status", p.logs)
        f, d = last["fusion"].rejected, last["detector-yx"].rejected
        for reason in ("msgpack", "not_a_map", "wrong_type", "version", "invalid"):
            assert f.get(reason, 0) >= 5 and d.get(reason, 0) >= 1, (reason, f, d)
        assert f["invalid"] >= 5 + 1 + 1, f  # garbage, the bad scan and the non-finite box
        assert d.get("image", 0) >= 1 and d.get("key_mismatch", 0) >= 1, d
        assert last["fusion"].last_rejection and last["detector-yx"].last_rejection

        t1 = time.monotonic()
        wait_for(
            lambda: [m for m in objects.since(t1) if m.objects and not m.stale],
            10,
            "objects still flowing after the garbage",
            p.logs,
        )
        assert all(s.alive() for s in services), p.logs()
        # A bad query parameter is an error reply, not a crash.
        (bad,) = p.client.get(keys.query_objects(R), {"shrink": "lots"})
        assert bad.error and "shrink" in bad.error
    finally:
        codes = p.close()
    assert all(c == 0 for c in codes.values()), codes
