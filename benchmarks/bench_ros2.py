"""Benchmark of the rmw_zenoh path (``--ros2`` in, ``--ros2-out`` out). Prints numbers; asserts
nothing.

1. Decode: a 640x480 rgb8 ``sensor_msgs/Image`` from CDR to the (480, 640, 3) array ingest
   publishes (rosbags ``deserialize_cdr`` + ``rosmsg.to_rgb``), and a 28,800-point PointCloud2
   (x, y, z, intensity, ring, time) to a LidarScan; baseline in the same run: the project's own
   CameraFrame of the same image from msgpack (``codec.decode`` + ``to_numpy``).
2. One hop, interleaved in the same run through one router in this process: the Image as an
   rmw_zenoh publisher sends it (CDR, attachment) and the ``--ros2`` source receives it
   (attachment check, CDR, array) against the project's own key and CameraFrame (msgpack,
   validation, array); the PointCloud2 likewise against the project's LidarScan. Latency from
   the send to the array, and CPU (this process, both ends) per message.
3. Out: one ObjectDepths of 10 objects to Detection3DArray + Detection2DArray + MarkerArray CDR
   (what ``--ros2-out`` adds per frame), against msgpack-encoding the ObjectDepths itself.
4. The round the issue's goal names (<= 1.3x the native hop), interleaved in the same run: the
   robot side sends a 640x480 Image and a 28,800-point PointCloud2 on rmw_zenoh keys; the other
   side turns both into arrays and, once it has both, answers with a Detection3DArray (10
   objects, built from an ObjectDepths as ``--ros2-out`` does) on an rmw_zenoh key, which the
   robot side deserializes. Baseline: the same round on the project's own keys (CameraFrame +
   LidarScan in, ObjectDepths out, msgpack). Latency from the first send to the answer decoded,
   CPU (process time, both ends, zenoh's threads and the router included) per round; the ratios
   of the medians are printed.

    python benchmarks/bench_ros2.py            # 300 messages per variant
    python benchmarks/bench_ros2.py --n 1000
    python benchmarks/bench_ros2.py --round-only     # only the goal's round (4.)
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from dataclasses import replace

import numpy as np
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.convert import msg_to_scan, scan_to_msg
from wastedepth.schemas.messages import (
    CameraFrame,
    Latencies,
    LidarScanMsg,
    ObjectDepth,
    ObjectDepthsMsg,
)

from wastedepth.ros2 import types as rt
from wastedepth.ros2 import vision, wire
from wastedepth.sources import rosmsg
from wastedepth.transport import Rejects, Transport, make_config, open_router, rmw
from wastedepth.types import LidarScan as ScanArrays


def stats(name: str, v, unit: str = "ms") -> str:
    v = np.asarray(v, float)
    return (f"{name}: n={v.size} min {v.min():.3f} median {np.median(v):.3f} "
            f"p99 {np.percentile(v, 99):.3f} {unit}")  # fmt: skip


def timed(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter_ns()
        fn()
        out.append((time.perf_counter_ns() - t) / 1e6)
    return out


def image_msg(store, rgb: np.ndarray, stamp_ns: int):
    T, H = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    sec, nsec = divmod(stamp_ns, 10**9)
    return store.types[rt.IMAGE](
        header=H(stamp=T(sec=sec, nanosec=nsec), frame_id="camera_color_optical_frame"),
        height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", is_bigendian=0,
        step=rgb.shape[1] * 3, data=rgb.reshape(-1),
    )  # fmt: skip


def cloud_msg(store, scan: ScanArrays, stamp_ns: int):
    T, H = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    PF = store.types["sensor_msgs/msg/PointField"]
    n = len(scan)
    rec = np.zeros(n, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                       ("ring", "<u2"), ("time", "<f4")])  # fmt: skip
    rec["x"], rec["y"], rec["z"] = scan.xyz.T
    rec["intensity"], rec["ring"], rec["time"] = scan.intensity, scan.ring, scan.time_s
    fields = [PF(name=nm, offset=rec.dtype.fields[nm][1], datatype=7 if nm != "ring" else 4,
                 count=1) for nm in rec.dtype.names]  # fmt: skip
    sec, nsec = divmod(stamp_ns, 10**9)
    return store.types[rt.POINTCLOUD2](
        header=H(stamp=T(sec=sec, nanosec=nsec), frame_id="velodyne"), height=1, width=n,
        fields=fields, is_bigendian=False, point_step=rec.dtype.itemsize,
        row_step=rec.dtype.itemsize * n, data=rec.view(np.uint8).reshape(-1), is_dense=True,
    )  # fmt: skip


def objects_msg(n: int = 10) -> ObjectDepthsMsg:
    objs = [ObjectDepth(id=i, class_id=0, class_name="plastic", score=0.8,
                        box=(10.0 * i, 20.0, 10.0 * i + 40, 80.0), depth_m=1.0 + i,
                        xyz_m=(0.1, 0.2, 1.0 + i), method="frustum", n_points=50, spread_m=0.01,
                        frac_camera=0.5, frac_lidar=0.5) for i in range(n)]  # fmt: skip
    return ObjectDepthsMsg(robot="bench", frame_id="f", seq=1, stamp_ns=time.time_ns(),
                        detector_id="d", model_id="m", method="frustum", shrink=0.4, objects=objs,
                        camera_depth=True, lidar=True,
                        latency=Latencies(**{k: 0.0 for k in Latencies.model_fields}),
                        published_ns=time.time_ns())  # fmt: skip


def decode_benchmark(store, rgb, scan, n: int) -> None:
    cdr = bytes(store.serialize_cdr(image_msg(store, rgb, time.time_ns()), rt.IMAGE))
    own = encode(CameraFrame(robot="bench", frame_id="f", seq=0, stamp_ns=1, rgb=Image.rgb(rgb),
                             published_ns=1))  # fmt: skip
    print(
        stats(
            "Image 640x480 rgb8, CDR -> array (rosbags + rosmsg)",
            timed(lambda: rosmsg.to_rgb(store.deserialize_cdr(cdr, rt.IMAGE)), n),
        )
    )
    print(stats("  baseline: CameraFrame msgpack -> array (project's own)",
                timed(lambda: decode(own, CameraFrame).rgb.to_numpy(), n)))  # fmt: skip
    pc = bytes(store.serialize_cdr(cloud_msg(store, scan, 1), rt.POINTCLOUD2))
    own_scan = encode(scan_to_msg("bench", 0, scan, 1))
    print(
        stats(
            f"PointCloud2 {len(scan)} points, CDR -> LidarScan",
            timed(lambda: rosmsg.pointcloud2_to_scan(store.deserialize_cdr(pc, rt.POINTCLOUD2)), n),
        )
    )
    print(stats("  baseline: LidarScan msgpack -> arrays (project's own)",
                timed(lambda: decode(own_scan, LidarScanMsg), n)))  # fmt: skip


def hop_benchmark(endpoint: str, store, rgb, scan, n: int) -> None:
    conf = lambda: make_config(mode="peer", connect=[endpoint], multicast_scouting=False)  # noqa: E731
    tx, rx = Transport.open(conf()), Transport.open(conf())
    node = rmw.RmwNode(tx, 0, "bench")
    h = {ty: rt.type_hash(store, ty) for ty in (rt.IMAGE, rt.POINTCLOUD2)}
    ros_pub = {ty: node.publisher(f"/bench/{ty.rsplit('/', 1)[1]}", ty, h[ty]) for ty in h}
    own_pub = {"img": tx.publisher(keys.camera_frame("bench")),
               "scan": tx.publisher(keys.lidar_scan("bench"))}  # fmt: skip
    done, t_sent = threading.Event(), [0]
    lat: dict[str, list] = {k: [] for k in ("ros img", "own img", "ros scan", "own scan")}
    cpu: dict[str, list] = {k: [] for k in lat}

    def arrived(name):
        lat[name].append((time.perf_counter_ns() - t_sent[0]) / 1e6)
        done.set()

    def on_ros(key, payload, att):
        wire.Attachment.from_bytes(att)
        _, _, ty, _ = wire.split_topic_key(key)
        msg = store.deserialize_cdr(payload, ty)
        if ty == rt.IMAGE:
            rosmsg.to_rgb(msg)
            arrived("ros img")
        else:
            rosmsg.pointcloud2_to_scan(msg)
            arrived("ros scan")

    for ty in h:
        rmw.subscribe(rx, wire.topic_key_any_hash(0, f"/bench/{ty.rsplit('/', 1)[1]}", ty), on_ros)
    rx.subscribe(keys.camera_frame("bench"), CameraFrame,
                 lambda k, m: (m.rgb.to_numpy(), arrived("own img")), Rejects())  # fmt: skip
    rx.subscribe(keys.lidar_scan("bench"), LidarScanMsg,
                 lambda k, m: (msg_to_scan(m), arrived("own scan")), Rejects())  # fmt: skip
    time.sleep(1.0)  # routes settle (a benchmark may wait; tests may not)
    img0, pc0 = image_msg(store, rgb, 0), cloud_msg(store, scan, 0)  # built once, restamped
    sends = {
        "ros img": lambda: ros_pub[rt.IMAGE].publish(
            store.serialize_cdr(_restamped(img0, time.time_ns()), rt.IMAGE)),
        "own img": lambda: own_pub["img"].put(CameraFrame(
            robot="bench", frame_id="f", seq=0, stamp_ns=time.time_ns(), rgb=Image.rgb(rgb),
            published_ns=time.time_ns())),
        "ros scan": lambda: ros_pub[rt.POINTCLOUD2].publish(
            store.serialize_cdr(_restamped(pc0, time.time_ns()), rt.POINTCLOUD2)),
        "own scan": lambda: own_pub["scan"].put(scan_to_msg("bench", 0, scan, time.time_ns())),
    }  # fmt: skip
    for i in range(n + 10):
        for name, send in sends.items():
            done.clear()
            c0 = time.process_time_ns()
            t_sent[0] = time.perf_counter_ns()
            send()
            if not done.wait(2.0):
                continue
            if i >= 10:
                cpu[name].append((time.process_time_ns() - c0) / 1e6)
            else:
                lat[name].pop()
    for name in lat:
        print(stats(f"hop {name}", lat[name]) + f"; CPU {np.median(cpu[name]):.3f} ms/msg")
    for what in ("img", "scan"):
        r = np.median(lat[f"ros {what}"]) / np.median(lat[f"own {what}"])
        c = np.median(cpu[f"ros {what}"]) / np.median(cpu[f"own {what}"])
        print(f"  rmw_zenoh / own keys, {what}: median latency ratio {r:.2f}, CPU ratio {c:.2f}")
    tx.close()
    rx.close()


def _restamped(msg, stamp_ns: int):
    """``msg`` with a new header stamp (rosbags messages are dataclasses; the arrays are shared)."""
    sec, nsec = divmod(stamp_ns, 10**9)
    stamp = replace(msg.header.stamp, sec=sec, nanosec=nsec)
    return replace(msg, header=replace(msg.header, stamp=stamp))


class _Round:
    """One side's state in :func:`round_benchmark`: the arrays of this round, then the answer."""

    def __init__(self, answer):
        self.answer, self.got, self.lock = answer, {}, threading.Lock()

    def take(self, what: str, arrays) -> None:
        with self.lock:
            self.got[what] = arrays
            both = len(self.got) == 2
            if both:
                self.got = {}
        if both:
            self.answer()


