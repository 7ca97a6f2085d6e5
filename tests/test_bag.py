"""``BagSource`` on ROS 1, ROS 2 sqlite3 and ROS 2 mcap bags written here with rosbags' writers
from real frames: two KITTI frames (bgr8 image, PointCloud2 with its fields out of the default
order, CameraInfo from P2, T_cam_lidar as a /tf_static chain) and the RealSense frame (colour,
aligned depth, the raw depth and infra streams a RealSense bag also holds, CameraInfo). The
events and calibration must equal the original files; each bad input is one clear error.
"""

from __future__ import annotations

import json
import threading

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from test_rosmsg import (
    FLOAT32,
    FLOAT64,
    ROS1,
    ROS2,
    camera_info_msg,
    cloud_msg,
    compressed_depth_png,
    compressed_msg,
    image_msg,
    rigid,
    tf_msg,
)
from wastedepth.schemas import keys
from wastedepth.schemas.codec import encode
from wastedepth.schemas.convert import calibration_to_msg

from wastedepth.calib_io import load_calibration, load_intrinsics
from wastedepth.errors import InputError
from wastedepth.io import read_depth, read_image_rgb, read_lidar
from wastedepth.recording.mcap_file import RecordingWriter
from wastedepth.sensors import VLP16
from wastedepth.sources.bag import BagSource, WireRecordingError, is_wire_recording
from wastedepth.sources.base import CameraEvent, ScanEvent

FORMATS = ("ros1", "sqlite3", "mcap")
KITTI_FRAMES = ("000003", "000004")
KITTI_LAYOUT = (("intensity", FLOAT32), ("z", FLOAT32), ("x", FLOAT64), ("y", FLOAT32))
T0 = 1_700_000_000_000_000_000  # header stamps, ns
PERIOD = 66_666_667  # 15 FPS


def write_bag(path, fmt: str, messages) -> object:
    """A bag at ``path`` in ``fmt`` of ``(topic, log_time_ns, msg)``; the topic's type is the
    message's. ROS 1 bags get a ``.bag`` name, ROS 2 bags are folders."""
    conns = {}
    if fmt == "ros1":
        path = path.with_suffix(".bag")
        writer, serialize = Writer1(path), ROS1.serialize_ros1
        ts = ROS1
    else:
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer2(path, version=9, storage_plugin=plugin), ROS2.serialize_cdr
        ts = ROS2
    with writer:
        for topic, t, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conns[topic], t, serialize(msg, msg.__msgtype__))
    return path


def ts_of(fmt):
    return ROS1 if fmt == "ros1" else ROS2


def load_kitti(shared_data):
    """Two KITTI frames ((rgb, scan) pairs) and their calibration."""
    d = shared_data / "kitti_object_samples/training"
    frames = [
        (read_image_rgb(d / f"image_2/{k}.png"), read_lidar(d / f"velodyne/{k}.bin"))
        for k in KITTI_FRAMES
    ]
    w, h = frames[0][0].shape[1], frames[0][0].shape[0]
    return frames, load_calibration(d / f"calib/{KITTI_FRAMES[0]}.txt", image_size=(w, h))


@pytest.fixture(scope="module")
def kitti(shared_data):
    return load_kitti(shared_data)


