"""Detector speed on one real 640x480 frame: the bundled model against YOLOX-nano, in one run.

Prints min / median / p99 of ``Detector.detect`` (pre-processing + inference + post-processing)
on ``rgbd_open3d_testdata/TUM_color.png``, the bare ``session.run`` on a ready tensor as a
baseline for each model (what the runtime adds on top of onnxruntime), the CPU time a call of
each (all threads: what a spinning onnxruntime burns shows there), and images/s for a batch
of 8 frames through ``detect_batch``. Issue 3's target: bundled model median <= 15 ms on this CPU.
A ``result`` line per model (see ``benchlib``): ``detect()``, its ratio to the bare session.run.
``--quick``: 10 runs, a batch of 2.

    python benchmarks/bench_detect.py [--threads N] [--spinning] [--runs 200] [--data DIR]
        [--bundled MODEL]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np
from benchlib import DATA, add_quick, load, result

from wastedepth.detect import Detector, default_model_path
from wastedepth.detect.preprocess import prepare


def stats_ms(times_s: list[float]) -> str:
    t = np.asarray(times_s) * 1e3
    return f"min {t.min():6.2f}  median {np.median(t):6.2f}  p99 {np.percentile(t, 99):6.2f} ms"


def time_calls(fn, runs: int) -> list[float]:
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def time_interleaved(fns, runs: int) -> tuple[list[list[float]], list[float]]:
    """Seconds per call of each of ``fns``, called in turn, so that a load spike from another
    process hits all of them alike (this machine is shared); and each one's mean CPU seconds a
    call, all of this process's threads (onnxruntime's intra-op threads too)."""
    out: list[list[float]] = [[] for _ in fns]
    cpu = [0.0] * len(fns)
    for _ in range(runs):
        for k, (fn, times) in enumerate(zip(fns, out, strict=True)):
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
            cpu[k] += time.process_time() - c0
    return out, [c / runs for c in cpu]


def bench(
    label: str,
    path: Path,
    rgb: np.ndarray,
    runs: int,
    threads: int | None,
    batch: int,
    spinning: bool = False,
) -> None:
    det = Detector.load(path, intra_op_threads=threads, spinning=spinning)
    det.warmup(5)
    x, _ = prepare(rgb, det.layout.preprocess)
    x = x[None]
    model = det._model  # the bare session, for the baseline
    (full, bare), (cpu_full, cpu_bare) = time_interleaved(
        [lambda: det.detect(rgb), lambda: model.run(x)], runs
    )
    n = len(det.detect(rgb))
    print(
        f"{label}: {det.model_id}  {det.family}  input {det.input_size[0]}x{det.input_size[1]}  "
        f"{det.provider} {det.precision}  ({n} detections)"
    )
    print(f"  detect()      {stats_ms(full)}   CPU {cpu_full * 1e3:6.2f} ms a call")
    print(f"  session.run   {stats_ms(bare)}   CPU {cpu_bare * 1e3:6.2f} ms a call (baseline)")
    print(f"  overhead      median {(np.median(full) - np.median(bare)) * 1e3:.2f} ms pre + post")
    result(
        f"detect_{label.lower().replace('-', '_')}",
        [t * 1e3 for t in full],
        "ms",
        float(np.median(full) / np.median(bare)),
        "detect() / session.run on a ready tensor, medians",
    )
    frames = [rgb] * batch
    reps = max(3, runs // (4 * batch))
    bt = time_calls(lambda: det.detect_batch(frames), reps)
    how = "one session call" if det.batch_size is None else f"fixed batch {det.batch_size}: looped"
    print(
        f"  batch of {batch}    {batch / np.median(bt):7.1f} images/s  ({how}; "
        f"{np.median(bt) * 1e3 / batch:.2f} ms/image; "
        f"single detect() {1 / np.median(full):.1f} images/s)"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="onnxruntime intra-op threads (default: its choice)",
    )
    p.add_argument(
        "--spinning",
        action="store_true",
        help="idle intra-op threads spin between operators (default: they sleep)",
    )
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--bundled", type=Path, help="benchmark this file as the bundled model")
    add_quick(p)
    args = p.parse_args()
    if args.quick:
        args.runs, args.batch = 10, 2
    bgr = cv2.imread(str(args.data / "rgbd_open3d_testdata/TUM_color.png"), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"cannot read {args.data}/rgbd_open3d_testdata/TUM_color.png (set --data)")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    print(
        f"frame {rgb.shape[1]}x{rgb.shape[0]}, {args.runs} runs, "
        f"threads {args.threads or 'default'}{' spinning' if args.spinning else ''}, "
        f"{os.cpu_count()} CPUs, {load()}"
    )
    bundled = args.bundled or default_model_path(must_exist=False)
    if bundled.is_file():
        bench("bundled", bundled, rgb, args.runs, args.threads, args.batch, args.spinning)
    else:
        print(f"bundled: skipped, {bundled} not found (train and export it first)")
    bench(
        "YOLOX-nano",
        args.data / "onnx_yolox_nano/yolox_nano.onnx",
        rgb,
        args.runs,
        args.threads,
        args.batch,
        args.spinning,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
