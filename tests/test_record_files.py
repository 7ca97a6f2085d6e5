"""Recordings as files: the MCAP layout, the Foxglove view messages, bad files, replay rewrites.

Messages are built from a real KITTI frame and scan; files are written by the real writer and read
by the ``mcap`` library's own reader as well as ours. The Foxglove JSON Schemas below are written
by hand from Foxglove's published schema text (foxglove/schemas, ``schemas/jsonschema``), with the
fields a panel needs to draw made ``required``; the view messages must validate against them.
"""

from __future__ import annotations

import base64
import json
import subprocess
import sys
import threading

import cv2
import jsonschema
import numpy as np
import pytest
from factories import make_calibration
from harness import cli
from mcap.reader import make_reader
from mcap.writer import Writer
from wastedepth.schemas import keys
from wastedepth.schemas.array import Array, Image
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.convert import calibration_to_msg
from wastedepth.schemas.export import OUT as SCHEMA_DIR
from wastedepth.schemas.messages import (
    CameraFrame,
    GroundTruth,
    Latencies,
    LidarScanMsg,
    ObjectDepth,
    ObjectDepthsMsg,
    ServiceStatus,
    TruthObject,
)
from wastedepth.services.replay import Replayer

from wastedepth.errors import ConfigError
from wastedepth.recording import foxglove_views as foxglove
from wastedepth.recording.core import Rewrite, rewrite
from wastedepth.recording.mcap_file import (
    RecordingError,
    RecordingWriter,
    is_recording,
    open_recording,
)
from wastedepth.sensors import VLP16
from wastedepth.sources.pacing import PaceClock

# ---------------------------------------------------------------- Foxglove's schemas, by hand