def kitti_messages(fmt, kitti, *, layout=KITTI_LAYOUT, info_size=None, info_model="plumb_bob"):
    """Two KITTI frames: bgr8 images (rows padded), shuffled PointCloud2s, CameraInfo, and
    T_cam_lidar as base_link -> velodyne and base_link -> camera_link -> optical frame."""
    ts = ts_of(fmt)
    frames, calib = kitti
    T_base_velo = rigid([0.0, 0.02, 0.01], [0.1, 0.0, 1.7])
    T_link_opt = rigid([-1.2091996, 1.2091996, -1.2091996], [0.0, 0.0, 0.0])  # REP 103 -> optical
    T_base_link = T_base_velo @ np.linalg.inv(calib.T_cam_lidar) @ np.linalg.inv(T_link_opt)
    tf = [
        ("base_link", "velodyne", T_base_velo),
        ("base_link", "camera_link", T_base_link),
        ("camera_link", "camera_color_optical_frame", T_link_opt),
    ]
    cam = calib.camera
    if info_size is not None:
        from wastedepth.calib import CameraIntrinsics

        cam = CameraIntrinsics(cam.K, *info_size)
    msgs = [("/tf_static", T0 - 10, tf_msg(ts, tf, T0))]
    for i, (rgb, scan) in enumerate(frames):
        stamp = T0 + i * 100_000_000
        msgs += [
            ("/kitti/camera/image_raw", stamp + 1000, image_msg(
                ts, rgb[..., ::-1], "bgr8", stamp, "camera_color_optical_frame", pad=2)),
            ("/kitti/camera/camera_info", stamp + 2000, camera_info_msg(
                ts, cam, info_model, stamp_ns=stamp, frame="camera_color_optical_frame")),
            ("/kitti/velodyne_points", stamp + 3000, cloud_msg(
                ts, scan, layout, stamp + 50_000_000, "velodyne", pad=4)),
        ]  # fmt: skip
    return msgs


@pytest.fixture(scope="module")
def realsense(shared_data):
    d = shared_data / "rgbd_realsense_6dposeannotator"
    depth, _ = read_depth(d / "depth.png", 0.001)
    cam = load_intrinsics(d / "realsense_intrinsic.json")
    return read_image_rgb(d / "rgb.png"), depth, cam


def realsense_messages(fmt, realsense, n=3, depth_lag_ns=3_000_000):
    """``n`` frames of a RealSense run as realsense2_camera records it: colour, aligned depth
    (stamped ``depth_lag_ns`` after colour), raw depth and infra1 in their own frames, two
    CameraInfo topics. The mcap bag carries compressed colour and compressedDepth instead."""
    ts = ts_of(fmt)
    rgb, depth, cam = realsense
    msgs = []
    for i in range(n):
        s = T0 + i * PERIOD
        colour_frame, depth_frame = "camera_color_optical_frame", "camera_depth_optical_frame"
        rgb_i, depth_i = np.roll(rgb, 5 * i, axis=1), np.roll(depth, 5 * i, axis=1)  # distinct
        if fmt == "mcap":
            ok, png = cv2.imencode(".png", rgb_i[..., ::-1])
            colour = (
                "/camera/color/image_raw/compressed",
                compressed_msg(ts, png.tobytes(), "rgb8; png compressed bgr8", s, colour_frame),
            )
            aligned = (
                "/camera/aligned_depth_to_color/image_raw/compressedDepth",
                compressed_msg(
                    ts,
                    compressed_depth_png(depth_i),
                    "16UC1; compressedDepth png",
                    s + depth_lag_ns,
                    colour_frame,
                ),
            )
        else:
            colour = ("/camera/color/image_raw", image_msg(ts, rgb_i, "rgb8", s, colour_frame))
            aligned = (
                "/camera/aligned_depth_to_color/image_raw",
                image_msg(ts, depth_i, "16UC1", s + depth_lag_ns, colour_frame, pad=8),
            )
        msgs += [
            (colour[0], s + 10_000, colour[1]),
            ("/camera/color/camera_info", s + 11_000, camera_info_msg(
                ts, cam, stamp_ns=s, frame=colour_frame)),
            (aligned[0], s + 12_000, aligned[1]),
            ("/camera/depth/image_rect_raw", s + 13_000, image_msg(
                ts, depth_i[:, ::-1], "16UC1", s + depth_lag_ns, depth_frame)),
            ("/camera/depth/camera_info", s + 14_000, camera_info_msg(
                ts, cam, stamp_ns=s, frame=depth_frame)),
            ("/camera/infra1/image_rect_raw", s + 15_000, image_msg(
                ts, rgb_i[..., 0], "mono8", s, "camera_infra1_optical_frame")),
        ]  # fmt: skip
    return msgs


