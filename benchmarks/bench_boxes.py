"""What one detection message costs fusion as its box count grows (issue 24: one message of 50
boxes stalled fusion 13 s, 1000 boxes for minutes).

The per-message path of the fusion service, in-process and without Zenoh, on one fused frame
(a random simulated scene of 10 objects, camera + VLP-16 at 640x480): the payload decoded with
the service's limits, the check before the message takes its frame
(``fusion_state.detections_problem``), the estimate of the kept boxes
(``fusion_objects.estimate_detections``: the ``--max-boxes`` cap, then the default method with
its occlusion step), the ObjectDepths message built and encoded. The fused depth is computed
once: fusion caches it per frame, whatever the box count.

Messages: the scene's 10 ground-truth boxes (the baseline), and those 10 among 990 random boxes
(random scores; 10-200 px, or up to the whole image with ``big``, overlapping), 1000 copies
of one box, and 1000 boxes of the whole image (the most pixels a box can cost). Each message
kind is timed in turn within a round, so machine load hits them alike; prints min / median /
p99 of the wall time, the difference of the medians to the baseline, and the median CPU time
of the process (the wall time on a busy machine is stretched by the load).

    .venv/bin/python benchmarks/bench_boxes.py [--rounds 30] [--max-boxes 100]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from wastedepth.schemas.array import Array
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.limits import DEFAULT_LIMITS
from wastedepth.schemas.messages import DetectionsMsg
from wastedepth.services.fusion_history import FrameEntry
from wastedepth.services.fusion_objects import estimate_detections, objects_message
from wastedepth.services.fusion_state import detections_problem

from wastedepth.eval.runner import FUSED, fuse_frame
from wastedepth.simulate import Simulator, random_scene


def _message(boxes: np.ndarray, scores: np.ndarray, size: tuple[int, int]) -> bytes:
    det = DetectionsMsg(
        robot="r1",
        frame_id="f0",
        seq=0,
        stamp_ns=1,
        detector_id="det",
        model_id="bench@0",
        names=["plastic", "carton", "glass", "metal"],
        image_width=size[0],
        image_height=size[1],
        boxes=Array.from_numpy(boxes.astype(np.float32)),
        scores=Array.from_numpy(scores.astype(np.float32)),
        class_ids=Array.from_numpy(np.zeros(len(boxes), np.int32)),
        inference_ms=0.0,
        received_ns=1,
        published_ns=1,
    )
    return encode(det)


def _random_boxes(rng: np.random.Generator, n: int, W: int, H: int, max_side: float):
    x0, y0 = rng.uniform(0, W - 10, n), rng.uniform(0, H - 10, n)
    w, h = rng.uniform(10, max_side, (2, n))
    return np.stack([x0, y0, np.minimum(x0 + w, W), np.minimum(y0 + h, H)], axis=1)


def _messages(truth: np.ndarray, W: int, H: int) -> dict[str, bytes]:
    rng = np.random.default_rng(24)
    out = {"10 (truth)": _message(truth, np.full(len(truth), 0.9), (W, H))}
    for name, side in (("1000 random", 200.0), ("1000 random big", float(W))):
        b = np.concatenate([truth, _random_boxes(rng, 990, W, H, side)])
        s = np.concatenate([np.full(len(truth), 0.9), rng.uniform(0, 1, 990)])
        out[name] = _message(b, s, (W, H))
    one = np.repeat(truth[:1], 1000, axis=0)
    out["1000 same box"] = _message(one, np.ones(1000), (W, H))
    whole = np.repeat([[0.0, 0.0, W, H]], 1000, axis=0)
    out["1000 whole image"] = _message(whole, np.ones(1000), (W, H))
    return out


def _fusion_cost(payload: bytes, pipe, fused, entry, max_boxes: int) -> int:
    """The fusion service's work for one detection message (see the module docstring)."""
    det = decode(payload, DetectionsMsg, limits=DEFAULT_LIMITS)
    why = detections_problem(
        det.boxes.to_numpy(), det.scores.to_numpy(), det.image_width, det.image_height
    )
    assert why is None, why
    est, dets, ids = estimate_detections(
        pipe, fused, det, max_boxes=max_boxes, method="frustum", shrink=0.4
    )
    msg = objects_message(
        "r1", det, entry, est, dets, camera_depth=True, scan=None, times=(1, 0.0, 0.0),
        now_ns=time.time_ns(), ids=ids,
    )  # fmt: skip
    encode(msg)
    return len(ids)


def _stats(ms: np.ndarray) -> str:
    return f"min {ms.min():7.2f}  median {np.median(ms):7.2f}  p99 {np.percentile(ms, 99):7.2f} ms"


def main(rounds: int, max_boxes: int) -> None:
    from wastedepth.pipeline import DepthPipeline

    scene = random_scene(1001, n_objects=10)
    sim = Simulator(scene)
    fr = sim.frame(0)
    fused = fuse_frame(FUSED, fr, sim.rig.lidar)
    pipe = DepthPipeline(fr.calib, sim.rig.lidar)
    H, W = fused.depth_m.shape
    truth = np.array([t.xyxy for t in fr.truth], float)
    truth[:, [0, 2]] = truth[:, [0, 2]].clip(0, W)
    truth[:, [1, 3]] = truth[:, [1, 3]].clip(0, H)
    entry = FrameEntry("f0", 0, 1, None, 0.001)
    msgs = _messages(truth, W, H)
    times: dict[str, list[float]] = {k: [] for k in msgs}
    cpu: dict[str, list[float]] = {k: [] for k in msgs}
    kept = {k: _fusion_cost(p, pipe, fused, entry, max_boxes) for k, p in msgs.items()}  # warm-up
    for _ in range(rounds):
        for k, p in msgs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            _fusion_cost(p, pipe, fused, entry, max_boxes)
            times[k].append((time.perf_counter() - t0) * 1e3)
            cpu[k].append((time.process_time() - c0) * 1e3)
    base = float(np.median(times["10 (truth)"]))
    base_cpu = float(np.median(cpu["10 (truth)"]))
    print(f"one detection message through fusion, --max-boxes {max_boxes}, {rounds} rounds")
    print(f"  (load average {os.getloadavg()[0]:.1f}; CPU time is less stretched by load)")
    for k, t in times.items():
        a, c = np.array(t), np.median(cpu[k])
        print(
            f"  {k:<17} ({kept[k]:>3} fused) {_stats(a)}   median - baseline "
            f"{np.median(a) - base:+7.2f} ms, CPU {c:6.2f} ms ({c - base_cpu:+7.2f})"
        )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--max-boxes", type=int, default=100)
    args = ap.parse_args()
    main(args.rounds, args.max_boxes)
