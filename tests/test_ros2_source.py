"""``--ros2``: a robot's topics over rmw_zenoh, through real Zenoh sessions on loopback. A
stand-in node (``ros2_robot``) announces rmw_zenoh's tokens and publishes the real data (a KITTI
frame, the real VLP-16 packets) as CDR with rmw_zenoh's attachments; the source must give the
same events as the bag source gives for the same messages, pick topics as documented, and count
and drop every kind of bad sample without dying."""

from __future__ import annotations

import queue
import struct
import threading
import time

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

    def first(self, publish, kind, limit=10.0):
        """``publish()`` until an event of ``kind`` comes through: the source subscribes in its
        thread, so what is published before its subscription is routed is lost."""
        deadline = time.monotonic() + scaled(limit)
        while True:
            publish()
            try:
                return self.next(kind, timeout=0.2)
            except queue.Empty:
                assert time.monotonic() < deadline, f"no {kind.__name__} within {limit} s"


@pytest.mark.slow  # 2-7 s on a busy machine; the default run's live path: the bad-samples test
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
    from wastedepth.sources.velodyne_packets import PacketDecoder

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
            pump.first(lambda: pub.publish(good), CameraEvent)  # the route is up: none is lost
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


def _cloud(store, n=4, point_step=16, row_step=None, data=None):
    """A PointCloud2 of ``n`` points (x, y, z, intensity float32); sizes may be made to lie."""
    T, H = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    PF = store.types["sensor_msgs/msg/PointField"]
    fields = [PF(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")]
    fields.append(PF(name="intensity", offset=12, datatype=7, count=1))
    pts = np.arange(n * 4, dtype=np.float32)
    data = pts.view(np.uint8) if data is None else data
    return store.types[rt.POINTCLOUD2](
        header=H(stamp=T(sec=1, nanosec=0), frame_id="velodyne"), height=1, width=n,
        fields=fields, is_bigendian=False, point_step=point_step,
        row_step=n * point_step if row_step is None else row_step, data=data, is_dense=True,
    )  # fmt: skip


def test_bad_pointclouds_are_counted_and_dropped_never_fatal(router):
    robot = Robot(router, name="velodyne")
    pub = robot.publisher("/velodyne_points", rt.POINTCLOUD2)
    good = robot.cdr(_cloud(robot.store))
    try:
        src = Ros2Source(open_peer(router), wait_s=scaled(10))
        pump = Pump(src)
        try:
            pump.first(lambda: pub.publish(good), ScanEvent)  # the route is up: none is lost
            pub.publish(robot.cdr(_cloud(robot.store, data=np.zeros(10, np.uint8))))  # short
            pub.publish(robot.cdr(_cloud(robot.store, point_step=8)))  # fields past the step
            pub.publish(robot.cdr(_cloud(robot.store, row_step=8)))  # row shorter than a point
            huge = bytearray(good)
            struct.pack_into("<I", huge, len(huge) - 1 - 64 - 4, 0x7FFFFFFF)  # data: said 2**31
            pub.publish(bytes(huge))
            pub.publish(good)
            ev = pump.next(ScanEvent)
            np.testing.assert_array_equal(ev.scan.xyz, np.arange(16.0).reshape(4, 4)[:, :3])
            want = {"decode_errors": 4}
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


def _sdk_publishers(port: int, store, topics: dict[str, str]):
    """zenoh-ros2-sdk publishers of ``{topic: type}``, or a skip where it is not installed. Its
    typestore gets this package's definitions (it would fetch them from GitHub otherwise)."""
    sdk = pytest.importorskip("zenoh_ros2_sdk", reason="zenoh-ros2-sdk (the dev extra) absent")
    s = sdk.ZenohSession.get_instance("127.0.0.1", port)
    s.store.register({k: v for k, v in store.fielddefs.items() if k not in s.store.fielddefs})
    s._registered_types.update({k: k for k in store.fielddefs})
    return s, {t: sdk.ROS2Publisher(topic=t, msg_type=ty, router_port=port, node_name="sdk_robot",
                                    type_hash=rt.type_hash(store, ty))
               for t, ty in topics.items()}  # fmt: skip


@pytest.mark.slow  # an independent implementation of the same path as the KITTI test above
def test_kitti_frame_from_zenoh_ros2_sdk_publishers(kitti):
    from dataclasses import fields

    from ros2_robot import restamped

    (rgb, scan), calib = kitti[0][0], kitti[1]
    latched, stream = kitti_frame(kitti)
    msgs = [*latched, *stream]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    r = open_router([endpoint])
    store = rt.typestore()
    session, pubs = _sdk_publishers(port, store, {t: m.__msgtype__ for t, m in msgs})
    stop = threading.Event()

    def publish():  # the SDK's publishers are volatile: everything again each 0.2 s
        while not stop.is_set():
            now = time.time_ns()
            for t, m in msgs:
                m = m if t == "/tf_static" else restamped(m, now)
                pubs[t].publish(**{f.name: getattr(m, f.name) for f in fields(m)})
            stop.wait(0.2)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        src = Ros2Source(open_peer(endpoint), wait_s=scaled(10))
        np.testing.assert_allclose(src.calib_parts().T_cam_lidar, calib.T_cam_lidar, atol=1e-9)
        pump = Pump(src)
        try:
            np.testing.assert_array_equal(pump.next(CameraEvent).rgb, rgb)
            got = pump.next(ScanEvent).scan
            np.testing.assert_array_equal(got.xyz[np.lexsort(got.xyz.T)],
                                          scan.xyz[np.lexsort(scan.xyz.T)])  # fmt: skip
            assert src.stats()["bad_attachment"] == src.stats()["type_hash_mismatch"] == 0
        finally:
            pump.close()
    finally:
        stop.set()
        th.join(5)
        session.close()
        type(session)._instance = None
        r.close()


def test_tf_static_of_two_nodes_composes_and_the_camera_frame_is_camera_infos(router):
    """robot_state_publisher and a static_transform_publisher each latch their own /tf_static
    message; T_cam_lidar needs both. The camera frame is the CameraInfo's frame_id."""
    from test_rosmsg import ROS2, camera_info_msg, cloud_msg, rigid, tf_msg

    from wastedepth.calib import CameraIntrinsics
    from wastedepth.types import LidarScan

    T_base_velo = rigid([0.0, 0.02, 0.01], [0.1, 0.0, 1.7])
    T_base_cam = rigid([-1.2, 1.2, -1.2], [0.2, 0.05, 1.5])
    cam = CameraIntrinsics(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), 640, 480)
    nodes = [Robot(router, name="robot_state_publisher"), Robot(router, name="static_tf")]
    robot = nodes[0]
    nodes[1].put("/tf_static", tf_msg(ROS2, [("base_link", "front_cam", T_base_cam)]))
    scan = LidarScan(np.ones((4, 3), np.float32), None, None, None, 0)
    latched = [("/tf_static", tf_msg(ROS2, [("base_link", "velodyne", T_base_velo)]))]
    info = camera_info_msg(ROS2, cam, frame="front_cam")
    stream = [("/camera/camera/color/camera_info", info),
              ("/velodyne_points", cloud_msg(ROS2, scan)),
              ("/camera/camera/color/image_raw", _image(robot.store))]  # fmt: skip
    streamer = Streamer(robot, latched, stream)
    nodes.append(streamer)
    try:
        src = Ros2Source(open_peer(router), wait_s=scaled(10))
        assert (src.camera_frame, src.lidar_frame) == ("front_cam", "velodyne")
        want = np.linalg.inv(T_base_cam) @ T_base_velo
        np.testing.assert_allclose(src.calib_parts().T_cam_lidar, want, atol=1e-9)
        src.close()
    finally:
        for n in reversed(nodes):
            n.close()
