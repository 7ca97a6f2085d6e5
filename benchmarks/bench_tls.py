"""Benchmark: one hop of a 640x480 RGB + z16 depth frame over mutual TLS against plain TCP.

Prints numbers; asserts nothing. Three variants on loopback: plain TCP, TLS with mutual
authentication and the generated access control (what ``--secure`` runs), and TLS without the
access control (to tell the encryption's cost from the ACL's). Each is a router, a publisher and
a subscriber session as Zenoh clients (the secure topology: every message crosses the router),
with robot certificates made here. The variants are interleaved frame by frame, so machine load
hits them alike. One sample: from the arrays to a CameraFrame, msgpack, publish, router,
receive, validation, numpy views (the services' transport end to end), in ms.

Two layouts (``--layout``):

- ``processes`` (the default, the deployment's): each router, publisher and subscriber is its
  own process, as ``wastedepth up`` runs the router in its own process and ingest (publisher)
  and fusion (subscriber) in theirs, so each has its own Zenoh runtime (tx/rx thread pools) and
  its own GIL. This process only coordinates, over pipes. The publisher stamps
  ``time.perf_counter_ns()`` before it builds the frame and the subscriber when it has the
  arrays: on Linux both read CLOCK_MONOTONIC, one clock for every process. CPU per frame is each
  process's own (user + sys, all its threads), sampled after every frame.
- ``inprocess``: every router and session in this one process, sharing one Zenoh runtime and
  one GIL (the layout of the earlier runs, kept for comparison); CPU is this process's.

Then where TLS's extra time goes: the cipher suite the sessions negotiate (read from the
router's ServerHello, sent in clear, through a loopback relay), and the floor: a frame crossing
the router is encrypted twice and decrypted twice (publisher -> router -> subscriber), each
pass an AEAD over the frame in 16 KiB TLS records plus a copy of it into or out of a record,
measured here with the ``cryptography`` library (OpenSSL) for the suites TLS 1.3 offers; in
the processes layout, the floor again from what TLS cost each process in the run itself. The
Zenoh pools' thread counts are printed too, so that a ``ZENOH_RUNTIME`` setting (inherited by
every process) is seen to take effect.

``--payload rgb-jpeg`` sends instead what crosses hosts when ingest runs with ``--rgb-jpeg 80``
(a detector on the GPU host): the RGB image alone as a 40 KB JPEG. ``--shm`` keeps Zenoh's
shared memory on, as on one host (``up --secure``), where the frame's bytes go beside the link.

A ``result`` line (see ``benchlib``): the TLS + mTLS + ACL hop, its ratio to plain TCP. A child
process that ends stops the benchmark at once, non-zero. ``--quick``: 15 frames at 30 Hz.

    python benchmarks/bench_tls.py --frames 200 --rate 15 [--layout inprocess] [--shm]
    python benchmarks/bench_tls.py --quick
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import socket
import struct
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
from benchlib import DATA, SubjectExited, add_quick, result, run_main
from cryptography.hazmat.primitives.ciphers.aead import AESGCM, ChaCha20Poly1305
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.messages import CameraFrame

from wastedepth.errors import ConfigError
from wastedepth.transport import Rejects, Transport, make_config
from wastedepth.trust.certs import Identity
from wastedepth.trust.secure import tls_overrides

ROBOT = "bench"
WARMUP = 10
POOLS = ("app", "acc", "tx", "rx", "net")
JPEG_QUALITY = 80  # zenoh-runtime's pools, named in their threads


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stats(name: str, v) -> str:
    v = np.asarray(v, float)
    return (
        f"{name:<26} n={v.size} min {v.min():.2f} median {np.median(v):.2f} "
        f"p99 {np.percentile(v, 99):.2f} max {v.max():.2f} ms"
    )


def _cfg(overrides: dict) -> list[str]:
    return [f"{k}:{json.dumps(v)}" for k, v in overrides.items()]


def test_frame() -> tuple[np.ndarray, np.ndarray]:
    """The frame every variant sends: RGB (480, 640, 3) uint8 and z16 depth (480, 640) in mm,
    random (incompressible), the same in every process."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), np.uint8)
    return rgb, rng.integers(0, 6000, (480, 640), np.uint16)


