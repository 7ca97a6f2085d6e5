"""Shared builders for tests: cameras, calibrations, and ray-cast synthetic LiDAR scans.

Everything is deterministic given its arguments (seeded ``numpy`` generators), so tests can
build the same scene twice and compare.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, CameraIntrinsics, rpy_xyz_to_T
from wastedepth.sensors import LidarModel
from wastedepth.types import LidarScan


def make_camera(
    width: int = 640,
    height: int = 480,
    fx: float = 615.0,
    fy: float | None = None,
    cx: float | None = None,
    cy: float | None = None,
    dist=(),
) -> CameraIntrinsics:
    """A pinhole camera (RealSense-D435-like colour stream by default)."""
    fy = fx if fy is None else fy
    cx = (width - 1) / 2 if cx is None else cx
    cy = (height - 1) / 2 if cy is None else cy
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return CameraIntrinsics(K=K, width=width, height=height, dist=np.asarray(dist, float))


def lidar_to_camera(rpy_deg=(0.0, 0.0, 0.0), xyz=(0.0, -0.1, -0.05)) -> np.ndarray:
    """(4, 4) T_cam_lidar for a LiDAR looking the camera's way, perturbed by a small rotation
    (roll, pitch, yaw in degrees about the LiDAR axes), with the LiDAR at ``xyz`` in the camera
    frame."""
    T_rot = rpy_xyz_to_T(*np.radians(rpy_deg), (0.0, 0.0, 0.0))
    T = np.eye(4)
    T[:3, :3] = R_OPTICAL_FROM_LIDAR @ T_rot[:3, :3]
    T[:3, 3] = xyz
    return T


def make_calibration(camera: CameraIntrinsics | None = None, **kw) -> Calibration:
    """A calibration of ``camera`` (default :func:`make_camera`) and :func:`lidar_to_camera`."""
    return Calibration(camera=camera or make_camera(), T_cam_lidar=lidar_to_camera(**kw))


def random_calibration(rng: np.random.Generator, *, distortion: bool = False) -> Calibration:
    """A plausible random camera + extrinsics (focal 300-1200 px, principal point near centre)."""
    w = int(rng.integers(160, 1281))
    h = int(rng.integers(120, 961))
    f = float(rng.uniform(300, 1200))
    cam = make_camera(
        w,
        h,
        f,
        f * float(rng.uniform(0.95, 1.05)),
        w / 2 + float(rng.uniform(-0.1, 0.1)) * w,
        h / 2 + float(rng.uniform(-0.1, 0.1)) * h,
        dist=rng.uniform(-0.05, 0.05, 5) if distortion else (),
    )
    T = lidar_to_camera(rpy_deg=rng.uniform(-10, 10, 3), xyz=rng.uniform(-0.3, 0.3, 3))
    return Calibration(cam, T)


def small_lidar(
    n_rings: int = 16, fov_deg=(-15.0, 15.0), azimuth_step_deg: float = 0.4
) -> LidarModel:
    """A LiDAR with ``n_rings`` evenly spaced beams, ring ids interleaved (laser-id-like)."""
    el = np.linspace(fov_deg[0], fov_deg[1], n_rings)
    order = np.argsort(np.arange(n_rings) % 2, kind="stable")  # even ids low half: interleaved
    table = np.empty(n_rings)
    table[order] = el
    return LidarModel(
        name=f"test-{n_rings}",
        elevations_deg=tuple(float(e) for e in table),
        azimuth_step_deg=azimuth_step_deg,
        min_range_m=0.3,
        max_range_m=120.0,
    )


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the LiDAR frame: min and max corners, metres."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


@dataclass(frozen=True)
class Scene:
    """Ground plane ``z = -sensor_height_m`` (if not None), optional wall plane ``x = wall_x_m``
    (in front or behind), axis-aligned boxes, and an optional cylinder round the sensor (every
    ray then returns: a full 28,800-point VLP-16 scan)."""

    sensor_height_m: float | None = 1.0
    wall_x_m: float | None = None
    boxes: tuple[Box, ...] = ()
    cylinder_radius_m: float | None = None  # a vertical cylinder round the sensor (a "room")


def ray_cast(dirs: np.ndarray, scene: Scene) -> np.ndarray:
    """Range (N,) along unit directions ``dirs`` (N, 3) from the origin (inf = no hit)."""
    t = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        if scene.sensor_height_m is not None:
            tg = -scene.sensor_height_m / dirs[:, 2]
            t = np.where((tg > 0) & (tg < t), tg, t)
        if scene.wall_x_m is not None:
            tw = scene.wall_x_m / dirs[:, 0]
            t = np.where((tw > 0) & (tw < t), tw, t)
        if scene.cylinder_radius_m is not None:
            tc = scene.cylinder_radius_m / np.hypot(dirs[:, 0], dirs[:, 1])
            t = np.minimum(t, tc)
        for b in scene.boxes:
            lo, hi = np.asarray(b.lo), np.asarray(b.hi)
            t1, t2 = lo / dirs, hi / dirs
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tmax >= tmin) & (tmin > 0)
            t = np.where(hit & (tmin < t), tmin, t)
    return t


def synthetic_scan(
    model: LidarModel,
    scene: Scene = Scene(),
    *,
    noise_m: float = 0.0,
    seed: int = 0,
    azimuth_offset_deg: float = 0.1,
    with_ring: bool = True,
) -> LidarScan:
    """A ray-cast revolution of ``model`` in ``scene``: one firing per ring and azimuth step."""
    rng = np.random.default_rng(seed)
    el = np.radians(np.asarray(model.elevations_deg))
    az = np.radians(
        -180.0 + azimuth_offset_deg + model.azimuth_step_deg * np.arange(model.n_azimuth)
    )
    ring = np.repeat(np.arange(model.n_rings), len(az))
    E, A = el[ring], np.tile(az, model.n_rings)
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=1)
    r = ray_cast(dirs, scene)
    r = r + rng.normal(0.0, noise_m, len(r)) if noise_m else r
    hit = np.isfinite(r) & (r >= model.min_range_m) & (r <= model.max_range_m)
    xyz = dirs[hit] * r[hit, None]
    return LidarScan(
        xyz=xyz.astype(np.float32),
        intensity=np.full(int(hit.sum()), 10.0, np.float32),
        ring=ring[hit].astype(np.uint16) if with_ring else None,
        time_s=(np.tile(np.arange(len(az)), model.n_rings)[hit] / len(az) / model.rate_hz).astype(
            np.float32
        ),
    )


def vlp16_like_points(n: int = 28_800, seed: int = 0) -> np.ndarray:
    """(n, 3) float32 points on VLP-16 beams at random azimuths and ranges 1-30 m (benchmarks)."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.radians(rng.choice(np.arange(-15, 16, 2), n))
    r = rng.uniform(1, 30, n)
    return np.stack(
        [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], 1
    ).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Camera depth of the same ray-cast scenes (fusion, estimation and pipeline tests)


