"""A ROS 2 robot on DDS through the bridge (``serve ros2-bridge``, extra ``ros2-dds``).

A real rclpy node in this process plays the robot: it publishes the KITTI frame as
realsense2_camera and a Velodyne driver would (sensor_msgs Image, CameraInfo, PointCloud2,
built with rclpy's own message classes and serialized by its own type support), over Fast DDS
on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a ROS domain of its own. The bridge
feeds detector and fusion over a loopback Zenoh router as the other end-to-end tests do; fusion's
depths must equal ``wastedepth fuse`` on the original files within 1 mm, and the MarkerArray and
PoseArray the node receives back must carry the query endpoint's depths. tf2_msgs has no wheel,
so ``T_cam_lidar`` comes from the KITTI calib file (``--calib``), as it does on such a robot.
Skipped where rclpy is not installed (CI installs the extra in a step of its own)."""

from __future__ import annotations

import array
import json
import os
import random
import threading

import numpy as np
import pytest
from harness import Collector, Pipeline, cli, scaled, wait_for
from test_bag import load_kitti
from test_bag_e2e import KITTI_BOXES, BoxDetector, _check_depths, _two, fuse_cli
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import ObjectDepthsMsg, ServiceStatus

ROBOT = "kitti"
NO_RCLPY = "rclpy absent: pip install 'wastedepth[ros2-dds]' (CI's ros2-dds step)"