class Payload:
    """What one sample publishes, by ``kind``:

    - ``frame``: the camera frame (RGB + z16 depth, 1.5 MB), built from the arrays per sample;
    - ``rgb-jpeg``: what a detector on another host receives on ``camera/rgb`` with ingest's
      ``--rgb-jpeg 80``: the real D435i image of ``../shared/data`` as JPEG, encoded once (the
      hop is timed, not the encoder), and not decoded on receipt.
    """

    def __init__(self, kind: str):
        self.kind = kind
        if kind == "frame":
            self.rgb, self.depth = test_frame()
            self.nbytes = self.rgb.nbytes + self.depth.nbytes
            self.title = f"640x480 RGB + z16 depth ({self.nbytes:,} B)"
        else:
            bgr = cv2.imread(str(DATA / "rgbd_realsense_6dposeannotator" / "rgb.png"))
            if bgr is None:
                raise SystemExit(f"bench_tls: cannot read the test image under {DATA}")
            self.jpeg = Image.rgb(bgr[..., ::-1], jpeg_quality=JPEG_QUALITY)
            self.nbytes = len(self.jpeg.data)
            self.title = f"640x480 RGB as JPEG {JPEG_QUALITY} ({self.nbytes:,} B)"

    def message(self, seq: int) -> CameraFrame:
        if self.kind == "frame":
            rgb, depth = Image.rgb(self.rgb), Image.depth(self.depth)
        else:
            rgb, depth = self.jpeg, None
        return CameraFrame(
            robot=ROBOT,
            frame_id=f"b-{seq}",
            seq=seq,
            stamp_ns=time.time_ns(),
            rgb=rgb,
            depth=depth,
            published_ns=time.time_ns(),
        )


def received(msg: CameraFrame) -> None:
    """What a subscriber does with a frame before it is timed: numpy views of raw images."""
    for im in (msg.rgb, msg.depth):
        if im is not None and im.encoding != "jpeg":
            im.to_numpy()


def pool_threads() -> dict[str, int]:
    """This process's threads of each zenoh-runtime pool (named ``<pool>-<n>``): workers and
    the blocking threads alive now."""
    names = Counter()
    for comm in Path("/proc/self/task").glob("*/comm"):
        pool, sep, n = comm.read_text().strip().rpartition("-")
        if sep and pool in POOLS and n.isdigit():
            names[pool] += 1
    return {p: names[p] for p in POOLS if names[p]}


class Hop:
    """In-process layout: a router, a publisher and a subscriber session in this process;
    ``send`` times one frame end to end."""

    def __init__(self, router_cfg: list[str], node_cfg: list[str], payload: Payload):
        self.router = Transport.open(make_config(cfg=router_cfg))
        self.tx = Transport.open(make_config(cfg=node_cfg))
        self.rx = Transport.open(make_config(cfg=node_cfg))
        self.payload = payload
        self.got = threading.Event()
        self.t0 = 0
        self.seq = 0
        self.late = 0
        self.samples: list[float] = []
        self.cpu_ms: dict[str, list[float]] = {"process": []}
        self.cpu0 = 0.0
        self.rejects = Rejects()
        self.rx.subscribe(keys.camera_frame(ROBOT), CameraFrame, self._on, self.rejects)
        self.pub = self.tx.publisher(keys.camera_frame(ROBOT))

    def _on(self, key, msg: CameraFrame) -> None:
        received(msg)
        if msg.seq != self.seq:  # a frame given up on, arriving after the next was sent
            self.late += 1
            return
        self.samples.append((time.perf_counter_ns() - self.t0) / 1e6)
        self.cpu_ms["process"].append((time.process_time() - self.cpu0) * 1e3)
        self.got.set()

    def send(self, timeout: float = 2.0) -> bool:
        self.got.clear()
        self.seq += 1
        self.cpu0 = time.process_time()
        self.t0 = time.perf_counter_ns()
        self.pub.put(self.payload.message(self.seq))
        return self.got.wait(timeout)

    def reset(self) -> None:
        self.samples.clear()
        self.cpu_ms["process"].clear()
        self.late = 0

    def stop(self) -> tuple[int, dict[str, dict[str, int]]]:
        """Close the sessions; (messages rejected, {"process": zenoh pool threads})."""
        threads = {"process": pool_threads()}
        for t in (self.tx, self.rx, self.router):
            t.close()
        return sum(self.rejects.snapshot().values()), threads


