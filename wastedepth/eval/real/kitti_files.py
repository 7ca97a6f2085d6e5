"""The KITTI object samples on disk: labels, calibration and scans as :class:`KittiFrame`.

Frames come from ``kitti_object_samples/`` (:func:`load_frames`): the KITTI training samples
and two demo frames, one of which (mmdet3d) keeps its labels and calibration in an info pickle.
Each scan gets ring ids inferred from its point order and its own LiDAR model
(:mod:`~wastedepth.eval.real.lidar_rings`).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from wastedepth.calib import Calibration, CameraIntrinsics
from wastedepth.calib_io import load_calibration, parse_kitti_calib
from wastedepth.eval.real.lidar_rings import infer_rings, lidar_model_from_scan
from wastedepth.io import read_kitti_bin
from wastedepth.sensors import LidarModel
from wastedepth.types import LidarScan


@dataclass(frozen=True)
class KittiObject:
    """One label_2 line (rectified camera-0 frame; location = bottom centre of the 3D box).

    Attributes:
        kind: class name ("Car", "Pedestrian", ..., "DontCare").
        truncated: 0..1 fraction outside the image; occluded: 0 visible .. 3 unknown.
        xyxy: (4,) 2D box in image-2 pixels.
        hwl_m: (3,) height, width, length, metres.
        loc_m: (3,) x, y, z of the bottom centre, rectified camera frame, metres.
        rotation_y: yaw about the camera y axis, radians.
    """

    kind: str
    truncated: float
    occluded: int
    xyxy: tuple[float, float, float, float]
    hwl_m: tuple[float, float, float]
    loc_m: tuple[float, float, float]
    rotation_y: float


@dataclass(frozen=True, eq=False)
class KittiFrame:
    """A KITTI frame ready to evaluate.

    Attributes:
        name: e.g. ``"training/000001"``.
        image_path: the image_2 PNG.
        scan: the Velodyne scan with inferred ``ring`` ids (LiDAR frame).
        lidar_model: the scan's own ring elevations (see :func:`lidar_model_from_scan`).
        calib: camera 2 intrinsics and ``T_cam_lidar`` into camera 2.
        T_rect_lidar: (4, 4) LiDAR -> rectified camera-0 frame, the frame of the labels.
        objects: the labels (DontCare included; the evaluation skips it).
        reduced: True when the file holds only camera-frustum points (velodyne_reduced).
    """

    name: str
    image_path: Path
    scan: LidarScan
    lidar_model: LidarModel
    calib: Calibration
    T_rect_lidar: np.ndarray
    objects: list[KittiObject]
    reduced: bool = False
    notes: list[str] = field(default_factory=list)


def read_labels(path: str | Path) -> list[KittiObject]:
    """Parse a KITTI label_2 file (15 fields per line; a 16th score field is ignored)."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) < 15:
            raise ValueError(f"{path}:{n}: expected 15 fields, got {len(f)}")
        v = [float(x) for x in f[1:15]]
        out.append(
            KittiObject(
                f[0], v[0], int(v[1]), tuple(v[3:7]), tuple(v[7:10]), tuple(v[10:13]), v[13]
            )
        )
    return out


def read_matrices(path: str | Path) -> dict[str, np.ndarray]:
    """The raw matrices of a KITTI calib txt: ``P2`` (3,4), ``R0_rect`` (3,3), ``Tr_velo_to_cam``
    (3,4)."""

    shapes = {12: (3, 4), 9: (3, 3)}
    flat = parse_kitti_calib(Path(path).read_text(), source=str(path))
    return {k: v.reshape(shapes[v.size]) for k, v in flat.items() if v.size in shapes}


def rect_from_matrices(mats: dict[str, np.ndarray]) -> np.ndarray:
    """(4, 4) ``T_rect_lidar = R0_rect @ Tr_velo_to_cam`` (LiDAR -> rectified camera 0)."""
    R0 = np.eye(4)
    R0[:3, :3] = mats["R0_rect"]
    Tr = np.vstack([mats["Tr_velo_to_cam"], [0, 0, 0, 1]])
    return R0 @ Tr


def calib_from_p2(P2: np.ndarray, T_rect_lidar: np.ndarray, width: int, height: int) -> Calibration:
    """Camera-2 calibration: K = P2[:, :3], and the rectified frame shifted by P2's baseline column.

    ``P2 = K [I | t]`` with ``t = K^-1 P2[:, 3]``, so ``T_cam_lidar = [I | t] @ T_rect_lidar``.
    """
    K = np.asarray(P2, float)[:, :3]
    t = np.linalg.solve(K, np.asarray(P2, float)[:, 3])
    T_cam_rect = np.eye(4)
    T_cam_rect[:3, 3] = t
    return Calibration(CameraIntrinsics(K, width, height), T_cam_rect @ T_rect_lidar)


