"""The robot's pose: ``/tf`` (odom -> base_link) and ``nav_msgs/Odometry`` in real rosbags-written
bags become each camera frame's ``T_odom_cam`` (with ``/tf_static``'s base_link -> camera), carried
on the wire to fusion; interpolation checked against the motion the bag was written from.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_bag import T0, kitti_messages, load_kitti, ts_of, write_bag
from test_rosmsg import header, rigid, tf_msg
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.convert import camera_pose, pose_of
from wastedepth.schemas.messages import CameraFrame

from wastedepth.errors import InputError
from wastedepth.sources import rosmsg
from wastedepth.sources.bag import BagSource
from wastedepth.sources.base import CameraEvent
from wastedepth.sources.pose import PoseTrack


@pytest.fixture(scope="module")
def kitti(shared_data):
    return load_kitti(shared_data)


def drive(t_s: float) -> np.ndarray:
    """T_odom_base of a robot driving 0.5 m/s along x and turning 0.2 rad/s about z (REP 103)."""
    return rigid([0.0, 0.0, 0.2 * t_s], [0.5 * t_s, 0.1 * t_s * t_s, 0.0])


def odom_msg(ts, stamp_ns: int, T: np.ndarray):
    """A nav_msgs/Odometry of pose ``T`` (odom -> base_link)."""
    q = tf_msg(ts, [("odom", "base_link", T)]).transforms[0].transform.rotation
    t = ts.types
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](*map(float, T[:3, 3])), orientation=q
    )
    cov = np.zeros(36)
    return t["nav_msgs/msg/Odometry"](
        header=header(ts, stamp_ns, "odom"),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
                angular=t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
            ),
            covariance=cov,
        ),
    )


def posed_messages(fmt, kitti, topic="/tf", rate_hz=50, also_map=True, frames=2, t0_s=0.0):
    """The KITTI bag's first ``frames`` frames with the robot's odometry at ``rate_hz`` on
    ``topic`` (/tf, with a map -> odom transform beside it that must be left out; or an
    Odometry topic), the drive at ``t0_s`` at the first frame."""
    ts = ts_of(fmt)
    msgs = kitti_messages(fmt, kitti)[: 1 + 3 * frames]
    step = 1_000_000_000 // rate_hz
    for k in range(-2, 20):  # from before the first frame to after the last
        stamp = T0 + k * step
        T = drive(t0_s + (stamp - T0) / 1e9)
        if topic == "/tf":
            edges = [("odom", "base_link", T)]
            if also_map:
                edges.append(("map", "odom", rigid([0, 0, 1.0], [5.0, 0, 0])))
            msgs.append(("/tf", stamp + 500, tf_msg(ts, edges, stamp)))
        else:
            msgs.append((topic, stamp + 500, odom_msg(ts, stamp, T)))
    return sorted(msgs, key=lambda m: m[1])


def base_to_camera(fmt, kitti) -> np.ndarray:
    statics = [m for t, _, m in kitti_messages(fmt, kitti) if t == "/tf_static"]
    return rosmsg.transform_between(
        rosmsg.tf_edges(statics), "base_link", "camera_color_optical_frame"
    )


def camera_events(src) -> list[CameraEvent]:
    return [e for e in src.events() if isinstance(e, CameraEvent)]


# --------------------------------------------------------------------------------------------


def test_pose_track_interpolates_translation_and_rotation():
    tr = PoseTrack(max_gap_ns=100_000_000, max_hold_ns=100_000_000)
    tr.add(0, drive(0.0))
    tr.add(100_000_000, rigid([0, 0, np.pi / 2], [1.0, 0, 0]))
    half = tr.at(50_000_000)
    np.testing.assert_allclose(half, rigid([0, 0, np.pi / 4], [0.5, 0, 0]), atol=1e-12)
    assert tr.at(-100_000_001) is None and tr.at(200_000_001) is None  # beyond max_hold
    np.testing.assert_allclose(tr.at(150_000_000), tr.at(100_000_000))  # the newest, held
    tr.add(400_000_000, drive(0.4))
    assert tr.at(300_000_000) is None  # a gap wider than max_gap is not bridged


def test_pose_track_empty_and_out_of_order():
    tr = PoseTrack(keep=3)
    assert tr.at(0) is None
    for k in (3, 1, 2, 0):  # out of order; keeps the three newest
        tr.add(k, drive(k))
    assert tr.stamps == [1, 2, 3]


@pytest.mark.parametrize("fmt", ("ros1", "sqlite3", "mcap"))
def test_bag_tf_gives_each_frame_the_camera_pose(tmp_path, kitti, fmt):
    path = write_bag(tmp_path / "posed", fmt, posed_messages(fmt, kitti))
    src = BagSource(path)
    assert src.pose_topic == "/tf"
    frames = camera_events(src)
    assert len(frames) == 2 and src.stats()["frames_without_pose"] == 0
    T_base_cam = base_to_camera(fmt, kitti)
    for ev in frames:
        want = drive((ev.stamp_ns - T0) / 1e9) @ T_base_cam
        # 50 Hz samples interpolated: the drive's curvature leaves well under a millimetre
        np.testing.assert_allclose(ev.T_odom_cam, want, atol=2e-4)
    # replayed again: the same poses
    again = camera_events(BagSource(path))
    for a, b in zip(frames, again, strict=True):
        np.testing.assert_array_equal(a.T_odom_cam, b.T_odom_cam)


def test_bag_odometry_topic_gives_the_same_poses(tmp_path, kitti):
    tf = camera_events(BagSource(write_bag(tmp_path / "tf", "sqlite3", posed_messages(
        "sqlite3", kitti))))  # fmt: skip
    path = write_bag(tmp_path / "odom", "sqlite3", posed_messages("sqlite3", kitti, "/odom"))
    src = BagSource(path)
    assert src.pose_topic == "/odom"
    for a, b in zip(tf, camera_events(src), strict=True):
        np.testing.assert_allclose(a.T_odom_cam, b.T_odom_cam, atol=1e-9)


def test_bag_without_odometry_has_no_pose_and_bad_pose_flags_are_one_line(tmp_path, kitti):
    plain = write_bag(tmp_path / "plain", "ros1", kitti_messages("ros1", kitti))
    src = BagSource(plain)
    assert src.pose_topic is None
    assert all(e.T_odom_cam is None for e in camera_events(src))
    with pytest.raises(InputError, match=r"--pose-topic /odom: no messages on it") as e:
        BagSource(plain, pose_topic="/odom")
    assert "\n" not in str(e.value)
    posed = write_bag(tmp_path / "posed", "ros1", posed_messages("ros1", kitti))
    with pytest.raises(InputError, match=r"no transform robot -> camera_color_optical_frame"):
        BagSource(posed, pose_topic="/tf", base_frame="robot")
    with pytest.raises(InputError, match=r"/kitti/camera/camera_info: .* is no TFMessage"):
        BagSource(posed, pose_topic="/kitti/camera/camera_info")
    # asked for nothing: no pose even with /tf there
    assert BagSource(posed, pose_topic="").pose_topic is None


def test_frames_far_from_any_odometry_sample_have_no_pose(tmp_path, kitti):
    msgs = [m for m in posed_messages("ros1", kitti) if m[0] != "/tf" or m[1] < T0 + 40_000_000]
    src = BagSource(write_bag(tmp_path / "early", "ros1", msgs))
    frames = camera_events(src)
    assert frames[0].T_odom_cam is not None and frames[1].T_odom_cam is None
    assert src.stats()["frames_without_pose"] == 1


def test_pose_on_the_wire_round_trips_and_a_non_rigid_one_is_refused():
    T = drive(1.3) @ rigid([-1.2, 1.2, -1.2], [0.1, 0.0, 1.5])
    frame = CameraFrame(robot="r1", frame_id="a-0", seq=0, stamp_ns=1, published_ns=1,
                        pose=camera_pose(T))  # fmt: skip
    back = decode(encode(frame), CameraFrame)
    np.testing.assert_array_equal(pose_of(back), T)
    assert back.pose.frame == "odom"
    assert pose_of(CameraFrame(robot="r1", frame_id="a-1", seq=1, stamp_ns=1,
                               published_ns=1)) is None  # fmt: skip
    bad = T.copy()
    bad[:3, :3] *= 2.0  # scaled: not a rotation
    with pytest.raises(ValueError, match="not a rigid transform"):
        pose_of(frame.model_copy(update={"pose": camera_pose(bad)}))
