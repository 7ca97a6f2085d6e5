"""Benchmark of ingest's sensor path: CPU per second of sensor data. Prints numbers only.

A sender process streams, in real time, a D435i-sized camera (the real 640x480 RGB + z16
RealSense frame in ../shared/data/rgbd_realsense_6dposeannotator, 15 FPS, over a loopback TCP
socket as a driver's frames would arrive) and VLP-16 packets at their real rate (753.5 packets/s,
the real payloads of ../shared/data/velodyne_vlp16_packets/recording.bin, looped with
continuing timestamps, over loopback UDP). This process then, in alternating windows:

- ``receive``: merely receives the same bytes (UDP ``recv_into``, TCP ``recv_into``) and drops
  them: the baseline;
- ``ingest``: receives the packets with :class:`VelodyneUdpSource` (velodyne-decoder, one
  LidarScan per revolution), converts (``scan_to_msg``; ``Image.rgb`` / ``Image.depth`` into
  ``CameraFrame`` s, as the ingest service does: depth on ``camera/frame``, RGB on ``camera/rgb``)
  and publishes over a real Zenoh session to a subscriber in a third process, which counts what
  arrives.

Cost = this process's CPU time (all threads, Zenoh's included) / sensor seconds in the window,
in % of one core; min / median / p99 over the windows. Goal (issue 10): ingest <= 15 %. A
``result`` line (see ``benchlib``): ingest's cost, its ratio to receive's. The sender and the
subscriber are watched: if either exits, the benchmark stops at once, non-zero, with its last
lines. ``--quick``: one window of 1 s per mode.

    python benchmarks/bench_ingest.py                  # 8 windows of 3 s per mode
    python benchmarks/bench_ingest.py --repeats 4 --window 2 --rgb-jpeg 80
    python benchmarks/bench_ingest.py --quick
"""

from __future__ import annotations

import argparse
import json
import selectors
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
from benchlib import DATA, BenchFailed, Subjects, add_quick, load, result, run_main
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.convert import scan_to_msg
from wastedepth.schemas.messages import CameraFrame

from wastedepth.sources.velodyne import VelodyneUdpSource
from wastedepth.sources.velodyne_packets import PAYLOAD_BYTES
from wastedepth.transport import Transport, make_config

ROBOT = "bench"
FPS = 15.0
PACKET_S = 24 * 55.296e-6  # VLP-16 single return: 1327.104 us a packet, 753.5 packets/s
HEADER = struct.Struct("<Q")  # a camera frame on the TCP stream: stamp_ns, then RGB, then z16


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def load_frame() -> tuple[np.ndarray, np.ndarray]:
    d = DATA / "rgbd_realsense_6dposeannotator"
    rgb = cv2.imread(str(d / "rgb.png"), cv2.IMREAD_COLOR)[..., ::-1]
    depth = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert rgb.shape == (480, 640, 3) and depth.dtype == np.uint16, (rgb.shape, depth.dtype)
    return np.ascontiguousarray(rgb), depth


def load_packets() -> list[bytes]:
    raw = (DATA / "velodyne_vlp16_packets" / "recording.bin").read_bytes()
    return [raw[i : i + PAYLOAD_BYTES] for i in range(0, len(raw), PAYLOAD_BYTES)]


# --- sender process -----------------------------------------------------------------------
def run_sender(udp_port: int, tcp_port: int) -> None:
    """Stream camera frames (TCP) and VLP-16 packets (UDP) in real time until killed."""
    rgb, depth = load_frame()
    frame_body = rgb.tobytes() + depth.tobytes()
    packets = load_packets()
    first_us = int.from_bytes(packets[0][1200:1204], "little")
    tcp = socket.create_connection(("127.0.0.1", tcp_port))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    i = k = 0
    while True:
        t_packet, t_frame = start + i * PACKET_S, start + k / FPS
        due = min(t_packet, t_frame)
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if t_frame <= t_packet:
            tcp.sendall(HEADER.pack(time.time_ns()) + frame_body)
            k += 1
            continue
        p = packets[i % len(packets)]
        us = (first_us + round(i * PACKET_S * 1e6)) % 3_600_000_000  # continuous across loops
        try:
            udp.sendto(p[:1200] + us.to_bytes(4, "little") + p[1204:], ("127.0.0.1", udp_port))
        except OSError:
            pass  # nobody bound while the benchmark switches modes
        i += 1