def shifted_scene(scene: Scene, origin) -> Scene:
    """``scene`` as seen from ``origin`` (LiDAR frame, metres): everything moved by ``-origin``."""
    o = np.asarray(origin, float)
    return Scene(
        sensor_height_m=None if scene.sensor_height_m is None else scene.sensor_height_m + o[2],
        wall_x_m=None if scene.wall_x_m is None else scene.wall_x_m - o[0],
        boxes=tuple(
            Box(tuple(np.subtract(b.lo, o)), tuple(np.subtract(b.hi, o))) for b in scene.boxes
        ),
    )


def render_depth_m(calib: Calibration, scene: Scene, *, max_m: float = 10.0) -> np.ndarray:
    """(H, W) float32 camera-frame Z of ``scene`` for every pixel of ``calib.camera`` (0 = none).

    Pixel centres at integer coordinates (OpenCV), no distortion; beyond ``max_m`` -> 0.
    """
    cam = calib.camera
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    K = cam.K
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    rays_cam = np.stack([x, y, np.ones_like(x)], -1).reshape(-1, 3)
    T = calib.T_lidar_cam
    rays = rays_cam @ T[:3, :3].T
    norm = np.linalg.norm(rays, axis=1)
    t = ray_cast(rays / norm[:, None], shifted_scene(scene, T[:3, 3]))
    z = (t / norm).reshape(cam.height, cam.width)
    return np.where(np.isfinite(z) & (z <= max_m), z, 0.0).astype(np.float32)


def box_xyxy(calib: Calibration, box: Box) -> np.ndarray:
    """(4,) image box (x1, y1, x2, y2) around the projected corners of a LiDAR-frame box."""
    c = np.array(
        [
            [x, y, z]
            for x in (box.lo[0], box.hi[0])
            for y in (box.lo[1], box.hi[1])
            for z in (box.lo[2], box.hi[2])
        ]
    )
    T = calib.T_cam_lidar
    p = c @ T[:3, :3].T + T[:3, 3]
    uv = (p @ calib.camera.K.T)[:, :2] / p[:, 2:]
    return np.array(
        [uv[:, 0].min() + 0.5, uv[:, 1].min() + 0.5, uv[:, 0].max() + 0.5, uv[:, 1].max() + 0.5]
    )


def detections_message(
    frame_id: str,
    stamp_ns: int,
    boxes=(),
    *,
    robot: str = "r1",
    seq: int = 0,
    detector_id: str = "det",
    class_ids=None,
    names=("plastic", "carton", "glass", "metal"),
    size=(640, 480),
):
    """A wire ``Detections`` of ``boxes`` (N, 4) xyxy pixels on frame ``frame_id``, score 1."""
    from wastedepth.schemas.array import Array
    from wastedepth.schemas.messages import DetectionsMsg

    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    c = np.zeros(len(b), np.int32) if class_ids is None else np.asarray(class_ids, np.int32)
    return DetectionsMsg(
        robot=robot,
        frame_id=frame_id,
        seq=seq,
        stamp_ns=stamp_ns,
        detector_id=detector_id,
        model_id="test@0",
        names=list(names),
        image_width=size[0],
        image_height=size[1],
        boxes=Array.from_numpy(b),
        scores=Array.from_numpy(np.ones(len(b), np.float32)),
        class_ids=Array.from_numpy(c),
        inference_ms=0.0,
        received_ns=stamp_ns,
        published_ns=0,
    )
