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
    """A folder written by ``wastedepth simulate --out`` (read with ``simulate.read_recording``),
    replayed in a loop at the rates in its ``rig.json`` (camera 15 FPS, LiDAR 10 Hz by default).

    Capture ``i`` is recorded frame ``i mod N`` with its ground truth; scan ``j`` is the scan
    recorded with the frame current at ``j / lidar_hz`` s (frame ``round(j * fps / hz) mod N``),
    so that with equal rates scan ``j`` is the one recorded with frame ``j``. All frames are
    loaded at start-up: a recording for replay is short.
    """

    def __init__(self, folder: str | Path):
        import json

        from wastedepth import simulate
        from wastedepth.errors import InputError

        folder = Path(folder)
        rec = simulate.read_recording(folder)
        if len(rec) == 0:
            raise InputError(f"{folder}: the recording holds no frames")
        self.name = f"recording:{folder}"
        self.frames = list(rec)
        self._calib = rec.calib
        rig_file = folder / "rig.json"
        rig = json.loads(rig_file.read_text()) if rig_file.is_file() else {}
        self.camera_fps = float(rig.get("camera_fps", 15.0))
        self.lidar_hz = float(rig.get("lidar_rate_hz", 10.0))
        self._lidar = _lidar_model(rig.get("lidar", {}), self.lidar_hz)

    @property
    def calibration(self) -> Calibration:
        return self._calib

    @property
    def lidar_model(self) -> LidarModel:
        return self._lidar

    def capture(self, i: int) -> Capture:
        f = self.frames[i % len(self.frames)]
        return Capture(f.rgb, f.depth_raw, float(f.depth_scale), tuple(f.truth))

    def scan(self, j: int) -> LidarScan:
        k = int(round(j * self.camera_fps / self.lidar_hz))
        return self.frames[k % len(self.frames)].scan


def _lidar_model(spec: dict, rate_hz: float) -> LidarModel:
    """The LiDAR of a recording's ``rig.json`` (the VLP-16 when it does not say)."""
    from dataclasses import replace

    from wastedepth.sensors import VLP16

    if not spec:
        return VLP16.with_rate(rate_hz) if abs(VLP16.rate_hz - rate_hz) > 1e-9 else VLP16
    # rig.json holds the azimuth step at the recorded rate already.
    return replace(
        VLP16,
        rate_hz=rate_hz,
        name=spec.get("name", VLP16.name),
        elevations_deg=tuple(spec.get("elevations_deg", VLP16.elevations_deg)),
        azimuth_step_deg=float(spec.get("azimuth_step_deg", VLP16.azimuth_step_deg)),
        range_noise_m=float(spec.get("range_noise_m", VLP16.range_noise_m)),
    )
