"""What tracking adds to fusion's frame: the untracked frame and the tracked one, same run.

One simulated frame (``random_scene(seed)``, 12 objects, the default rig) is fused and
estimated as fusion does; the tracked variant adds fusion's tracking step (``Tracker.update``
on the estimate, the TrackStates for the wire, the waste map's update). Frames alternate
between the two, the boxes jittered by 1.5 px and the stamp advanced by 1/15 s per frame, so the
tracker associates as on a live stream. Printed: min / median / p99 ms of both, of the tracking
step alone, and the load average (timings are noisy on a shared 2-core machine).

    python benchmarks/bench_tracking.py [--repeat 200] [--seed 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from wastedepth.services.fusion_objects import objects_from_estimate, track_states

from wastedepth.pipeline import DepthPipeline
from wastedepth.simulate import SimRig, Simulator, random_scene
from wastedepth.track import WasteMap, new_tracker, valid_xyz
from wastedepth.types import Detections


def stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"min {a.min():7.3f}  median {np.median(a):7.3f}  p99 {np.percentile(a, 99):7.3f} ms"


def main(repeat: int, seed: int) -> None:
    sim = Simulator(random_scene(seed, n_objects=12), SimRig.default())
    f = sim.frame(0)
    pipe = DepthPipeline(f.calib)
    boxes = np.array([t.xyxy for t in f.truth], np.float32)
    cls = np.array([t.class_id for t in f.truth], np.int32)
    names = ("plastic", "carton", "glass", "metal")
    tracker = new_tracker(None, f.calib.camera.K)
    wmap = WasteMap()
    rng = np.random.default_rng(0)
    plain, tracked, step = [], [], []
    for k in range(2 * repeat):
        b = boxes + rng.normal(0, 1.5, boxes.shape).astype(np.float32)
        dets = Detections(b, np.full(len(b), 0.8, np.float32), cls, names)
        t0 = time.perf_counter()
        fused = pipe.fuse(f.depth_raw, f.depth_scale, f.scan)
        est = pipe.estimate(fused, dets)
        tracks = None
        t1 = time.perf_counter()
        if k % 2:
            stamp = f.stamp_ns + k * 66_666_667
            tf = tracker.update(stamp, dets.xyxy, dets.class_id, valid_xyz(est))
            tracks = track_states(tf)
            wmap.update(stamp, tf.track_id, cls, tf.xyz_ref, tf.cov_ref, tf.frames_seen)
        t2 = time.perf_counter()
        objects_from_estimate(est, dets, tracks=tracks)
        t3 = time.perf_counter()
        (tracked if k % 2 else plain).append((t3 - t0) * 1e3)
        if k % 2:
            step.append((t2 - t1) * 1e3)
    print(f"frame: {len(boxes)} objects, 640x480, VLP-16 scan; {repeat} frames each")
    print(f"untracked fusion frame  {stats(plain)}")
    print(f"tracked fusion frame    {stats(tracked)}")
    print(f"tracking step alone     {stats(step)}")
    print(f"tracks alive {len(tracker.tracks)}, map entries {len(wmap.entries)}")
    load = " ".join(open("/proc/loadavg").read().split()[:3])
    print(f"load average {load} on {os.cpu_count()} cpus")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=200)
    p.add_argument("--seed", type=int, default=3)
    a = p.parse_args()
    main(a.repeat, a.seed)
