"""``--ros2``: a robot's topics over rmw_zenoh, through real Zenoh sessions on loopback. A
stand-in node (``ros2_robot``) announces rmw_zenoh's tokens and publishes the real data (a KITTI
frame, the real VLP-16 packets) as CDR with rmw_zenoh's attachments; the source must give the
same events as the bag source gives for the same messages, pick topics as documented, and count
and drop every kind of bad sample without dying."""

from __future__ import annotations

import queue
import struct
import threading

import numpy as np
import pytest
from harness import free_port, scaled, wait_for
from ros2_robot import Robot, Streamer, kitti_frame, open_peer, velodyne_scan
from test_bag import load_kitti

from wastedepth.errors import InputError
from wastedepth.ros2 import types as rt
from wastedepth.ros2 import wire
from wastedepth.sources.base import CameraEvent, ScanEvent
from wastedepth.sources.ros2 import Ros2Source, choose_topics
from wastedepth.transport import open_router

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def kitti(shared_data):
    return load_kitti(shared_data)


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = open_router([endpoint])
    yield endpoint
    r.close()


class Pump:
    """A source's events collected from a thread, so the test waits on them."""

    def __init__(self, src):
        self.src, self.q = src, queue.Queue()
        self.th = threading.Thread(target=lambda: [self.q.put(e) for e in src.events()],
                                   daemon=True)  # fmt: skip
        self.th.start()

    def next(self, kind, timeout=10.0):
        deadline = scaled(timeout)
        while True:
            ev = self.q.get(timeout=deadline)
            if isinstance(ev, kind):
                return ev

    def close(self):
        self.src.close()
        self.th.join(5)


def test_kitti_frame_over_rmw_zenoh_converts_as_the_bag_does(router, kitti):
    (rgb, scan), calib = kitti[0][0], kitti[1]
    robot = Robot(router)
    streamer = Streamer(robot, *kitti_frame(kitti))
    try:
        src = Ros2Source(open_peer(router), wait_s=scaled(10))
        assert src.topics == {"rgb": "/kitti/camera/image_raw", "depth": None,
                              "lidar": "/kitti/velodyne_points",
                              "info": "/kitti/camera/camera_info"}  # fmt: skip
        parts = src.calib_parts()
        np.testing.assert_allclose(parts.camera.K, calib.camera.K, atol=1e-9)
        np.testing.assert_allclose(parts.T_cam_lidar, calib.T_cam_lidar, atol=1e-9)
        pump = Pump(src)
        try:
            cam = pump.next(CameraEvent)
            np.testing.assert_array_equal(cam.rgb, rgb)
            assert cam.arrival_ns is not None and cam.depth_raw is None
            lid = pump.next(ScanEvent)
            order = np.lexsort(lid.scan.xyz.T)
            want = np.lexsort(scan.xyz.T)
            np.testing.assert_array_equal(lid.scan.xyz[order], scan.xyz[want])
            assert sum(src.stats().values()) == 0, src.stats()
        finally:
            pump.close()
    finally:
        streamer.close()
        robot.close()


@pytest.mark.slow  # ~3 revolutions decoded twice: a few seconds on a busy machine
def test_the_real_vlp16_packets_as_velodyne_scans(router, shared_data):
    from wastedepth.sources.bag import message_to_scan
    from wastedepth.velodyne import PacketDecoder

    data = (shared_data / "velodyne_vlp16_packets/recording.bin").read_bytes()
    packets = [data[i : i + 1206] for i in range(0, 1206 * 228, 1206)]  # ~3 revolutions
    t0 = 1_700_000_000_000_000_000
    stamps = [t0 + i * 1_327_000 for i in range(len(packets))]
    robot = Robot(router, name="velodyne_driver")
    store = rt.typestore()
    msgs = [velodyne_scan(store, packets[i : i + 76], stamps[i : i + 76], stamps[i])
            for i in range(0, len(packets), 76)]  # fmt: skip
    try:
        robot.publisher("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan")
        src = Ros2Source(open_peer(router), wait_s=scaled(10))
        assert src.topics["lidar"] == "/velodyne_packets" and src.topics["rgb"] is None
        pump = Pump(src)
        try:
            got = []
            for m in msgs:
                robot.put("/velodyne_packets", m)
                got.append(pump.next(ScanEvent).scan)
            ref = PacketDecoder()
            for m, scan in zip(msgs, got, strict=True):
                want = message_to_scan(m, ref)
                assert len(scan) > 1000
                np.testing.assert_array_equal(scan.xyz, want.xyz)
                np.testing.assert_array_equal(scan.ring, want.ring)
            assert src.calib_parts().lidar is not None
        finally:
            pump.close()
    finally:
        robot.close()


