"""A ROS 2 robot on rmw_zenoh through the services: a stand-in node publishes the KITTI frame
(image, PointCloud2, CameraInfo, /tf_static) on rmw_zenoh keys with tokens and attachments;
``serve ingest --ros2`` finds and reads it, fusion (``--ros2-out``) fuses it with the test's
boxes, and its depths must equal ``wastedepth fuse`` on the original files within 1 mm. The
Detection3DArray fusion publishes back, decoded by rosbags' CDR deserializer and received by
zenoh-ros2-sdk's subscriber (an independent rmw_zenoh implementation, where installed), carries
the query endpoint's depths, and its topic shows in zenoh-ros2-sdk's discovery with its type."""

from __future__ import annotations

import json
import threading

import pytest
from harness import Pipeline, wait_for
from ros2_robot import Robot, Streamer, kitti_frame
from test_bag import load_kitti
from test_bag_e2e import KITTI_BOXES, BoxDetector, _check_depths, _two, fuse_cli
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import ObjectDepthsMsg

from wastedepth.ros2 import types as rt
from wastedepth.ros2 import wire
from wastedepth.transport import rmw

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]
ROBOT = "kitti"


class Received:
    """The Detection3DArrays on the robot's rmw_zenoh key, deserialized by rosbags."""

    def __init__(self, t, store):
        self.store, self.msgs, self.atts = store, [], []
        self.lock = threading.Lock()
        key = wire.topic_key(0, f"/wastedepth/{ROBOT}/detections_3d", rt.DETECTION3D_ARRAY,
                             rt.type_hash(store, rt.DETECTION3D_ARRAY))  # fmt: skip
        rmw.subscribe(t, key, self.on_sample)

    def on_sample(self, key, payload, attachment):
        msg = self.store.deserialize_cdr(payload, rt.DETECTION3D_ARRAY)
        with self.lock:
            self.msgs.append(msg)
            self.atts.append(wire.Attachment.from_bytes(attachment))

    def full(self, n):
        with self.lock:
            return [m for m in self.msgs if len(m.detections) == n]


def _sdk_subscriber(port: int, store, got: list):
    """zenoh-ros2-sdk's subscriber of the Detection3DArray topic (None where not installed).
    The SDK fetches message definitions from GitHub, which tests cannot reach: its typestore
    gets this package's definitions instead, and the type hash is given."""
    try:
        from zenoh_ros2_sdk import ROS2Subscriber, ZenohSession
    except ImportError:
        return None
    s = ZenohSession.get_instance("127.0.0.1", port)
    s.store.register({k: v for k, v in store.fielddefs.items() if k not in s.store.fielddefs})
    s._registered_types.update({k: k for k in store.fielddefs})
    return ROS2Subscriber(
        topic=f"/wastedepth/{ROBOT}/detections_3d", msg_type=rt.DETECTION3D_ARRAY,
        callback=got.append, router_port=port,
        type_hash=rt.type_hash(store, rt.DETECTION3D_ARRAY),
    )  # fmt: skip