_TIME = {
    "type": "object",
    "required": ["sec", "nsec"],
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
_NUM = {"type": "number"}
_POINT2 = {"type": "object", "required": ["x", "y"], "properties": {"x": _NUM, "y": _NUM}}
_COLOR = {
    "type": "object",
    "required": ["r", "g", "b", "a"],
    "properties": {c: {"type": "number", "minimum": 0, "maximum": 1} for c in "rgba"},
}
_B64 = {"type": "string", "contentEncoding": "base64"}
_XYZ = {"type": "object", "required": list("xyz"), "properties": {a: _NUM for a in "xyz"}}
_POSE = {
    "type": "object",
    "required": ["position", "orientation"],
    "properties": {
        "position": _XYZ,
        "orientation": {"type": "object", "required": list("xyzw")},
    },
}
_ENTITY_LISTS = ("metadata", "arrows", "cubes", "spheres", "cylinders", "lines", "triangles",
                 "texts", "models")  # fmt: skip
_SCENE_UPDATE = {
    "type": "object",
    "required": ["deletions", "entities"],
    "properties": {
        "deletions": {
            "type": "array",
            "items": {"type": "object", "required": ["timestamp", "type", "id"],
                      "properties": {"type": {"enum": [0, 1]}, "id": {"type": "string"}}},
        },
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked",
                             *_ENTITY_LISTS],
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    **{k: {"type": "array"} for k in _ENTITY_LISTS},
                    "spheres": {"type": "array", "items": {
                        "type": "object", "required": ["pose", "size", "color"],
                        "properties": {"pose": _POSE, "size": _XYZ, "color": _COLOR}}},
                    "texts": {"type": "array", "items": {
                        "type": "object",
                        "required": ["pose", "billboard", "font_size", "scale_invariant",
                                     "color", "text"],
                        "properties": {"pose": _POSE, "text": {"type": "string"},
                                       "color": _COLOR}}},
                },
            },
        },
    },
}  # fmt: skip
FOXGLOVE = {
    "foxglove.CompressedImage": {
        "type": "object",
        "required": ["timestamp", "frame_id", "data", "format"],
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": _B64,
            "format": {"type": "string"},
        },
    },
    "foxglove.ImageAnnotations": {
        "type": "object",
        "required": ["circles", "points", "texts"],
        "properties": {
            "circles": {"type": "array"},
            "points": {
                "type": "array",
                "items": {
                    "type": "object",
                    "required": ["timestamp", "type", "points", "outline_color", "thickness"],
                    "properties": {
                        "timestamp": _TIME,
                        "type": {"enum": [0, 1, 2, 3, 4]},  # UNKNOWN POINTS LINE_LOOP ...
                        "points": {"type": "array", "items": _POINT2},
                        "outline_color": _COLOR,
                        "outline_colors": {"type": "array", "items": _COLOR},
                        "fill_color": _COLOR,
                        "thickness": _NUM,
                    },
                },
            },
            "texts": {
                "type": "array",
                "items": {
                    "type": "object",
                    "required": ["timestamp", "position", "text", "font_size", "text_color"],
                    "properties": {
                        "timestamp": _TIME,
                        "position": _POINT2,
                        "text": {"type": "string"},
                        "font_size": _NUM,
                        "text_color": _COLOR,
                        "background_color": _COLOR,
                    },
                },
            },
        },
    },
    "foxglove.PointCloud": {
        "type": "object",
        "required": ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"],
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {
                "type": "object",
                "required": ["position", "orientation"],
                "properties": {
                    "position": {"type": "object", "required": list("xyz")},
                    "orientation": {"type": "object", "required": list("xyzw")},
                },
            },
            "point_stride": {"type": "integer", "minimum": 0},
            "fields": {
                "type": "array",
                "items": {
                    "type": "object",
                    "required": ["name", "offset", "type"],
                    "properties": {
                        "name": {"type": "string"},
                        "offset": {"type": "integer", "minimum": 0},
                        "type": {"enum": list(range(9))},  # UNKNOWN UINT8 ... FLOAT32=7 FLOAT64
                    },
                },
            },
            "data": _B64,
        },
    },
    "foxglove.SceneUpdate": _SCENE_UPDATE,
    "foxglove.FrameTransform": {
        "type": "object",
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": {
                "type": "object",
                "required": list("xyz"),
                "properties": {a: _NUM for a in "xyz"},
            },
            "rotation": {
                "type": "object",
                "required": list("xyzw"),
                "properties": {a: _NUM for a in "xyzw"},
            },
        },
    },
}


def validate_view(schema_name: str, msg: dict) -> None:
    """Validate one view message against Foxglove's schema and check its base64 decodes."""
    jsonschema.Draft202012Validator(FOXGLOVE[schema_name]).validate(msg)
    if "data" in msg:
        base64.b64decode(msg["data"], validate=True)


def cloud_points(msg: dict) -> np.ndarray:
    """(N, 3) float32 x, y, z of a foxglove.PointCloud, read through its declared fields."""
    raw = np.frombuffer(base64.b64decode(msg["data"]), np.uint8)
    stride = msg["point_stride"]
    rows = raw.reshape(-1, stride)
    by_name = {f["name"]: f for f in msg["fields"]}
    cols = []
    for axis in "xyz":
        f = by_name[axis]
        assert f["type"] == 7  # FLOAT32
        cols.append(rows[:, f["offset"] : f["offset"] + 4].copy().view("<f4")[:, 0])
    return np.stack(cols, axis=1)


# ---------------------------------------------------------------- real messages


ROBOT = "kitti"
T0 = 1_700_000_000_000_000_000


def _kitti(shared_data):
    """(rgb (H, W, 3) uint8, points (N, 4) float32 x y z reflectance) of KITTI frame 000003."""
    d = shared_data / "kitti_object_samples" / "training"
    rgb = cv2.imread(str(d / "image_2" / "000003.png"))[..., ::-1].copy()
    pts = np.fromfile(d / "velodyne" / "000003.bin", np.float32).reshape(-1, 4)
    return rgb, pts