def _events(src):
    events = list(src.events())
    return [e for e in events if isinstance(e, CameraEvent)], [
        e for e in events if isinstance(e, ScanEvent)
    ]


# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
def test_kitti_bag_gives_the_original_image_points_and_calibration(tmp_path, kitti, fmt):
    path = write_bag(tmp_path / "kitti", fmt, kitti_messages(fmt, kitti))
    src = BagSource(path)
    assert src.kinds == {"camera", "lidar"} and not src.live
    assert src.name == f"bag:{path.name}"
    assert (src.rgb_topic, src.depth_topic, src.info_topic, src.lidar_topic) == (
        "/kitti/camera/image_raw",
        None,
        "/kitti/camera/camera_info",
        "/kitti/velodyne_points",
    )
    frames, calib = kitti
    parts = src.calib_parts()
    np.testing.assert_array_equal(parts.camera.K, calib.camera.K)
    assert parts.camera.size == calib.camera.size and not parts.camera.has_distortion
    # KITTI's Tr_velo_to_cam is orthonormal to ~1e-10, a quaternion exactly: that is the gap
    np.testing.assert_allclose(parts.T_cam_lidar, calib.T_cam_lidar, atol=1e-9)
    assert parts.depth_scale_m is None and parts.lidar is None
    for _ in range(2):  # events() is restartable
        cams, scans = _events(src)
        assert len(cams) == len(scans) == len(frames)
        for i, ((rgb, scan), c, s) in enumerate(zip(frames, cams, scans, strict=True)):
            np.testing.assert_array_equal(c.rgb, rgb)
            assert c.depth_raw is None and c.stamp_ns == T0 + i * 100_000_000
            assert c.arrival_ns is None
            np.testing.assert_array_equal(s.scan.xyz, scan.xyz)
            np.testing.assert_array_equal(s.scan.intensity, scan.intensity)
            assert s.scan.ring is None and s.scan.time_s is None
            assert s.scan.stamp_ns == T0 + i * 100_000_000 + 50_000_000
    assert src.stats() == {
        "decode_errors": 0,
        "read_errors": 0,
        "rgb_without_depth": 0,
        "unpaired_depth": 0,
        "unsupported_encoding": 0,
        "frames_without_pose": 0,
    }


@pytest.mark.parametrize("fmt", FORMATS)
def test_realsense_bag_pairs_colour_with_aligned_depth(tmp_path, realsense, fmt):
    path = write_bag(tmp_path / "rs", fmt, realsense_messages(fmt, realsense))
    src = BagSource(path)
    assert src.kinds == {"camera"}
    # the aligned depth shares the colour frame; the colour CameraInfo is the colour sibling
    assert src.depth_topic.startswith("/camera/aligned_depth_to_color/image_raw")
    assert src.info_topic == "/camera/color/camera_info"
    rgb, depth, cam = realsense
    parts = src.calib_parts()
    np.testing.assert_array_equal(parts.camera.K, cam.K)
    assert parts.T_cam_lidar is None and parts.depth_scale_m == 0.001
    cams, scans = _events(src)
    assert len(cams) == 3 and not scans
    for i, c in enumerate(cams):
        np.testing.assert_array_equal(c.rgb, np.roll(rgb, 5 * i, axis=1))
        np.testing.assert_array_equal(c.depth_raw, np.roll(depth, 5 * i, axis=1))
        assert c.depth_raw.dtype == np.uint16 and c.depth_scale_m == 0.001
        assert c.stamp_ns == T0 + i * PERIOD  # the colour frame's stamp
    assert src.stats()["rgb_without_depth"] == src.stats()["unpaired_depth"] == 0


