"""``BagSource`` on ``velodyne_msgs/VelodyneScan``: every test of the raw-packet path is here.

They need ``wastedepth.sources.velodyne_packets.PacketDecoder`` and
``wastedepth.sources.rosbag_types`` (the
Velodyne engineer's modules); the real bag is nebula's ROS 2 test bag of VLP-16 packets, which
carries no message definitions (rosbag2 metadata version 5).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from test_bag import T0, kitti_messages, load_kitti, write_bag
from test_rosmsg import ROS1, ROS2, header

from wastedepth.errors import CalibrationError
from wastedepth.io import read_pcd
from wastedepth.sources.bag import BagSource
from wastedepth.sources.base import CameraEvent, ScanEvent
from wastedepth.sources.rosbag_types import VELODYNE_SCAN, register_velodyne_msgs
from wastedepth.sources.velodyne_packets import PacketDecoder

NEBULA = "velodyne_vlp16_rosbag2_nebula"
for _store in (ROS1, ROS2):
    register_velodyne_msgs(_store)


@pytest.fixture(scope="module")
def kitti(shared_data):
    return load_kitti(shared_data)


@pytest.fixture(scope="module")
def nebula(shared_data):
    """The nebula bag's folder and its four revolutions as (payloads, stamps), read here with
    rosbags directly."""
    path = shared_data / NEBULA / "1673400471837873222"
    store = get_typestore(Stores.ROS2_HUMBLE)
    register_velodyne_msgs(store)
    scans = []
    with AnyReader([path], default_typestore=store) as r:
        for conn, _, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            scans.append(
                (
                    [bytes(p.data) for p in msg.packets],
                    [p.stamp.sec * 10**9 + p.stamp.nanosec for p in msg.packets],
                )
            )
    return path, scans


def _within(ref: np.ndarray, pts: np.ndarray, tol: float) -> float:
    """Fraction of ``ref`` points with a point of ``pts`` within ``tol`` metres (exact nearest
    neighbours, OpenCV's brute-force matcher)."""
    matches = cv2.BFMatcher(cv2.NORM_L2).match(
        np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(pts, np.float32)
    )
    return float(np.mean([m.distance <= tol for m in matches]))


def test_nebula_bag_scans_equal_the_decoder_and_the_reference(nebula, shared_data):
    path, packets = nebula
    src = BagSource(path, lidar_model="vlp16")
    assert src.kinds == {"lidar"} and src.lidar_topic == "/velodyne_packets"
    assert src.calib_parts().lidar.n_rings == 16 and src.calib_parts().camera is None
    events = list(src.events())
    assert len(events) == 4 and all(isinstance(e, ScanEvent) for e in events)
    decoder = PacketDecoder(model="vlp16")
    for e, (payloads, stamps) in zip(events, packets, strict=True):
        want = decoder.decode_packets(payloads, stamps)
        np.testing.assert_array_equal(e.scan.xyz, want.xyz)
        np.testing.assert_array_equal(e.scan.ring, want.ring)
        np.testing.assert_array_equal(e.scan.intensity, want.intensity)
        # Stamped on the bag's clock: the ROS stamp of the packet with the first firing (the
        # decoded firing times are the LiDAR's own clock, 25 minutes off the host's here).
        assert e.scan.stamp_ns == decoder.arrival_ns_of(want.stamp_ns) and len(e.scan) > 14_000
        assert stamps[0] <= e.scan.stamp_ns <= stamps[-1] and want.stamp_ns < stamps[0] - 10**12
        rings = set(np.unique(e.scan.ring).tolist())
        assert rings <= set(range(16)) and len(rings) >= 15  # one beam sees nothing indoors
    # nebula's own decoding of the last revolution
    ref = read_pcd(shared_data / NEBULA / "1673400472138016708.pcd").xyz
    assert _within(ref, events[-1].scan.xyz, 0.03) >= 0.995
    assert src.stats()["decode_errors"] == 0


def test_lidar_calib_decodes_the_bags_packets_with_that_file(nebula, shared_data, tmp_path):
    """``--lidar-calib`` reaches a bag's packets (it was ignored for bags); a bad file is one
    error at construction, before any message is read."""
    path, packets = nebula
    calib = str(shared_data / "velodyne_vlp16_packets" / "VLP16db.yaml")  # zero offsets
    events = list(BagSource(path, lidar_model="vlp16", lidar_calib=calib).events())
    plain = PacketDecoder(model="vlp16")
    with_file = PacketDecoder(model="vlp16", calib_file=calib)
    payloads, stamps = packets[0]
    want = with_file.decode_packets(payloads, stamps)
    np.testing.assert_array_equal(events[0].scan.xyz, want.xyz)
    assert not np.array_equal(want.xyz, plain.decode_packets(payloads, stamps).xyz)
    with pytest.raises(CalibrationError, match="nope.yaml: file not found"):
        BagSource(path, lidar_model="vlp16", lidar_calib=str(tmp_path / "nope.yaml"))


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_velodyne_scans_beside_a_camera_in_ros1_and_mcap(tmp_path, nebula, kitti, fmt):
    """The nebula packets re-recorded as VelodyneScan next to the KITTI camera: the lidar topic
    is the packet topic, its scans decode as in the original bag, the clouds go."""
    _, packets = nebula
    ts = ROS1 if fmt == "ros1" else ROS2
    T = ts.types
    msgs = [m for m in kitti_messages(fmt, kitti) if m[0] != "/kitti/velodyne_points"]
    for i, (payloads, stamps) in enumerate(packets):
        pk = [
            T["velodyne_msgs/msg/VelodynePacket"](
                stamp=T["builtin_interfaces/msg/Time"](sec=s // 10**9, nanosec=s % 10**9),
                data=np.frombuffer(p, np.uint8),
            )
            for p, s in zip(payloads, stamps, strict=True)
        ]
        scan = T[VELODYNE_SCAN](header=header(ts, stamps[-1], "velodyne"), packets=pk)
        msgs.append(("/velodyne_packets", T0 + i * 100_000_000 + 5, scan))
    path = write_bag(tmp_path / "vs", fmt, msgs)
    src = BagSource(path, lidar_model="VLP-16")
    assert src.kinds == {"camera", "lidar"} and src.lidar_topic == "/velodyne_packets"
    events = list(src.events())
    scans = [e.scan for e in events if isinstance(e, ScanEvent)]
    assert len(scans) == 4 and sum(isinstance(e, CameraEvent) for e in events) == 2
    decoder = PacketDecoder(model="vlp16")
    for scan, (payloads, stamps) in zip(scans, packets, strict=True):
        np.testing.assert_array_equal(scan.xyz, decoder.decode_packets(payloads, stamps).xyz)
        assert stamps[0] <= scan.stamp_ns <= stamps[-1]  # on the clock the bag's stamps are in
    assert src.calib_parts().T_cam_lidar is not None  # /tf_static still names velodyne


def test_ingest_publishes_the_nebula_scans_as_the_reference_decodes_them(tmp_path, shared_data):
    """``serve ingest --bag --loop`` on nebula's bag: one published scan per VelodyneScan (scan
    seq k carries revolution k mod 4; the first may go before the subscription reaches ingest),
    VLP-16 points, the last revolution within 3 cm of 99.5 % of nebula's own decoding."""
    from harness import Collector, Pipeline, wait_for
    from wastedepth.schemas import keys
    from wastedepth.schemas.convert import msg_to_scan
    from wastedepth.schemas.messages import LidarScanMsg

    path = shared_data / NEBULA / "1673400471837873222"
    sizes = [len(e.scan) for e in BagSource(path, lidar_model="vlp16").events()]
    p = Pipeline(tmp_path)
    try:
        scans = Collector(p.client, keys.lidar_scan("neb"), LidarScanMsg)
        p.start("ingest", "neb", "--bag", str(path), "--lidar-model", "vlp16", "--loop")
        wait_for(lambda: {m.seq % 4 for m in scans.snapshot()} == {0, 1, 2, 3}, 90,
                 "every revolution of the bag", p.logs)  # fmt: skip
    finally:
        p.close()
    got = {m.seq: msg_to_scan(m) for m in scans.snapshot()}
    assert all(len(scan) == sizes[seq % 4] for seq, scan in got.items())
    ref = read_pcd(shared_data / NEBULA / "1673400472138016708.pcd").xyz
    last = next(scan for seq, scan in got.items() if seq % 4 == 3)
    assert set(np.unique(last.ring).tolist()) <= set(range(16))
    assert _within(ref, last.xyz, 0.03) >= 0.995


def test_a_vlp32c_bag_names_its_model_before_the_first_scan(shared_data, tmp_path, kitti):
    """nebula's VLP-32C packets: the model comes from their factory byte (0x28) at open, so
    ingest's start-up line and its calibration say VLP-32C, not the VLP-16 default."""
    from test_bag import _opened

    path = shared_data / "velodyne_vlp32c_rosbag2_nebula/1713492677464078412"
    lidar = BagSource(path).calib_parts().lidar
    assert (lidar.name, lidar.n_rings) == ("VLP-32C", 32)
    sources = _opened("--bag", path)
    try:
        assert sources.lidar_known and sources.lidar.name == "VLP-32C"
    finally:
        for s in sources.sources:
            s.close()
    # PointCloud2 names no model: VLP-16 is assumed, and ingest says so
    msgs = [m for m in kitti_messages("ros1", kitti) if "velodyne" in m[0]]
    sources = _opened("--bag", write_bag(tmp_path / "clouds", "ros1", msgs))
    try:
        assert not sources.lidar_known and sources.lidar.name == "VLP-16"
    finally:
        for s in sources.sources:
            s.close()