def _scan_from_bin(path: Path) -> LidarScan:
    raw = read_kitti_bin(path)
    return LidarScan(raw.xyz, raw.intensity, infer_rings(raw.xyz))


def _image_size(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return img.shape[1], img.shape[0]


def _frame(
    name, image, scan_path, P2, T_rect, objects, reduced, notes=(), calib_txt=None
) -> KittiFrame:
    w, h = _image_size(image)
    scan = _scan_from_bin(scan_path)
    model = lidar_model_from_scan(scan, "HDL-64E (rings inferred)")
    if calib_txt is not None:  # the project's own loader, so the evaluation exercises it
        calib = load_calibration(calib_txt, image_size=(w, h))
    else:
        calib = calib_from_p2(P2, T_rect, w, h)
    return KittiFrame(name, image, scan, model, calib, T_rect, objects, reduced, list(notes))


def load_frames(
    root: str | Path, *, limit: int | None = None
) -> tuple[list[KittiFrame], list[str]]:
    """The KITTI sample frames under ``root`` (``kitti_object_samples/``) and notes on skipped ones.

    Frames: ``training/000000``-``000005``, ``pointpillars_demo_000134`` and
    ``mmdet3d_demo_000008`` (its labels and calibration come from the mmdet3d info pickle,
    trusted local data that needs only numpy to unpickle).
    """
    root = Path(root)
    frames: list[KittiFrame] = []
    notes: list[str] = []
    tr = root / "training"
    for calib_path in sorted((tr / "calib").glob("*.txt")):
        sid = calib_path.stem
        mats = read_matrices(calib_path)
        frames.append(
            _frame(
                f"training/{sid}",
                tr / "image_2" / f"{sid}.png",
                tr / "velodyne" / f"{sid}.bin",
                mats["P2"],
                rect_from_matrices(mats),
                read_labels(tr / "label_2" / f"{sid}.txt"),
                reduced=False,
                calib_txt=calib_path,
            )
        )
    pp = root / "pointpillars_demo_000134"
    if (pp / "000134.bin").exists():
        mats = read_matrices(pp / "000134.txt")
        frames.append(
            _frame(
                "pointpillars/000134",
                pp / "000134.png",
                pp / "000134.bin",
                mats["P2"],
                rect_from_matrices(mats),
                read_labels(pp / "000134_gt.txt"),
                reduced=True,
                calib_txt=pp / "000134.txt",
            )
        )
    mm = root / "mmdet3d_demo_000008"
    if (mm / "000008.pkl").exists():
        try:
            frames.append(_mmdet3d_frame(mm))
        except (pickle.UnpicklingError, ModuleNotFoundError, AttributeError, KeyError) as e:
            notes.append(f"mmdet3d/000008 skipped: its info pickle could not be read ({e})")
    if limit is not None:
        frames = frames[:limit]
    return frames, notes


def _mmdet3d_frame(folder: Path) -> KittiFrame:
    with (folder / "000008.pkl").open("rb") as f:
        info = pickle.load(f)  # trusted local data (see SOURCE.md); plain dicts, lists and numpy
    entry = info["data_list"][0]
    P2 = np.asarray(entry["images"]["CAM2"]["cam2img"], float)[:3, :4]
    T_rect = np.asarray(entry["images"]["CAM2"]["lidar2cam"], float)
    objects = []
    for inst in entry["instances"]:
        x, y, z, length, h, w, ry = (float(v) for v in inst["bbox_3d"])
        label = int(inst["bbox_label"])
        kind = "DontCare" if label < 0 else ("Pedestrian", "Cyclist", "Car")[label]
        objects.append(
            KittiObject(
                kind,
                float(inst.get("truncated", 0.0)),
                int(inst.get("occluded", 0)),
                tuple(float(v) for v in inst["bbox"]),
                (h, w, length),
                (x, y, z),
                ry,
            )
        )
    return _frame(
        "mmdet3d/000008",
        folder / "000008.png",
        folder / "000008.bin",
        P2,
        T_rect,
        objects,
        reduced=True,
        notes=["labels and calibration from the mmdet3d info pickle"],
    )