# --- subscriber process -------------------------------------------------------------------
def run_subscriber(endpoint: str) -> None:
    """Count messages and bytes per key until stdin closes; print them as JSON."""
    counts: dict[str, list[int]] = {}
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        with lock:
            c = counts.setdefault(key.rsplit("/", 2)[-2] + "/" + key.rsplit("/", 1)[-1], [0, 0])
            c[0] += 1
            c[1] += len(payload)

    conf = make_config(mode="peer", connect=[endpoint], multicast_scouting=False)
    with Transport.open(conf) as t:
        t.subscribe_raw(f"wastedepth/{ROBOT}/**", on_sample)
        print("ready", flush=True)
        sys.stdin.read()
    print(json.dumps(counts), flush=True)


# --- the process under test ---------------------------------------------------------------
class Camera:
    """Reads frames off the TCP stream; in ingest mode converts and publishes each."""

    def __init__(self, conn: socket.socket, transport: Transport, jpeg: int | None):
        self.conn, self.jpeg = conn, jpeg
        self.ingest = False
        self.frames = 0
        self.pub_frame = transport.publisher(keys.camera_frame(ROBOT))
        self.pub_rgb = transport.publisher(keys.camera_rgb(ROBOT))
        self.buf = bytearray(HEADER.size + 480 * 640 * 5)
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        view = memoryview(self.buf)
        while True:
            got = 0
            while got < len(self.buf):
                n = self.conn.recv_into(view[got:])
                if n == 0:
                    return
                got += n
            self.frames += 1
            if self.ingest:
                self._publish(self.frames)

    def _publish(self, seq: int) -> None:
        stamp = HEADER.unpack_from(self.buf)[0]
        rgb = np.frombuffer(self.buf, np.uint8, 480 * 640 * 3, HEADER.size).reshape(480, 640, 3)
        off = HEADER.size + rgb.nbytes
        depth = np.frombuffer(self.buf, "<u2", 480 * 640, off).reshape(480, 640)
        common = dict(robot=ROBOT, frame_id=f"f{seq}", seq=seq, stamp_ns=stamp)
        self.pub_frame.put(
            CameraFrame(**common, depth=Image.depth(depth), published_ns=time.time_ns())
        )
        rgb_msg = Image.rgb(rgb, jpeg_quality=self.jpeg)
        self.pub_rgb.put(CameraFrame(**common, rgb=rgb_msg, published_ns=time.time_ns()))


class Lidar:
    """Binds the UDP port in one mode: ``receive`` (plain recv_into) or ``ingest`` (the source,
    decoded and published)."""

    def __init__(self, port: int, transport: Transport, ingest: bool):
        self.packets = self.scans = self.points = 0
        self.stop = threading.Event()
        if ingest:
            self.source = VelodyneUdpSource("127.0.0.1", port)
            pub = transport.publisher(keys.lidar_scan(ROBOT))
            target = lambda: self._ingest(pub)  # noqa: E731
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
            self.sock.bind(("127.0.0.1", port))
            self.sock.setblocking(False)
            self.wake_r, self.wake_w = socket.socketpair()
            target = self._receive
        self.is_ingest = ingest
        self.thread = threading.Thread(target=target, daemon=True)
        self.thread.start()

    def _receive(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ)
        sel.register(self.wake_r, selectors.EVENT_READ)
        buf = bytearray(65535)
        while not self.stop.is_set():
            sel.select()
            while True:
                try:
                    self.sock.recv_into(buf)
                except BlockingIOError:
                    break
                self.packets += 1
        sel.close()

    def _ingest(self, pub) -> None:
        for ev in self.source.events():
            msg = scan_to_msg(ROBOT, ev.seq, ev.scan, published_ns=time.time_ns())
            pub.put(msg)
            self.scans += 1
            self.points += len(ev.scan)

    def count(self) -> int:
        return self.source.stats()["packets"] if self.is_ingest else self.packets

    def close(self) -> dict:
        if self.is_ingest:
            self.source.close()
            self.thread.join(5)
            return self.source.stats()
        self.stop.set()
        self.wake_w.send(b"x")
        self.thread.join(5)
        self.sock.close()
        return {}


def summary(name: str, costs: list[float]) -> str:
    v = 100 * np.asarray(costs)
    return (
        f"{name:<8} n={v.size} min {v.min():5.1f} %  median {np.median(v):5.1f} %  "
        f"p99 {np.percentile(v, 99):5.1f} % of one core"
    )


