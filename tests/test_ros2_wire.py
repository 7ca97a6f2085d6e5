"""rmw_zenoh's wire format (``wastedepth.ros2.wire``) byte for byte, rosbags' RIHS01 hashes
against the rosidl JSON ROS ships, the vision_msgs messages fusion's objects become, and the
``--ros2`` / ``--ros2-out`` flag checks."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from harness import cli
from wastedepth.schemas.messages import Latencies, ObjectDepth, ObjectDepthsMsg

from wastedepth.ros2 import types as rt
from wastedepth.ros2 import vision, wire

# A real rmw_zenoh_cpp 0.2.13 talker's /chatter publisher token and one of its samples'
# attachments (seq 3), as captured from the wire by another rmw_zenoh interop project.
TALKER = ("@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/"
          "std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259"
          "e948f6b1a18/::,7:,:,:,,")  # fmt: skip
TALKER_ATTACHMENT = "0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748"


def test_a_real_talkers_token_parses_and_formats_back_byte_for_byte():
    e = wire.parse_token(TALKER)
    assert (e.domain, e.node_id, e.entity_id, e.kind) == (87, 0, 11, wire.PUBLISHER)
    assert (e.node, e.topic, e.msgtype, e.qos) == ("talker", "/chatter", "std_msgs/msg/String",
                                                    wire.qos_chunk(depth=7))  # fmt: skip
    assert e.key() == TALKER


def test_the_gid_in_a_real_attachment_is_the_xxh3_of_the_publishers_token():
    pytest.importorskip("xxhash", reason="the ros2 extra's xxhash computes rmw_zenoh's GID")
    a = wire.Attachment.from_bytes(bytes.fromhex(TALKER_ATTACHMENT))
    assert a.seq == 3 and a.gid == wire.gid_of(TALKER)
    assert a.to_bytes().hex() == TALKER_ATTACHMENT


@pytest.mark.parametrize("bad", [b"", bytes(32), bytes(34), bytes(16) + b"\x0f" + bytes(16)])
def test_attachments_of_another_layout_are_refused(bad):
    with pytest.raises(wire.WireError):
        wire.Attachment.from_bytes(bad)


def test_topic_keys_qos_and_names():
    key = wire.topic_key(0, "/camera/camera/color/image_raw/", rt.IMAGE, "RIHS01_ab")
    assert key == "0/camera/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_ab"
    assert wire.split_topic_key(key) == (0, "/camera/camera/color/image_raw", rt.IMAGE, "RIHS01_ab")
    assert wire.qos_chunk(depth=42) == "::,:,:,:,,"  # all rmw_zenoh's defaults: empty
    assert wire.qos_chunk(depth=1, transient_local=True) == ":1:,1:,:,:,,"
    assert wire.qos_chunk(depth=5, reliable=False) == "2::,5:,:,:,,"
    node = wire.Entity(3, "ab12", 0, 0, wire.NODE, "", "/robot1", "cam")
    assert node.key() == "@ros2_lv/3/ab12/0/0/NN/%/%robot1/cam"
    for bad in ("0/a", "x/a/b/c", "@ros2_lv/0/z/0/0/XX/%/%/n"):
        with pytest.raises(wire.WireError):
            (wire.parse_token if bad.startswith("@") else wire.split_topic_key)(bad)


def _rosidl_share() -> Path | None:
    """``share/`` of the installed ros-sensor-msgs wheel (its rosidl JSON files), if any."""
    for base in {sys.prefix, sys.base_prefix}:
        d = Path(base) / "share/sensor_msgs/msg"
        if (d / "Image.json").is_file():
            return d
    return None


@pytest.mark.parametrize("name", ["Image", "CompressedImage", "CameraInfo", "PointCloud2",
                                  "PointField", "Imu", "LaserScan"])  # fmt: skip
def test_rihs01_hashes_equal_the_rosidl_json_of_the_sensor_msgs_wheel(name):
    share = _rosidl_share()
    if share is None:
        pytest.skip("the ros-sensor-msgs wheel is not installed (its rosidl JSON is the "
                    "reference; .ci/run installs it): pip install --no-deps "
                    "ros-sensor-msgs==5.5.1")  # fmt: skip
    doc = json.loads((share / f"{name}.json").read_text())
    want = {h["type_name"]: h["hash_string"] for h in doc["type_hashes"]}
    store = rt.typestore()
    for msgtype, hash_ in want.items():  # the type and every type it refers to
        assert rt.type_hash(store, msgtype) == hash_, msgtype


def _objects(depths) -> ObjectDepthsMsg:
    objs = [ObjectDepth(id=i, class_id=0, class_name="plastic", score=0.9, box=b, depth_m=d,
                        xyz_m=None if d is None else xyz, method="frustum", n_points=10,
                        frac_camera=0.0, frac_lidar=1.0)
            for i, (b, d, xyz) in enumerate(depths)]  # fmt: skip
    lat = Latencies(**{k: 0.0 for k in Latencies.model_fields})
    return ObjectDepthsMsg(robot="r1", frame_id="f1", seq=1, stamp_ns=1_700_000_000_123_456_789,
                        detector_id="d", model_id="m", method="frustum", shrink=0.4,
                        objects=objs, camera_depth=False, lidar=True, latency=lat,
                        published_ns=1)  # fmt: skip


def test_objects_become_detection_arrays_and_markers_that_round_trip_through_cdr():
    K = [[500.0, 0, 320], [0, 400.0, 240], [0, 0, 1]]
    msg = _objects([((100, 100, 150, 140), 2.0, (0.1, 0.2, 2.0)), ((0, 0, 10, 10), None, None)])
    store = rt.typestore()
    out = vision.messages(store, msg, "camera_color_optical_frame", K)
    back = {ty: store.deserialize_cdr(bytes(store.serialize_cdr(m, ty)), ty)
            for ty, m in out.items()}  # fmt: skip
    d3 = back[rt.DETECTION3D_ARRAY]
    assert (d3.header.stamp.sec, d3.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    (det,) = d3.detections  # the object without depth is not in 3D
    assert det.id == "0" and det.results[0].hypothesis.class_id == "plastic"
    c, s = det.bbox.center.position, det.bbox.size
    assert (c.x, c.y, c.z) == (0.1, 0.2, 2.0)
    np.testing.assert_allclose([s.x, s.y, s.z], [50 * 2 / 500, 40 * 2 / 400, 50 * 2 / 500])
    assert len(back[rt.DETECTION2D_ARRAY].detections) == 2
    b2 = back[rt.DETECTION2D_ARRAY].detections[0].bbox
    assert (b2.center.position.x, b2.center.position.y, b2.size_x, b2.size_y) == (125, 120, 50, 40)
    markers = back[rt.MARKER_ARRAY].markers
    assert [m.action for m in markers] == [3, 0, 0]  # DELETEALL, then a cube and its label
    assert markers[2].text == "plastic 2.00 m"


def test_empty_frames_give_empty_arrays():
    store = rt.typestore()
    out = vision.messages(store, _objects([]), "cam", [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert out[rt.DETECTION3D_ARRAY].detections == [] and len(out[rt.MARKER_ARRAY].markers) == 1


@pytest.mark.parametrize("argv, words", [
    (["serve", "ingest", "--ros-domain", "3"], "--ros-domain: only with --ros2"),
    (["serve", "ingest", "--ros2", "--ros-domain", "300"], "expected a ROS domain id 0-232"),
    (["serve", "ingest", "--ros2", "--ros-wait", "0"], "--ros-wait: expected seconds"),
    (["serve", "ingest", "--ros2", "--bag", "x.bag"], "--bag and --ros2"),
    (["serve", "ingest", "--ros2", "--cut-azimuth", "10"], "--cut-azimuth: only for"),
    (["serve", "fusion", "--ros2-depth", "5"], "only with --ros2-out"),
    (["serve", "fusion", "--ros2-out", "--ros2-depth", "0"], "--ros2-depth: expected 1-1000"),
    (["up", "--ros-router", "tcp/127.0.0.1:7447"], "up listens there itself"),
    (["up", "--ros2", "--ros-wait", "-1"], "--ros-wait: expected seconds"),
])  # fmt: skip
def test_bad_ros2_flags_exit_2_with_one_line(argv, words):
    out = cli(*argv)
    assert out.returncode == 2, out
    assert words in out.stderr, out.stderr
