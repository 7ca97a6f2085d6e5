"""The simulated headline of the default method on detector boxes, without the whole eval.

``wastedepth eval`` scores every method, shrink and sensor set; tuning an estimator needs only
one row of it: fused depth, detector boxes at conf 0.25, the 40 % box, objects 0.3-6 m (the
``overall`` part's scenes: the paper's three scenarios, 6 frames each, and the 200 seeded random
scenes seen from 2 viewpoints). Rendering and detection cost ~0.6 s a frame and do not depend
on the estimator, so ``--cache DIR`` keeps each frame's fused depth, boxes and truth (the
records are built as :func:`wastedepth.eval.sim.score_frame` builds them: matched detections,
the ground-truth box for an object no detection matched, which then has no estimate); a rerun
with a changed estimator then takes seconds a method.

Prints median, p95, p99 and std of |error| with scene-bootstrap 95 % intervals, per half of the
random scenes (``even``/``odd`` seeds, to tune on one and check on the other) and overall, and
the worst objects. The ``result`` line (see ``benchlib``): |error| of the first method (default:
the fusion service's), its ratio to the paper's median on the same objects (scored beside it).
``--quick``: two random scenes, no scenarios, in a temporary cache unless ``--cache``.

    .venv/bin/python benchmarks/depth_tail.py --cache /tmp/depth_tail --methods frustum median
    .venv/bin/python benchmarks/depth_tail.py --quick
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from benchlib import add_quick, load, result, run_main
from wastedepth.services.fusion import build_parser as fusion_parser

from wastedepth import simulate
from wastedepth.calib import CameraIntrinsics
from wastedepth.estimate import estimate_methods
from wastedepth.eval.bootstrap import bootstrap_ci
from wastedepth.eval.metrics import PAPER_RANGE_M
from wastedepth.eval.overall import HEADLINE_OP, scene_tasks
from wastedepth.eval.runner import FUSED, fuse_frame
from wastedepth.eval.sim import iou_matrix, load_detector, match, run_detector
from wastedepth.eval.viewpoints import moved
from wastedepth.types import FusedDepth

SCENARIOS = ("paper_exp1", "paper_exp2", "paper_exp3")
BASELINE = "median"  # the paper's, scored beside the methods for the result line
STATS = ("median", "p95", "p99", "std")


def _frames(first_seed: int = 1000, n_random: int = 200, scenarios=SCENARIOS):
    """(scene name, frame index, render) of the overall part's plan, in its order (other seeds
    give scenes the evaluation never saw, to check a change on); ``render()`` gives the
    (SimFrame, LiDAR model), so a cached frame costs nothing."""
    for task in scene_tasks(scenarios, 6, n_random, first_seed, 2):
        if task.scenario is not None:
            sims: list = []  # the scenario's simulator, made on the first render

            def render(i, name=task.scenario, sims=sims):
                if not sims:
                    sims.append(simulate.Simulator(simulate.load_scenario(name)))
                return sims[0].frame(i), sims[0].rig.lidar

            for i in range(task.frames):
                yield task.scenario, i, lambda i=i, r=render: r(i)
            continue
        for k in range(task.frames):

            def render(k=k, seed=task.seed):
                sim = simulate.Simulator(moved(simulate.random_scene(seed), k))
                return sim.frame(k), sim.rig.lidar

            yield f"random_{task.seed}", k, render


def build_cache(cache: Path, first_seed: int = 1000, n_random: int = 200, scenarios=SCENARIOS):
    """Render, fuse and detect every frame once; one ``.npz`` per frame under ``cache``."""
    cache.mkdir(parents=True, exist_ok=True)
    detector, note = load_detector()
    if detector is None:
        raise SystemExit(note)
    for n, (name, i, render) in enumerate(_frames(first_seed, n_random, scenarios)):
        out = cache / f"{n:04d}.npz"
        if out.exists():
            continue
        fr, model = render()
        fused = fuse_frame(FUSED, fr, model)
        dets = run_detector(detector, fr.rgb, HEADLINE_OP)
        truth = list(fr.truth)
        cam = fr.calib.camera
        np.savez_compressed(
            out,
            scene=name,
            frame=i,
            depth_m=fused.depth_m,
            source=fused.source,
            det_xyxy=dets.xyxy.reshape(-1, 4),
            det_score=dets.score,
            gt_xyxy=np.array([t.xyxy for t in truth], float).reshape(-1, 4),
            true_m=np.array([t.depth_m for t in truth], float),
            visible=np.array([t.visible_fraction for t in truth], float),
            cls=np.array([t.class_name for t in truth]),
            K=cam.K,
            dist=cam.dist,
            size=np.array([cam.width, cam.height]),
        )
        if n % 50 == 0:
            print(f"cached {n} frames", flush=True)


def score(cache: Path, methods: tuple[str, ...], gt_boxes: bool = False) -> list[dict]:
    """Records (scene, frame, object, class, true_m, visible, iou, method, est_m, occluded);
    with ``gt_boxes`` every object is read in its ground-truth box (the eval's ``gt`` rows)."""
    recs = []
    for f in sorted(cache.glob("*.npz")):
        z = np.load(f)
        gt = z["gt_xyxy"]
        if not len(gt):
            continue
        dxy, dsc = z["det_xyxy"], z["det_score"]
        idx = match(gt, dxy, dsc) if not gt_boxes else np.arange(len(gt))
        hit = idx >= 0
        if gt_boxes:
            dxy = gt
        boxes = np.where(hit[:, None], dxy[np.clip(idx, 0, None)] if len(dxy) else gt, gt)
        ious = iou_matrix(gt, dxy) if len(dxy) else np.zeros((len(gt), 0))
        w, h = z["size"].tolist()
        cam = CameraIntrinsics(K=z["K"], width=w, height=h, dist=z["dist"])
        fused = FusedDepth(z["depth_m"], z["source"])
        res = estimate_methods(fused, boxes, cam, methods=methods, shrink=0.4)
        for m, r in res.items():
            est = np.where(r.valid & hit, r.depth_m, np.nan)
            for o in range(len(gt)):
                recs.append(
                    {
                        "scene": str(z["scene"]),
                        "frame": int(z["frame"]),
                        "object": o,
                        "class": str(z["cls"][o]),
                        "true_m": float(z["true_m"][o]),
                        "visible": float(z["visible"][o]),
                        "iou": float(ious[o, idx[o]]) if hit[o] else 0.0,
                        "method": m,
                        "est_m": float(est[o]),
                        "occluded": float(r.occluded[o]),
                    }
                )
    return recs


def _stat(e: np.ndarray, s: str) -> float:
    if s == "std":
        return float(np.std(e))
    q = 50.0 if s == "median" else float(s[1:])
    return float(np.percentile(e, q))


def report(recs: list[dict], method: str, worst: int) -> None:
    """The headline statistics of ``method`` per half and overall, and its worst objects."""
    lo, hi = PAPER_RANGE_M
    rows = [
        r
        for r in recs
        if r["method"] == method and lo <= r["true_m"] <= hi and np.isfinite(r["est_m"])
    ]

    def seed_of(r):
        s = r["scene"]
        return int(s.split("_")[1]) if s.startswith("random_") else None

    halves = {
        "even seeds": [r for r in rows if seed_of(r) is not None and seed_of(r) % 2 == 0],
        "odd seeds": [r for r in rows if seed_of(r) is not None and seed_of(r) % 2 == 1],
        "all": rows,
    }
    for label, sel in halves.items():
        e = np.array([abs(r["est_m"] - r["true_m"]) for r in sel])
        g = [r["scene"] for r in sel]
        parts = []
        for s in STATS:
            a, b = bootstrap_ci(e, s, groups=g)
            parts.append(f"{s} {_stat(e, s):.4f} [{a:.4f}, {b:.4f}]")
        print(f"{method:15s} {label:10s} n={len(e):4d}  " + "  ".join(parts))
    bad = sorted(rows, key=lambda r: -abs(r["est_m"] - r["true_m"]))[:worst]
    for r in bad:
        print(
            f"   {r['scene']:12s} {r['frame']} {r['object']:2d} {r['class']:8s} "
            f"true {r['true_m']:.3f} err {r['est_m'] - r['true_m']:+.3f} "
            f"vis {r['visible']:.2f} iou {r['iou']:.2f} occ {r['occluded']:.2f}"
        )


def headline_errors(recs: list[dict], method: str) -> np.ndarray:
    """|error| (m) of ``method`` over the objects in the paper's range that it estimated."""
    lo, hi = PAPER_RANGE_M
    return np.array(
        [
            abs(r["est_m"] - r["true_m"])
            for r in recs
            if r["method"] == method and lo <= r["true_m"] <= hi and np.isfinite(r["est_m"])
        ]
    )


def main() -> int:
    default = fusion_parser().get_default("method")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, help="folder of the rendered frames (required)")
    ap.add_argument(
        "--methods", nargs="+", default=[default], help=f"(default: the service's, {default})"
    )
    ap.add_argument("--worst", type=int, default=12, help="worst objects to list per method")
    ap.add_argument("--first-seed", type=int, default=1000, help="the first random scene")
    ap.add_argument("--random-scenes", type=int, default=200)
    ap.add_argument("--no-scenarios", action="store_true", help="random scenes only")
    ap.add_argument("--gt-boxes", action="store_true", help="ground-truth boxes, not detections")
    add_quick(ap)
    a = ap.parse_args()
    if a.quick:
        a.random_scenes, a.no_scenarios, a.worst = 2, True, 3
        if a.cache is None:
            with tempfile.TemporaryDirectory(prefix="depth-tail-") as tmp:
                return run(a, Path(tmp))
    if a.cache is None:
        ap.error("--cache is required (or --quick)")
    return run(a, a.cache)


def run(a: argparse.Namespace, cache: Path) -> int:
    t0 = time.perf_counter()
    build_cache(cache, a.first_seed, a.random_scenes, () if a.no_scenarios else SCENARIOS)
    t1 = time.perf_counter()
    c0 = time.process_time()
    scored = tuple(dict.fromkeys([*a.methods, BASELINE]))
    recs = score(cache, scored, a.gt_boxes)
    c1 = time.process_time()
    for m in a.methods:
        report(recs, m, a.worst)
    wall = time.perf_counter() - t1
    print(f"cache {t1 - t0:.1f} s; scoring {wall:.1f} s wall, {c1 - c0:.1f} s CPU; {load()}")
    first, base = headline_errors(recs, a.methods[0]), headline_errors(recs, BASELINE)
    result(
        f"depth_error_{a.methods[0]}",
        first,
        "m",
        float(np.median(first) / np.median(base)) if first.size and base.size else float("nan"),
        f"absolute error of {a.methods[0]} / the paper's {BASELINE}, medians, objects "
        f"{PAPER_RANGE_M[0]}-{PAPER_RANGE_M[1]} m, {'ground-truth' if a.gt_boxes else 'detector'} "
        "boxes",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
