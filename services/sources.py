"""Sensor sources for ingest: the simulator, or a folder recorded by ``wastedepth simulate``.

A source gives the calibration once, then camera captures and LiDAR scans by index; ingest
decides when to publish them (the sensors' real rates) and stamps them with the wall clock.
A recording is replayed in a loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wastedepth.calib import Calibration
from wastedepth.sensors import LidarModel
from wastedepth.types import LidarScan


@dataclass(frozen=True, eq=False)
class Capture:
    """One camera capture: RGB (H, W, 3) uint8, depth (H, W) uint16 in ``depth_scale_m`` units,
    and the simulator's ground truth objects (empty for recordings)."""

    rgb: np.ndarray
    depth_raw: np.ndarray | None
    depth_scale_m: float
    truth: tuple = ()


class SimSource:
    """The simulator on a scenario (a shipped name like ``paper_exp1``, a file, or ``random:SEED``).

    Capture ``i`` is ``Simulator.camera(i)`` and scan ``j`` is ``Simulator.scan(j)``: deterministic
    for a scene and index (fresh noise per index), so a test can render any published frame again.
    """

    def __init__(self, scenario: str):
        from wastedepth import simulate

        if scenario.startswith("random:"):
            scene = simulate.random_scene(int(scenario.split(":", 1)[1]))
        else:
            scene = simulate.load_scenario(scenario)
        self.rig = simulate.SimRig.default()
        self.sim = simulate.Simulator(scene, self.rig)
        self.name = f"sim:{scenario}"
        self.camera_fps = float(self.rig.camera_fps)
        self.lidar_hz = float(self.rig.lidar_rate_hz)
        self.depth_scale_m = float(self.rig.depth_camera.depth_scale_m)

    @property
    def calibration(self) -> Calibration:
        return self.rig.calib

    @property
    def lidar_model(self) -> LidarModel:
        return self.rig.lidar

    def capture(self, i: int) -> Capture:
        rgb, depth_raw = self.sim.camera(i)
        return Capture(rgb, depth_raw, self.depth_scale_m, tuple(self.sim.truth))

    def scan(self, j: int) -> LidarScan:
        return self.sim.scan(j)


class RecordingSource:
    """A folder written by ``wastedepth simulate --out`` (read with ``simulate.read_recording``)."""

    def __init__(self, folder: str | Path, camera_fps: float = 15.0, lidar_hz: float = 10.0):
        from wastedepth import simulate

        self.rec = simulate.read_recording(Path(folder))
        self.name = f"recording:{folder}"
        self.camera_fps, self.lidar_hz = camera_fps, lidar_hz
        self.frames = list(self.rec.frames) if hasattr(self.rec, "frames") else list(self.rec)
        if not self.frames:
            from wastedepth.errors import InputError

            raise InputError(f"{folder}: the recording holds no frames")

    @property
    def calibration(self) -> Calibration:
        return getattr(self.rec, "calib", None) or self.frames[0].calib

    @property
    def lidar_model(self) -> LidarModel:
        from wastedepth.sensors import VLP16

        return getattr(self.rec, "lidar", None) or VLP16

    def capture(self, i: int) -> Capture:
        f = self.frames[i % len(self.frames)]
        return Capture(f.rgb, f.depth_raw, float(f.depth_scale), tuple(getattr(f, "truth", ())))

    def scan(self, j: int) -> LidarScan:
        f = self.frames[int(round(j * self.camera_fps / self.lidar_hz)) % len(self.frames)]
        return f.scan