def _image(store, width=4, height=2, step=None, data=None):
    T, H = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    Img = store.types[rt.IMAGE]
    step = width * 3 if step is None else step
    data = np.arange(step * height, dtype=np.uint8) if data is None else data
    return Img(header=H(stamp=T(sec=1, nanosec=0), frame_id="cam"), height=height,
               width=width, encoding="rgb8", is_bigendian=0, step=step, data=data)  # fmt: skip


def test_bad_samples_are_counted_and_dropped_never_fatal(router):
    robot = Robot(router, name="camera")
    store = robot.store
    pub = robot.publisher("/camera/camera/color/image_raw", rt.IMAGE)
    good = robot.cdr(_image(store))
    try:
        src = Ros2Source(open_peer(router), wait_s=scaled(10))
        pump = Pump(src)
        try:
            pub.publish(good[:30])  # malformed: cut short
            huge = bytearray(good)
            struct.pack_into("<I", huge, len(huge) - 28, 0x7FFFFFFF)  # data: 24 bytes, said 2**31
            pub.publish(bytes(huge))
            pub.publish(robot.cdr(_image(store, step=5)))  # step disagrees with width x 3
            # a wrong type hash on the same topic, and a sample without attachment
            wrong = wire.topic_key(
                0, "/camera/camera/color/image_raw", rt.IMAGE, "RIHS01_" + "0" * 64
            )
            robot.t.session.put(wrong, good, attachment=wire.Attachment(1, 1, bytes(16)).to_bytes())
            robot.t.session.put(pub.key, good)
            pub.publish(good)
            ev = pump.next(CameraEvent)
            assert ev.rgb.shape == (2, 4, 3)
            want = {"decode_errors": 3, "type_hash_mismatch": 1, "bad_attachment": 1}
            wait_for(lambda: all(src.stats()[k] == v for k, v in want.items()), 5,
                     f"counters {want} (got {src.stats()})")  # fmt: skip
        finally:
            pump.close()
    finally:
        robot.close()


SEEN = {
    "/camera/camera/color/image_raw": (rt.IMAGE, "h"),
    "/camera/camera/aligned_depth_to_color/image_raw": (rt.IMAGE, "h"),
    "/camera/camera/depth/image_rect_raw": (rt.IMAGE, "h"),
    "/camera/camera/infra1/image_rect_raw": (rt.IMAGE, "h"),
    "/camera/camera/color/camera_info": (rt.CAMERA_INFO, "h"),
    "/camera/camera/depth/camera_info": (rt.CAMERA_INFO, "h"),
    "/velodyne_points": (rt.POINTCLOUD2, "h"),
    "/velodyne_packets": ("velodyne_msgs/msg/VelodyneScan", "h"),
}
NONE = dict(rgb=None, depth=None, info=None, lidar=None)


def test_driver_default_topics_are_chosen():
    assert choose_topics(SEEN, NONE) == {
        "rgb": "/camera/camera/color/image_raw",
        "depth": "/camera/camera/aligned_depth_to_color/image_raw",
        "info": "/camera/camera/color/camera_info",
        "lidar": "/velodyne_points",
    }


def test_topic_choice_errors_list_what_was_seen():
    two_clouds = {"/a/points": (rt.POINTCLOUD2, "h"), "/b/points": (rt.POINTCLOUD2, "h")}
    with pytest.raises(InputError, match=r"2 LiDAR topics: /a/points, /b/points; choose one "
                                         r"with --lidar-topic"):  # fmt: skip
        choose_topics(two_clouds, NONE)
    assert choose_topics(two_clouds, {**NONE, "lidar": "b/points"})["lidar"] == "/b/points"
    with pytest.raises(InputError, match=r"--lidar-topic /c: no publisher of it seen "
                                         r"\(publishers seen: /a/points"):  # fmt: skip
        choose_topics(two_clouds, {**NONE, "lidar": "/c"})
    with pytest.raises(InputError, match="is sensor_msgs/msg/PointCloud2, not a colour image"):
        choose_topics(two_clouds, {**NONE, "rgb": "/a/points"})


def test_no_publisher_at_all_is_one_line(router):
    with pytest.raises(InputError, match=r"ROS 2 domain 7: no colour image or LiDAR publisher "
                                         r"\(publishers seen: none\)"):  # fmt: skip
        Ros2Source(open_peer(router), domain=7, wait_s=0.3)
