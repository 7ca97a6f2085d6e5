"""Late LiDAR scans, and no LiDAR: fusion as a real process on loopback Zenoh, fed by the test.

The test publishes the calibration, the simulator's camera frames, detections (the ground-truth
boxes of each frame) and scans itself, so that it controls their order. Frames come every
0.4 s, so a scan stamped with one frame is far out of ``--lidar-tolerance`` (0.1 s) of the
others: a frame fused without its own scan shows as camera-only.

- Late scans: each frame's scan is published 60 ms after the frame's detection. Fusion must hold
  the detection for it and publish each frame once, LiDAR-backed (objects beyond 3 m get LiDAR
  pixels), with exactly the depths of that frame fused with that scan.
- No LiDAR, then a LiDAR on time, then none again (it died): camera-only objects appear without
  any wait, LiDAR-backed ones while it runs. "On time" means fusion has the scan before the
  detection: the test waits for fusion's status to count it. Each frame follows the previous
  one's objects, except the first after the LiDAR died: it comes 0.4 s after the last scan, so
  that it is not waited for (the LiDAR silent for longer than tolerance + wait).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from factories import detections_message
from harness import Collector, Pipeline, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.convert import calibration_to_msg, scan_to_msg
from wastedepth.schemas.messages import CameraFrame, ObjectDepthsMsg, ServiceStatus

from wastedepth.types import LidarScan

pytestmark = pytest.mark.timeout(180)
PERIOD_S = 0.4
MS = 1_000_000


class Feeder:
    """Publishes what ingest and a detector would, for robot ``robot``, from the simulator."""

    def __init__(self, p: Pipeline, robot: str):
        from wastedepth.simulate import CLASSES, SimRig, Simulator, load_scenario

        self.robot = robot
        self.sim = Simulator(load_scenario("paper_exp1"), SimRig.default())
        self.rig = self.sim.rig
        self.client = p.client
        self.pub_frame = p.client.publisher(keys.camera_frame(robot))
        self.pub_scan = p.client.publisher(keys.lidar_scan(robot))
        self.pub_det = p.client.publisher(keys.detections(robot, "gt"))
        self.pub_calib = p.client.publisher(keys.camera_calibration(robot), express=False)
        self.boxes = np.array([t.xyxy for t in self.sim.truth], np.float32)
        self.class_ids = [CLASSES.index(t.class_name) for t in self.sim.truth]
        self.names = CLASSES
        self.stamps: dict[int, int] = {}  # frame seq -> stamp
        self.scan_stamps: dict[int, int] = {}  # scan seq -> stamp

    def calibration(self) -> None:
        self.pub_calib.put(
            calibration_to_msg(self.robot, self.rig.calib, self.rig.lidar, time.time_ns())
        )

    def frame(self, k: int) -> int:
        _, depth_raw = self.sim.camera(k)
        stamp = self.stamps[k] = time.time_ns()
        self.pub_frame.put(
            CameraFrame(
                robot=self.robot,
                frame_id=f"t-{k}",
                seq=k,
                stamp_ns=stamp,
                depth=Image.depth(depth_raw),
                depth_scale_m=self.rig.depth_camera.depth_scale_m,
                published_ns=time.time_ns(),
            )
        )
        return stamp

    def detections(self, k: int) -> None:
        det = detections_message(
            f"t-{k}",
            self.stamps[k],
            self.boxes,
            robot=self.robot,
            seq=k,
            detector_id="gt",
            class_ids=self.class_ids,
            names=self.names,
        )
        self.pub_det.put(det)

    def scan(self, j: int, stamp_ns: int) -> None:
        s = self.sim.scan(j)
        self.scan_stamps[j] = stamp_ns
        s = LidarScan(s.xyz, s.intensity, s.ring, s.time_s, stamp_ns)
        self.pub_scan.put(scan_to_msg(self.robot, j, s, published_ns=time.time_ns()))


def _start(p: Pipeline, robot: str, *args: str, lidar: bool = False):
    objects = Collector(p.client, keys.objects(robot), ObjectDepthsMsg)
    status = Collector(p.client, keys.status(robot, "fusion"), ServiceStatus)
    p.start("fusion", robot, "--status-period", "0.2", *args)
    wait_for(lambda: status.snapshot(), 60, "fusion status", p.logs)
    feeder = Feeder(p, robot)
    # Calibration (and scans on time, with ``lidar``) until the first objects show that fusion
    # has it and hears us.
    k = 0
    while not [m for m in objects.snapshot() if m.objects]:
        assert k < 50, p.logs()
        feeder.calibration()
        stamp = feeder.frame(k)
        if lidar:
            feeder.scan(k, stamp)
        feeder.detections(k)
        time.sleep(0.2)
        k += 1
    return objects, status, feeder, k


def _final_status(status, p) -> ServiceStatus:
    """A status published two status periods from now: it counts everything done until now."""
    t0 = time.monotonic() + 0.4
    return wait_for(lambda: status.since(t0)[-1:], 10, "a last status", p.logs)[0]


def test_late_scan_still_gives_a_lidar_backed_result_for_its_frame(tmp_path):
    from wastedepth.pipeline import DepthPipeline

    p = Pipeline(tmp_path)
    try:
        objects, status, feeder, k0 = _start(p, "lscan", "--scan-wait-ms", "500", lidar=True)
        t_start = time.monotonic()
        frames = range(k0, k0 + 8)
        for k in frames:
            stamp = feeder.frame(k)
            feeder.detections(k)
            time.sleep(0.06)  # the scan of this frame lags its detection
            feeder.scan(k, stamp + 10 * MS)
            time.sleep(PERIOD_S - 0.06)
        wait_for(
            lambda: {m.seq for m in objects.since(t_start) if not m.stale} >= set(frames),
            30,
            "objects of every frame",
            p.logs,
        )
        last = _final_status(status, p)
    finally:
        p.close()

    pipe = DepthPipeline(feeder.rig.calib, feeder.rig.lidar)
    far = [i for i, t in enumerate(feeder.sim.truth) if t.depth_m > 3.0]
    msgs = [m for m in objects.since(t_start) if not m.stale and m.seq in frames]
    assert sorted(m.seq for m in msgs) == list(frames), "each frame is published once"
    for m in msgs:
        assert m.lidar and m.camera_depth and m.lidar_seq == m.seq, (m.seq, m.lidar_seq)
        assert m.lidar_offset_ms == pytest.approx(10.0, abs=1e-6)
        assert sum(m.objects[i].frac_lidar > 0 for i in far) >= len(far) // 2, m.objects
        # Exactly the depths of its own frame fused with its own (late) scan.
        _, depth_raw = feeder.sim.camera(m.seq)
        scan = feeder.sim.scan(m.seq)
        fused = pipe.fuse(depth_raw, feeder.rig.depth_camera.depth_scale_m, scan)
        est = pipe.estimate(fused, feeder.boxes, method=m.method, shrink=m.shrink)
        want = np.where(est.valid, est.depth_m, np.nan)
        got = np.array([np.nan if o.depth_m is None else o.depth_m for o in m.objects])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, equal_nan=True)
    c = last.counters
    assert c.get("scan_waits", 0) >= 1 and c.get("scan_waits_met", 0) >= 1, c
    assert c.get("scan_waits_missed", 0) == 0, c
    assert c["scan_waits"] == c["scan_waits_met"], c  # nothing is still held
    assert last.latencies_ms["scan_wait"].max_ms < 500, last.latencies_ms


def test_without_lidar_camera_only_objects_come_at_once(tmp_path):
    p = Pipeline(tmp_path)
    try:
        objects, status, feeder, k0 = _start(p, "nolidar")
        t_start = time.monotonic()
        phases = {"none": range(k0, k0 + 3), "lidar": range(k0 + 3, k0 + 6)}
        phases["dead"] = range(k0 + 6, k0 + 9)
        scans, last_scan_ns = 0, 0
        for phase, frames in phases.items():
            if phase == "dead":  # the LiDAR silent for PERIOD_S: no wait is due
                time.sleep(max(0.0, PERIOD_S - (time.time_ns() - last_scan_ns) / 1e9))
            for k in frames:
                stamp = feeder.frame(k)
                if phase == "lidar":  # on time: the scan is there before the detection
                    feeder.scan(k, stamp)
                    scans, last_scan_ns = scans + 1, stamp
                    wait_for(
                        lambda n=scans: status.snapshot()[-1].counters.get("scans", 0) >= n,
                        10,
                        f"fusion to have scan {k}",
                        p.logs,
                    )
                feeder.detections(k)
                objects.wait(
                    lambda items, k=k: any(m.seq == k for _, m in items),
                    10,
                    f"the objects of frame {k}",
                    p.logs,
                )
        wait_for(
            lambda: {m.seq for m in objects.since(t_start)} >= set(range(k0, k0 + 9)),
            30,
            "objects of every frame",
            p.logs,
        )
        last = _final_status(status, p)
    finally:
        p.close()

    by_seq = {m.seq: m for m in objects.since(t_start) if not m.stale}
    for phase, frames in phases.items():
        for k in frames:
            m = by_seq[k]
            assert m.camera_depth and m.lidar == (phase == "lidar"), (phase, k, m.lidar)
            if phase != "lidar":
                assert all(o.frac_lidar == 0.0 for o in m.objects)
                near = [o for o in m.objects if o.depth_m is not None and o.depth_m < 3.0]
                assert near, "camera-only objects still get their depths"
    c = last.counters
    assert c.get("scan_waits", 0) == 0, c  # nothing waited for a scan that was not coming
    assert c.get("without_lidar", 0) >= 6, c
