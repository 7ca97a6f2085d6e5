"""Real-data evaluation on the KITTI object samples: LiDAR-only depth of labelled objects.

KITTI has no depth camera, so this measures the LiDAR half of the pipeline on real clutter:
the projected (and densified) Velodyne depth inside each labelled 2D box, with every estimator
and box shrink, on the full 64-beam scan and on the same scan thinned to 16 beams (every 4th
ring) to mimic the paper's VLP-16.

Ground truth (defined here, used on every KITTI table): the **median camera-frame Z of the
full 64-beam LiDAR points inside the object's labelled 3D box**, excluding the lowest 15 cm
of the box (road points under wheels and feet). This is the depth of the object's visible
surface as a LiDAR sees it, the same quantity the simulator's ground truth measures (median Z
of the visible surface), and unlike the label's box-centre ``z`` it does not sit half a car
length behind the surface. Objects with fewer than :data:`MIN_GT_POINTS` points inside their
box have no trustworthy ground truth and are skipped (listed in the results).

Ring ids: KITTI ``.bin`` files have no ring field. The points are stored laser by laser, each
laser's sweep with increasing azimuth, so a new ring starts wherever the azimuth jumps back
(:func:`infer_rings`). Each ring's elevation is the median elevation of its points, which gives
the :class:`~wastedepth.sensors.LidarModel` the densifier needs for that very scan.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wastedepth.calib import Calibration, CameraIntrinsics
from wastedepth.sensors import LidarModel
from wastedepth.types import Detections, LidarScan

KITTI_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram")
EVAL_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Cyclist")
MIN_GT_POINTS = 8
GROUND_MARGIN_M = 0.15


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
    from wastedepth.calib_io import parse_kitti_calib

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


def infer_rings(xyz: np.ndarray, *, min_jump_deg: float = 20.0) -> np.ndarray:
    """(N,) ring ids of a KITTI scan from the order of its points, 0 = top laser.

    A laser's points come in order of increasing azimuth; a new laser starts where the
    azimuth drops by more than ``min_jump_deg``. Segments are then renumbered by their median
    elevation, top to bottom, so ring 0 is the highest beam in every file.
    """
    xyz = np.asarray(xyz, float)
    if len(xyz) == 0:
        return np.zeros(0, np.uint16)
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    start = np.zeros(len(xyz), np.int64)
    start[1:] = np.diff(az) < -min_jump_deg
    seg = np.cumsum(start)
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    med = np.array([np.median(el[seg == s]) for s in range(seg.max() + 1)])
    rank = np.empty_like(seg[: len(med)])
    rank[np.argsort(-med, kind="stable")] = np.arange(len(med))
    return rank[seg].astype(np.uint16)


def lidar_model_from_scan(scan: LidarScan, name: str) -> LidarModel:
    """A LidarModel whose ring ``r`` has the median elevation of the scan's ring-``r`` points."""
    xyz = scan.xyz.astype(np.float64)
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    n = int(scan.ring.max()) + 1 if len(scan) else 1
    elev = []
    steps = []
    for r in range(n):
        sel = scan.ring == r
        elev.append(float(np.median(el[sel])) if sel.any() else math.nan)
        d = np.diff(az[sel])
        d = d[(d > 0) & (d < 1.0)]
        if d.size:
            steps.append(float(np.median(d)))
    elev = np.array(elev)
    if np.isnan(elev).any():  # an empty ring: interpolate its elevation from the neighbours
        idx = np.arange(n)
        ok = ~np.isnan(elev)
        elev[~ok] = np.interp(idx[~ok], idx[ok], elev[ok])
    step = float(np.median(steps)) if steps else 0.17
    return LidarModel(
        name=name,
        elevations_deg=tuple(elev.tolist()),
        azimuth_step_deg=step,
        min_range_m=1.0,
        max_range_m=120.0,
        range_noise_m=0.02,
    )