def round_benchmark(endpoint: str, store, rgb, scan, n: int) -> tuple[float, float]:
    """Image + PointCloud2 in, Detection3DArray out, against the project's own keys (module
    docstring, 4.); returns the median latency and CPU ratios."""
    conf = lambda: make_config(mode="peer", connect=[endpoint], multicast_scouting=False)  # noqa: E731
    tx, rx = Transport.open(conf()), Transport.open(conf())
    robot, wd = rmw.RmwNode(tx, 0, "bench_robot"), rmw.RmwNode(rx, 0, "bench_wastedepth")
    h = {ty: rt.type_hash(store, ty) for ty in (rt.IMAGE, rt.POINTCLOUD2, rt.DETECTION3D_ARRAY)}
    img_pub = robot.publisher("/camera/color/image_raw", rt.IMAGE, h[rt.IMAGE])
    pc_pub = robot.publisher("/velodyne_points", rt.POINTCLOUD2, h[rt.POINTCLOUD2])
    det_pub = wd.publisher("/wastedepth/bench/detections_3d", rt.DETECTION3D_ARRAY,
                           h[rt.DETECTION3D_ARRAY])  # fmt: skip
    objects = objects_msg()
    K = [[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]]
    done = threading.Event()

    def ros_answer():
        (d3,) = vision.messages(store, objects, "camera_color_optical_frame", K,
                                types=(rt.DETECTION3D_ARRAY,)).values()  # fmt: skip
        det_pub.publish(store.serialize_cdr(d3, rt.DETECTION3D_ARRAY))

    ros_side, own_side = _Round(ros_answer), _Round(lambda: own_objects.put(objects))
    own_objects = rx.publisher(keys.objects("bench"))

    def on_ros(key, payload, att):
        wire.Attachment.from_bytes(att)
        _, _, ty, _ = wire.split_topic_key(key)
        msg = store.deserialize_cdr(payload, ty)
        if ty == rt.IMAGE:
            ros_side.take("img", rosmsg.to_rgb(msg))
        else:
            ros_side.take("scan", rosmsg.pointcloud2_to_scan(msg))

    rmw.subscribe(rx, wire.topic_key_any_hash(0, "/camera/color/image_raw", rt.IMAGE), on_ros)
    rmw.subscribe(rx, wire.topic_key_any_hash(0, "/velodyne_points", rt.POINTCLOUD2), on_ros)
    rmw.subscribe(
        tx,
        wire.topic_key_any_hash(0, "/wastedepth/bench/detections_3d", rt.DETECTION3D_ARRAY),
        lambda k, p, a: (wire.Attachment.from_bytes(a),
                         store.deserialize_cdr(p, rt.DETECTION3D_ARRAY), done.set()),
    )  # fmt: skip
    rejects = Rejects()
    rx.subscribe(keys.camera_frame("bench"), CameraFrame,
                 lambda k, m: own_side.take("img", m.rgb.to_numpy()), rejects)  # fmt: skip
    rx.subscribe(keys.lidar_scan("bench"), LidarScanMsg,
                 lambda k, m: own_side.take("scan", msg_to_scan(m)), rejects)  # fmt: skip
    tx.subscribe(keys.objects("bench"), ObjectDepthsMsg, lambda k, m: done.set(), rejects)
    own_img, own_scan = tx.publisher(keys.camera_frame("bench")), tx.publisher(
        keys.lidar_scan("bench"))  # fmt: skip

    # the robot's messages built once, as a driver has them; each send restamps and serializes
    img0, pc0 = image_msg(store, rgb, 0), cloud_msg(store, scan, 0)

    def ros_send():
        now = time.time_ns()
        img_pub.publish(store.serialize_cdr(_restamped(img0, now), rt.IMAGE))
        pc_pub.publish(store.serialize_cdr(_restamped(pc0, now), rt.POINTCLOUD2))

    def own_send():
        now = time.time_ns()
        own_img.put(CameraFrame(robot="bench", frame_id="f", seq=0, stamp_ns=now,
                                rgb=Image.rgb(rgb), published_ns=now))  # fmt: skip
        own_scan.put(scan_to_msg("bench", 0, scan, now))

    time.sleep(1.0)  # routes settle (a benchmark may wait; tests may not)
    lat: dict[str, list] = {"ros": [], "own": []}
    cpu: dict[str, list] = {"ros": [], "own": []}
    lost = dict.fromkeys(lat, 0)
    for i in range(n + 10):
        for name, send in (("ros", ros_send), ("own", own_send)):
            done.clear()
            c0, t0 = time.process_time_ns(), time.perf_counter_ns()
            send()
            if not done.wait(2.0):
                lost[name] += 1
                continue
            if i >= 10:
                lat[name].append((time.perf_counter_ns() - t0) / 1e6)
                cpu[name].append((time.process_time_ns() - c0) / 1e6)
    rows = {"ros": "rmw_zenoh Image + PointCloud2 in, Detection3DArray out",
            "own": "  baseline: own keys, CameraFrame + LidarScan in, ObjectDepths"}  # fmt: skip
    for name, what in rows.items():
        print(stats(f"round {what}", lat[name]) + f"; CPU median {np.median(cpu[name]):.3f} "
              f"ms/round; lost {lost[name]}")  # fmt: skip
    r_lat = float(np.median(lat["ros"]) / np.median(lat["own"]))
    r_cpu = float(np.median(cpu["ros"]) / np.median(cpu["own"]))
    added = np.median(lat["ros"]) - np.median(lat["own"])
    print(f"  round rmw_zenoh / own keys: median latency ratio {r_lat:.2f} (added {added:+.3f} "
          f"ms), CPU ratio {r_cpu:.2f} (goal: both <= 1.3)")  # fmt: skip
    tx.close()
    rx.close()
    return r_lat, r_cpu


