"""wastedepth.sources.velodyne_packets on real VLP-16 packets, against velodyne-decoder itself and
the raw bytes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.errors import CalibrationError, InputError
from wastedepth.io import read_pcd
from wastedepth.sensors import VLP16
from wastedepth.sources.velodyne_packets import (
    PAYLOAD_BYTES,
    PacketDecoder,
    camera_azimuth_deg,
    model_key,
    point_azimuth_deg,
)

vd = pytest.importorskip("velodyne_decoder")
pytest.importorskip("rosbags")

from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from wastedepth.sources.rosbag_types import register_velodyne_msgs  # noqa: E402
from wastedepth.sources.velodyne import read_pcap_udp  # noqa: E402

PACKETS = "velodyne_vlp16_packets"
NEBULA = "velodyne_vlp16_rosbag2_nebula"


@pytest.fixture(scope="module")
def pcap_packets(shared_data) -> list[tuple[int, bytes]]:
    """(capture ns, payload) of the 84 data packets of the real capture (factory byte 0x21)."""
    with open(shared_data / PACKETS / "velodyne_vlp16.pcap", "rb") as f:
        return list(read_pcap_udp(f, 2368))


@pytest.fixture(scope="module")
def recording(shared_data) -> list[bytes]:
    """The 1000 real payloads of recording.bin (factory byte 0x22), laid end to end."""
    raw = (shared_data / PACKETS / "recording.bin").read_bytes()
    return [raw[i : i + PAYLOAD_BYTES] for i in range(0, len(raw), PAYLOAD_BYTES)]


def decode_all(dec: PacketDecoder, payloads, stamps=None):
    scans = []
    for i, p in enumerate(payloads):
        scans += dec.feed(p, None if stamps is None else stamps[i])
    return scans + dec.flush()


def reference(payloads, stamps_s, model=None, cut=None, factory_byte=None):
    """velodyne-decoder's own scans, (N, 8) arrays, with the factory byte set to the model's."""
    config = vd.Config(model=model, cut_angle=cut, timestamp_first_packet=True)
    dec = vd.StreamDecoder(config)
    out = []
    for t, p in zip(stamps_s, payloads, strict=True):
        if factory_byte is not None:
            p = p[:-1] + bytes((factory_byte,))
        r = dec.decode(t, p)
        if r is not None:
            out.append(r[1])
    r = dec.finish()
    return out + ([r[1]] if r is not None else [])


def assert_same_points(scans, ref_clouds, laser_of_ring):
    assert [len(s) for s in scans] == [len(c) for c in ref_clouds]
    for s, c in zip(scans, ref_clouds, strict=True):
        np.testing.assert_array_equal(s.xyz, c[:, :3])
        np.testing.assert_array_equal(s.intensity, c[:, 3])
        np.testing.assert_array_equal(s.ring, laser_of_ring[c[:, 6].astype(int)])
        np.testing.assert_allclose(s.time_s, c[:, 4] - c[:, 4].min(), atol=1e-7)


def test_the_capture_needs_the_model_forced(pcap_packets):
    # velodyne-decoder reads the factory byte 0x21 as an HDL-32E and refuses to force a VLP-16.
    dec = vd.StreamDecoder(vd.Config(model=vd.Model.VLP16))
    with pytest.raises(RuntimeError, match="Expected model ID <34> in packet, got <33>"):
        for t, p in pcap_packets:
            dec.decode(t * 1e-9, p)
    auto = PacketDecoder()
    scans = decode_all(auto, [p for _, p in pcap_packets])
    assert auto.lidar_model.name == "HDL-32E" and auto.lidar_model.n_rings == 32
    assert len(np.unique(np.concatenate([s.ring for s in scans]))) == 32
    for model, scan in (
        (auto.lidar_model, scans[0]),
        (VLP16, decode_all(PacketDecoder(model="vlp16"), [p for _, p in pcap_packets])[0]),
    ):
        assert_rings_index_elevations(model, scan)


def assert_rings_index_elevations(model, scan, far_m: float = 5.0, tol_deg: float = 0.3):
    """Each point's elevation is its ring's in the model, within a fraction of the 1.3-2 degree
    ring spacing (far points: the lasers' few-mm vertical offsets tilt near ones)."""
    far = np.linalg.norm(scan.xyz, axis=1) > far_m
    xyz = scan.xyz[far]
    elev = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    err = np.abs(elev - np.asarray(model.elevations_deg)[scan.ring[far]])
    assert far.sum() > 1000 and err.max() < tol_deg, err.max()


@pytest.mark.parametrize("cut", [None, 90.0, 250.0])
def test_forced_vlp16_capture_gives_velodyne_decoders_points(pcap_packets, cut):
    payloads = [p for _, p in pcap_packets]
    stamps = [t for t, _ in pcap_packets]
    dec = PacketDecoder(model="VLP-16", cut_azimuth_deg=cut)
    scans = decode_all(dec, payloads, stamps)
    model = dec.lidar_model
    assert model.name == "VLP-16" and model.n_rings == 16
    for s in scans:
        assert set(np.unique(s.ring)) == set(range(16))
    ref = reference(payloads, [t * 1e-9 for t in stamps], vd.Model.VLP16, cut, factory_byte=0x22)
    laser_of_ring = np.argsort(model.elevations_deg, kind="stable")
    assert_same_points(scans, ref, laser_of_ring)
    assert dec.stats["packets"] == 84 and dec.stats["decode_errors"] == 0
    assert dec.stats["packets_dropped"] == 0 and dec.stats["out_of_order"] == 0


def raw_returns(payloads):
    """Straight from the VLP-16 layout: (packets, 12, 32) ranges in metres, laser ids (channel
    mod 16), and which returns velodyne-decoder keeps (0.1-200 m)."""
    blocks = np.stack([np.frombuffer(p, np.uint8, count=1200) for p in payloads])
    cells = blocks.reshape(-1, 12, 100)[:, :, 4:].reshape(-1, 12, 32, 3)
    dist_m = (cells[..., 0].astype(np.uint32) | cells[..., 1].astype(np.uint32) << 8) * 0.002
    laser = np.broadcast_to(np.arange(32) % 16, dist_m.shape)
    return dist_m, laser, (dist_m >= 0.1) & (dist_m <= 200.0)


def test_capture_points_match_the_raw_bytes(shared_data, pcap_packets):
    """Independent of velodyne-decoder: every return in the packets is one point, its ring is
    its laser id (channel mod 16), and with the zero-offset VLP16db.yaml |xyz| is its range and
    its elevation is the file's angle for that laser."""
    calib = str(shared_data / PACKETS / "VLP16db.yaml")
    dec = PacketDecoder(model="vlp16", calib_file=calib)
    scans = decode_all(dec, [p for _, p in pcap_packets])
    pts = np.concatenate([s.xyz for s in scans])
    ring = np.concatenate([s.ring for s in scans])
    dist_m, laser, kept = raw_returns([p for _, p in pcap_packets])
    assert len(pts) == kept.sum()
    np.testing.assert_array_equal(
        np.bincount(ring, minlength=16), np.bincount(laser[kept], minlength=16)
    )
    np.testing.assert_allclose(
        np.sort(np.linalg.norm(pts, axis=1)), np.sort(dist_m[kept]), atol=2e-4
    )
    elev = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    want = np.asarray(dec.lidar_model.elevations_deg)[ring]
    assert np.abs(elev - want).max() < 0.01
    assert dec.lidar_model.elevations_deg[:3] == pytest.approx((-15.0, 1.0, -13.0))


def test_recording_bin_gives_velodyne_decoders_points(recording):
    dec = PacketDecoder()  # factory byte 0x22: VLP-16
    scans = decode_all(dec, recording)
    assert dec.lidar_model.name == "VLP-16"
    assert len(scans) == 14  # 13 azimuth wraps in 1000 packets
    us = [int.from_bytes(p[1200:1204], "little") for p in recording]
    ref = reference(recording, [u * 1e-6 for u in us])
    assert_same_points(scans, ref, np.argsort(dec.lidar_model.elevations_deg, kind="stable"))
    # Indoors two lasers see nothing in range; every laser that returns is its own ring.
    ring = np.concatenate([s.ring for s in scans])
    _, laser, kept = raw_returns(recording)
    np.testing.assert_array_equal(
        np.bincount(ring, minlength=16), np.bincount(laser[kept], minlength=16)
    )
    assert len(np.unique(ring)) == 14
    stats = dec.stats
    assert stats["packets"] == 1000 and stats["decode_errors"] == 0
    assert stats["packets_dropped"] == 0 and stats["out_of_order"] == 0
    # No arrival time: stamps are the sensor's microseconds past the hour, first firing first.
    assert scans[0].stamp_ns == us[0] * 1000 + round(float(ref[0][:, 4].min()) * 1e9)
    assert all(0 <= s.time_s.min() and s.time_s.max() < 0.11 for s in scans)
    assert np.all(np.diff([s.stamp_ns for s in scans]) > 0)


@pytest.mark.parametrize("cut", [0.0, 90.0, 359.0])
def test_revolutions_are_cut_at_the_azimuth(recording, cut):
    dec = PacketDecoder(cut_azimuth_deg=cut)
    scans = decode_all(dec, recording)
    whole = decode_all(PacketDecoder(), recording)
    assert sum(map(len, scans)) == sum(map(len, whole))  # the cut moves points, loses none
    for s in scans[1:-1]:  # complete revolutions
        first = s.xyz[np.argmin(s.time_s)]
        last = s.xyz[np.argmax(s.time_s)]
        # They start just past the cut and end within one packet (12 blocks of 0.4 degrees) of it.
        assert (point_azimuth_deg(first[None])[0] - cut) % 360 < 5.3
        assert (point_azimuth_deg(last[None])[0] - cut) % 360 < 5.3
        assert 0.095 < s.time_s.max() < 0.105


def test_bad_packets_are_counted_and_dropped(recording):
    rng = np.random.default_rng(3)
    bad_flag = bytearray(recording[5])
    bad_flag[700] = 0x00  # block 7's 0xFFEE flag
    other_model = recording[6][:-1] + b"\x21"
    garbage = [b"", b"\xff\xee" * 10, rng.bytes(PAYLOAD_BYTES), bytes(bad_flag), other_model]
    stream = list(recording[:300])
    for i, g in enumerate(garbage):
        stream.insert(40 + 50 * i, g)
    dec = PacketDecoder()
    scans = decode_all(dec, stream)
    clean = decode_all(PacketDecoder(), recording[:300])
    assert [len(s) for s in scans] == [len(s) for s in clean]
    for a, b in zip(scans, clean, strict=True):
        np.testing.assert_array_equal(a.xyz, b.xyz)
    stats = dec.stats
    assert stats["decode_errors"] == 5
    assert (stats["bad_size"], stats["bad_flags"], stats["unknown_model"]) == (2, 2, 1)
    assert stats["packets"] == 300


def test_lost_and_out_of_order_packets_are_counted(recording):
    stream = list(recording[:400])
    del stream[100:105]  # 5 lost
    stream[200], stream[201] = stream[201], stream[200]  # one arrives late
    dec = PacketDecoder()
    decode_all(dec, stream)
    assert dec.stats["packets_dropped"] == 5 + 1  # the late one's slot is a gap when it is skipped
    assert dec.stats["out_of_order"] == 1


def _with_us(payload: bytes, us: int) -> bytes:
    return payload[:1200] + (us % 3_600_000_000).to_bytes(4, "little") + payload[1204:]


def test_sensor_time_is_continuous_across_the_hour(recording):
    start = 3_600_000_000 - 200 * 1327  # the hour wraps at the 200th packet
    stream = [_with_us(p, start + 1327 * i) for i, p in enumerate(recording[:500])]
    arrival = 1_700_000_000_000_000_000
    dec = PacketDecoder()
    scans = decode_all(dec, stream, [arrival + 1_327_000 * i for i in range(500)])
    stamps = np.array([s.stamp_ns for s in scans])
    assert np.all(np.diff(stamps) > 0) and np.all(np.diff(stamps) < 120_000_000)
    assert dec.stats["out_of_order"] == 0 and dec.stats["packets_dropped"] == 0
    assert dec.stats["clock_resets"] == 0
    # The hour is the one nearest the host time of the first packet.
    assert abs(stamps[0] - arrival) < 1_800_000_000_000
    assert (stamps[0] // 1000) % 3_600_000_000 >= start


def test_sensor_clock_reset_is_not_out_of_order(recording):
    stream = [_with_us(p, 1_000_000_000 + 1327 * i) for i, p in enumerate(recording[:100])]
    stream += [_with_us(p, 1327 * i) for i, p in enumerate(recording[100:200])]  # 1000 s back
    stream += [_with_us(p, 900_000_000 + 1327 * i) for i, p in enumerate(recording[200:300])]
    dec = PacketDecoder()
    scans = decode_all(dec, stream)
    stats = dec.stats
    assert stats["clock_resets"] == 2  # back 1000 s, then 900 s ahead
    assert stats["out_of_order"] == 0 and stats["packets_dropped"] == 0
    assert sum(map(len, scans)) == sum(map(len, decode_all(PacketDecoder(), recording[:300])))


def _nebula_scans(shared_data):
    store = get_typestore(Stores.ROS2_HUMBLE)
    register_velodyne_msgs(store)
    register_velodyne_msgs(store)  # idempotent
    with Reader(shared_data / NEBULA / "1673400471837873222") as reader:
        return [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()]


def nearest_m(query: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) distance from each query point to its nearest point (exact, brute force in C++)."""
    matches = cv2.BFMatcher(cv2.NORM_L2).match(
        np.ascontiguousarray(query, np.float32), np.ascontiguousarray(points, np.float32)
    )
    return np.array([m.distance for m in sorted(matches, key=lambda m: m.queryIdx)])


def test_nebula_bag_matches_the_reference_decoding(shared_data):
    msgs = _nebula_scans(shared_data)
    assert len(msgs) == 4
    dec = PacketDecoder()
    for msg in msgs:
        stamps = [p.stamp.sec * 1_000_000_000 + p.stamp.nanosec for p in msg.packets]
        scan = dec.decode_packets([p.data for p in msg.packets], stamps)
    header_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    ref = read_pcd(shared_data / NEBULA / "1673400472138016708.pcd")
    assert len(ref) == 14831
    assert dec.lidar_model.name == "VLP-16"
    assert set(np.unique(scan.ring)) <= set(range(16)) and len(np.unique(scan.ring)) >= 14
    near = nearest_m(ref.xyz, scan.xyz) < 0.03
    assert near.mean() >= 0.995, f"{near.mean():.4f} of the reference points within 3 cm"
    assert (nearest_m(scan.xyz, ref.xyz) < 0.03).mean() >= 0.99
    stats = dec.stats
    assert stats["scans"] == 4 and stats["decode_errors"] == 0
    assert stats["packets_dropped"] == 0 and stats["out_of_order"] == 0
    # A free-running sensor clock: the nearest hour to the host stamp, then unwrapped.
    assert abs(scan.stamp_ns - header_ns) < 1_800_000_000_000
    assert 0 <= scan.time_s.min() and scan.time_s.max() < 0.11


def test_decode_packets_drops_bad_payloads(recording):
    dec = PacketDecoder()
    good = dec.decode_packets(recording[:150])
    mixed = PacketDecoder().decode_packets(recording[:75] + [b"junk"] + recording[75:150])
    np.testing.assert_array_equal(good.xyz, mixed.xyz)
    empty = PacketDecoder().decode_packets([b"junk"], [123])
    assert len(empty) == 0 and empty.stamp_ns == 123
    with pytest.raises(InputError, match="stamps_ns"):
        dec.decode_packets(recording[:2], [1])


def test_models_and_calibration_errors(tmp_path, shared_data):
    assert model_key("vlp16") == model_key("VLP 16") == "vlp16"
    with pytest.raises(InputError, match="unknown Velodyne model 'hdl64'.*VLP-16"):
        PacketDecoder(model="hdl64")
    with pytest.raises(CalibrationError, match="nope.yaml: file not found"):
        PacketDecoder(calib_file=str(tmp_path / "nope.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("lasers: [1, 2\n")
    with pytest.raises(CalibrationError, match="bad.yaml: ") as e:
        PacketDecoder(calib_file=str(bad))
    assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="cut_azimuth_deg"):
        PacketDecoder(cut_azimuth_deg=float("nan"))
    calib = str(shared_data / PACKETS / "VLP16db.yaml")
    dec = PacketDecoder(model="vlp16", calib_file=calib)
    assert dec.lidar_model.n_rings == 16 and dec.lidar_model.elevations_deg[1] == pytest.approx(1)
    with pytest.raises(CalibrationError, match="VLP16db.yaml: 16 lasers, but a HDL-32E has 32"):
        PacketDecoder(model="HDL-32E", calib_file=calib)


def test_auto_model_that_the_calibration_does_not_fit_is_dropped(shared_data, pcap_packets):
    # The capture's byte says HDL-32E (32 lasers): the VLP-16 calibration cannot decode it.
    dec = PacketDecoder(calib_file=str(shared_data / PACKETS / "VLP16db.yaml"))
    assert decode_all(dec, [p for _, p in pcap_packets]) == []
    assert dec.stats["unknown_model"] == dec.stats["decode_errors"] == 84
    assert dec.lidar_model is None


def _rotation(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


unit = st.floats(-1, 1, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(unit, unit, unit, unit), st.tuples(unit, unit, unit))
def test_camera_azimuth_is_the_azimuth_of_what_the_camera_sees(q, t):
    if np.linalg.norm(q) < 0.1:
        return
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rotation(q), t
    horizontal = np.hypot(*T[2, :2])
    if horizontal < 1e-3:
        with pytest.raises(CalibrationError):
            camera_azimuth_deg(T)
    if horizontal < 0.05:
        return
    # A point far down the optical axis, taken into the LiDAR frame.
    p_cam = np.array([0.0, 0.0, 1e6, 1.0])
    p_lidar = (np.linalg.inv(T) @ p_cam)[:3]
    got = camera_azimuth_deg(T)
    assert 0 <= got < 360
    diff = (got - point_azimuth_deg(p_lidar[None])[0] + 180) % 360 - 180
    assert abs(diff) < 1e-3


def test_camera_azimuth_rejects_bad_matrices():
    with pytest.raises(CalibrationError, match="T_cam_lidar: expected a finite"):
        camera_azimuth_deg(np.eye(3))
    with pytest.raises(CalibrationError, match="straight up or down"):
        camera_azimuth_deg(np.eye(4))  # optical axis = LiDAR z