def serve(role: str, cfg: list[str], kind: str, conn) -> None:
    """A child of the processes layout: one session of ``role`` (``router``, ``publisher`` or
    ``subscriber``) doing what the coordinator asks on ``conn`` until ``stop``.

    Requests: ``("send", seq)`` (publisher: stamp, build, publish; replies ``("sent", seq,
    t0_ns)``), ``("cpu",)`` (replies ``("cpu", process CPU ns)``), ``("stop",)`` (replies
    ``("stopped", rejected, pool threads)``). The subscriber sends ``("got", seq, t1_ns)`` for
    every frame, from zenoh's thread.
    """
    lock = threading.Lock()

    def reply(*msg) -> None:
        with lock:
            conn.send(msg)

    def on(key, msg: CameraFrame) -> None:
        received(msg)
        reply("got", msg.seq, time.perf_counter_ns())

    t = Transport.open(make_config(cfg=cfg))
    rejects = Rejects()
    if role == "subscriber":
        t.subscribe(keys.camera_frame(ROBOT), CameraFrame, on, rejects)
    pub = t.publisher(keys.camera_frame(ROBOT)) if role == "publisher" else None
    payload = Payload(kind) if role == "publisher" else None
    reply("ready")
    try:
        while (req := conn.recv())[0] != "stop":
            if req[0] == "send":
                t0 = time.perf_counter_ns()
                pub.put(payload.message(req[1]))
                reply("sent", req[1], t0)
            elif req[0] == "cpu":
                reply("cpu", time.process_time_ns())
        threads = pool_threads()
    finally:
        t.close()
    reply("stopped", sum(rejects.snapshot().values()), threads)


class Child:
    """One process of the processes layout and this end of its pipe."""

    def __init__(self, ctx, role: str, cfg: list[str], kind: str = "frame"):
        self.role = role
        self.conn, theirs = ctx.Pipe()
        self.proc = ctx.Process(target=serve, args=(role, cfg, kind, theirs), daemon=True)
        self.proc.start()
        theirs.close()
        self.late = 0  # frames that arrived after the coordinator had given up on them
        self.cpu_ns = 0

    def expect(self, kind: str, timeout: float = 60.0, seq: int | None = None) -> tuple | None:
        """The next message of ``kind`` (and ``seq``), or None after ``timeout`` s; frames
        received for an older seq on the way are counted late."""
        deadline = time.monotonic() + timeout
        while self.conn.poll(max(0.0, deadline - time.monotonic())):
            try:
                msg = self.conn.recv()
            except EOFError:
                self.proc.join(5)
                raise SubjectExited(
                    self.role, self.proc.exitcode, "    (its traceback, if any, is above)"
                ) from None
            if msg[0] == kind and (seq is None or msg[1] == seq):
                return msg
            if msg[0] == "got":
                self.late += 1
        if not self.proc.is_alive():
            raise SubjectExited(
                self.role, self.proc.exitcode, "    (its traceback, if any, is above)"
            )
        return None

    def cpu_delta_ms(self) -> float:
        """This process's CPU since the last call, in ms."""
        self.conn.send(("cpu",))
        now = self.expect("cpu")[1]
        delta, self.cpu_ns = now - self.cpu_ns, now
        return delta / 1e6

    def stop(self) -> tuple[int, dict[str, int]]:
        self.conn.send(("stop",))
        msg = self.expect("stopped", 20.0)
        self.proc.join(10)
        return (msg[1], msg[2]) if msg else (0, {})