def test_pairing_takes_the_nearest_depth_within_half_the_colour_period(tmp_path, realsense):
    """Depth 40 ms after colour at 15 FPS is nearer the next colour frame (26.7 ms) than its own:
    colour i pairs with depth i - 1, colour 0 has none in its 33 ms window, the last depth none."""
    rgb, depth, _ = realsense
    msgs = realsense_messages("sqlite3", realsense, depth_lag_ns=40_000_000)
    src = BagSource(write_bag(tmp_path / "late", "sqlite3", msgs))
    cams, _ = _events(src)
    assert len(cams) == 3 and cams[0].depth_raw is None
    for i in (1, 2):
        np.testing.assert_array_equal(cams[i].depth_raw, np.roll(depth, 5 * (i - 1), axis=1))
    assert src.stats()["rgb_without_depth"] == 1 and src.stats()["unpaired_depth"] == 1
    msgs = realsense_messages("sqlite3", realsense, depth_lag_ns=-30_000_000)
    cams, _ = _events(BagSource(write_bag(tmp_path / "early", "sqlite3", msgs)))
    for i in range(3):  # 30 ms early: within 33 ms of its own frame
        np.testing.assert_array_equal(cams[i].depth_raw, np.roll(depth, 5 * i, axis=1))


def test_colour_goes_on_without_depth_when_the_depth_stream_stops(tmp_path, realsense):
    msgs = realsense_messages("sqlite3", realsense, n=12)
    aligned = [m for m in msgs if m[0] == "/camera/aligned_depth_to_color/image_raw"]
    msgs = [m for m in msgs if m[0] != "/camera/aligned_depth_to_color/image_raw"] + aligned[:2]
    src = BagSource(write_bag(tmp_path / "stop", "sqlite3", msgs))
    cams, _ = _events(src)
    assert [c.depth_raw is not None for c in cams] == [True] * 2 + [False] * 10
    assert [c.stamp_ns for c in cams] == [T0 + i * PERIOD for i in range(12)]
    assert src.stats()["rgb_without_depth"] == 10


def test_events_leave_in_stamp_order_when_scans_are_logged_late(tmp_path, kitti):
    """Each scan logged 150 ms after its stamp, after the next camera frame (as a driver logs a
    revolution once it is complete): the events still leave in stamp order."""
    msgs = [
        (tp, t + 150_000_000 if tp == "/kitti/velodyne_points" else t, m)
        for tp, t, m in kitti_messages("sqlite3", kitti)
    ]
    msgs.sort(key=lambda m: m[1])
    assert [m[0] for m in msgs if "image_raw" in m[0] or "points" in m[0]] == [
        "/kitti/camera/image_raw", "/kitti/camera/image_raw",
        "/kitti/velodyne_points", "/kitti/velodyne_points"]  # fmt: skip
    events = list(BagSource(write_bag(tmp_path / "late", "sqlite3", msgs)).events())
    assert [type(e).__name__ for e in events] == ["CameraEvent", "ScanEvent"] * 2
    stamps = [e.stamp_ns for e in events]
    assert stamps == sorted(stamps)


def test_topics_given_by_flag_and_frames_by_name(tmp_path, realsense, kitti):
    path = write_bag(tmp_path / "rs", "sqlite3", realsense_messages("sqlite3", realsense))
    src = BagSource(path, rgb_topic="/camera/infra1/image_rect_raw",
                    depth_topic="/camera/depth/image_rect_raw",
                    info_topic="/camera/depth/camera_info")  # fmt: skip
    cams, _ = _events(src)
    rgb, depth, _ = realsense
    np.testing.assert_array_equal(cams[0].rgb, np.repeat(rgb[..., :1], 3, axis=2))
    np.testing.assert_array_equal(cams[0].depth_raw, depth[:, ::-1])
    # T_cam_lidar between frames named by flag: the inverse when the roles swap
    path = write_bag(tmp_path / "k", "mcap", kitti_messages("mcap", kitti))
    src = BagSource(path, camera_frame="velodyne", lidar_frame="camera_color_optical_frame")
    np.testing.assert_allclose(src.calib_parts().T_cam_lidar, np.linalg.inv(kitti[1].T_cam_lidar),
                               atol=1e-9)  # fmt: skip
    src = BagSource(path, camera_frame="base_link", lidar_frame="base_link")
    np.testing.assert_allclose(src.calib_parts().T_cam_lidar, np.eye(4))


