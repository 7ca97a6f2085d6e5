"""The default estimator's cost on every LiDAR the ingest reads: one real scan of each.

Each capture in the shared data is read the way the ingest reads it (a VLP-16 and an HDL-32E
pcap through ``PcapSource``, a VLP-32C ROS 2 bag of VelodyneScan packets and a ringless Luminar
PointCloud2 ROS 1 bag through ``BagSource``; a capture that is not there, or whose optional
library is missing, is skipped with a line). None of them has a camera, so each is seen by
bench_fusion's 640x480 camera (the LiDAR 0.1 m above it, looking along its x axis, or the
cloud's median azimuth where it lies elsewhere: :func:`facing_camera`), its rings read from
the scan's elevations (``lidar_model_from_scan``, densify x2; a cloud whose rings cannot be
inferred is projected as it is), and ten 64x64-pixel boxes centred on projected points spread
across the image. Timed: LiDAR-only fusion + the service's default method per frame; the
baseline, in the same run, is bench_fusion's synthetic frame (camera + VLP-16, ten objects).

    python benchmarks/bench_lidars.py [--repeat 100] [--quick]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from bench_fusion import _stats, service_default, synthetic_frame
from benchlib import DATA, add_quick, load, result

from wastedepth.errors import InputError
from wastedepth.fusion import FusionConfig
from wastedepth.pipeline import DepthPipeline, lidar_model_from_scan
from wastedepth.projection import project_to_pixels
from wastedepth.sensors import VLP16

CAPTURES = (  # (label, path under the shared data, how to read it, model)
    ("VLP-16 pcap", "velodyne_vlp16_packets/velodyne_vlp16.pcap", "pcap", "vlp16"),
    ("HDL-32E pcap", "velodyne_hdl32e_pcap_mrpt/sample_velodyne_hdl32.pcap", "pcap", "hdl32e"),
    ("VLP-32C ROS 2 bag", "velodyne_vlp32c_rosbag2_nebula/1713492677464078412", "bag", "vlp32c"),
    ("ringless PointCloud2 (Luminar)", "lidar_luminar_pointcloud2_ros1/test.bag", "bag", None),
)


def read_scan(path, how: str, model: str | None):
    """The fullest of the first few scans of a capture, read as the ingest reads it."""
    if how == "pcap":
        from wastedepth.sources.velodyne import PcapSource

        src = PcapSource(path, model=model)
    else:
        from wastedepth.sources.bag import BagSource

        src = BagSource(path, lidar_model=model)
    scans = []
    try:
        for ev in src.events():
            if getattr(ev, "kind", None) == "lidar":
                scans.append(ev.scan)
            if len(scans) >= 3:
                break
    finally:
        src.close()
    if not scans:
        raise InputError(f"{path}: no LiDAR scan")
    return max(scans, key=len)


def facing_camera(scan, calib) -> tuple[object, float]:
    """The scan turned about its z axis so that its points face the camera, and the turn
    (degrees): none where a tenth of them already project, else the median azimuth (a
    forward-looking LiDAR whose frame is not x-forward: the Luminar's points lie at 30-150)."""
    flat, _, _ = project_to_pixels(scan.xyz, calib)
    if len(flat) * 10 >= len(scan):
        return scan, 0.0
    az = float(np.median(np.arctan2(scan.xyz[:, 1], scan.xyz[:, 0])))
    c, s = np.cos(-az), np.sin(-az)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], np.float32)
    return replace(scan, xyz=(scan.xyz @ R.T).astype(np.float32)), float(np.degrees(az))


def boxes_on(lidar_depth: np.ndarray, n: int = 10, side: int = 64) -> np.ndarray:
    """``n`` boxes of ``side`` pixels centred on projected points spread across the image:
    the points' n column quantiles, each at the point of that column nearest the middle row."""
    h, w = lidar_depth.shape
    ys, xs = np.nonzero(lidar_depth > 0)
    if len(xs) == 0:
        return np.zeros((0, 4))
    order = np.argsort(xs * h + np.abs(ys - h // 2), kind="stable")
    pick = order[np.linspace(0, len(order) - 1, n).astype(int)]
    c = np.stack([xs[pick], ys[pick]], axis=1).astype(float)
    lo = np.clip(c - side / 2, 0, [w - side, h - side])
    return np.concatenate([lo, lo + side], axis=1)


def timed(frame, repeat: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        frame()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        frame()
        out.append(time.perf_counter() - t0)
    return out


def main(repeat: int = 100, warmup: int = 5) -> None:
    method, shrink = service_default()
    calib, scan0, depth_raw, scale, boxes0 = synthetic_frame()
    pipe0 = DepthPipeline(calib, VLP16, FusionConfig(densify_factor=2))

    def base():
        fused = pipe0.fuse(depth_raw, scale, scan0)
        return pipe0.estimate_methods(fused, boxes0, methods=(method,), shrink=shrink)

    print(f"default method {method}, shrink {shrink}; {repeat} frames each; {load()}")
    t_base = timed(base, repeat, warmup)
    print(f"baseline: bench_fusion's synthetic frame       {_stats(t_base)}")
    for label, rel, how, model in CAPTURES:
        path = DATA / rel
        try:
            scan = read_scan(path, how, model)
        except (ImportError, InputError, OSError) as e:
            print(f"{label}: skipped ({str(e).splitlines()[0]})")
            continue
        scan, yaw = facing_camera(scan, calib)
        try:
            lm = lidar_model_from_scan(scan, name=label)
        except InputError:
            lm = None
        pipe = DepthPipeline(calib, lm, FusionConfig(densify_factor=2))
        boxes = boxes_on(pipe.lidar_depth(scan))

        def frame(pipe=pipe, scan=scan, boxes=boxes):
            fused = pipe.fuse(None, 0.001, scan)
            return pipe.estimate_methods(fused, boxes, methods=(method,), shrink=shrink)

        est = frame()[method]
        ts = timed(frame, repeat, warmup)
        rings = "rings" if scan.ring is not None else "no rings"
        beams = f"{len(lm.elevations_deg)} beams inferred" if lm is not None else "no beams"
        beams += f", turned {yaw:.0f} deg to face the camera" if yaw else ""
        print(
            f"{label}: {len(scan)} points ({rings}, {beams}), {int(est.valid.sum())} of "
            f"{len(boxes)} boxes with a depth  {_stats(ts)}"
        )
        key = label.split()[0].lower().replace("-", "")
        result(
            f"lidar_{key}_{method}",
            [t * 1e3 for t in ts],
            "ms",
            float(np.median(ts) / np.median(t_base)),
            f"{label}: LiDAR-only fusion + {method}, 10 boxes / the synthetic frame, medians",
        )
    print(load())


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=100, help="timed frames per capture")
    add_quick(ap)
    a = ap.parse_args()
    main(repeat=10, warmup=2) if a.quick else main(a.repeat)