class ProcHop:
    """Processes layout: a router, a publisher and a subscriber, each in its own process."""

    def __init__(self, router: Child, ctx, node_cfg: list[str], kind: str):
        self.children = {
            "router": router,
            "publisher": Child(ctx, "publisher", node_cfg, kind),
            "subscriber": Child(ctx, "subscriber", node_cfg),
        }
        self.seq = 0
        self.samples: list[float] = []
        self.cpu_ms: dict[str, list[float]] = {role: [] for role in self.children}

    @property
    def late(self) -> int:
        return self.children["subscriber"].late

    def ready(self) -> None:
        for c in self.children.values():
            if c.role != "router" and c.expect("ready") is None:
                raise RuntimeError(f"the {c.role} process did not start")

    def send(self, timeout: float = 2.0) -> bool:
        self.seq += 1
        pub, sub = self.children["publisher"], self.children["subscriber"]
        pub.conn.send(("send", self.seq))
        t0 = pub.expect("sent", seq=self.seq)[2]
        got = sub.expect("got", timeout, seq=self.seq)
        if got is not None:
            self.samples.append((got[2] - t0) / 1e6)
        for role, c in self.children.items():
            self.cpu_ms[role].append(c.cpu_delta_ms())
        return got is not None

    def reset(self) -> None:
        self.samples.clear()
        for v in self.cpu_ms.values():
            v.clear()
        self.children["subscriber"].late = 0

    def stop(self) -> tuple[int, dict[str, dict[str, int]]]:
        """Stop the processes; (messages rejected, {role: zenoh pool threads})."""
        out = {role: c.stop() for role, c in self.children.items()}
        return sum(r for r, _ in out.values()), {role: th for role, (_, th) in out.items()}


# TLS 1.3 cipher suites (RFC 8446 B.4) by their code in a ServerHello.
SUITES = {
    0x1301: "TLS13_AES_128_GCM_SHA256",
    0x1302: "TLS13_AES_256_GCM_SHA384",
    0x1303: "TLS13_CHACHA20_POLY1305_SHA256",
}
RECORD = 16384  # the largest plaintext of one TLS record (RFC 8446 5.1)


def server_hello_suite(data: bytes) -> int | None:
    """The cipher suite of the ServerHello at the start of ``data`` (server -> client bytes),
    or None while fewer bytes than it needs have come."""
    # record: type 22 (handshake), version, length; handshake: type 2 (ServerHello), length,
    # legacy_version, random (32), session id (length-prefixed), then the cipher suite.
    if len(data) < 44:
        return None
    if data[0] != 22 or data[5] != 2:
        raise ValueError(f"not a TLS ServerHello: {data[:8].hex()}")
    sid = data[43]
    if len(data) < 44 + sid + 2:
        return None
    return struct.unpack_from(">H", data, 44 + sid)[0]


def negotiated_suite(router_port: int, cert_dir: Path, timeout: float = 10.0) -> str:
    """The cipher suite a robot session and the router at ``router_port`` agree on: a session
    connects through a relay on loopback that reads the router's ServerHello on its way."""
    lsock = socket.create_server(("127.0.0.1", 0))
    relay = lsock.getsockname()[1]
    found: list[int] = []
    done = threading.Event()

    def pipe(src: socket.socket, dst: socket.socket, sniff: bool) -> None:
        seen = b""
        try:
            while chunk := src.recv(65536):
                if sniff and not found:
                    seen += chunk
                    suite = server_hello_suite(seen)
                    if suite is not None:
                        found.append(suite)
                        done.set()
                dst.sendall(chunk)
        except OSError:
            pass
        finally:
            for sk in (src, dst):
                try:
                    sk.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def accept() -> None:
        try:
            cli, _ = lsock.accept()
        except OSError:
            return
        srv = socket.create_connection(("127.0.0.1", router_port))
        threading.Thread(target=pipe, args=(cli, srv, False), daemon=True).start()
        threading.Thread(target=pipe, args=(srv, cli, True), daemon=True).start()

    threading.Thread(target=accept, daemon=True).start()
    node = tls_overrides(cert_dir, "robot", ROBOT, endpoint=f"tls/127.0.0.1:{relay}")
    t = Transport.open(make_config(cfg=_cfg(node)))
    try:
        done.wait(timeout)
    finally:
        t.close()
        lsock.close()
    if not found:
        return "unknown (no ServerHello seen)"
    return SUITES.get(found[0], f"0x{found[0]:04x}")