def thin_rings(scan: LidarScan, every: int = 4) -> LidarScan:
    """Keep rings 0, every, 2*every, ... renumbered 0, 1, 2, ... (64 beams -> 16 for every=4)."""
    keep = scan.ring % every == 0
    out = scan.select(keep)
    return LidarScan(
        out.xyz, out.intensity, (out.ring // every).astype(np.uint16), out.time_s, out.stamp_ns
    )


def _scan_from_bin(path: Path) -> LidarScan:
    try:
        from wastedepth.io import read_kitti_bin

        raw = read_kitti_bin(path)
        xyz, inten = raw.xyz, raw.intensity
    except ImportError:  # io.py not there yet: the format is four float32 per point
        a = np.fromfile(path, np.float32).reshape(-1, 4)
        xyz, inten = a[:, :3], a[:, 3]
    return LidarScan(xyz, inten, infer_rings(xyz))


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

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
        from wastedepth.calib_io import load_calibration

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


def points_in_box(
    xyz_rect: np.ndarray, obj: KittiObject, *, ground_margin_m: float = GROUND_MARGIN_M
) -> np.ndarray:
    """(N,) bool: which rectified-camera points lie inside the object's 3D box.

    The box frame: origin at the bottom centre, x along the length (yaw ``rotation_y`` about
    the camera y axis), y down (the box spans y in [-h, 0]), z across the width. The lowest
    ``ground_margin_m`` of the box is left out so road points do not count as the object.
    """
    h, w, length = obj.hwl_m
    c, s = math.cos(obj.rotation_y), math.sin(obj.rotation_y)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # object -> camera rotation
    local = (np.asarray(xyz_rect, float) - np.asarray(obj.loc_m)) @ R  # = R^T (p - loc)
    return (
        (np.abs(local[:, 0]) <= length / 2)
        & (np.abs(local[:, 2]) <= w / 2)
        & (local[:, 1] >= -h)
        & (local[:, 1] <= -ground_margin_m)
    )


def _transform(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    return xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class GroundTruth:
    """The ground truth of one labelled object: depth (m) and how many points support it."""

    index: int
    obj: KittiObject
    depth_m: float
    n_points: int


def ground_truth(frame: KittiFrame) -> tuple[list[GroundTruth], list[str]]:
    """Ground truth of every evaluable object of ``frame`` (see the module docstring)."""
    xyz = frame.scan.xyz
    rect = _transform(frame.T_rect_lidar, xyz)
    zcam = _transform(frame.calib.T_cam_lidar, xyz)[:, 2]
    out, skipped = [], []
    for i, obj in enumerate(frame.objects):
        if obj.kind not in EVAL_CLASSES:
            continue
        inside = points_in_box(rect, obj)
        n = int(inside.sum())
        if n < MIN_GT_POINTS:
            skipped.append(
                f"{frame.name} #{i} {obj.kind} at z={obj.loc_m[2]:.1f} m: "
                f"{n} LiDAR points in its box"
            )
            continue
        out.append(GroundTruth(i, obj, float(np.median(zcam[inside])), n))
    return out, skipped


def detections_of(gts: list[GroundTruth], width: int, height: int) -> Detections:
    """The labelled 2D boxes of ``gts`` as Detections (score 1), clipped to the image."""
    names = EVAL_CLASSES
    if not gts:
        return Detections.empty(names)
    xyxy = np.array([g.obj.xyxy for g in gts], np.float32)
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, width)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, height)
    return Detections(
        xyxy, np.ones(len(gts), np.float32), np.array([names.index(g.obj.kind) for g in gts]), names
    )


SHRINKS = tuple(round(0.1 * i, 1) for i in range(10))


def evaluate(
    frames: list[KittiFrame],
    *,
    methods: tuple[str, ...],
    shrinks: tuple[float, ...] = SHRINKS,
    beams: tuple[int, ...] = (64, 16),
    densify: tuple[int, ...] = (1, 2),
    progress: bool = True,
) -> tuple[list[dict], list[str]]:
    """Every method x shrink on every labelled object, LiDAR only, per beam count and densify.

    Returns (records, skipped): one record per (object, beams, densify, method, shrink) with the
    estimate ``est_m`` (NaN = no depth) and the ground truth ``true_m``; and a note per object
    left out for lack of ground truth.
    """
    from wastedepth.eval.progress import Progress
    from wastedepth.eval.runner import Modality, estimate_sweep, fuse

    records: list[dict] = []
    skipped: list[str] = []
    with Progress(len(frames) * len(beams) * len(densify), "KITTI frames", enabled=progress) as bar:
        for fr in frames:
            gts, sk = ground_truth(fr)
            skipped += sk
            dets = detections_of(gts, fr.calib.camera.width, fr.calib.camera.height)
            for nb in beams:
                every = max(1, round(64 / nb))
                scan = fr.scan if every == 1 else thin_rings(fr.scan, every)
                model = (
                    fr.lidar_model
                    if every == 1
                    else lidar_model_from_scan(scan, f"HDL-64E/{every}")
                )
                for f in densify:
                    bar.update()
                    if not gts:
                        continue
                    fused = fuse(
                        Modality("lidar", camera=False, densify=f),
                        fr.calib,
                        scan=scan,
                        lidar_model=model,
                    )
                    sweep = estimate_sweep(
                        fused, fr.calib, dets.xyxy, methods=methods, shrinks=shrinks
                    )
                    for (m, s), est in sweep.items():
                        for g, e in zip(gts, est, strict=True):
                            x1, y1, x2, y2 = g.obj.xyxy
                            records.append(
                                {
                                    "dataset": "kitti",
                                    "frame": fr.name,
                                    "object": g.index,
                                    "class": g.obj.kind,
                                    "occluded": g.obj.occluded,
                                    "truncated": g.obj.truncated,
                                    "box_h_px": round(y2 - y1, 1),
                                    "box_w_px": round(x2 - x1, 1),
                                    "label_z_m": g.obj.loc_m[2],
                                    "true_m": g.depth_m,
                                    "n_gt_points": g.n_points,
                                    "beams": nb,
                                    "densify": f,
                                    "method": m,
                                    "shrink": s,
                                    "est_m": float(e),
                                }
                            )
    return records, skipped
