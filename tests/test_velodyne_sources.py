"""VelodyneUdpSource over real loopback UDP and PcapSource on the real capture."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest

from wastedepth.errors import InputError

pytest.importorskip("velodyne_decoder")

from wastedepth.sources.velodyne import PcapError, PcapSource, VelodyneUdpSource  # noqa: E402
from wastedepth.sources.velodyne_packets import PAYLOAD_BYTES, PacketDecoder  # noqa: E402

PCAP = "velodyne_vlp16_packets/velodyne_vlp16.pcap"


@pytest.fixture
def pcap(shared_data):
    return shared_data / PCAP


def expected_scans(payloads, **options) -> list[int]:
    """Point counts of the revolutions a packet stream completes (no end-of-stream flush)."""
    dec = PacketDecoder(**options)
    return [len(s) for p in payloads for s in dec.feed(p)]


class Receiver:
    """Runs ``source.events()`` on a thread; ``wait(n)`` blocks until n events came."""

    def __init__(self, source):
        self.source, self.events = source, []
        self._cond = threading.Condition()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        for ev in self.source.events():
            with self._cond:
                self.events.append(ev)
                self._cond.notify_all()

    def wait(self, n: int, timeout: float = 60.0) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: len(self.events) >= n, timeout)

    def stop(self) -> None:
        self.source.close()
        self.thread.join(10)
        assert not self.thread.is_alive(), "close() did not unblock events()"


def wait_until(condition, timeout: float = 60.0) -> bool:
    """Poll ``condition`` until it holds (the source counts packets, it has no per-packet event)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def replay(address, packets: list[tuple[int, bytes]]) -> None:
    """Send payloads to ``address`` at their recorded timing (capture ns) on loopback."""
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start, t0 = time.monotonic_ns(), packets[0][0]
    for t_ns, payload in packets:
        delay = (start + t_ns - t0 - time.monotonic_ns()) / 1e9
        if delay > 0:
            time.sleep(delay)
        tx.sendto(payload, address)
    tx.close()


def test_udp_replay_of_the_capture_gives_one_scan_per_revolution(pcap):
    packets = list(PcapSource(pcap, model="vlp16").packets())
    payloads = [p for _, p in packets]
    want = expected_scans(payloads, model="vlp16")
    assert want == [18154]  # the capture holds one whole revolution (and a bit)
    src = VelodyneUdpSource("127.0.0.1", 0, model="vlp16")
    rx = Receiver(src)
    sent_ns = time.time_ns()
    replay(src.address, [(packets[0][0], b"not a velodyne packet")] + packets)
    assert rx.wait(len(want)), f"got {len(rx.events)} of {len(want)} scans"
    assert wait_until(lambda: src.stats()["packets"] == len(packets)), src.stats()
    rx.stop()
    assert [len(e.scan) for e in rx.events] == want
    ev = rx.events[0]
    assert ev.seq == 0 and len(np.unique(ev.scan.ring)) == 16
    # Arrival: host time of the first firing's packet, in the replay's window.
    assert sent_ns <= ev.arrival_ns <= time.time_ns()
    stats = src.stats()
    assert stats["decode_errors"] == 1 and stats["bad_size"] == 1
    assert stats["packets_dropped"] == 0 and stats["out_of_order"] == 0
    assert src.calib_parts().lidar.n_rings == 16


def test_udp_replay_of_the_recording_at_its_own_timing(shared_data):
    raw = (shared_data / "velodyne_vlp16_packets" / "recording.bin").read_bytes()
    payloads = [raw[i : i + PAYLOAD_BYTES] for i in range(0, len(raw), PAYLOAD_BYTES)]
    us = [int.from_bytes(p[1200:1204], "little") for p in payloads]
    want = expected_scans(payloads, cut_azimuth_deg=200.0)
    src = VelodyneUdpSource("127.0.0.1", 0, cut_azimuth_deg=200.0)
    rx = Receiver(src)
    replay(src.address, [(u * 1000, p) for u, p in zip(us, payloads, strict=True)])
    assert rx.wait(len(want)), f"got {len(rx.events)} of {len(want)} scans"
    rx.stop()
    # 13 revolutions cut at 200 degrees after the partial first one
    assert [len(e.scan) for e in rx.events] == want and len(want) == 14
    assert [e.seq for e in rx.events] == list(range(14))
    stamps = [e.scan.stamp_ns for e in rx.events]
    assert np.all(np.diff(stamps) > 0)
    # The sensor's hour is the one nearest the host clock: stamps within half an hour of it.
    assert all(abs(e.scan.stamp_ns - e.arrival_ns) < 1_800_000_000_000 for e in rx.events)
    assert src.stats()["packets_dropped"] == 0 and src.stats()["out_of_order"] == 0