def test_kitti_frame_from_an_rmw_zenoh_robot_through_the_services_equals_fuse(
    tmp_path, shared_data
):
    kitti = load_kitti(shared_data)
    d = shared_data / "kitti_object_samples/training"
    boxes = json.dumps([{"xyxy": b} for b in KITTI_BOXES])
    want = fuse_cli("--image", str(d / "image_2/000003.png"), "--lidar",
                    str(d / "velodyne/000003.bin"), "--calib", str(d / "calib/000003.txt"),
                    "--densify", "1", "--boxes", boxes)  # fmt: skip
    n_depths = sum(w["depth_m"] is not None for w in want)
    p = Pipeline(tmp_path)
    robot = Robot(p.endpoint, name="kitti_player")
    streamer = Streamer(robot, *kitti_frame(kitti), period_s=0.2)
    sdk_got: list = []
    sdk = None
    try:
        store = rt.typestore()
        received = Received(p.client, store)
        sdk = _sdk_subscriber(p.port, store, sdk_got)
        det = BoxDetector(p.client, ROBOT, KITTI_BOXES, (1242, 375))
        p.start("fusion", ROBOT, "--densify", "1", "--ros2-out")
        p.start("ingest", ROBOT, "--ros2")
        results = wait_for(lambda: _two(det.results(True)), 150, "fused frames", p.logs)
        _check_depths(results, want, KITTI_BOXES)

        arrays = wait_for(lambda: received.full(n_depths), 30, "Detection3DArrays", p.logs)

        def answered():  # once LiDAR-backed: a frame whose scan was dropped answers without depths
            (reply,) = p.client.get(keys.query_objects(ROBOT))
            a = decode(reply.payload, ObjectDepthsMsg)
            return a if sum(o.depth_m is not None for o in a.objects) == n_depths else None

        answer = wait_for(answered, 30, "a LiDAR-backed answer of query/objects", p.logs, 0.2)
        by_id = {str(o.id): o.depth_m for o in answer.objects if o.depth_m is not None}
        for arr in arrays[-2:]:
            got = {det3.id: det3.bbox.center.position.z for det3 in arr.detections}
            assert got.keys() == by_id.keys()
            for k, z in got.items():
                assert abs(z - by_id[k]) < 1e-6, (k, z, by_id[k])
            assert arr.header.frame_id == "camera_color_optical_frame"
            labels = {det3.results[0].hypothesis.class_id for det3 in arr.detections}
            assert labels <= {o.class_name for o in answer.objects}
        seqs = [a.seq for a in received.atts]
        assert seqs == sorted(seqs) and seqs[0] >= 1 and len({a.gid for a in received.atts}) == 1
        if sdk is not None:
            from zenoh_ros2_sdk import get_topic_names_and_types

            sdk_arr = wait_for(lambda: [m for m in sdk_got if len(m.detections) == n_depths],
                               30, "zenoh-ros2-sdk's Detection3DArray")  # fmt: skip
            z = {x.id: x.bbox.center.position.z for x in sdk_arr[-1].detections}
            assert all(abs(v - by_id[k]) < 1e-6 for k, v in z.items())
            topics = dict(get_topic_names_and_types(router_port=p.port))
            assert topics[f"/wastedepth/{ROBOT}/detections_3d"] == [rt.DETECTION3D_ARRAY]
            assert topics[f"/wastedepth/{ROBOT}/markers"] == [rt.MARKER_ARRAY]
    finally:
        if sdk is not None:
            from zenoh_ros2_sdk import ZenohSession

            ZenohSession.get_instance().close()
            ZenohSession._instance = None
        streamer.close()
        robot.close()
        p.close()


def test_up_beside_a_robots_router_reads_its_topics_and_publishes_markers_back(
    tmp_path, shared_data
):
    """``up --ros2 --ros2-out --ros-router``: up's own router linked to a stand-in rmw_zenohd
    (another router, where the robot's node is); the bundled detector on the KITTI frame, so
    only that objects come back as ROS 2 messages on the robot's router is checked."""
    import os
    import signal
    import subprocess
    import sys

    from harness import free_port

    from wastedepth.transport import open_router

    robot_ep = f"tcp/127.0.0.1:{free_port()}"
    rmw_zenohd = open_router([robot_ep])
    robot = Robot(robot_ep, name="kitti_player")
    streamer = Streamer(robot, *kitti_frame(load_kitti(shared_data)), period_s=0.2)
    store = rt.typestore()
    got: list = []
    key = wire.topic_key(0, "/wastedepth/r1/markers", rt.MARKER_ARRAY,
                         rt.type_hash(store, rt.MARKER_ARRAY))  # fmt: skip
    rmw.subscribe(
        robot.t, key, lambda k, p, a: got.append(store.deserialize_cdr(p, rt.MARKER_ARRAY))
    )
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(
            [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--no-standby",
             "--listen", f"tcp/127.0.0.1:{free_port()}", "--ros-router", robot_ep, "--ros2",
             "--ros2-out", "--detector-args", "--threads 1 --conf 0.05"],
            stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
    try:
        wait_for(lambda: got, 120, "a MarkerArray on the robot's router", log.read_text)
        tokens = robot.t.alive_keys("@ros2_lv/0/**")
        names = {wire.parse_token(k).topic for k in tokens if "/MP/" in k}
        assert {"/wastedepth/r1/detections_3d", "/wastedepth/r1/markers"} <= names
        assert any("/NN/" in k and k.endswith("/wastedepth_r1") for k in tokens)
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
        streamer.close()
        robot.close()
        rmw_zenohd.close()
