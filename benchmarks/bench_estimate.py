"""Per-frame cost of the estimators: the default (frustum, with the occlusion step) against the
paper's median and the former default centre_cluster, on the same fused frames.

Frames: paper_exp3 (9 objects, two occlusions) and a random scene, fused camera + VLP-16 at
640x480 with x2 densification, ground-truth boxes, 40 % shrink. The methods are timed in turn
within each round so machine load hits them alike; prints min / median / p99 per method.

    .venv/bin/python benchmarks/bench_estimate.py --rounds 200
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from wastedepth.estimate import estimate_methods
from wastedepth.eval.runner import FUSED, fuse_frame
from wastedepth.simulate import Simulator, load_scenario, random_scene

METHODS = ("median", "centre_cluster", "frustum")


def _frames():
    for scene in (load_scenario("paper_exp3"), random_scene(1001, n_objects=10)):
        sim = Simulator(scene)
        fr = sim.frame(0)
        fused = fuse_frame(FUSED, fr, sim.rig.lidar)
        yield scene.name, fused, np.array([t.xyxy for t in fr.truth]), fr.calib.camera


def _stats(ms: list[float]) -> str:
    a = np.array(ms)
    return f"min {a.min():6.3f}  median {np.median(a):6.3f}  p99 {np.percentile(a, 99):6.3f} ms"


def main(rounds: int) -> None:
    for name, fused, boxes, cam in _frames():
        times: dict[str, list[float]] = {m: [] for m in METHODS}
        for _ in range(rounds):
            for m in METHODS:
                t0 = time.perf_counter()
                estimate_methods(fused, boxes, cam, methods=(m,))
                times[m].append((time.perf_counter() - t0) * 1e3)
        print(f"{name}: {len(boxes)} objects, {rounds} rounds")
        for m in METHODS:
            print(f"  {m:<15} {_stats(times[m])}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=200)
    main(ap.parse_args().rounds)