def test_bag_with_images_and_clouds_but_no_calibration_is_normal(tmp_path, kitti):
    msgs = [m for m in kitti_messages("ros1", kitti) if "camera_info" not in m[0]]
    msgs = [m for m in msgs if m[0] != "/tf_static"]
    src = BagSource(write_bag(tmp_path / "bare", "ros1", msgs))
    parts = src.calib_parts()
    assert parts.camera is None and parts.T_cam_lidar is None
    assert src.kinds == {"camera", "lidar"} and len(list(src.events())) == 4


def _opened(*argv):
    import argparse

    from wastedepth.sources.options import add_source_arguments, open_sources

    p = argparse.ArgumentParser()
    add_source_arguments(p)
    return open_sources(p.parse_args([str(a) for a in argv]))


def test_a_kitti_calib_file_takes_its_image_size_from_the_bags_first_frame(
    tmp_path, kitti, shared_data
):
    msgs = [m for m in kitti_messages("ros1", kitti) if "camera_info" not in m[0]]
    bag = write_bag(tmp_path / "bare", "ros1", [m for m in msgs if m[0] != "/tf_static"])
    txt = shared_data / f"kitti_object_samples/training/calib/{KITTI_FRAMES[0]}.txt"
    sources = _opened("--bag", bag, "--calib", txt)
    try:
        _, calib = kitti  # loaded with the image's size, as `wastedepth fuse` does
        assert sources.calib.camera.size == calib.camera.size == (1242, 375)
        np.testing.assert_array_equal(sources.calib.camera.K, calib.camera.K)
        np.testing.assert_array_equal(sources.calib.T_cam_lidar, calib.T_cam_lidar)
    finally:
        for s in sources.sources:
            s.close()
    clouds = write_bag(tmp_path / "clouds", "ros1", [m for m in msgs if "velodyne" in m[0]])
    with pytest.raises(InputError) as e:
        _opened("--bag", clouds, "--calib", txt)
    assert str(e.value).startswith(f"--calib {txt}: a KITTI calib file holds no image size")


def test_close_from_another_thread_ends_events(tmp_path, kitti):
    src = BagSource(write_bag(tmp_path / "k", "sqlite3", kitti_messages("sqlite3", kitti)))
    got = []
    for e in src.events():
        got.append(e)
        t = threading.Thread(target=src.close)
        t.start()
        t.join()
    assert len(got) == 1
    src.close()  # idempotent
    assert list(src.events()) == []  # closed for good


def test_messages_that_fail_to_convert_are_counted_and_dropped(tmp_path, kitti):
    msgs = kitti_messages("sqlite3", kitti)
    bad_image = next(m for m in msgs[4:] if m[0] == "/kitti/camera/image_raw")[2]
    bad_image.encoding = "yuv422"  # the second frame: a format, counted apart
    bad_cloud = next(m for m in msgs[4:] if m[0] == "/kitti/velodyne_points")[2]
    bad_cloud.data = bad_cloud.data[:100]
    src = BagSource(write_bag(tmp_path / "bad", "sqlite3", msgs))
    cams, scans = _events(src)
    assert len(cams) == len(scans) == 1
    assert src.stats()["decode_errors"] == 1 and src.stats()["unsupported_encoding"] == 1


# --------------------------------------------------------------------------------------------
# bad input: one line naming the file and the problem


