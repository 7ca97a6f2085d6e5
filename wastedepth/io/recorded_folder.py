"""Recorded simulator folders: write a simulator's frames to files, read them back as frames.

The layout (``docs/recorded_folder.md``) is made of ordinary files that ``wastedepth fuse`` reads
directly: ``NNNNNN.rgb.png``, ``NNNNNN.depth.png`` (z16, mm), ``NNNNNN.lidar.pcd`` (binary PCD
v0.7: x y z intensity ring time), ``calibration.json`` (project format), ``NNNNNN.boxes.json``
(the ``--boxes`` list), plus the ground truth (``NNNNNN.truth.json``, ``NNNNNN.mask.png``),
``scene.json`` and the index ``frames.jsonl``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wastedepth.calib import Calibration
from wastedepth.calib_io import dumps_project_calibration, load_project_calibration
from wastedepth.errors import InputError
from wastedepth.io.pcd import read_pcd, write_pcd
from wastedepth.simulate.randomize import random_scene
from wastedepth.simulate.scenario import scene_from_dict
from wastedepth.simulate.scene import CLASSES, Scene, scene_to_dict
from wastedepth.simulate.simulator import ObjectTruth, SimFrame, SimRig, Simulator

FORMAT = "wastedepth.recording/1"
DEPTH_DEFINITION = "median camera-frame Z of the visible pixels in the noise-free render (m)"


def _truth_json(t: ObjectTruth) -> dict:
    return {
        "id": t.id,
        "class_id": t.class_id,
        "class": t.class_name,
        "xyxy": [float(v) for v in t.xyxy],
        "depth_m": t.depth_m,
        "center_cam": [float(v) for v in t.center_cam],
        "visible_fraction": t.visible_fraction,
        "occluded": t.occluded,
        "truncated": t.truncated,
        "n_pixels": t.n_pixels,
    }


def write_frame(folder: Path, f: SimFrame) -> dict:
    """Write the files of one frame into ``folder``; returns its ``frames.jsonl`` entry."""
    stem = f"{f.index:06d}"
    names = {
        k: f"{stem}.{k}.{ext}"
        for k, ext in (
            ("rgb", "png"),
            ("depth", "png"),
            ("lidar", "pcd"),
            ("truth", "json"),
            ("mask", "png"),
            ("boxes", "json"),
        )
    }
    if not cv2.imwrite(str(folder / names["rgb"]), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR)):
        raise InputError(f"{folder / names['rgb']}: cannot write")
    cv2.imwrite(str(folder / names["depth"]), f.depth_raw)
    write_pcd(folder / names["lidar"], f.scan, binary=True)
    ids = np.zeros(f.depth_raw.shape, np.uint16)
    for t in f.truth:
        ids[t.mask] = t.id + 1
    cv2.imwrite(str(folder / names["mask"]), ids)
    truth = {
        "index": f.index,
        "stamp_ns": f.stamp_ns,
        "depth_definition": DEPTH_DEFINITION,
        "mask_png": names["mask"],
        "mask_values": "object id + 1 (0 = no object)",
        "objects": [_truth_json(t) for t in f.truth],
    }
    (folder / names["truth"]).write_text(json.dumps(truth, indent=1))
    boxes = [
        {
            "xyxy": [float(v) for v in t.xyxy],
            "label": t.class_name,
            "id": t.id,
            "depth_m": t.depth_m,
        }
        for t in f.truth
    ]
    (folder / names["boxes"]).write_text(json.dumps(boxes, indent=1))
    return {
        "index": f.index,
        "stamp_ns": f.stamp_ns,
        "depth_scale": f.depth_scale,
        "lidar_stamp_ns": f.scan.stamp_ns,
        **names,
    }


def _write_header(folder: Path, sim: Simulator) -> None:
    """calibration.json, scene.json and rig.json of ``sim``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calibration.json").write_text(dumps_project_calibration(sim.rig.calib))
    (folder / "scene.json").write_text(json.dumps(scene_to_dict(sim.scene), indent=1))
    rig = sim.rig
    (folder / "rig.json").write_text(
        json.dumps(
            {
                "format": FORMAT,
                "camera_fps": rig.camera_fps,
                "lidar_rate_hz": rig.lidar_rate_hz,
                "lidar": {
                    "name": rig.lidar.name,
                    "elevations_deg": list(rig.lidar.elevations_deg),
                    "azimuth_step_deg": rig.lidar.azimuth_step_deg,
                    "range_noise_m": rig.lidar.range_noise_m,
                },
                "depth_camera": {
                    "name": rig.depth_camera.name,
                    "noise_coeff": rig.depth_camera.noise_coeff,
                    "depth_scale_m": rig.depth_camera.depth_scale_m,
                    "min_depth_m": rig.depth_camera.min_depth_m,
                    "max_depth_m": rig.depth_camera.max_depth_m,
                },
                "classes": list(CLASSES),
            },
            indent=1,
        )
    )


