"""What recording costs: CPU time of ``RecordingWriter`` per second of a D435i + VLP-16 stream.

One second of stream: 15 camera frames, each published twice as ingest does (``camera/frame``
with the z16 depth, ``camera/rgb`` with raw rgb8), built from the real RealSense frame in
``../shared/data/rgbd_realsense_6dposeannotator``, and 10 LiDAR scans of 28,800 points (the first
28,800 of a real KITTI scan). Each frame gets a little sensor noise (+-2 RGB levels, +-3 mm) so
that no two frames are the same bytes, and its own stamp, as on the wire.

Printed per compression (zstd, lz4, none; and zstd with ``--view``): min / median / p99 of the CPU
seconds spent per second of stream (``time.process_time``, so another process's load does not
count), the MB written per second of stream, and in the same run two baselines: decoding the
same payloads (what any subscriber pays) and writing the same bytes to a file unframed. A
``result`` line (see ``benchlib``): zstd's CPU, its ratio to writing the same bytes plain.
``--quick``: 3 seconds of stream per case.

    python benchmarks/bench_record.py [--repeat 15]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from benchlib import DATA, add_quick, load, result
from wastedepth.schemas import keys
from wastedepth.schemas.array import Array, Image
from wastedepth.schemas.codec import decode_any, encode
from wastedepth.schemas.messages import CameraFrame, LidarScanMsg

from wastedepth.recording.mcap_file import COMPRESSIONS, RecordingWriter

ROBOT = "bench"


def one_second() -> list[tuple[str, bytes]]:
    """(key, payload) of one second of stream, in publication order."""
    d = DATA / "rgbd_realsense_6dposeannotator"
    rgb = cv2.imread(str(d / "rgb.png"))[..., ::-1].copy()
    depth = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.uint16)
    k = DATA / "kitti_object_samples" / "training" / "velodyne" / "000003.bin"
    pts = np.fromfile(k, np.float32).reshape(-1, 4)[:28_800]
    rng = np.random.default_rng(0)
    t0 = time.time_ns()
    out = []
    for i in range(15):
        # Sensor noise, so that no two frames are the same bytes (a compressor would see repeats).
        rgb_i = np.clip(rgb + rng.integers(-2, 3, rgb.shape), 0, 255).astype(np.uint8)
        depth_i = np.where(depth > 0, depth + rng.integers(-3, 4, depth.shape), 0).astype(np.uint16)
        stamp = t0 + i * 66_666_667
        common = dict(robot=ROBOT, frame_id=f"b-{i}", seq=i, stamp_ns=stamp, published_ns=stamp)
        frame = CameraFrame(**common, depth=Image.depth(depth_i))
        out.append((keys.camera_frame(ROBOT), encode(frame)))
        out.append((keys.camera_rgb(ROBOT), encode(CameraFrame(**common, rgb=Image.rgb(rgb_i)))))
        if i % 3 != 2:  # 10 of 15
            scan = LidarScanMsg(
                robot=ROBOT,
                seq=i,
                stamp_ns=stamp + 10_000_000,
                points=Array.from_numpy(np.ascontiguousarray(pts[:, :3])),
                intensity=Array.from_numpy(np.ascontiguousarray(pts[:, 3])),
                published_ns=stamp,
            )
            out.append((keys.lidar_scan(ROBOT), encode(scan)))
    return out


def stats(v: list[float]) -> str:
    a = np.asarray(v)
    return f"min {a.min():.3f}  median {np.median(a):.3f}  p99 {np.percentile(a, 99):.3f}"


def run(repeat: int) -> None:
    second = one_second()
    mb = sum(len(p) for _, p in second) / 1e6
    print(f"one second of stream: {len(second)} messages, {mb:.1f} MB of payload; {load()}")
    cpu_of: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        cases = [(c, False) for c in COMPRESSIONS] + [("zstd", True)]
        for compression, view in cases:
            cpu, size = [], 0
            with open(path, "wb") as f:
                w = RecordingWriter(f, robot=ROBOT, view=view, compression=compression)
                for r in range(repeat):
                    c0 = time.process_time()
                    for j, (key, payload) in enumerate(second):
                        w.write(key, payload, r * 10**9 + j)
                    cpu.append(time.process_time() - c0)
                w.finish()
            size = path.stat().st_size / 1e6 / repeat
            name = compression + (" + view" if view else "")
            cpu_of[name] = cpu
            print(f"{name:<12} CPU s per s of stream: {stats(cpu)}   {size:.1f} MB/s written")
        dec = []
        for _ in range(repeat):
            c0 = time.process_time()
            for _, payload in second:
                decode_any(payload)
            dec.append(time.process_time() - c0)
        print(f"{'baseline':<12} decoding the same payloads:   {stats(dec)}")
        raw = []
        with open(path, "wb") as f:
            for _ in range(repeat):
                c0 = time.process_time()
                for _, payload in second:
                    f.write(payload)
                f.flush()
                os.fsync(f.fileno())
                raw.append(time.process_time() - c0)
        print(f"{'baseline':<12} writing the same bytes plain: {stats(raw)}")
    result(
        "record_zstd",
        cpu_of["zstd"],
        "cpu_s/s",
        float(np.median(cpu_of["zstd"]) / np.median(raw)),
        "CPU s per s of stream recording zstd / writing the same bytes plain, medians",
    )
    print(load())


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=15, help="seconds of stream to write per case")
    add_quick(p)
    a = p.parse_args()
    run(3 if a.quick else a.repeat)