def main(args: argparse.Namespace) -> int:
    udp_port, tcp_port, zenoh_port = free_port(socket.SOCK_DGRAM), free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    me = [sys.executable, str(Path(__file__).resolve())]
    conf = make_config(mode="peer", listen=[endpoint], multicast_scouting=False)
    # The subjects' logs only matter when one fails, and then their last lines are printed.
    with (
        tempfile.TemporaryDirectory(prefix="bench-ingest-") as log_dir,
        Transport.open(conf) as transport,
        Subjects(Path(log_dir)) as subjects,
    ):
        sub = subjects.start(
            "subscriber",
            me + ["--role", "subscriber", "--endpoint", endpoint],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        if sub.stdout.readline().strip() != "ready":
            subjects.wait_for(lambda: False, 10, "the subscriber's exit after no 'ready'")
        server = socket.create_server(("127.0.0.1", tcp_port))
        server.settimeout(0.1)
        sender = subjects.start(
            "sender",
            me + ["--role", "sender", "--udp-port", str(udp_port), "--tcp-port", str(tcp_port)],
        )

        def accept():
            try:
                return server.accept()[0]
            except TimeoutError:
                return None

        conn = subjects.wait_for(accept, 60, "the sender's camera connection")
        conn.settimeout(None)
        camera = Camera(conn, transport, args.rgb_jpeg)
        costs: dict[str, list[float]] = {"receive": [], "ingest": []}
        rates: dict[str, list[tuple[float, float]]] = {"receive": [], "ingest": []}
        scans = points = 0
        decoder_stats: dict = {}
        try:
            for _ in range(args.repeats):
                for mode in ("receive", "ingest"):
                    lidar = Lidar(udp_port, transport, ingest=mode == "ingest")
                    camera.ingest = mode == "ingest"
                    subjects.sleep(args.warmup)  # let the mode settle (first scan, first frames)
                    c0, t0 = time.process_time(), time.monotonic()
                    p0, f0 = lidar.count(), camera.frames
                    subjects.sleep(args.window)
                    c1, t1 = time.process_time(), time.monotonic()
                    p1, f1 = lidar.count(), camera.frames
                    camera.ingest = False
                    stats = lidar.close()
                    costs[mode].append((c1 - c0) / (t1 - t0))
                    rates[mode].append(((p1 - p0) / (t1 - t0), (f1 - f0) / (t1 - t0)))
                    if mode == "ingest":
                        scans, points = scans + lidar.scans, points + lidar.points
                        for k, v in stats.items():
                            decoder_stats[k] = decoder_stats.get(k, 0) + v
        finally:
            subjects.release(sender)
            subjects.release(sub)
            sender.kill()
            sender.wait()
            sub.stdin.close()
            received = json.loads(sub.stdout.readline() or "{}")
            sub.wait(10)
    if not all(r[1] > 0 for rs in rates.values() for r in rs):
        raise BenchFailed(f"a window received no camera frames: {rates}")
    print(f"sensor data: VLP-16 {1 / PACKET_S:.1f} packets/s + 640x480 RGB + z16 at {FPS:g} FPS")
    for mode in ("receive", "ingest"):
        r = np.asarray(rates[mode])
        print(
            f"{mode}: received {r[:, 0].mean():.1f} packets/s, {r[:, 1].mean():.2f} frames/s "
            f"(window {args.window:g} s x {args.repeats})"
        )
    print(summary("receive", costs["receive"]))
    print(summary("ingest", costs["ingest"]))
    extra = np.median(costs["ingest"]) - np.median(costs["receive"])
    print(f"ingest - receive (median): {100 * extra:.1f} % of one core; goal: ingest <= 15 %")
    result(
        "ingest_cpu",
        [100 * c for c in costs["ingest"]],
        "%core",
        float(np.median(costs["ingest"]) / np.median(costs["receive"])),
        "ingest's CPU per sensor second / merely receiving the same bytes, medians",
    )
    print(
        f"published {scans} scans ({points / max(scans, 1):.0f} points each); decoder "
        + ", ".join(f"{k} {v}" for k, v in decoder_stats.items() if v)
    )
    print(
        "subscriber received: "
        + ", ".join(f"{k} {n} ({b / 1e6:.0f} MB)" for k, (n, b) in received.items())
    )
    print(load())
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=8, help="windows per mode (default 8)")
    p.add_argument("--window", type=float, default=3.0, help="seconds per window (default 3)")
    p.add_argument("--warmup", type=float, default=1.0, help="seconds before each window")
    p.add_argument("--rgb-jpeg", type=int, metavar="Q", help="JPEG the detector RGB (default raw)")
    p.add_argument("--role", choices=("main", "sender", "subscriber"), default="main")
    p.add_argument("--udp-port", type=int)
    p.add_argument("--tcp-port", type=int)
    p.add_argument("--endpoint")
    add_quick(p)
    return p


if __name__ == "__main__":
    a = build_parser().parse_args()
    if a.role == "sender":
        run_sender(a.udp_port, a.tcp_port)
    elif a.role == "subscriber":
        run_subscriber(a.endpoint)
    else:
        if a.quick:
            a.repeats, a.window, a.warmup = 1, 1.0, 0.5
        raise SystemExit(run_main(lambda: main(a)))
