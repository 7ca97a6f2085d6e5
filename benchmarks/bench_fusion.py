"""One frame of fusion + estimation, timed; and the memory of a long stream of frames.

The frame (issue 2): a VLP-16 scan of 28,800 points (16 rings x 1800 azimuth bins, ray-cast on
a ground plane, a ring of walls, a wall ahead and ten boxes, 3 cm range noise), x2
densification, a 640x480 z16 camera depth image (ray-cast on the same scene, noise growing
with the square of distance), ten objects.

The frame is what the fusion service runs: fusion, then its default method at its default
shrink, both read from the service's own flags (``wastedepth.services.fusion``'s ``--method``
and ``--shrink``), so that a change of default changes what is timed. Beside it, in the same
run, each method alone on the same fused frame (labelled), the paper's four methods in one
call (the number this benchmark printed before the default changed), a lower bound for the
frame's work: one numpy pass over the same bytes (a copy of the depth image and of the scan), and
what tracking adds to the frame (fusion's tracking step: ``Tracker.update`` with a moving pose,
the wire's TrackStates and the waste map's update; the boxes jittered by 1.5 px, the stamp
advanced by 1/15 s a frame; goal <= 1 ms).

Printed: min / median / p99 of each, the ratio frame / copy (the ``result`` lines of
``benchlib``); with ``--frames N`` the RSS and tracemalloc growth over N frames and the peak a
single frame allocates. Timings are noisy on a shared 2-core machine: compare the ratio, and
rerun.

    python benchmarks/bench_fusion.py [--repeat 300] [--frames 10000] [--quick]
"""

from __future__ import annotations

import argparse
import gc
import os
import time
import tracemalloc

import numpy as np
from benchlib import add_quick, load, result
from wastedepth.services.fusion import build_parser as fusion_parser
from wastedepth.services.fusion_objects import track_states

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, CameraIntrinsics
from wastedepth.estimate import METHODS, PAPER_METHODS
from wastedepth.fusion import FusionConfig
from wastedepth.pipeline import DepthPipeline
from wastedepth.sensors import VLP16
from wastedepth.track import WasteMap, new_tracker, valid_xyz
from wastedepth.types import LidarScan

LIDAR_HEIGHT_M = 0.8  # LiDAR above the ground; the camera sits 0.1 m below it


def _slab(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Ray (o + t d) to axis-aligned box distance t, inf where missed. d: (N, 3)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin > 0)
    return np.where(hit, tmin, np.inf)


def _boxes(rng: np.random.Generator, n: int = 10) -> list[tuple[np.ndarray, np.ndarray]]:
    """n waste-sized boxes on the ground in front of the sensors (LiDAR frame)."""
    out = []
    for k in range(n):
        dist = 1.5 + 4.5 * k / (n - 1)
        az = np.radians(-25 + 50 * ((k * 7) % n) / (n - 1))
        c = np.array([dist * np.cos(az), dist * np.sin(az)])
        half = rng.uniform([0.08, 0.08, 0.1], [0.25, 0.25, 0.35])
        lo = np.array([c[0] - half[0], c[1] - half[1], -LIDAR_HEIGHT_M])
        hi = np.array([c[0] + half[0], c[1] + half[1], -LIDAR_HEIGHT_M + 2 * half[2]])
        out.append((lo, hi))
    return out


