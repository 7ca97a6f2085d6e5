"""Benchmark: one hop of a 640x480 RGB + z16 depth frame over mutual TLS against plain TCP.

Prints numbers; asserts nothing. Three routers in this process on loopback: plain TCP, TLS with
mutual authentication and the generated access control (what ``--secure`` runs), and TLS without
the access control (to tell the encryption's cost from the ACL's). Each has a publisher and a
subscriber session as Zenoh clients (the secure topology: every message crosses the router), with
robot certificates made here. The variants are interleaved frame by frame, so machine load hits
them alike. One sample: from the arrays to a CameraFrame, msgpack, publish, router, receive,
validation, numpy views (the services' transport end to end), in ms, and the CPU time (user +
sys, every thread of this process) it took.

Then where TLS's extra time goes: the cipher suite the sessions negotiate (read from the
router's ServerHello, sent in clear, through a loopback relay), and the floor: a frame crossing
the router is encrypted twice and decrypted twice (publisher -> router -> subscriber), each
pass an AEAD over the frame in 16 KiB TLS records plus a copy of it into or out of a record,
measured here with the ``cryptography`` library (OpenSSL) for the suites TLS 1.3 offers.

    python benchmarks/bench_tls.py --frames 300 --rate 15
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from cryptography.hazmat.primitives.ciphers.aead import AESGCM, ChaCha20Poly1305
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.messages import CameraFrame

from wastedepth.certs import Identity
from wastedepth.secure import tls_overrides
from wastedepth.transport import Rejects, Transport, make_config

ROBOT = "bench"
WARMUP = 10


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


class Hop:
    """A router, a publisher and a subscriber session; ``send`` times one frame end to end."""

    def __init__(self, router_cfg: list[str], node_cfg: list[str]):
        self.router = Transport.open(make_config(cfg=router_cfg))
        self.tx = Transport.open(make_config(cfg=node_cfg))
        self.rx = Transport.open(make_config(cfg=node_cfg))
        self.got = threading.Event()
        self.t0 = 0
        self.seq = 0
        self.late = 0
        self.port: int | None = None  # the router's, for negotiated_suite
        self.samples: list[float] = []
        self.cpu_ms: list[float] = []
        self.cpu0 = 0.0
        self.rejects = Rejects()
        self.rx.subscribe(keys.camera_frame(ROBOT), CameraFrame, self._on, self.rejects)
        self.pub = self.tx.publisher(keys.camera_frame(ROBOT))

    def _on(self, key, msg: CameraFrame) -> None:
        msg.rgb.to_numpy()
        msg.depth.to_numpy()
        if msg.seq != self.seq:  # a frame given up on, arriving after the next was sent
            self.late += 1
            return
        self.samples.append((time.perf_counter_ns() - self.t0) / 1e6)
        self.cpu_ms.append((time.process_time() - self.cpu0) * 1e3)
        self.got.set()

    def send(self, rgb: np.ndarray, depth: np.ndarray, timeout: float = 2.0) -> bool:
        self.got.clear()
        self.seq += 1
        i = self.seq
        self.cpu0 = time.process_time()
        self.t0 = time.perf_counter_ns()
        self.pub.put(
            CameraFrame(
                robot=ROBOT,
                frame_id=f"b-{i}",
                seq=i,
                stamp_ns=time.time_ns(),
                rgb=Image.rgb(rgb),
                depth=Image.depth(depth),
                published_ns=time.time_ns(),
            )
        )
        return self.got.wait(timeout)

    def close(self) -> None:
        for t in (self.tx, self.rx, self.router):
            t.close()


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


def hops(cert_dir: Path, shm: bool) -> dict[str, Hop]:
    """The three variants, each on its own free loopback port.

    Without ``shm``, Zenoh's shared memory is off in every session: on one host it would carry
    the frame's bytes beside the link, TLS or not, while TLS is for links between hosts.
    """
    extra = [] if shm else ["transport/shared_memory/enabled:false"]
    tcp = f"tcp/127.0.0.1:{free_port()}"
    plain_router = ['mode:"router"', f"listen/endpoints:{json.dumps([tcp])}", *extra]
    plain_node = ['mode:"client"', f"connect/endpoints:{json.dumps([tcp])}", *extra]
    out = {"tcp": Hop(plain_router, plain_node)}
    ident = [Identity("robot", ROBOT)]
    for name, acl in (("tls + mTLS + ACL", True), ("tls + mTLS, no ACL", False)):
        ep = f"tls/127.0.0.1:{free_port()}"
        router = tls_overrides(cert_dir, "robot", ROBOT, router=True, endpoint=ep, acl=ident)
        if not acl:
            del router["access_control"]
        node = tls_overrides(cert_dir, "robot", ROBOT, endpoint=ep)
        out[name] = Hop(_cfg(router) + extra, _cfg(node) + extra)
        out[name].port = int(ep.rsplit(":", 1)[1])
    return out


def main(frames: int, rate_hz: float, shm: bool = False) -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), np.uint8)
    depth = rng.integers(0, 6000, (480, 640), np.uint16)
    with tempfile.TemporaryDirectory() as d:
        variants = hops(Path(d), shm)
        load = (0.0, 0.0, 0.0)
        suite = "unknown"
        try:
            for h in variants.values():  # routes learnt before timing
                deadline = time.monotonic() + 10
                while not h.send(rgb, depth, 0.2) and time.monotonic() < deadline:
                    pass
                h.samples.clear()
                h.cpu_ms.clear()
                h.late = 0
            lost = dict.fromkeys(variants, 0)
            for _ in range(frames + WARMUP):
                for name, h in variants.items():
                    lost[name] += not h.send(rgb, depth)
                    time.sleep(1.0 / rate_hz)
            load = os.getloadavg()
            suite = negotiated_suite(variants["tls + mTLS + ACL"].port, Path(d))
        finally:
            for h in variants.values():
                h.close()
    nbytes = rgb.nbytes + depth.nbytes
    print(f"one hop, 640x480 RGB + z16 depth ({nbytes:,} B), through a router")
    print(
        f"on loopback, {frames} frames per variant interleaved at {rate_hz:g} Hz each, "
        f"shared memory {'on' if shm else 'off'}; load average {load[0]:.1f} {load[1]:.1f}"
    )
    base = np.asarray(variants["tcp"].samples[WARMUP:])
    base_cpu = np.asarray(variants["tcp"].cpu_ms[WARMUP:])
    for name, h in variants.items():
        v = np.asarray(h.samples[WARMUP:])
        cpu = np.asarray(h.cpu_ms[WARMUP:])
        rejected = sum(h.rejects.snapshot().values())
        print(stats(name, v) + f"  lost {lost[name]} (late {h.late})  rejected {rejected}")
        print(f"{'':<26} CPU (user+sys, all threads) median {np.median(cpu):.2f} ms per frame")
        if name != "tcp":
            print(
                f"{'':<26} ratio to tcp: median {np.median(v) / np.median(base):.2f}  "
                f"p99 {np.percentile(v, 99) / np.percentile(base, 99):.2f}  (goal <= 1.2)  "
                f"CPU {np.median(cpu) / np.median(base_cpu):.2f}"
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


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=300, help="frames per variant (default 300)")
    p.add_argument("--rate", type=float, default=15.0, help="frames/s per variant (default 15)")
    p.add_argument("--shm", action="store_true", help="keep zenoh's shared memory on (same host)")
    a = p.parse_args()
    main(a.frames, a.rate, a.shm)
