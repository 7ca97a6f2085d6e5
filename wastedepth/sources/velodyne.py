"""Velodyne sources: live packets on a UDP socket, and the UDP payloads of a pcap capture.

Both feed :class:`wastedepth.sources.velodyne_packets.PacketDecoder` and yield one
:class:`ScanEvent` per
revolution. The pcap reader is the standard library's ``struct`` over the classic libpcap format
(microsecond or nanosecond magic, either byte order; Ethernet with 802.1Q tags, Linux cooked,
raw IP or BSD loopback links; IPv4 or IPv6 UDP): the format is small and fixed, and reading it
here lets a truncated file be reported at construction with its name and offset.
"""

from __future__ import annotations

import os
import selectors
import socket
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from wastedepth.errors import InputError
from wastedepth.sources.base import LIDAR, CalibParts, ScanEvent, Source
from wastedepth.sources.velodyne_packets import PacketDecoder

_RCVBUF_BYTES = 8 << 20  # ~5 s of VLP-16 packets: a busy ingest must not lose them in the kernel
_MAX_DATAGRAM = 65535

_MAGIC = {  # first 4 bytes of a libpcap file -> (byte order, ns per timestamp fraction unit)
    b"\xd4\xc3\xb2\xa1": ("<", 1000),
    b"\xa1\xb2\xc3\xd4": (">", 1000),
    b"\x4d\x3c\xb2\xa1": ("<", 1),
    b"\xa1\xb2\x3c\x4d": (">", 1),
}
_PCAPNG = b"\x0a\x0d\x0d\x0a"
_LINK_ETHERNET, _LINK_NULL, _LINK_RAW, _LINK_SLL, _LINK_IPV4, _LINK_LOOP = 1, 0, 101, 113, 228, 108


class PcapError(InputError):
    """A pcap file that cannot be read: not a pcap, an unsupported link type, truncated."""


def _udp_payload(link: int, frame: bytes, port: int) -> bytes | None:
    """The UDP payload of one captured frame if it is addressed to ``port``, else None."""
    if link == _LINK_ETHERNET:
        off, ethertype = 14, int.from_bytes(frame[12:14], "big")
        while ethertype in (0x8100, 0x88A8) and len(frame) >= off + 4:  # VLAN tags
            ethertype, off = int.from_bytes(frame[off + 2 : off + 4], "big"), off + 4
        version = {0x0800: 4, 0x86DD: 6}.get(ethertype)
    elif link == _LINK_SLL:
        off = 16
        version = {0x0800: 4, 0x86DD: 6}.get(int.from_bytes(frame[14:16], "big"))
    elif link in (_LINK_NULL, _LINK_LOOP):
        off = 4
        version = 4 if frame[:4] in (b"\x02\0\0\0", b"\0\0\0\x02") else 6
    else:  # raw IP
        off = 0
        version = frame[0] >> 4 if frame else None
    if version == 4 and len(frame) >= off + 20 and frame[off + 9] == 17:
        if int.from_bytes(frame[off + 6 : off + 8], "big") & 0x1FFF:
            return None  # a later fragment: no UDP header
        off += (frame[off] & 0x0F) * 4
    elif version == 6 and len(frame) >= off + 40 and frame[off + 6] == 17:
        off += 40
    else:
        return None
    if len(frame) < off + 8 or int.from_bytes(frame[off + 2 : off + 4], "big") != port:
        return None
    length = int.from_bytes(frame[off + 4 : off + 6], "big")
    return frame[off + 8 : off + max(length, 8)]