def aead_pass_ms(nbytes: int, repeat: int = 30) -> dict[str, tuple[float, float]]:
    """Per TLS 1.3 suite: (min, median) ms of one pass over ``nbytes`` as TLS does it: the
    plaintext copied into 16 KiB records, each sealed (the ``cryptography`` library, OpenSSL)."""
    data = os.urandom(nbytes)
    nonce = os.urandom(12)
    out = {}
    for name, aead in (
        ("TLS13_AES_128_GCM_SHA256", AESGCM(os.urandom(16))),
        ("TLS13_AES_256_GCM_SHA384", AESGCM(os.urandom(32))),
        ("TLS13_CHACHA20_POLY1305_SHA256", ChaCha20Poly1305(os.urandom(32))),
    ):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for i in range(0, nbytes, RECORD):
                aead.encrypt(nonce, data[i : i + RECORD], None)
            times.append((time.perf_counter() - t0) * 1e3)
        out[name] = (min(times), float(np.median(times)))
    return out


def variant_configs(
    cert_dir: Path, shm: bool, cfg: list[str], tls_cfg: list[str]
) -> dict[str, tuple[list[str], list[str], int]]:
    """Per variant: (router's ``--cfg`` entries, a client's, the router's port), each on its
    own free loopback port. ``cfg`` is laid over every session, ``tls_cfg`` over the TLS ones.

    Without ``shm``, Zenoh's shared memory is off in every session: on one host it would carry
    the frame's bytes beside the link, TLS or not, while TLS is for links between hosts.
    """
    extra = ([] if shm else ["transport/shared_memory/enabled:false"]) + list(cfg)
    port = free_port()
    tcp = f"tcp/127.0.0.1:{port}"
    plain_router = ['mode:"router"', f"listen/endpoints:{json.dumps([tcp])}", *extra]
    plain_node = ['mode:"client"', f"connect/endpoints:{json.dumps([tcp])}", *extra]
    out = {"tcp": (plain_router, plain_node, port)}
    ident = [Identity("robot", ROBOT)]
    for name, acl in (("tls + mTLS + ACL", True), ("tls + mTLS, no ACL", False)):
        port = free_port()
        ep = f"tls/127.0.0.1:{port}"
        router = tls_overrides(cert_dir, "router", "router", router=True, endpoint=ep, acl=ident)
        if not acl:
            del router["access_control"]
        node = tls_overrides(cert_dir, "robot", ROBOT, endpoint=ep)
        out[name] = (_cfg(router) + extra + list(tls_cfg), _cfg(node) + extra + list(tls_cfg), port)
    return out


def start_hops(layout: str, configs: dict, payload: Payload) -> dict:
    """The variants' hops in ``layout``, connected and ready."""
    for entries in (e for r, n, _ in configs.values() for e in (r, n)):
        make_config(cfg=entries)  # a bad --cfg is told here in one line, not by a child
    if layout == "inprocess":
        return {name: Hop(r, n, payload) for name, (r, n, _) in configs.items()}
    # spawn, not fork: a child must not inherit a copy of this process's zenoh runtime
    ctx = multiprocessing.get_context("spawn")
    routers = {name: Child(ctx, "router", r) for name, (r, _, _) in configs.items()}
    for c in routers.values():  # a client's session opens only once its router listens
        if c.expect("ready") is None:
            raise RuntimeError("a router process did not start")
    out = {
        name: ProcHop(routers[name], ctx, n, payload.kind) for name, (_, n, _) in configs.items()
    }
    for h in out.values():
        h.ready()
    return out