@pytest.fixture(scope="module")
def kitti(shared_data):
    return _kitti(shared_data)


def _messages(kitti) -> list[tuple[str, object, int]]:
    """(key, message, received_ns) of a small run, received out of stamp order once."""
    rgb, pts = kitti
    h, w = rgb.shape[:2]
    calib = calibration_to_msg(ROBOT, make_calibration(), VLP16, T0)
    frame = CameraFrame(
        robot=ROBOT,
        frame_id="run-0",
        seq=0,
        stamp_ns=T0 + 1000,
        rgb=Image.rgb(rgb),
        depth=Image.depth(np.full((h, w), 1500, np.uint16)),
        published_ns=T0 + 2000,
    )
    rgb_jpeg = frame.model_copy(update={"rgb": Image.rgb(rgb, 90), "depth": None})
    scan = LidarScanMsg(
        robot=ROBOT,
        seq=7,
        stamp_ns=T0 + 40_000_000,
        points=Array.from_numpy(np.ascontiguousarray(pts[:, :3])),
        intensity=Array.from_numpy(np.ascontiguousarray(pts[:, 3])),
        published_ns=T0 + 41_000_000,
    )
    obj = ObjectDepth(
        id=0,
        class_id=1,
        class_name="bottle",
        score=0.9,
        box=(614.0, 181.0, 727.0, 284.0),
        depth_m=12.5,
        method="centre_cluster",
        n_points=40,
        frac_camera=0.0,
        frac_lidar=1.0,
    )
    lat = Latencies(inference_ms=1, detection_ms=2, fusion_ms=3, estimate_ms=4, total_ms=10)
    objects = ObjectDepthsMsg(
        robot=ROBOT,
        frame_id="run-0",
        seq=0,
        stamp_ns=frame.stamp_ns,
        detector_id="det",
        model_id="m",
        method="centre_cluster",
        shrink=0.4,
        objects=[obj, obj.model_copy(update={"id": 1, "depth_m": None, "box": (1, 2, 30, 40)})],
        camera_depth=True,
        lidar=True,
        latency=lat,
        published_ns=T0 + 90_000_000,
    )
    truth = GroundTruth(
        robot=ROBOT,
        frame_id="run-0",
        seq=0,
        stamp_ns=frame.stamp_ns,
        objects=[
            TruthObject(
                id=0,
                class_id=1,
                class_name="bottle",
                box=(614.0, 181.0, 727.0, 284.0),
                depth_m=12.4,
                center_cam=(0.1, 0.2, 12.4),
                visible_fraction=1.0,
            )
        ],
    )
    status = ServiceStatus(
        robot=ROBOT, service="fusion", instance="fusion", host="h", pid=1, stamp_ns=T0, uptime_s=1
    )
    return [
        (keys.camera_calibration(ROBOT), calib, T0 + 500),
        (keys.camera_frame(ROBOT), frame, T0 + 3_000_000),
        (keys.camera_rgb(ROBOT), rgb_jpeg, T0 + 2_000_000),  # received before the depth frame
        (keys.sim_truth(ROBOT), truth, T0 + 2_500_000),
        (keys.lidar_scan(ROBOT), scan, T0 + 45_000_000),
        (keys.objects(ROBOT), objects, T0 + 95_000_000),
        (keys.status(ROBOT, "fusion"), status, T0 + 96_000_000),
    ]