def read_pcap_udp(f: BinaryIO, port: int, name: str = "pcap") -> Iterator[tuple[int, bytes]]:
    """(capture time ns since the epoch, UDP payload) of each packet to ``port`` in a libpcap
    stream, in file order. A bad header or a truncated record raises :class:`PcapError` naming
    ``name`` (the file) and the byte offset."""
    head = f.read(24)
    if head[:4] == _PCAPNG:
        raise PcapError(f"{name}: pcapng is not supported; convert it with `editcap -F pcap`")
    if len(head) < 24 or head[:4] not in _MAGIC:
        raise PcapError(f"{name}: not a pcap file (magic {head[:4].hex() or 'missing'})")
    order, frac_ns = _MAGIC[head[:4]]
    link = struct.unpack(order + "I", head[20:24])[0] & 0x0FFFFFFF
    if link not in (_LINK_ETHERNET, _LINK_NULL, _LINK_RAW, _LINK_SLL, _LINK_IPV4, _LINK_LOOP):
        raise PcapError(f"{name}: unsupported link type {link} (Ethernet, SLL, raw IP, loopback)")
    record = struct.Struct(order + "IIII")
    offset = 24
    while True:
        rec = f.read(16)
        if not rec:
            return
        if len(rec) < 16:
            raise PcapError(f"{name}: truncated: record header at byte {offset} is cut short")
        sec, frac, caplen, _ = record.unpack(rec)
        frame = f.read(caplen)
        if len(frame) < caplen:
            raise PcapError(
                f"{name}: truncated: record at byte {offset} holds {len(frame)} of {caplen} bytes"
            )
        offset += 16 + caplen
        payload = _udp_payload(link, frame, port)
        if payload is not None:
            yield sec * 1_000_000_000 + frac * frac_ns, payload


class PcapSource(Source):
    """Velodyne packets from a libpcap capture, decoded as they would be live (``live=False``).

    Construction reads the whole file once: a missing, non-pcap or truncated file, or one with
    no UDP packets to ``port``, raises :class:`InputError` with one line naming it; the first
    data packet decides the LiDAR model when ``model`` is None. :meth:`events` yields one
    :class:`ScanEvent` per revolution (the last, partial one at the end included), stamped in
    the sensor's clock (the capture times anchor its hour), unpaced, and may be called again.
    """

    live = False
    kinds = frozenset({LIDAR})

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        port: int = 2368,
        model: str | None = None,
        calib_file: str | None = None,
        cut_azimuth_deg: float | None = None,
    ):
        self.path = Path(path)
        self.port = int(port)
        self.name = f"pcap:{self.path.name}"
        self._options = dict(model=model, calib_file=calib_file, cut_azimuth_deg=cut_azimuth_deg)
        self._closed = threading.Event()
        peek = PacketDecoder(**self._options)  # validates model and calibration first
        if not self.path.is_file():
            raise InputError(f"{self.path}: file not found")
        first = last = None
        n = 0
        for t_ns, payload in self.packets():
            if peek.lidar_model is None:
                peek.feed(payload, t_ns)  # the first data packet's factory byte fixes the model
            first = t_ns if first is None else first
            last, n = t_ns, n + 1
        if first is None:
            raise InputError(f"{self.path}: no UDP packets to port {self.port}")
        if peek.lidar_model is None:
            raise InputError(
                f"{self.path}: none of the {n} packets to port {self.port} is a data packet of "
                f"a known Velodyne model (dropped as {_reason(peek.stats)})"
            )
        self._lidar = peek.lidar_model
        span = last - first
        self.loop_period_ns = span + span // (n - 1) if n > 1 else None
        self._decoder: PacketDecoder | None = None
        self._totals: dict[str, int] = {}

    def packets(self) -> Iterator[tuple[int, bytes]]:
        """(capture time ns, payload) of every UDP packet to the port, in file order (for a
        pacer that replays the raw packets, or a test that sends them)."""
        with open(self.path, "rb") as f:
            yield from read_pcap_udp(f, self.port, str(self.path))

    def calib_parts(self) -> CalibParts:
        return CalibParts(lidar=self._lidar)

    def events(self) -> Iterator[ScanEvent]:
        if self._decoder is not None:
            for k, v in self._decoder.stats.items():
                self._totals[k] = self._totals.get(k, 0) + v
        decoder = self._decoder = PacketDecoder(**self._options)
        seq = 0
        for t_ns, payload in self.packets():
            if self._closed.is_set():
                return
            for scan in decoder.feed(payload, t_ns):
                yield ScanEvent(scan, seq=seq)
                seq += 1
        for scan in decoder.flush():
            yield ScanEvent(scan, seq=seq)

    def close(self) -> None:
        self._closed.set()

    def stats(self) -> dict[str, int]:
        """The decoder's counters summed over every pass of :meth:`events`."""
        now = self._decoder.stats if self._decoder is not None else {}
        return {k: self._totals.get(k, 0) + now.get(k, 0) for k in {**self._totals, **now}}


