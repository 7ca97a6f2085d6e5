"""The wire contract: round trips, zero-copy decoding, versions, rejections, JSON Schema sync."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from wastedepth.schemas import keys
from wastedepth.schemas.array import Array, Image
from wastedepth.schemas.codec import (
    RejectedMessage,
    decode,
    decode_any,
    decode_json,
    encode,
    encode_json,
)
from wastedepth.schemas.convert import (
    calibration_to_msg,
    detections_to_msg,
    msg_to_calibration,
    msg_to_detections,
    msg_to_scan,
    scan_to_msg,
)
from wastedepth.schemas.export import main as export_main
from wastedepth.schemas.export import schema_texts
from wastedepth.schemas.messages import (
    MESSAGES,
    SCHEMA_VERSION,
    CameraCalibration,
    CameraFrame,
    DetectionsMsg,
    Latencies,
    LidarScanMsg,
    ObjectDepth,
    ObjectDepthsMsg,
    ServiceStatus,
)

from wastedepth.errors import ConfigError, SchemaError


def _frame(**kw) -> CameraFrame:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), np.uint8)
    depth = rng.integers(0, 6000, (48, 64), np.uint16)
    base = dict(
        robot="r1",
        frame_id="ab-1",
        seq=1,
        stamp_ns=10,
        rgb=Image.rgb(rgb),
        depth=Image.depth(depth),
        published_ns=11,
    )
    return CameraFrame(**{**base, **kw})


def _dets(n: int = 2, masks: bool = False):
    from wastedepth.types import Detections as D

    xyxy = np.array([[1, 2, 30, 40], [5, 5, 20, 20]][:n], np.float32).reshape(-1, 4)
    m = np.zeros((n, 48, 64), bool)
    m[:, 10:20, 3:13] = True
    return D(
        xyxy,
        np.array([0.9, 0.5][:n], np.float32),
        np.array([1, 0][:n], np.int32),
        ("a", "b"),
        m if masks else None,
    )


def test_camera_frame_round_trip_decodes_without_copies():
    f = _frame()
    payload = encode(f)
    g = decode(payload, CameraFrame)
    assert g == f
    rgb, depth = g.rgb.to_numpy(), g.depth.to_numpy()
    assert rgb.shape == (48, 64, 3) and depth.dtype == np.uint16
    np.testing.assert_array_equal(depth, f.depth.to_numpy())
    # Views over the bytes msgpack produced: no copy, read-only.
    assert not rgb.flags.owndata and not rgb.flags.writeable
    assert np.shares_memory(depth, np.frombuffer(g.depth.data, np.uint8))


def test_array_rejects_size_mismatch_and_odd_dtypes():
    a = Array.from_numpy(np.arange(6, dtype=">i4").reshape(2, 3))
    assert a.dtype == "<i4" and a.to_numpy().tolist() == [[0, 1, 2], [3, 4, 5]]
    with pytest.raises(ValueError, match="needs 24"):
        Array(dtype="<f4", shape=(2, 3), data=b"\0" * 20)
    with pytest.raises(ValueError):
        Array(dtype="object", shape=(1,), data=b"\0" * 8)
    with pytest.raises(ValueError):
        Array.from_numpy(np.zeros(2, np.complex64))
    assert Array.from_numpy(np.zeros((0, 3), np.float32)).to_numpy().shape == (0, 3)


def test_compressed_images_round_trip():
    rng = np.random.default_rng(1)
    depth = rng.integers(0, 65535, (48, 64), np.uint16)
    png = Image.depth(depth, png=True)
    assert png.encoding == "png"
    np.testing.assert_array_equal(png.to_numpy(), depth)  # lossless
    rgb = np.full((48, 64, 3), (200, 30, 90), np.uint8)
    jpg = Image.rgb(rgb, jpeg_quality=90)
    assert jpg.encoding == "jpeg" and len(jpg.data) < rgb.nbytes
    assert np.abs(jpg.to_numpy().astype(int) - rgb).max() <= 8  # RGB order kept
    with pytest.raises(ValueError, match="do not start with a JPEG"):
        Image(encoding="jpeg", width=64, height=48, data=b"nope").to_numpy()
    with pytest.raises(ValueError, match="header says 64x48, announced 10x10"):
        Image(encoding="png", width=10, height=10, data=png.data).to_numpy()


def test_frame_rejects_depth_in_the_rgb_slot():
    with pytest.raises(ValueError, match="rgb"):
        _frame(rgb=Image.depth(np.zeros((4, 4), np.uint16)))


def test_detections_round_trip_with_packed_masks():
    f = _frame()
    d = _dets(masks=True)
    msg = detections_to_msg(
        f, d, detector_id="det", model_id="m@1", inference_ms=3.0, received_ns=12
    )
    assert len(msg.masks.bits) == 2 * 48 * 8
    back = msg_to_detections(decode(encode(msg), DetectionsMsg))
    np.testing.assert_array_equal(back.xyxy, d.xyxy)
    np.testing.assert_array_equal(back.masks, d.masks)
    assert back.labels == ["b", "a"] and (msg.frame_id, msg.seq, msg.stamp_ns) == ("ab-1", 1, 10)
    empty = detections_to_msg(
        f, _dets(0), detector_id="det", model_id="m", inference_ms=1, received_ns=0
    )
    assert len(msg_to_detections(decode(encode(empty), DetectionsMsg))) == 0


def test_detections_validation():
    msg = detections_to_msg(
        _frame(), _dets(), detector_id="d", model_id="m", inference_ms=1, received_ns=0
    )
    raw = msgpack.unpackb(encode(msg))
    raw["class_ids"] = Array.from_numpy(np.array([5, 0], np.int32)).model_dump()
    with pytest.raises(RejectedMessage, match="class_ids") as e:
        decode(msgpack.packb(raw), DetectionsMsg)
    assert e.value.reason == "invalid"


def test_scan_and_calibration_round_trip():
    from wastedepth.calib import Calibration, CameraIntrinsics
    from wastedepth.sensors import VLP16
    from wastedepth.types import LidarScan as S

    rng = np.random.default_rng(2)
    s = S(
        rng.normal(size=(100, 3)), rng.random(100), rng.integers(0, 16, 100), rng.random(100), 123
    )
    back = msg_to_scan(decode(encode(scan_to_msg("r1", 7, s)), LidarScanMsg))
    np.testing.assert_array_equal(back.xyz, s.xyz)
    np.testing.assert_array_equal(back.ring, s.ring)
    assert back.stamp_ns == 123
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    calib = Calibration(CameraIntrinsics(K, 640, 480), np.eye(4))
    msg = calibration_to_msg("r1", calib, VLP16, 5)
    c2, lidar = msg_to_calibration(decode(encode(msg), CameraCalibration))
    np.testing.assert_array_equal(c2.camera.K, K)
    assert lidar == VLP16
    with pytest.raises(ValueError, match="K"):
        CameraCalibration(**{**msg.model_dump(), "K": [[1, 2], [3, 4]]})


@pytest.mark.parametrize(
    "payload,reason",
    [
        (b"", "msgpack"),
        (b"\xc1", "msgpack"),
        (msgpack.packb([1, 2]), "not_a_map"),
        (msgpack.packb({"type": "LidarScan", "schema_version": 1}), "wrong_type"),
        (msgpack.packb({"type": "CameraFrame", "schema_version": 4}), "version"),
        (msgpack.packb({"type": "CameraFrame"}), "version"),
        (msgpack.packb({"type": "CameraFrame", "schema_version": 1, "robot": "r1"}), "invalid"),
    ],
)
def test_malformed_payloads_raise_schema_error_with_reason(payload, reason):
    with pytest.raises(SchemaError) as e:
        decode(payload, CameraFrame)
    assert e.value.reason == reason and str(e.value).startswith(reason)


def test_unknown_fields_are_rejected():
    raw = msgpack.unpackb(encode(_frame()))
    raw["surprise"] = 1
    with pytest.raises(RejectedMessage, match="surprise|Extra"):
        decode(msgpack.packb(raw), CameraFrame)


def test_messages_are_frozen():
    f = _frame()
    with pytest.raises(ValueError):
        f.seq = 2


def test_object_depths_json_round_trip_and_decode_any():
    lat = Latencies(inference_ms=1, detection_ms=2, fusion_ms=3, estimate_ms=0.5, total_ms=9)
    o = ObjectDepth(
        id=0,
        class_id=1,
        class_name="carton",
        score=0.9,
        box=(1, 2, 3, 4),
        depth_m=None,
        method="median",
        n_points=0,
        frac_camera=0,
        frac_lidar=0,
    )
    msg = ObjectDepthsMsg(
        robot="r1",
        frame_id="x-1",
        seq=1,
        stamp_ns=1,
        detector_id="d",
        model_id="m",
        method="median",
        shrink=0.4,
        objects=[o],
        camera_depth=True,
        lidar=False,
        latency=lat,
        published_ns=2,
    )
    j = encode_json(msg)
    assert json.loads(j)["objects"][0]["depth_m"] is None
    assert decode_json(j, ObjectDepthsMsg) == msg
    assert decode_any(encode(msg)) == msg
    s = ServiceStatus(
        robot="r1",
        service="fusion",
        instance="fusion",
        host="h",
        pid=1,
        stamp_ns=1,
        uptime_s=1.0,
        rejected={"msgpack": 2},
    )
    assert decode_any(encode(s)) == s
    with pytest.raises(RejectedMessage, match="unknown"):
        decode_any(msgpack.packb({"type": "Other", "schema_version": 1}))
    # A version-1 payload (no occluded/confidence: what a recording of version 1 holds) still
    # reads; a version-2 one, which a version-1 reader would refuse, carries the new fields.
    v1 = msgpack.unpackb(encode(msg))
    assert v1["schema_version"] == SCHEMA_VERSION == 3 and "occluded" in v1["objects"][0]
    v1["schema_version"] = 1
    for obj in v1["objects"]:
        del obj["occluded"], obj["confidence"], obj["track_id"], obj["track"]
    old = decode(msgpack.packb(v1), ObjectDepthsMsg)
    assert old.objects[0].occluded is None and old.model_dump(exclude={"schema_version"}) == (
        msg.model_dump(exclude={"schema_version"})
    )


def test_bytes_in_json_are_base64url():
    a = Array(dtype="|u1", shape=(3,), data=b"\xfb\xff\xfe")
    assert json.loads(a.model_dump_json())["data"] == "-__-"  # RFC 4648 base64url, padded


def test_json_schemas_are_in_sync_with_the_models(tmp_path):
    assert export_main(check=True) == 0, "run python -m wastedepth.schemas.export"
    texts = schema_texts()
    assert set(texts) == {f"{m.wire_type()}.json" for m in MESSAGES}
    for text in texts.values():
        s = json.loads(text)
        assert s["additionalProperties"] is False and "schema_version" in s["properties"]
    assert export_main(tmp_path, check=True) == 1  # an empty folder is out of date


def test_keys_are_built_in_one_place():
    assert keys.camera_frame("r1") == "wastedepth/r1/camera/frame"
    assert keys.detections("r1", "yolo") == "wastedepth/r1/detections/yolo"
    assert keys.detections("*") == "wastedepth/*/detections/*"
    assert keys.query_objects("*") == "wastedepth/*/query/objects"
    assert keys.alive("r1", "fusion") == "wastedepth/r1/alive/fusion"
    assert keys.robot_of("wastedepth/r2/objects") == "r2"
    for bad in ("", "a/b", "a*", "x?y", "$z"):
        with pytest.raises(ConfigError):
            keys.objects(bad)


def _big_frame() -> CameraFrame:
    rng = np.random.default_rng(3)
    return CameraFrame(
        robot="r1",
        frame_id="big-1",
        seq=1,
        stamp_ns=10,
        rgb=Image.rgb(rng.integers(0, 255, (480, 640, 3), np.uint8)),
        depth=Image.depth(rng.integers(0, 6000, (480, 640), np.uint16)),
        published_ns=11,
    )


def test_large_frame_encodes_like_msgpack_and_decodes_as_views_of_the_payload():
    f = _big_frame()
    payload = encode(f)
    assert payload == msgpack.packb(
        {k: (v.tobytes() if isinstance(v, memoryview) else v) for k, v in _plain(f).items()},
        use_bin_type=True,
    )
    g = decode(payload, CameraFrame)
    assert g == f
    depth = g.depth.to_numpy()
    assert np.shares_memory(depth, np.frombuffer(payload, np.uint8))  # a view, no copy
    assert not depth.flags.writeable
    np.testing.assert_array_equal(depth, f.depth.to_numpy())
    assert decode_json(encode_json(g), CameraFrame) == f  # views base64 like bytes


def _plain(msg) -> dict:
    def conv(v):
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        return v.tobytes() if isinstance(v, memoryview) else v

    return conv(msg.model_dump(mode="python"))


def test_large_malformed_payloads_are_rejected_with_a_reason():
    payload = encode(_big_frame())
    cases = {
        payload[:-1]: "msgpack",  # truncated inside the depth bytes
        payload[: len(payload) // 2]: "msgpack",
        payload + b"\x00": "msgpack",  # extra data
        b"\xc1" + payload[1:]: "msgpack",
        msgpack.packb([b"\0" * 40000]): "not_a_map",
        msgpack.packb({"type": "CameraFrame", "schema_version": 1, "x": b"\0" * 40000}): "invalid",
        msgpack.packb({1: b"\0" * 40000}, strict_types=False): "msgpack",
    }
    raw = msgpack.unpackb(payload)
    raw["depth"]["data"] = raw["depth"]["data"][:-2]
    cases[msgpack.packb(raw)] = "invalid"  # size does not match width x height
    for bad, reason in cases.items():
        with pytest.raises(RejectedMessage) as e:
            decode(bad, CameraFrame)
        assert e.value.reason == reason, (reason, e.value)


_msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=False)
    | st.text(max_size=40)
    | st.binary(max_size=3000),
    lambda kids: (
        st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8), kids, max_size=5)
    ),
    max_leaves=30,
)


@settings(max_examples=200, deadline=None)
@given(_msgpack_values)
def test_view_codec_agrees_with_msgpack(obj):
    from wastedepth.schemas.views import pack, unpack_views

    packed = msgpack.packb(obj, use_bin_type=True)
    assert pack(obj) == packed

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, list):
            return [plain(x) for x in v]
        return v.tobytes() if isinstance(v, memoryview) else v

    assert plain(unpack_views(packed)) == msgpack.unpackb(packed, raw=False)


def _every_kind_of_message() -> list:
    """One message of each shape the encoder walks: nested models, lists and maps of models,
    large and small byte strings, tuples, None."""
    from wastedepth.schemas.messages import LatencySummary, TrackState, WasteEntry, WasteMap

    from wastedepth.calib import Calibration, CameraIntrinsics
    from wastedepth.sensors import VLP16
    from wastedepth.types import LidarScan as S

    rng = np.random.default_rng(4)
    scan = S(rng.normal(size=(500, 3)), rng.random(500), rng.integers(0, 16, 500), None, 5)
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    calib = Calibration(CameraIntrinsics(K, 640, 480), np.eye(4))
    track = TrackState(
        depth_m=1.5,
        xyz_m=(0.1, 0.2, 1.5),
        ref_frame="camera",
        sigma_m=0.1,
        frames_seen=3,
        first_seen_ns=1,
        last_seen_ns=2,
    )
    obj = ObjectDepth(
        id=0,
        class_id=1,
        class_name="carton",
        score=0.9,
        box=(1, 2, 3, 4),
        depth_m=1.5,
        method="median",
        n_points=3,
        frac_camera=1,
        frac_lidar=0,
        track_id=7,
        track=track,
    )
    lat = Latencies(inference_ms=1, detection_ms=2, fusion_ms=3, estimate_ms=0.5, total_ms=9)
    entry = WasteEntry(
        id=1,
        class_id=1,
        class_name="carton",
        xyz_m=(1, 2, 3),
        sigma_m=0.1,
        observations=2,
        first_seen_ns=1,
        last_seen_ns=2,
        track_ids=[7, 9],
    )
    return [
        _frame(),
        _big_frame(),
        _frame(rgb=None, depth=Image.depth(np.zeros((48, 64), np.uint16), png=True)),
        detections_to_msg(
            _frame(),
            _dets(masks=True),
            detector_id="d",
            model_id="m",
            inference_ms=1,
            received_ns=0,
        ),
        scan_to_msg("r1", 7, scan),
        calibration_to_msg("r1", calib, VLP16, 5),
        ObjectDepthsMsg(
            robot="r1",
            frame_id="x-1",
            seq=1,
            stamp_ns=1,
            detector_id="d",
            model_id="m",
            method="median",
            shrink=0.4,
            objects=[obj, obj],
            camera_depth=True,
            lidar=False,
            latency=lat,
            published_ns=2,
        ),
        ServiceStatus(
            robot="r1",
            service="fusion",
            instance="fusion",
            host="h",
            pid=1,
            stamp_ns=1,
            uptime_s=1.0,
            rates_hz={"frames": 15.0},
            latencies_ms={"fuse": LatencySummary(n=3, median_ms=1, p99_ms=2, max_ms=3)},
            counters={"frames": 3},
            rejected={"msgpack": 2},
        ),
        WasteMap(robot="r1", frame="camera", stamp_ns=3, entries=[entry]),
    ]


@pytest.mark.parametrize("i", range(9))
def test_encode_is_msgpack_of_the_python_dump(i):
    """The encoder walks the model itself (no model_dump): the bytes must stay msgpack's."""
    msg = _every_kind_of_message()[i]
    payload = encode(msg)
    assert payload == msgpack.packb(_plain(msg), use_bin_type=True)
    assert decode(payload, type(msg)) == msg