def _one_line_error(exc_info, path, *words):
    msg = str(exc_info.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    for w in words:
        assert w in msg, msg
    return msg


@pytest.mark.parametrize("fmt", FORMATS)
def test_asked_topic_missing(tmp_path, kitti, fmt):
    path = write_bag(tmp_path / "k", fmt, kitti_messages(fmt, kitti))
    with pytest.raises(InputError) as e:
        BagSource(path, rgb_topic="/camera/color/image_raw")
    _one_line_error(e, path, "no topic /camera/color/image_raw", "/kitti/camera/image_raw")
    with pytest.raises(InputError) as e:
        BagSource(path, lidar_topic="/velodyne_points")
    _one_line_error(e, path, "no topic /velodyne_points", "/kitti/velodyne_points")
    with pytest.raises(InputError) as e:
        BagSource(path, rgb_topic="/kitti/velodyne_points")
    _one_line_error(e, path, "is not a colour image topic")


def test_ambiguous_topics_list_the_candidates(tmp_path, kitti):
    msgs = kitti_messages("sqlite3", kitti)
    msgs += [("/kitti/camera2/image_raw", t + 1, m) for tp, t, m in msgs if "image_raw" in tp]
    path = write_bag(tmp_path / "two", "sqlite3", msgs)
    with pytest.raises(InputError) as e:
        BagSource(path)
    _one_line_error(e, path, "2 colour image topics", "/kitti/camera/image_raw",
                    "/kitti/camera2/image_raw", "--rgb-topic")  # fmt: skip
    assert BagSource(path, rgb_topic="/kitti/camera2/image_raw").rgb_topic.endswith("2/image_raw")


def test_pointcloud2_without_x(tmp_path, kitti):
    layout = (("intensity", FLOAT32), ("z", FLOAT32), ("y", FLOAT32))
    path = write_bag(tmp_path / "nox", "mcap", kitti_messages("mcap", kitti, layout=layout))
    with pytest.raises(InputError) as e:
        BagSource(path)
    _one_line_error(e, path, "/kitti/velodyne_points", "no x field", "intensity, z, y")


def test_camera_info_size_disagrees_with_the_image(tmp_path, kitti):
    path = write_bag(
        tmp_path / "size", "ros1", kitti_messages("ros1", kitti, info_size=(1280, 720))
    )
    with pytest.raises(InputError) as e:
        BagSource(path)
    _one_line_error(e, path, "/kitti/camera/camera_info", "1280x720", "1242x375")


def test_refused_camera_info_names_its_topic_once(tmp_path, kitti):
    msgs = kitti_messages("ros1", kitti, info_model="equidistant")
    path = write_bag(tmp_path / "fish", "ros1", msgs)
    with pytest.raises(InputError) as e:
        BagSource(path)
    _one_line_error(e, path, "/kitti/camera/camera_info", "distortion_model", "equidistant")
    assert str(e.value).count("/kitti/camera/camera_info") == 1


def test_realsense_sdk_recording_reads_the_sdks_distortion_model_names(shared_data):
    """The SDK's own .bag names its model "Brown Conrady" (coefficients all zero here)."""
    path = shared_data / "realsense_d435_sdk_bag/single_depth_color_640x480.bag"
    src = BagSource(
        path,
        rgb_topic="/device_0/sensor_1/Color_0/image/data",
        depth_topic="/device_0/sensor_0/Depth_0/image/data",
        info_topic="/device_0/sensor_1/Color_0/info/camera_info",
    )
    cam = src.calib_parts().camera
    assert cam.size == (640, 480) and not cam.has_distortion
    np.testing.assert_allclose(
        [cam.fx, cam.fy, cam.cx, cam.cy], [613.20, 613.42, 319.94, 239.18], atol=0.01
    )
    cams, scans = _events(src)
    assert len(cams) == 1 and not scans and cams[0].rgb.shape == (480, 640, 3)
    # The pairing rule on a real recording: its two depth frames lie 102 and 268 ms after the
    # colour frame, outside half a 15 FPS period: the colour frame leaves alone, both counted.
    assert cams[0].depth_raw is None
    assert (src.stats()["rgb_without_depth"], src.stats()["unpaired_depth"]) == (1, 2)


def _storage_file(path, fmt):
    return path if fmt == "ros1" else next(path.glob("*.db3" if fmt == "sqlite3" else "*.mcap"))


@pytest.mark.parametrize("damage", ["head zeroed", "truncated"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_corrupted_bag(tmp_path, kitti, fmt, damage):
    path = write_bag(tmp_path / "k", fmt, kitti_messages(fmt, kitti))
    target = _storage_file(path, fmt)
    raw = bytearray(target.read_bytes())
    if damage == "truncated":  # a recorder killed half way
        raw = raw[: len(raw) // 2]
    else:
        raw[: len(raw) // 2] = bytes(len(raw) // 2)
    target.write_bytes(bytes(raw))
    with pytest.raises(InputError) as e:
        BagSource(path)
    _one_line_error(e, path)


def test_damage_found_while_streaming_is_counted_and_ends_the_stream(tmp_path, kitti):
    path = write_bag(tmp_path / "k", "sqlite3", kitti_messages("sqlite3", kitti))
    target = _storage_file(path, "sqlite3")
    raw = bytearray(target.read_bytes())
    raw[len(raw) // 2 : len(raw) // 2 + 5000] = b"\xff" * 5000  # a damaged page mid-file
    target.write_bytes(bytes(raw))
    src = BagSource(path)  # the first messages and the index still read
    events = list(src.events())
    assert 0 < len(events) < 4 and src.stats()["read_errors"] == 1


def test_not_a_bag_and_no_such_file(tmp_path, kitti):
    with pytest.raises(InputError) as e:
        BagSource(tmp_path / "missing.bag")
    _one_line_error(e, tmp_path / "missing.bag", "no such file")
    text = tmp_path / "notes.bag"
    text.write_text("hello")
    with pytest.raises(InputError) as e:
        BagSource(text)
    _one_line_error(e, text, "not a readable ROS bag")
    only_tf = [m for m in kitti_messages("sqlite3", kitti) if m[0] == "/tf_static"]
    path = write_bag(tmp_path / "tf", "sqlite3", only_tf)
    with pytest.raises(InputError) as e:
        BagSource(path)
    _one_line_error(
        e, path, "no colour image or LiDAR topic", "/tf_static (tf2_msgs/msg/TFMessage)"
    )


def test_wire_recording_is_refused_pointing_at_the_wire_replay(tmp_path):
    """A file as ``wastedepth record`` writes it: msgpack messages on wastedepth key channels,
    their JSON schemas (written here with the mcap library)."""
    import msgpack
    from mcap.writer import Writer

    path = tmp_path / "run.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(
            "CameraFrame", "jsonschema", json.dumps({"type": "object"}).encode()
        )
        cid = w.register_channel("wastedepth/r1/camera/frame", "msgpack", sid)
        for k in range(20):
            w.add_message(cid, log_time=k, publish_time=k, data=msgpack.packb({"seq": k}))
        w.finish()
    assert is_wire_recording(path)
    with pytest.raises(WireRecordingError) as e:
        BagSource(path)
    _one_line_error(e, path, "wastedepth wire recording", "wastedepth record")
    cut = tmp_path / "killed.mcap"  # a recorder killed before it wrote the summary
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    assert is_wire_recording(cut)
    with pytest.raises(WireRecordingError):
        BagSource(cut)
    ros_mcap = write_bag(tmp_path / "ros", "mcap", [])
    assert not is_wire_recording(next(ros_mcap.glob("*.mcap")))


def test_a_wastedepth_record_file_is_refused(tmp_path, kitti):
    """A file written by ``wastedepth record``'s own writer, whole and cut short."""
    path = tmp_path / "recorded.mcap"
    with open(path, "wb") as f:
        w = RecordingWriter(f, robot="r1")
        for k in range(5):
            msg = calibration_to_msg("r1", kitti[1], VLP16, T0 + k)
            w.write(keys.camera_calibration("r1"), encode(msg), T0 + k)
        w.finish()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:2000])
    for p in (path, cut):
        with pytest.raises(WireRecordingError) as e:
            BagSource(p)
        _one_line_error(e, p, "wastedepth wire recording")