def _reason(stats: dict[str, int]) -> str:
    reasons = [k for k in ("bad_size", "bad_flags", "unknown_model") if stats.get(k)]
    return reasons[0] if reasons else "undecodable"


class VelodyneUdpSource(Source):
    """Live Velodyne data packets on a UDP socket bound to ``host:port`` (``0.0.0.0:2368`` on a
    robot; tests bind 127.0.0.1 and a free port).

    :meth:`events` yields a :class:`ScanEvent` per revolution as it completes, with
    ``arrival_ns`` the host time at which the packet of its first firing arrived; it ends when
    :meth:`close` is called from another thread. Counters: the decoder's (``decode_errors``,
    ``packets_dropped`` from gaps in the packets' own timestamps, ``out_of_order``, ...) and
    ``socket_errors``.
    """

    live = True
    kinds = frozenset({LIDAR})

    def __init__(
        self,
        host: str,
        port: int = 2368,
        *,
        model: str | None = None,
        calib_file: str | None = None,
        cut_azimuth_deg: float | None = None,
    ):
        self.decoder = PacketDecoder(model, calib_file, cut_azimuth_deg)
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
            family, _, _, _, addr = infos[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except (OSError, OverflowError) as e:
            raise InputError(f"velodyne-udp {host}:{port}: {e}") from None
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            sock.bind(addr)
        except OSError as e:
            sock.close()
            raise InputError(f"velodyne-udp {host}:{port}: cannot bind: {e.strerror}") from None
        sock.setblocking(False)
        self._sock = sock
        self.address = sock.getsockname()[:2]
        self.name = f"velodyne-udp:{host}:{self.address[1]}"
        self._wake_r, self._wake_w = socket.socketpair()
        self._lock = threading.Lock()
        self._closed = False
        self._running = False
        self._socket_errors = 0

    def calib_parts(self) -> CalibParts:
        return CalibParts(lidar=self.decoder.lidar_model)

    def events(self) -> Iterator[ScanEvent]:
        with self._lock:
            if self._closed or self._running:
                return
            self._running = True
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ)
        sel.register(self._wake_r, selectors.EVENT_READ)
        buf = bytearray(_MAX_DATAGRAM)
        view = memoryview(buf)
        seq = 0
        try:
            while not self._closed:
                sel.select()
                while not self._closed:
                    try:
                        n = self._sock.recv_into(buf)
                    except BlockingIOError:
                        break
                    except OSError:
                        self._socket_errors += 1
                        break
                    arrival_ns = time.time_ns()
                    for scan in self.decoder.feed(view[:n], arrival_ns):
                        arrival = self.decoder.arrival_ns_of(scan.stamp_ns)
                        arrival = arrival_ns if arrival is None else arrival
                        yield ScanEvent(scan, arrival_ns=arrival, seq=seq)
                        seq += 1
        finally:
            sel.close()
            with self._lock:
                self._running = False
                self._release()

    def _release(self) -> None:
        if self._closed and not self._running and self._sock.fileno() >= 0:
            self._sock.close()
            self._wake_r.close()
            self._wake_w.close()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass
            self._release()

    def stats(self) -> dict[str, int]:
        return {**self.decoder.stats, "socket_errors": self._socket_errors}