def out_benchmark(store, n: int) -> None:
    msg = objects_msg()
    K = [[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]]

    def ros2_out():
        for ty, m in vision.messages(store, msg, "camera_color_optical_frame", K).items():
            store.serialize_cdr(m, ty)

    print(stats("out: ObjectDepths (10 objects) -> 3 ROS 2 arrays, CDR", timed(ros2_out, n)))
    print(stats("  baseline: ObjectDepths msgpack encode", timed(lambda: encode(msg), n)))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=300, help="messages per variant (300)")
    p.add_argument("--round-only", action="store_true", help="only 4., the goal's round")
    args = p.parse_args()
    print(f"load {open('/proc/loadavg').read().split()[:3]}, {os.cpu_count()} cores, "
          f"python {sys.version.split()[0]}")  # fmt: skip
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), np.uint8)
    k = 28_800
    xyz = rng.normal(0, 5, (k, 3)).astype(np.float32)
    ring = (np.arange(k) % 16).astype(np.uint16)
    t = np.linspace(0, 0.1, k, dtype=np.float32)
    scan = ScanArrays(xyz, rng.random(k, np.float32), ring, t, time.time_ns())
    store = rt.typestore()
    if not args.round_only:
        decode_benchmark(store, rgb, scan, args.n)
        out_benchmark(store, args.n)
    port = 20000 + os.getpid() % 20000
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_router([endpoint])
    try:
        if not args.round_only:
            hop_benchmark(endpoint, store, rgb, scan, args.n)
        round_benchmark(endpoint, store, rgb, scan, args.n)
    finally:
        router.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