def main(
    frames: int,
    rate_hz: float,
    layout: str = "processes",
    kind: str = "frame",
    shm: bool = False,
    cfg: list[str] = (),
    tls_cfg: list[str] = (),
) -> None:
    payload = Payload(kind)
    with tempfile.TemporaryDirectory() as d:
        configs = variant_configs(Path(d), shm, cfg, tls_cfg)
        variants = start_hops(layout, configs, payload)
        load = (0.0, 0.0, 0.0)
        suite = "unknown"
        ends = {}
        try:
            for h in variants.values():  # routes learnt before timing
                deadline = time.monotonic() + 10
                while not h.send(0.2) and time.monotonic() < deadline:
                    pass
                h.reset()
            lost = dict.fromkeys(variants, 0)
            for _ in range(frames + WARMUP):
                for name, h in variants.items():
                    lost[name] += not h.send()
                    time.sleep(1.0 / rate_hz)
            load = os.getloadavg()
            suite = negotiated_suite(configs["tls + mTLS + ACL"][2], Path(d))
        finally:
            for name, h in variants.items():
                ends[name] = h.stop()
    nbytes = payload.nbytes
    print(f"one hop, {payload.title}, through a router; layout {layout}")
    print(
        f"on loopback, {frames} frames per variant interleaved at {rate_hz:g} Hz each, "
        f"shared memory {'on' if shm else 'off'}; load average {load[0]:.1f} {load[1]:.1f}"
    )
    for what, entries in (("every session", cfg), ("the TLS sessions", tls_cfg)):
        if entries:
            print(f"config laid over {what}: {' '.join(entries)}")
    runtime = os.environ.get("ZENOH_RUNTIME")
    pools = ", ".join(
        f"{role} " + " ".join(f"{p} {n}" for p, n in th.items())
        for role, th in ends["tls + mTLS + ACL"][1].items()
    )
    print(f"zenoh pool threads ({'ZENOH_RUNTIME=' + runtime if runtime else 'defaults'}): {pools}")
    base = np.asarray(variants["tcp"].samples[WARMUP:])
    base_cpu = sum(np.median(v[WARMUP:]) for v in variants["tcp"].cpu_ms.values())
    for name, h in variants.items():
        v = np.asarray(h.samples[WARMUP:])
        print(stats(name, v) + f"  lost {lost[name]} (late {h.late})  rejected {ends[name][0]}")
        per = {role: float(np.median(c[WARMUP:])) for role, c in h.cpu_ms.items()}
        cpu = sum(per.values())
        parts = "  ".join(f"{role} {ms:.2f}" for role, ms in per.items()) if len(per) > 1 else ""
        print(f"{'':<26} CPU (user+sys, all threads) median ms per frame: {parts}  total {cpu:.2f}")
        if name != "tcp":
            print(
                f"{'':<26} ratio to tcp: median {np.median(v) / np.median(base):.2f}  "
                f"p99 {np.percentile(v, 99) / np.percentile(base, 99):.2f}  (goal <= 1.2)  "
                f"CPU {cpu / base_cpu:.2f}"
            )
    print(f"negotiated cipher suite (the router's ServerHello): {suite}")
    passes = aead_pass_ms(nbytes)
    print("one AEAD pass over the frame in 16 KiB records (OpenSSL via cryptography), min/median:")
    for name, (lo, med) in passes.items():
        mark = "  <- negotiated" if name == suite else ""
        print(f"  {name:<32} {lo:.2f} / {med:.2f} ms{mark}")
    lo = passes.get(suite, passes["TLS13_AES_256_GCM_SHA384"])[0]
    tcp_med = float(np.median(base))
    print(
        f"floor of the TLS extra: 4 passes (publisher seals, router opens and seals, subscriber "
        f"opens) = {4 * lo:.2f} ms of CPU; with the two ends of each link on two free cores, "
        f"2 passes on the critical path = {2 * lo:.2f} ms; ratio floor "
        f"{(tcp_med + 2 * lo) / tcp_med:.2f} .. {(tcp_med + 4 * lo) / tcp_med:.2f} at this run's "
        f"tcp median {tcp_med:.2f} ms (copies into and out of records not included)"
    )
    if layout == "processes":
        print_measured_floor(variants["tcp"], variants["tls + mTLS + ACL"])
    tls = np.asarray(variants["tls + mTLS + ACL"].samples[WARMUP:])
    result(
        "tls_hop",
        tls,
        "ms",
        float(np.median(tls) / tcp_med),
        f"one hop of {payload.title} over TLS + mTLS + ACL / plain TCP, medians, layout {layout}",
    )