@pytest.fixture
def domain(monkeypatch) -> int:
    """A ROS domain of this test's own, discovery on this host only (the bridge inherits it)."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    return random.Random(os.getpid()).randint(30, 100)  # 7400 + 250 * id stays below 32768


class RobotNode:
    """A real rclpy node: publishes sensor messages, keeps what comes back on its topics."""

    def __init__(self, domain: int, name: str = "kitti_robot"):
        rclpy = pytest.importorskip("rclpy", reason=NO_RCLPY)
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)  # fmt: skip
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.got: dict[str, list] = {}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.spinner = threading.Thread(target=self._spin, daemon=True)
        self.spinner.start()

    def _spin(self):
        while not self.stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def publisher(self, cls, topic: str):
        return self.node.create_publisher(cls, topic, 10)

    def listen(self, cls, topic: str) -> None:
        self.got[topic] = []

        def keep(msg):
            with self.lock:
                self.got[topic].append(msg)

        self.node.create_subscription(cls, topic, keep, 10)

    def received(self, topic: str) -> list:
        with self.lock:
            return list(self.got[topic])

    def close(self) -> None:
        self.stop.set()
        self.spinner.join(5)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.shutdown()


def kitti_ros_messages(kitti, stamp_ns: int):
    """The first KITTI frame as rclpy messages: (Image rgb8, CameraInfo, PointCloud2 of x, y, z,
    intensity float32), stamped ``stamp_ns``."""
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
    from std_msgs.msg import Header

    (rgb, scan), calib = kitti[0][0], kitti[1]
    sec, nsec = divmod(stamp_ns, 10**9)
    cam_header = Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="camera_color_optical_frame")
    h, w = rgb.shape[:2]
    image = Image(
        header=cam_header,
        height=h,
        width=w,
        encoding="rgb8",
        is_bigendian=0,
        step=w * 3,
        data=array.array("B", np.ascontiguousarray(rgb).tobytes()),
    )
    K = calib.camera.K.astype(float)
    info = CameraInfo(header=cam_header, height=h, width=w, distortion_model="plumb_bob",
                      d=[0.0] * 5, k=K.reshape(-1).tolist(), r=np.eye(3).reshape(-1).tolist(),
                      p=np.c_[K, np.zeros(3)].reshape(-1).tolist())  # fmt: skip
    pts = np.c_[scan.xyz, scan.intensity].astype("<f4")
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate(("x", "y", "z", "intensity"))]  # fmt: skip
    cloud = PointCloud2(header=Header(stamp=cam_header.stamp, frame_id="velodyne"), height=1,
                        width=len(pts), fields=fields, is_bigendian=False, point_step=16,
                        row_step=16 * len(pts), data=array.array("B", pts.tobytes()),
                        is_dense=True)  # fmt: skip
    return image, info, cloud


class Streamer:
    """Publishes the frame again and again with fresh stamps, ``period_s`` apart, as a live
    robot does, until closed."""

    TOPICS = ("/kitti/camera/image_raw", "/kitti/camera/camera_info", "/kitti/velodyne_points")

    def __init__(self, robot: RobotNode, kitti, period_s: float = 1.0):
        import time

        self.time, self.robot, self.kitti, self.period = time, robot, kitti, period_s
        msgs = kitti_ros_messages(kitti, time.time_ns())
        self.pubs = [robot.publisher(type(m), t) for m, t in zip(msgs, self.TOPICS, strict=True)]
        self.image, self.stop = msgs[0], threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        msgs = list(kitti_ros_messages(self.kitti, self.time.time_ns()))
        while not self.stop.is_set():
            sec, nsec = divmod(self.time.time_ns(), 10**9)
            for pub, m in zip(self.pubs, msgs, strict=True):
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
                pub.publish(m)
            self.stop.wait(self.period)

    def close(self):
        self.stop.set()
        self.th.join(5)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_kitti_frame_from_a_dds_robot_through_the_bridge_and_markers_back(
    tmp_path, shared_data, domain
):
    robot = RobotNode(domain)
    from geometry_msgs.msg import PoseArray
    from visualization_msgs.msg import MarkerArray

    kitti = load_kitti(shared_data)
    d = shared_data / "kitti_object_samples/training"
    calib = d / "calib/000003.txt"
    boxes = json.dumps([{"xyxy": b} for b in KITTI_BOXES])
    want = fuse_cli("--image", str(d / "image_2/000003.png"), "--lidar",
                    str(d / "velodyne/000003.bin"), "--calib", str(calib), "--densify", "1",
                    "--boxes", boxes)  # fmt: skip
    n_depths = sum(w["depth_m"] is not None for w in want)
    robot.listen(MarkerArray, f"/wastedepth/{ROBOT}/markers")
    robot.listen(PoseArray, f"/wastedepth/{ROBOT}/poses")
    streamer = Streamer(robot, kitti)
    p = Pipeline(tmp_path)
    bridge = None
    try:
        status = Collector(p.client, keys.status(ROBOT, "ingest"), ServiceStatus)
        det = BoxDetector(p.client, ROBOT, KITTI_BOXES, (1242, 375))
        p.start("fusion", ROBOT, "--densify", "1")
        bridge = p.start("ros2_bridge", ROBOT, "--ros-domain", domain, "--calib", calib,
                         "--ros-wait", 30)  # fmt: skip
        results = wait_for(lambda: _two(det.results(True)), 150, "fused frames", p.logs)
        _check_depths(results, want, KITTI_BOXES)

        def answered():  # the query endpoint's latest objects, once LiDAR-backed (a frame whose
            (reply,) = p.client.get(keys.query_objects(ROBOT))  # scan was dropped has none)
            a = decode(reply.payload, ObjectDepthsMsg)
            return a if sum(o.depth_m is not None for o in a.objects) == n_depths else None

        answer = wait_for(answered, 30, "a LiDAR-backed answer of query/objects", p.logs, 0.2)
        by_id = {o.id: o.depth_m for o in answer.objects if o.depth_m is not None}

        def of_answer(topic, header):  # what the robot received for the answer's frame
            ns = lambda m: header(m).stamp.sec * 10**9 + header(m).stamp.nanosec  # noqa: E731
            return [m for m in robot.received(topic) if ns(m) == answer.stamp_ns]

        markers = wait_for(lambda: of_answer(f"/wastedepth/{ROBOT}/markers",
                                             lambda m: m.markers[0].header), 30,
                           "the answer's MarkerArray on the robot's node", p.logs)  # fmt: skip
        poses = wait_for(lambda: of_answer(f"/wastedepth/{ROBOT}/poses", lambda m: m.header), 30,
                         "the answer's PoseArray on the robot's node", p.logs)  # fmt: skip
        got = {mk.id // 2: mk.pose.position.z for mk in markers[-1].markers if mk.type == mk.CUBE}
        assert got.keys() == by_id.keys()
        assert all(abs(z - by_id[k]) < 1e-6 for k, z in got.items()), (got, by_id)
        labels = [mk.text for mk in markers[-1].markers if mk.type == mk.TEXT_VIEW_FACING]
        assert sorted(float(t.split()[-2]) for t in labels) == sorted(
            round(v, 2) for v in by_id.values()
        )
        assert markers[-1].markers[0].header.frame_id == "camera_color_optical_frame"
        assert sorted(ps.position.z for ps in poses[-1].poses) == pytest.approx(
            sorted(by_id.values()), abs=1e-6
        )
        assert poses[-1].header.frame_id == "camera_color_optical_frame"

        # an image in an encoding no converter takes, on the matched publisher: counted, the
        # bridge goes on
        pub, yuv = streamer.pubs[0], streamer.image
        streamer.close()
        yuv.encoding = "yuv422"

        def unsupported():
            pub.publish(yuv)
            counts = [m.counters.get("ros2-dds.unsupported_encoding", 0) for m in status.snapshot()]
            return max(counts, default=0) >= 1

        wait_for(unsupported, 30, "unsupported_encoding in the bridge's status", p.logs, 0.25)
        assert all(s.alive() for s in p.services), p.logs()
    finally:
        streamer.close()
        if bridge is not None:  # its rclpy node and session end in seconds, more under load
            bridge.stop(timeout=scaled(20))
        p.close()
        robot.close()


def test_no_sensor_topic_within_the_wait_is_one_line_listing_what_was_seen(domain):
    robot = RobotNode(domain, name="talker")
    from std_msgs.msg import String

    pub = robot.publisher(String, "/chatter")
    try:
        pub.publish(String(data="hello"))
        r = cli("serve", "ros2-bridge", "--ros-domain", str(domain), "--ros-wait", "3")
        assert r.returncode == 2, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert f"ROS 2 domain {domain}: no colour image or LiDAR publisher" in line
        assert "/chatter (std_msgs/msg/String)" in line
    finally:
        robot.close()


def test_an_rmw_implementation_not_installed_is_one_line_before_rcl_can_exit(monkeypatch):
    pytest.importorskip("rclpy", reason=NO_RCLPY)
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_zenoh_cpp")
    r = cli("serve", "ros2-bridge")
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert "RMW_IMPLEMENTATION=rmw_zenoh_cpp: not installed here (installed: rmw_fastrtps" in line
    assert "--ros2" in line


def test_without_rclpy_the_bridge_says_which_extra_to_install():
    import importlib.util

    if importlib.util.find_spec("rclpy") is not None:
        pytest.skip("rclpy is installed here")
    r = cli("serve", "ros2-bridge")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "wastedepth serve: error: the DDS bridge needs rclpy and the ROS 2 message "
        "wheels: pip install 'wastedepth[ros2-dds]'"
    ]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--scenario", "paper_exp1"], "--scenario: not for the DDS bridge"),
        (["--ros2"], "--ros2: not for the DDS bridge"),
        (["--ros-domain", "300"], "--ros-domain: expected a ROS domain id 0-232"),
        (["--ros2-depth", "0"], "--ros2-depth: expected 1-1000"),
        (["--calib", "/no/such.json"], "--calib /no/such.json: no such file"),
    ],
)
def test_bad_bridge_flags_exit_2_with_one_line(argv, words):
    r = cli("serve", "ros2-bridge", *argv)
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert words in line, line


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_up_with_the_bridge_in_place_of_ingest_sends_markers_back(tmp_path, shared_data, domain):
    """``up --ros2-bridge``: the bundled detector on the KITTI frame from a DDS robot; only that
    objects come back to the robot's node as MarkerArrays is checked (what they hold, above)."""
    import signal
    import subprocess
    import sys

    from harness import free_port

    robot = RobotNode(domain)
    from visualization_msgs.msg import MarkerArray

    robot.listen(MarkerArray, "/wastedepth/r1/markers")
    streamer = Streamer(robot, load_kitti(shared_data))
    calib = shared_data / "kitti_object_samples/training/calib/000003.txt"
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(
            [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--no-standby",
             "--listen", f"tcp/127.0.0.1:{free_port()}", "--ros2-bridge", "--ros-domain",
             str(domain), "--calib", str(calib), "--ros-wait", "30",
             "--detector-args", "--threads 1 --conf 0.05"],
            stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
    try:
        wait_for(lambda: robot.received("/wastedepth/r1/markers"), 150,
                 "a MarkerArray from up's bridge", log.read_text)  # fmt: skip
        assert up.poll() is None, log.read_text()
        names = dict(robot.node.get_node_names_and_namespaces())
        assert "wastedepth_bridge_r1" in names, names
        topics = dict(robot.node.get_topic_names_and_types())  # `ros2 topic list -t`
        assert topics["/wastedepth/r1/markers"] == ["visualization_msgs/msg/MarkerArray"]
        assert topics["/wastedepth/r1/poses"] == ["geometry_msgs/msg/PoseArray"]
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
        streamer.close()
        robot.close()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--ros2-bridge", "--ros2"], "--ros2-bridge and --ros2: the bridge is one DDS robot's"),
        (["--ros2-bridge", "--robots", "2"], "--ros2-bridge and --robots 2"),
        (["--ros2-bridge", "--scenario", "paper_exp2"], "ingest: --scenario: not for the DDS"),
    ],
)
def test_bad_up_bridge_flags_exit_2_with_one_line(argv, words):
    r = cli("up", *argv)
    assert r.returncode == 2
    assert words in r.stderr, r.stderr