def _write_index(folder: Path, entries: list[dict]) -> None:
    (folder / "frames.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))


def write_recording(folder: str | Path, sim: Simulator, n_frames: int, start: int = 0) -> Path:
    """Write frames ``start .. start + n_frames - 1`` of ``sim`` (and the calibration, the scene,
    the rig and the index) into ``folder``, created if needed. Returns the folder."""
    folder = Path(folder)
    _write_header(folder, sim)
    _write_index(
        folder, [write_frame(folder, sim.frame(i)) for i in range(start, start + n_frames)]
    )
    return folder


def write_sequence(folder: str | Path, sims: Sequence[Simulator]) -> Path:
    """Write frame ``k`` of ``sims[k]`` as frame ``k``: a recording whose scene, objects, classes
    and ground truth change from one frame to the next (for checking that a frame is fused with
    its own detections). All simulators must share one rig; ``scene.json`` is the first scene
    and each entry of ``frames.jsonl`` names its own (``NNNNNN.scene.json``). Returns the folder.
    """
    if not sims:
        raise InputError("write_sequence: no simulators given")
    rig = sims[0].rig
    for s in sims[1:]:
        if s.rig is not rig:
            raise InputError("write_sequence: every frame must come from the same rig")
    folder = Path(folder)
    _write_header(folder, sims[0])
    entries = []
    for k, sim in enumerate(sims):
        entry = write_frame(folder, sim.frame(k))
        entry["scene"] = f"{k:06d}.scene.json"
        (folder / entry["scene"]).write_text(json.dumps(scene_to_dict(sim.scene), indent=1))
        entries.append(entry)
    _write_index(folder, entries)
    return folder


def write_random_sequence(
    folder: str | Path, n_frames: int, seed: int = 0, n_objects: int | None = None
) -> Path:
    """:func:`write_sequence` of ``n_frames`` random scenes, seeds ``seed .. seed + n - 1``."""
    rig = SimRig.default()
    sims = [Simulator(random_scene(seed + k, n_objects=n_objects), rig) for k in range(n_frames)]
    return write_sequence(folder, sims)


@dataclass(frozen=True, eq=False)
class RecordedFolder(Sequence):
    """A recorded folder: ``calib``, ``scene``, and frames loaded lazily by index (``SimFrame`` with
    ``depth_true_m = None``; the truth masks come from the mask PNG)."""

    folder: Path
    calib: Calibration
    scene: Scene
    entries: tuple[dict, ...]

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return self._load(self.entries[i])

    def _load(self, e: dict) -> SimFrame:
        p = self.folder
        bgr = cv2.imread(str(p / e["rgb"]), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(p / e["depth"]), cv2.IMREAD_UNCHANGED)
        ids = cv2.imread(str(p / e["mask"]), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth is None or ids is None:
            raise InputError(f"{p}: frame {e['index']}: missing or unreadable image file")
        scan = read_pcd(p / e["lidar"], allow_empty=True)
        scan = type(scan)(
            scan.xyz, scan.intensity, scan.ring, scan.time_s, int(e["lidar_stamp_ns"])
        )
        doc = json.loads((p / e["truth"]).read_text())
        truth = tuple(
            ObjectTruth(
                o["id"],
                o["class_id"],
                o["class"],
                np.asarray(o["xyxy"], float),
                ids == o["id"] + 1,
                float(o["depth_m"]),
                np.asarray(o["center_cam"], float),
                float(o["visible_fraction"]),
                bool(o["occluded"]),
                int(o["n_pixels"]),
                bool(o.get("truncated", False)),
            )
            for o in doc["objects"]
        )
        return SimFrame(
            int(e["index"]),
            int(e["stamp_ns"]),
            cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
            depth.astype(np.uint16),
            float(e["depth_scale"]),
            None,
            scan,
            self.calib,
            truth,
        )


def read_recording(folder: str | Path) -> RecordedFolder:
    """Open a folder written by :func:`write_recording` (or ``wastedepth simulate``)."""
    folder = Path(folder)
    index = folder / "frames.jsonl"
    if not index.is_file():
        raise InputError(f"{folder}: not a recording (no frames.jsonl)")
    entries = tuple(json.loads(line) for line in index.read_text().splitlines() if line.strip())
    scene = scene_from_dict(
        json.loads((folder / "scene.json").read_text()), str(folder / "scene.json")
    )
    return RecordedFolder(
        folder, load_project_calibration(folder / "calibration.json"), scene, entries
    )
