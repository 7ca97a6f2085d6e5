"""One frame of fusion + estimation with ``segment3d`` (ground fit per scan) against today's
``frustum`` (no ground fit), in the same run.

The frame is bench_fusion's (a VLP-16 scan of 28,800 points, x2 densification, a 640x480 z16
camera depth image, ten objects); each variant runs it fused (camera + LiDAR) and LiDAR only
(no camera depth: every box read by the 3D path). The variants alternate within each round so
machine load hits them alike. Prints min / median / p99 per variant and /proc/loadavg.

    .venv/bin/python benchmarks/bench_segment.py [--repeat 300]
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fusion import synthetic_frame  # noqa: E402

from wastedepth.fusion import FusionConfig  # noqa: E402
from wastedepth.pipeline import DepthPipeline  # noqa: E402
from wastedepth.sensors import VLP16  # noqa: E402


def _stats(ts: list[float]) -> str:
    a = np.sort(np.asarray(ts)) * 1e3
    return f"min {a[0]:7.3f}  median {np.median(a):7.3f}  p99 {a[int(0.99 * (len(a) - 1))]:7.3f} ms"


def main(repeat: int) -> None:
    calib, scan, depth_raw, scale, boxes = synthetic_frame()
    cfg = FusionConfig(densify_factor=2)
    variants = {
        "frustum (today)": (DepthPipeline(calib, VLP16, replace(cfg, fit_ground=False)), "frustum"),
        "segment3d + ground": (DepthPipeline(calib, VLP16, cfg), "segment3d"),
    }
    with open("/proc/loadavg") as f:
        print(f"load before: {f.read().strip()}")
    print(f"scan {len(scan)} points, {len(boxes)} objects, densify x2, {repeat} rounds")
    for label, depth in (("fused", depth_raw), ("LiDAR only", None)):
        times: dict[str, list[float]] = {k: [] for k in variants}
        for pipe, m in variants.values():
            for _ in range(10):
                pipe.estimate(pipe.fuse(depth, scale, scan), boxes, method=m)
        gc.disable()
        for _ in range(repeat):
            for k, (pipe, m) in variants.items():
                t0 = time.perf_counter()
                pipe.estimate(pipe.fuse(depth, scale, scan), boxes, method=m)
                times[k].append(time.perf_counter() - t0)
        gc.enable()
        print(f"{label}: frame (fuse + estimate)")
        for k, ts in times.items():
            print(f"  {k:<20} {_stats(ts)}")
    with open("/proc/loadavg") as f:
        print(f"load after: {f.read().strip()}   target: median <= 3 ms")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=300)
    main(ap.parse_args().repeat)