def _cast(o: np.ndarray, d: np.ndarray, boxes) -> np.ndarray:
    """Distance along unit rays d from o to the scene: ground, walls 8 m ahead and 20 m round."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, (-LIDAR_HEIGHT_M - o[2]) / d[:, 2], np.inf)
        t_ahead = np.where(d[:, 0] > 0, (8.0 - o[0]) / d[:, 0], np.inf)
    p = o[:2] + d[:, :2] * t_ahead[:, None]
    t_ahead = np.where(np.abs(p[:, 1]) < 3.0, t_ahead, np.inf)
    # the surrounding wall: |o + t d|_xy = 20
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - 400.0
    t_ring = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    t = np.minimum(np.minimum(t_ground, t_ahead), t_ring)
    for lo, hi in boxes:
        t = np.minimum(t, _slab(o, d, lo, hi))
    return t


def synthetic_frame(seed: int = 0):
    """(calib, scan, depth_raw z16, depth_scale, boxes (10, 4) xyxy) of one synthetic frame."""
    rng = np.random.default_rng(seed)
    boxes3d = _boxes(rng)
    # LiDAR: 16 rings x 1800 azimuth bins, laser-id order, per-point ring.
    el = np.radians(np.asarray(VLP16.elevations_deg))
    az = np.radians(np.arange(1800) * 0.2 - 180.0)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    r = _cast(np.zeros(3), d, boxes3d) + rng.normal(0, 0.03, len(d))
    xyz = (d * r[:, None]).astype(np.float32)
    ring = np.repeat(np.arange(16), 1800).astype(np.uint16)
    scan = LidarScan(xyz=xyz, ring=ring, intensity=np.full(len(xyz), 50, np.float32))
    # Camera 0.1 m under the LiDAR, looking forward.
    cam = CameraIntrinsics(
        K=[[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]], width=640, height=480
    )
    t_lidar_in_cam = np.array([0.0, -0.1, 0.0])  # LiDAR origin is 0.1 m above: y down
    T = np.eye(4)
    T[:3, :3] = R_OPTICAL_FROM_LIDAR
    T[:3, 3] = t_lidar_in_cam
    calib = Calibration(cam, T)
    v, u = np.mgrid[0:480, 0:640]
    rays_cam = np.stack(
        [(u - 320.0) / 615.0, (v - 240.0) / 615.0, np.ones_like(u, float)], -1
    ).reshape(-1, 3)
    rays_l = rays_cam @ R_OPTICAL_FROM_LIDAR  # camera-frame rays in the LiDAR frame
    norm = np.linalg.norm(rays_l, axis=1)
    origin_l = np.array([0.0, 0.0, -0.1])
    t = _cast(origin_l, rays_l / norm[:, None], boxes3d)
    z = (t / norm).reshape(480, 640)  # camera-frame Z
    z = z + rng.normal(0, 1, z.shape) * 0.0016 * z**2
    z[(z > 10.0) | (rng.random(z.shape) < 0.02)] = 0.0
    depth_raw = np.rint(np.nan_to_num(z, posinf=0.0) * 1000).astype(np.uint16)
    # Image boxes of the 3D boxes (projected corners).
    xyxy = []
    for lo, hi in boxes3d:
        corners = np.array(
            [[x, y, zz] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for zz in (lo[2], hi[2])]
        )
        pc = corners @ T[:3, :3].T + T[:3, 3]
        uv = pc[:, :2] / pc[:, 2:] * 615.0 + [320.0, 240.0]
        xyxy.append([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    return calib, scan, depth_raw, 0.001, np.array(xyxy)


def _stats(ts: list[float]) -> str:
    a = np.sort(np.asarray(ts)) * 1e3
    return f"min {a[0]:7.3f}  median {np.median(a):7.3f}  p99 {a[int(0.99 * (len(a) - 1))]:7.3f} ms"


def _rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def service_default() -> tuple[str, float]:
    """(method, shrink) the fusion service estimates with when given no flags."""
    p = fusion_parser()
    return p.get_default("method"), p.get_default("shrink")


def _tracking(calib, boxes):
    """Fusion's tracking step on a frame's estimate, as a callable: a tracker seeing the frame
    again 1/15 s later, the boxes jittered by 1.5 px, the robot moving 3 cm forward a frame."""
    tracker = new_tracker(None, calib.camera.K, calib.camera.size)
    wmap = WasteMap(frame="world")
    rng = np.random.default_rng(0)
    box = np.asarray(boxes, np.float64).reshape(-1, 4)
    cls = np.zeros(len(box), np.int64)
    k = [0]

    def step(est) -> None:
        k[0] += 1
        T = np.eye(4)
        T[2, 3] = 0.03 * k[0]
        xyz = valid_xyz(est) - [0.0, 0.0, 0.03 * k[0]]  # the objects stay in the world
        b = box + rng.normal(0, 1.5, box.shape)
        tf = tracker.update(k[0] * 66_666_667, b, cls, xyz, T)
        track_states(tf)
        wmap.update(k[0] * 66_666_667, tf.track_id, cls, tf.xyz_ref, tf.cov_ref, tf.frames_seen)

    return step


def main(repeat: int = 300, frames: int = 0, warmup: int = 20) -> None:
    calib, scan, depth_raw, scale, boxes = synthetic_frame()
    pipe = DepthPipeline(calib, VLP16, FusionConfig(densify_factor=2))
    default, shrink = service_default()
    print(
        f"scan {len(scan)} points, depth {depth_raw.shape[1]}x{depth_raw.shape[0]} z16, "
        f"{len(boxes)} objects, densify x2; the service's default: method {default}, "
        f"shrink {shrink}; {repeat} frames, {load()}"
    )

    def frame():
        fused = pipe.fuse(depth_raw, scale, scan)
        return pipe.estimate_methods(fused, boxes, methods=(default,), shrink=shrink)

    def paper(fused):
        return pipe.estimate_methods(fused, boxes, methods=PAPER_METHODS, shrink=shrink)

    for _ in range(warmup):
        frame()
    t_frame, t_lidar, t_fuse, t_paper, t_base, t_track = [], [], [], [], [], []
    track = _tracking(calib, boxes)
    t_method: dict[str, list[float]] = {m: [] for m in METHODS}
    buf_d = np.empty_like(depth_raw)
    buf_s = np.empty_like(scan.xyz)
    gc.disable()
    for _ in range(repeat):
        t0 = time.perf_counter()
        est = frame()[default]
        t1 = time.perf_counter()
        lid, flat = pipe._project(scan)
        t2 = time.perf_counter()
        fused = pipe._fuser.fuse(depth_raw, scale, lid, lidar_flat=flat)
        t3 = time.perf_counter()
        for m, ts in t_method.items():
            s0 = time.perf_counter()
            pipe.estimate_methods(fused, boxes, methods=(m,), shrink=shrink)
            ts.append(time.perf_counter() - s0)
        t4 = time.perf_counter()
        paper(fused)
        t5 = time.perf_counter()
        np.copyto(buf_d, depth_raw)
        np.copyto(buf_s, scan.xyz)
        t6 = time.perf_counter()
        track(est)
        t_track.append(time.perf_counter() - t6)
        t_frame.append(t1 - t0)
        t_lidar.append(t2 - t1)
        t_fuse.append(t3 - t2)
        t_paper.append(t5 - t4)
        t_base.append(t6 - t5)
    gc.enable()
    fused = pipe.fuse(depth_raw, scale, scan)
    res_all = pipe.estimate_methods(fused, boxes, methods=METHODS, shrink=shrink)
    print(
        f"points projected per frame: {len(pipe.lidar_points(scan))}; objects with depth: "
        + ", ".join(f"{m} {int(r.valid.sum())}" for m, r in res_all.items())
        + f" of {len(boxes)}"
    )
    n = len(boxes)
    print(f"frame: fusion + {default} (default)  {_stats(t_frame)}")
    print(f"  LiDAR densify + project        {_stats(t_lidar)}")
    print(f"  fusion                         {_stats(t_fuse)}")
    for m, ts in t_method.items():
        label = f"{m} (default)" if m == default else m
        print(f"  estimation {label:<19} {_stats(ts)}   ({n} objects)")
    print(f"  estimation, paper's 4 at once  {_stats(t_paper)}   ({', '.join(PAPER_METHODS)})")
    print(f"  tracking step (pose, map)      {_stats(t_track)}   ({n} objects)")
    print(f"baseline (copy depth + scan)     {_stats(t_base)}")
    base = float(np.median(t_base))
    ms = lambda ts: [t * 1e3 for t in ts]  # noqa: E731
    result(
        f"fusion_frame_{default}",
        ms(t_frame),
        "ms",
        float(np.median(t_frame)) / base,
        f"fusion + the default method {default} / copy of depth + scan, medians; target 3 ms",
    )
    result(
        "fusion_frame_paper4",
        ms([a + b + c for a, b, c in zip(t_lidar, t_fuse, t_paper, strict=True)]),
        "ms",
        float(np.median(t_lidar) + np.median(t_fuse) + np.median(t_paper)) / base,
        "fusion + the paper's four methods at once / copy, medians (estimation added)",
    )
    result(
        "fusion_tracking_added",
        ms(t_track),
        "ms",
        float(np.median(t_track)) / float(np.median(t_frame)),
        f"tracking step / the untracked frame (fusion + {default}), medians; goal <= 1 ms",
    )
    for m, ts in t_method.items():
        label = "default method " if m == default else "method "
        result(
            f"estimate_{m}",
            ms(ts),
            "ms",
            float(np.median(ts)) / base,
            f"{label}{m} alone, {n} objects / copy, medians",
        )
    print(load())

    if frames:
        for _ in range(200):
            frame()
        gc.collect()
        tracemalloc.start()
        frame()
        tracemalloc.reset_peak()
        s0 = tracemalloc.get_traced_memory()[0]
        frame()
        peak = tracemalloc.get_traced_memory()[1] - s0
        tracemalloc.stop()
        frame_bytes = depth_raw.size * 4
        print(
            f"one frame allocates at peak {peak / 1e6:.2f} MB = {peak / frame_bytes:.2f} float32 "
            f"frame buffers ({frame_bytes / 1e6:.2f} MB each)"
        )
        gc.collect()
        rss0 = _rss_mb()
        tracemalloc.start()
        m0 = tracemalloc.get_traced_memory()[0]
        t0 = time.perf_counter()
        for i in range(frames):
            frame()
            if i == frames // 2:
                rss_mid = _rss_mb()
        gc.collect()
        m1 = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        rss1 = _rss_mb()
        print(
            f"{frames} frames in {time.perf_counter() - t0:.1f} s (tracemalloc on): RSS "
            f"{rss0:.1f} -> {rss_mid:.1f} (half) -> {rss1:.1f} MB; "
            f"traced growth {(m1 - m0) / 1e3:.1f} kB"
        )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=300, help="timed frames (default 300)")
    ap.add_argument(
        "--frames", type=int, default=0, help="also run N frames for the memory check (e.g. 10000)"
    )
    add_quick(ap)
    a = ap.parse_args()
    if a.quick:
        main(repeat=15, frames=min(a.frames, 20), warmup=3)
    else:
        main(a.repeat, a.frames)