def print_measured_floor(tcp: ProcHop, tls: ProcHop) -> None:
    """The floor again from what TLS cost each process in this run (median CPU per frame over
    tcp's): the router is store-and-forward (it reassembles the frame before it sends it on), so
    the hops run one after the other, and within a hop the best case is the two ends working in
    parallel on the two cores: extra = max(publisher, router/2) + max(router/2, subscriber)."""
    extra = {  # below zero is noise
        role: max(0.0, np.median(tls.cpu_ms[role][WARMUP:]) - np.median(tcp.cpu_ms[role][WARMUP:]))
        for role in tls.cpu_ms
    }
    half = extra["router"] / 2
    overlap = max(extra["publisher"], half) + max(half, extra["subscriber"])
    serial = sum(extra.values())
    tcp_med = float(np.median(tcp.samples[WARMUP:]))
    got = float(np.median(tls.samples[WARMUP:])) - tcp_med
    print(
        "TLS's extra CPU per frame measured here (rustls in zenoh: AEAD and record copies): "
        + "  ".join(f"{role} {ms:+.2f}" for role, ms in extra.items())
        + f" ms; on the critical path {overlap:.2f} ms with each link's ends in parallel, "
        f"{serial:.2f} ms one after the other: ratio floor {(tcp_med + overlap) / tcp_med:.2f} "
        f".. {(tcp_med + serial) / tcp_med:.2f}; measured extra {got:.2f} ms "
        f"(ratio {(tcp_med + got) / tcp_med:.2f})"
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=300, help="frames per variant (default 300)")
    p.add_argument("--rate", type=float, default=15.0, help="frames/s per variant (default 15)")
    p.add_argument(
        "--layout",
        choices=("processes", "inprocess"),
        default="processes",
        help="router, publisher and subscriber each in its own process, as deployed (default), "
        "or all in this one",
    )
    p.add_argument(
        "--payload",
        choices=("frame", "rgb-jpeg"),
        default="frame",
        help="the camera frame, RGB + depth, 1.5 MB (default), or the RGB-only JPEG a detector "
        "on another host receives with ingest's --rgb-jpeg 80",
    )
    p.add_argument("--shm", action="store_true", help="keep zenoh's shared memory on (same host)")
    p.add_argument(
        "--cfg",
        metavar="KEY:VALUE",
        action="append",
        default=[],
        help="a zenoh config change for every session (repeatable), e.g. "
        "'transport/link/rx/buffer_size:131072'",
    )
    p.add_argument(
        "--tls-cfg",
        metavar="KEY:VALUE",
        action="append",
        default=[],
        help="a zenoh config change for the TLS variants' sessions only (repeatable)",
    )
    add_quick(p)
    a = p.parse_args()
    if a.quick:
        a.frames, a.rate = 15, 30.0
    try:
        raise SystemExit(
            run_main(lambda: main(a.frames, a.rate, a.layout, a.payload, a.shm, a.cfg, a.tls_cfg))
        )
    except ConfigError as e:
        p.exit(2, f"bench_tls: {e}\n")
