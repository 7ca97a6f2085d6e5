"""``--ros2`` with the robot's pose: a stand-in rmw_zenoh node streams the KITTI frame and its
odometry on ``/tf`` (odom -> base_link at 50 Hz, stamped now), through real Zenoh sessions; each
camera event carries ``T_odom_cam`` = the odometry at its stamp times /tf_static's base -> camera.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from harness import free_port, scaled
from ros2_robot import Robot, Streamer, kitti_frame, open_peer
from test_bag import load_kitti
from test_pose import base_to_camera, drive
from test_ros2_source import Pump
from test_rosmsg import ROS2, tf_msg

from wastedepth.errors import InputError
from wastedepth.sources.base import CameraEvent
from wastedepth.sources.ros2 import Ros2Source
from wastedepth.transport import open_router

pytestmark = pytest.mark.timeout(120)


class Odometry:
    """/tf at 50 Hz from a thread: the drive of test_pose since ``t0_ns``."""

    def __init__(self, robot: Robot):
        self.robot, self.t0_ns = robot, time.time_ns()
        robot.publisher("/tf", "tf2_msgs/msg/TFMessage")
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            now = time.time_ns()
            T = drive((now - self.t0_ns) / 1e9)
            self.robot.put("/tf", tf_msg(ROS2, [("odom", "base_link", T)], now))
            self.stop.wait(0.02)

    def close(self) -> None:
        self.stop.set()
        self.th.join(5)


def test_ros2_tf_gives_each_frame_the_camera_pose(shared_data):
    kitti = load_kitti(shared_data)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    robot = Robot(endpoint)
    odom = Odometry(robot)
    streamer = Streamer(robot, *kitti_frame(kitti))
    try:
        with pytest.raises(InputError, match="--pose-topic /odom: nobody publishes it"):
            Ros2Source(open_peer(endpoint), wait_s=scaled(10), pose_topic="/odom")
        src = Ros2Source(open_peer(endpoint), wait_s=scaled(10))
        assert src.pose_topic == "/tf"
        pump = Pump(src)
        try:
            T_base_cam = base_to_camera("ros2", kitti)
            posed = 0
            for _ in range(10):
                ev = pump.next(CameraEvent)
                if ev.T_odom_cam is None:  # before the first odometry sample came
                    continue
                want = drive((ev.stamp_ns - odom.t0_ns) / 1e9) @ T_base_cam
                # held at most one 20 ms period behind the frame: < 2 cm at 0.5 m/s
                np.testing.assert_allclose(ev.T_odom_cam, want, atol=0.02)
                posed += 1
            assert posed >= 5, src.stats()
        finally:
            pump.close()
    finally:
        streamer.close()
        odom.close()
        robot.close()
        router.close()
