"""Per-frame cost of the estimators: the fusion service's default (read from its ``--method``
flag; frustum, with the occlusion step, when written) against the paper's median and the former
default centre_cluster, on the same fused frames.

Frames: paper_exp3 (9 objects, two occlusions) and a random scene, fused camera + VLP-16 at
640x480 with x2 densification, ground-truth boxes, the service's default shrink (40 %). The
methods are timed in turn within each round so machine load hits them alike; prints min /
median / p99 per method, and a ``result`` line per scene: the default method, its ratio to the
paper's median. ``--quick``: paper_exp3 only, 10 rounds.

    .venv/bin/python benchmarks/bench_estimate.py --rounds 200
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from benchlib import add_quick, load, result
from wastedepth.services.fusion import build_parser as fusion_parser

from wastedepth.estimate import estimate_methods
from wastedepth.eval.runner import FUSED, fuse_frame
from wastedepth.simulate import Simulator, load_scenario, random_scene

BASELINE = "median"  # the paper's


def _frames(quick: bool = False):
    scenes = [load_scenario("paper_exp3")]
    if not quick:
        scenes.append(random_scene(1001, n_objects=10))
    for scene in scenes:
        sim = Simulator(scene)
        fr = sim.frame(0)
        fused = fuse_frame(FUSED, fr, sim.rig.lidar)
        yield scene.name, fused, np.array([t.xyxy for t in fr.truth]), fr.calib.camera


def _stats(ms: list[float]) -> str:
    a = np.array(ms)
    return f"min {a.min():6.3f}  median {np.median(a):6.3f}  p99 {np.percentile(a, 99):6.3f} ms"


def main(rounds: int, quick: bool = False) -> None:
    p = fusion_parser()
    default, shrink = p.get_default("method"), p.get_default("shrink")
    methods = tuple(dict.fromkeys((BASELINE, "centre_cluster", default)))
    print(f"the service's default: {default}, shrink {shrink}; {load()}")
    for name, fused, boxes, cam in _frames(quick):
        times: dict[str, list[float]] = {m: [] for m in methods}
        for _ in range(rounds):
            for m in methods:
                t0 = time.perf_counter()
                estimate_methods(fused, boxes, cam, methods=(m,), shrink=shrink)
                times[m].append((time.perf_counter() - t0) * 1e3)
        print(f"{name}: {len(boxes)} objects, {rounds} rounds")
        for m in methods:
            label = f"{m} (default)" if m == default else m
            print(f"  {label:<25} {_stats(times[m])}")
        result(
            f"estimate_{name}_{default}",
            times[default],
            "ms",
            float(np.median(times[default]) / np.median(times[BASELINE])),
            f"the default method {default} / the paper's {BASELINE}, {len(boxes)} objects, medians",
        )
    print(load())


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=200)
    add_quick(ap)
    a = ap.parse_args()
    main(10 if a.quick else a.rounds, a.quick)