@pytest.fixture(scope="module")
def recorded(kitti, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    msgs = _messages(kitti)
    with open(path, "wb") as f:
        w = RecordingWriter(f, robot=ROBOT, view=True)
        for key, msg, t in msgs:
            assert w.write(key, encode(msg), t) == msg.type
        assert w.write(keys.camera_frame(ROBOT), b"\xc1 not msgpack", T0 + 97_000_000) is None
        stats = w.finish()
    return path, msgs, stats


# ---------------------------------------------------------------- layout


def test_payloads_come_back_untouched_in_log_time_order(recorded):
    path, msgs, stats = recorded
    rec = open_recording(path)
    assert rec.robots == (ROBOT,)
    assert rec.message_count == len(msgs)
    assert stats.rejected == {"msgpack": 1}
    assert rec.start_ns == T0 + 500 and rec.end_ns == T0 + 96_000_000
    got = list(rec.messages())
    want = sorted(msgs, key=lambda m: m[2])
    assert [(r.log_time_ns, r.key, r.message_type) for r in got] == [
        (t, k, m.type) for k, m, t in want
    ]
    assert [r.payload for r in got] == [encode(m) for _, m, _ in want]
    sensors = list(rec.messages({"CameraFrame", "LidarScan"}))
    assert [r.key for r in sensors] == [
        keys.camera_rgb(ROBOT),
        keys.camera_frame(ROBOT),
        keys.lidar_scan(ROBOT),
    ]


def test_mcap_library_reads_channels_schemas_and_times(recorded):
    path, msgs, _ = recorded
    stamps = {k: m.stamp_ns for k, m, _ in msgs}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert reader.get_header().profile == "wastedepth"
        wire = {
            c.topic: summary.schemas[c.schema_id]
            for c in summary.channels.values()
            if c.message_encoding == "msgpack"
        }
        assert set(wire) == {k for k, _, _ in msgs}
        for key, msg, _ in msgs:
            schema = wire[key]
            assert schema.name == f"wastedepth.{msg.type}" and schema.encoding == "jsonschema"
            assert schema.data.decode() == (SCHEMA_DIR / f"{msg.type}.json").read_text()
        n = 0
        for _schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "msgpack":
                assert message.publish_time == stamps[channel.topic]
                n += 1
        assert n == len(msgs)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["wastedepth.recording"]["robot"] == ROBOT
    assert meta["wastedepth.recording"]["format_version"] == "1"


def test_view_channels_are_foxglove_messages(recorded, kitti):
    path, msgs, stats = recorded
    rgb, pts = kitti
    by = {k: m for k, m, _ in msgs}
    views = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                assert json.loads(schema.data)["title"] == schema.name
                views[channel.topic] = (schema.name, json.loads(message.data), message)
    names = ("camera", "annotations", "lidar", "tf", "scene")
    assert set(views) == {f"wastedepth/{ROBOT}/view/{n}" for n in names}
    assert stats.view_errors == 0
    for name, msg, _ in views.values():
        validate_view(name, msg)

    name, img, m = views[f"wastedepth/{ROBOT}/view/camera"]
    assert name == "foxglove.CompressedImage" and img["format"] == "jpeg"
    frame = by[keys.camera_rgb(ROBOT)]
    assert base64.b64decode(img["data"]) == bytes(frame.rgb.data)  # the JPEG as sent
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), np.uint8), 1)
    assert decoded.shape == rgb.shape
    assert img["timestamp"] == {"sec": frame.stamp_ns // 10**9, "nsec": frame.stamp_ns % 10**9}

    name, ann, _ = views[f"wastedepth/{ROBOT}/view/annotations"]
    assert name == "foxglove.ImageAnnotations"
    objects = by[keys.objects(ROBOT)]
    assert ann["points"][0]["timestamp"] == img["timestamp"]  # pairs with its image
    assert ann["points"][0]["type"] == 2  # LINE_LOOP
    xs = [p["x"] for p in ann["points"][0]["points"]]
    ys = [p["y"] for p in ann["points"][0]["points"]]
    assert (min(xs), min(ys), max(xs), max(ys)) == objects.objects[0].box
    assert [t["text"] for t in ann["texts"]] == ["bottle 0.90 12.50 m", "bottle 0.90 no depth"]

    name, cloud, _ = views[f"wastedepth/{ROBOT}/view/lidar"]
    assert name == "foxglove.PointCloud" and cloud["frame_id"] == "lidar"
    np.testing.assert_array_equal(cloud_points(cloud), pts[:, :3])

    name, tf, _ = views[f"wastedepth/{ROBOT}/view/tf"]
    calib = by[keys.camera_calibration(ROBOT)]
    assert name == "foxglove.FrameTransform"
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == (calib.sensor_frame, "lidar")
    # The transform maps LiDAR points into the camera frame as T_cam_lidar does.
    T = np.array(calib.T_cam_lidar)
    q = tf["rotation"]
    w, v = q["w"], np.array([q["x"], q["y"], q["z"]])
    p = pts[:100, :3].astype(np.float64)
    rotated = p + 2 * w * np.cross(v, p) + 2 * np.cross(v, np.cross(v, p))
    moved = rotated + [tf["translation"][a] for a in "xyz"]
    np.testing.assert_allclose(moved, p @ T[:3, :3].T + T[:3, 3], atol=1e-9)


@pytest.mark.parametrize("rpy", [(0, 0, 0), (90, 0, -90), (179.9, 5, 3), (-30, 60, 170)])
def test_quaternion_of_rotations(rpy):
    R = cv2.Rodrigues(np.radians(np.array(rpy, float)))[0]
    q = foxglove.quaternion(R)
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    back = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(back, R, atol=1e-9)
    assert w >= 0 and abs(x * x + y * y + z * z + w * w - 1) < 1e-12


def test_raw_rgb_is_jpeg_compressed_for_the_view(kitti):
    rgb, _ = kitti
    frame = _messages(kitti)[1][1]
    img = foxglove.compressed_image(frame, jpeg_quality=95)
    validate_view("foxglove.CompressedImage", img)
    # OpenCV's JPEG of this very image, its channels in the order JPEG readers expect.
    ok, want = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok and base64.b64decode(img["data"]) == want.tobytes()
    assert foxglove.compressed_image(frame.model_copy(update={"rgb": None})) is None


def test_empty_frame_annotations_and_empty_scan_validate():
    lat = Latencies(inference_ms=0, detection_ms=0, fusion_ms=0, estimate_ms=0, total_ms=0)
    none = ObjectDepthsMsg(
        robot="r", frame_id="f", seq=0, stamp_ns=5, detector_id="d", model_id="m", method="x",
        shrink=0.4, objects=[], camera_depth=False, lidar=False, latency=lat, published_ns=6,
    )  # fmt: skip
    validate_view("foxglove.ImageAnnotations", foxglove.image_annotations(none))
    empty = LidarScanMsg(
        robot="r", seq=0, stamp_ns=5, points=Array.from_numpy(np.zeros((0, 3), np.float32))
    ,published_ns=5)  # fmt: skip
    cloud = foxglove.point_cloud(empty)
    validate_view("foxglove.PointCloud", cloud)
    assert cloud["data"] == ""


# ---------------------------------------------------------------- bad files


def _one_line_error(path, exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text and str(path) in text, text
    return text


@pytest.mark.parametrize("keep", [0.5, 0.99, 40])
def test_truncated_recording_is_one_clear_error(recorded, tmp_path, keep):
    path = recorded[0]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep) if keep < 1 else keep])
    with pytest.raises(RecordingError) as e:
        open_recording(cut)
    assert "truncated" in _one_line_error(cut, e)