def test_udp_close_unblocks_an_idle_source_and_is_idempotent():
    src = VelodyneUdpSource("127.0.0.1", 0)
    rx = Receiver(src)
    rx.stop()
    src.close()
    assert rx.events == [] and list(src.events()) == []


def test_udp_port_in_use_is_one_clear_error():
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        with pytest.raises(InputError, match=f"velodyne-udp 127.0.0.1:{port}: cannot bind"):
            VelodyneUdpSource("127.0.0.1", port)
    finally:
        holder.close()


def test_pcap_source_decodes_the_capture_and_restarts(pcap):
    src = PcapSource(pcap, model="vlp16")
    assert src.name == "pcap:velodyne_vlp16.pcap" and not src.live and src.kinds == {"lidar"}
    assert src.calib_parts().lidar.name == "VLP-16"
    first = list(src.events())
    again = list(src.events())  # a --loop calls events() again
    assert [len(e.scan) for e in first] == [18154, 1425] == [len(e.scan) for e in again]
    assert [e.scan.stamp_ns for e in first] == [e.scan.stamp_ns for e in again]
    assert all(e.arrival_ns is None for e in first)
    assert src.stats()["packets"] == 2 * 84 and src.stats()["decode_errors"] == 0
    # 84 packets 1.327 ms apart: the loop period is 84 packet intervals.
    assert src.loop_period_ns == pytest.approx(84 * 1_327_104, rel=0.01)
    # The capture times anchor the sensor's hour.
    t_capture = next(iter(src.packets()))[0]
    assert abs(first[0].scan.stamp_ns - t_capture) < 1_800_000_000_000


def test_pcap_without_forcing_reads_the_factory_byte(pcap):
    src = PcapSource(pcap)
    assert src.calib_parts().lidar.name == "HDL-32E"


def test_pcap_close_ends_events(pcap):
    src = PcapSource(pcap, model="vlp16", cut_azimuth_deg=0.0)
    it = src.events()
    next(it)
    src.close()
    assert list(it) == []


def _truncate(src, dst, n: int):
    dst.write_bytes(src.read_bytes()[:n])
    return dst


@pytest.mark.parametrize(
    ("size", "message"),
    [
        (0, "not a pcap file"),
        (10, "not a pcap file"),
        (24 + 10, "truncated: record header at byte 24 is cut short"),
        (24 + 16 + 600, "truncated: record at byte 24 holds 600 of"),
        (-100, "truncated: record at byte"),
    ],
)
def test_truncated_pcap_is_one_clear_error(pcap, tmp_path, size, message):
    n = size if size >= 0 else pcap.stat().st_size + size
    bad = _truncate(pcap, tmp_path / "cut.pcap", n)
    with pytest.raises(PcapError, match=message) as e:
        PcapSource(bad, model="vlp16")
    assert str(e.value).startswith(str(bad)) and "\n" not in str(e.value)


def test_other_bad_files(shared_data, pcap, tmp_path):
    with pytest.raises(InputError, match="nope.pcap: file not found"):
        PcapSource(tmp_path / "nope.pcap")
    with pytest.raises(PcapError, match="recording.bin: not a pcap file"):
        PcapSource(shared_data / "velodyne_vlp16_packets" / "recording.bin")
    with pytest.raises(InputError, match="no UDP packets to port 9999"):
        PcapSource(pcap, port=9999)
    # Port 8308 carries the 16 position packets: none is a data packet.
    with pytest.raises(InputError, match="none of the 16 packets to port 8308.*bad_size"):
        PcapSource(pcap, port=8308)
    ng = tmp_path / "capture.pcapng"
    ng.write_bytes(b"\x0a\x0d\x0d\x0a" + bytes(40))
    with pytest.raises(PcapError, match="pcapng is not supported"):
        PcapSource(ng)


def test_pcap_link_types_and_byte_orders(pcap, tmp_path):
    """The same payloads in a big-endian, nanosecond, raw-IPv4 capture decode the same."""
    packets = list(PcapSource(pcap, model="vlp16").packets())
    out = bytearray(struct.pack(">IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 228))
    for t_ns, payload in packets:
        udp = struct.pack(">HHHH", 2368, 2368, 8 + len(payload), 0) + payload
        ip = struct.pack(
            ">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0, bytes(4), bytes(4)
        )
        frame = ip + udp
        out += struct.pack(">IIII", t_ns // 10**9, t_ns % 10**9, len(frame), len(frame)) + frame
    raw_ip = tmp_path / "raw.pcap"
    raw_ip.write_bytes(bytes(out))
    src = PcapSource(raw_ip, model="vlp16")
    assert list(src.packets()) == packets
    assert [len(e.scan) for e in src.events()] == [18154, 1425]