def test_other_files_are_one_clear_error(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not a recording\n" * 10)
    with pytest.raises(RecordingError) as e:
        open_recording(text)
    assert "not an MCAP file" in _one_line_error(text, e)

    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("pose", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/pose", "json", sid)
        w.add_message(cid, log_time=1, data=b'{"x": 1}', publish_time=1)
        w.finish()
    with pytest.raises(RecordingError) as e:
        open_recording(other)
    assert "not a wastedepth recording" in _one_line_error(other, e) and "/pose" in str(e.value)

    missing = tmp_path / "missing.mcap"
    with pytest.raises(RecordingError) as e:
        open_recording(missing)
    assert "cannot open" in _one_line_error(missing, e)


def test_corrupt_chunk_is_an_error_when_read(recorded, tmp_path):
    path = recorded[0]
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = open_recording(bad)  # the summary is intact
    with pytest.raises(RecordingError) as e:
        list(rec.messages())
    assert "corrupt" in _one_line_error(bad, e)


def test_replay_service_refuses_bad_files_in_one_line(tmp_path):
    bad = tmp_path / "half.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    r = subprocess.run(
        [sys.executable, "-m", "wastedepth.services.replay", "--bag", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "error" in lines[0], r.stderr


def test_record_refuses_bad_flags_in_one_line(tmp_path):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep me")
    for argv, want in (
        ([str(out)], "exists"),
        ([str(tmp_path / "no" / "x.mcap")], "does not exist"),
        ([str(tmp_path / "y.mcap"), "--duration", "-1"], "--duration"),
    ):
        r = cli("record", *argv)  # in this process: the same cli.main
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and want in lines[0], r.stderr
    assert out.read_bytes() == b"keep me"


# ---------------------------------------------------------------- replay rewrites


def test_pace_clock_keeps_spacing_on_the_host_clock():
    m = PaceClock(rec_start_ns=1_000, wall_start_ns=10**18, rate=1.0)
    assert m(1_000) == 10**18 and m(1_333) - m(1_000) == 333
    fast = PaceClock(rec_start_ns=0, wall_start_ns=100, rate=2.0)
    assert fast(1_000) == 600 and fast.due_s(2 * 10**9) == 1.0
    stop = threading.Event()
    now = PaceClock.starting_now(0, rate=1.0)
    assert now.wait(-(10**9), stop) >= 10**9  # due a second before the start: that late
    stop.set()
    assert now.wait(60 * 10**9, stop) is None  # stopped while waiting


def test_rewrite_moves_stamps_and_robot_and_keeps_ids_on_the_first_pass(kitti):
    msgs = {m.type: m for _, m, _ in _messages(kitti)}
    stamps = PaceClock(T0, 2 * T0)
    first = Rewrite(stamps, robot="r9")
    frame = rewrite(msgs["CameraFrame"], first, now_ns=123)
    assert (frame.robot, frame.frame_id, frame.seq) == ("r9", "run-0", 0)
    assert frame.stamp_ns == msgs["CameraFrame"].stamp_ns + T0 and frame.published_ns == 123
    assert bytes(frame.rgb.data) == bytes(msgs["CameraFrame"].rgb.data)
    scan = rewrite(msgs["LidarScan"], first, now_ns=5)
    assert (
        scan.stamp_ns - frame.stamp_ns == msgs["LidarScan"].stamp_ns - msgs["CameraFrame"].stamp_ns
    )
    calib = rewrite(msgs["CameraCalibration"], first, 0)
    assert calib.robot == "r9" and calib.K == msgs["CameraCalibration"].K
    # A later loop: no frame id or sequence number repeats.
    third = Rewrite(stamps, robot=None, loop=2, seq_span=10)
    again = rewrite(msgs["CameraFrame"], third, 0)
    assert (again.robot, again.frame_id, again.seq) == (ROBOT, "run-0~2", 20)
    truth = rewrite(msgs["GroundTruth"], third, 0)
    assert (truth.frame_id, truth.seq) == ("run-0~2", 20)
    assert rewrite(msgs["LidarScan"], third, 0).seq == 27
    # Every rewritten message is still valid on the wire.
    for m in (frame, scan, calib, again, truth):
        assert decode(encode(m), type(m)) == m
    with pytest.raises(TypeError):
        rewrite(msgs["ObjectDepths"], first, 0)


def test_keys_for_recording():
    assert keys.everything("r1") == "wastedepth/r1/**"
    assert keys.everything("*") == "wastedepth/*/**"
    assert keys.with_robot("wastedepth/r1/camera/frame", "r2") == "wastedepth/r2/camera/frame"
    with pytest.raises(ValueError):
        keys.with_robot("other/r1/x", "r2")


def test_replayer_refuses_what_it_cannot_replay(recorded, tmp_path, kitti):
    rec = open_recording(recorded[0])
    with pytest.raises(ConfigError, match="--rate"):
        Replayer(rec, rate=-1)
    with pytest.raises(ConfigError, match="robot"):
        Replayer(rec, robot="bad/name")
    assert Replayer(rec).status_robot == ROBOT and Replayer(rec, robot="x").status_robot == "x"
    # Two robots: replayed as they were, not merged into one.
    msgs = _messages(kitti)
    two = tmp_path / "two.mcap"
    with open(two, "wb") as f:
        w = RecordingWriter(f, robot="*")
        for key, msg, t in msgs:
            w.write(key, encode(msg), t)
            other = msg.model_copy(update={"robot": "r2"})
            w.write(keys.with_robot(key, "r2"), encode(other), t + 1)
        w.finish()
    both = open_recording(two)
    assert both.robots == ("kitti", "r2") and Replayer(both).status_robot == "*"
    with pytest.raises(ConfigError, match="kitti, r2") as e:
        Replayer(both, robot="r1")
    assert str(two) in str(e.value)
    # Only the services' answers: nothing for the sensors' side.
    answers = tmp_path / "answers.mcap"
    with open(answers, "wb") as f:
        w = RecordingWriter(f, robot=ROBOT)
        for key, msg, t in msgs:
            if msg.type in ("ObjectDepths", "ServiceStatus"):
                w.write(key, encode(msg), t)
        w.finish()
    with pytest.raises(RecordingError, match="no sensor messages") as e:
        Replayer(open_recording(answers))
    assert str(answers) in str(e.value)


def test_is_recording_recognises_even_a_truncated_recording(recorded, tmp_path):
    path = recorded[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:2000])
    assert is_recording(path) and is_recording(cut)
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    text = tmp_path / "t.mcap"
    text.write_text("not mcap")
    assert not is_recording(other) and not is_recording(text)
    assert not is_recording(tmp_path / "missing.mcap") and not is_recording(tmp_path)


def test_record_duration_leaves_out_what_arrives_after_it():
    """``record --duration``: a writer that fell behind still writes the backlog received in
    time, and leaves out what was received after the end (it used to write it all)."""
    import io
    import queue
    import threading
    import time

    from wastedepth.commands.record import drain, format_summary, write_until

    payload = encode(calibration_to_msg(ROBOT, make_calibration(), VLP16, T0))
    key = keys.camera_calibration(ROBOT)
    end = time.time_ns() + 200_000_000
    inbox: queue.Queue = queue.Queue()
    for received in (end - 2, end - 1, end, end + 1):  # in time, in time, late, late
        inbox.put((key, payload, received))
    f = io.BytesIO()
    writer = RecordingWriter(f, robot=ROBOT)
    assert write_until(inbox, writer, threading.Event(), end) == 1
    assert drain(inbox, writer, end) == 1
    stats = writer.finish()
    assert stats.messages == {key: 2}
    f.seek(0)
    log_times = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert log_times == [end - 2, end - 1]
    assert "left out 2 messages received after --duration" in format_summary(
        stats, "x.mcap", 0.2, 0, 2
    )
    # with no end, a stop ends it; the time being up with an empty inbox ends it too
    stop = threading.Event()
    stop.set()
    assert write_until(queue.Queue(), writer, stop, None) == 0
    t0 = time.monotonic()
    assert write_until(queue.Queue(), writer, threading.Event(), time.time_ns() + 50_000_000) == 0
    assert time.monotonic() - t0 < 1.0
