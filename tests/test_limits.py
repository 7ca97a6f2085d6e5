"""Bounded before the cost, without Zenoh: the decoder's limits, image headers, query
parameters, the calibration choice and the per-detector queue (issue 11 items 4 and 5)."""

from __future__ import annotations

import struct
import time

import msgpack
import numpy as np
import pytest
from factories import detections_message, make_calibration, small_lidar
from wastedepth.schemas.array import Image, jpeg_header, png_header
from wastedepth.schemas.codec import RejectedMessage, decode, encode
from wastedepth.schemas.convert import calibration_to_msg
from wastedepth.schemas.limits import DEFAULT_LIMITS, Limits, parse_limit
from wastedepth.schemas.messages import CameraCalibration, CameraFrame, DetectionsMsg
from wastedepth.services.fusion_history import FrameEntry, FrameHistory
from wastedepth.services.fusion_objects import parse_query_params, quote
from wastedepth.services.fusion_state import DetectionQueue, StampWindow, choose_calibration

from wastedepth.errors import ConfigError, InputError


def _reason(payload, model=DetectionsMsg, limits=DEFAULT_LIMITS) -> str:
    with pytest.raises(RejectedMessage) as e:
        decode(payload, model, limits)
    return e.value.reason


@pytest.mark.parametrize("big", [False, True])  # msgpack's C unpacker and the view decoder
def test_msgpack_lengths_are_capped_at_their_header(big):
    pad = b"x" * (40_000 if big else 10)
    limits = Limits(max_array_len=100, max_map_len=8, max_str_len=64)
    assert _reason(msgpack.packb([pad, *range(200)]), limits=limits) == "limit"
    assert (
        _reason(msgpack.packb({"p": pad, **{str(i): i for i in range(9)}}), limits=limits)
        == "limit"
    )
    assert _reason(msgpack.packb({"p": pad, "s": "y" * 65}), limits=limits) == "limit"
    # An array header claiming 4 billion elements is refused before any is read.
    assert _reason(b"\xdd\xff\xff\xff\xff" + pad) == "limit"


def test_payload_size_and_value_budget():
    assert _reason(bytes(DEFAULT_LIMITS.max_payload_bytes + 1)) == "too_large"
    # The value budget bounds the view decoder of large payloads (a small one is bounded by
    # its size: msgpack's C unpacker builds at most one object per byte, fast).
    big = msgpack.packb({"p": b"z" * 40_000, "a": [[0] * 50 for _ in range(10)]})
    assert _reason(big, limits=Limits(max_values=100)) == "limit"


def test_boxes_points_pixels_and_masks_are_capped_on_decode_only():
    boxes = np.tile([[1, 1, 20, 20]], (11, 1))
    msg = detections_message("f", 1, boxes)  # built here: no cap
    limits = Limits(max_boxes=10)
    assert decode(encode(msg), DetectionsMsg).boxes.shape == (11, 4)
    with pytest.raises(RejectedMessage, match="boxes: 11 exceeds the limit 10") as e:
        decode(encode(msg), DetectionsMsg, limits)
    assert e.value.reason == "limit"
    frame = CameraFrame(
        robot="r", frame_id="f", seq=0, stamp_ns=1, published_ns=0,
        depth=Image.depth(np.zeros((40, 50), np.uint16)),
    )  # fmt: skip
    assert _reason(encode(frame), CameraFrame, Limits(max_image_pixels=1999)) == "limit"
    assert decode(encode(frame), CameraFrame, Limits(max_image_pixels=2000)).depth.width == 50


@pytest.mark.parametrize("value", [0.0, -1.0, float("inf"), float("nan")])
def test_depth_scale_must_be_finite_and_positive(value):
    frame = {"type": "CameraFrame", "schema_version": 1, "robot": "r", "frame_id": "f",
             "seq": 0, "stamp_ns": 1, "published_ns": 0, "depth_scale_m": value}  # fmt: skip
    assert _reason(msgpack.packb(frame), CameraFrame) == "invalid"


def test_calibration_sizes_and_numbers_are_capped():
    msg = calibration_to_msg("r", make_calibration(), small_lidar(), 1)
    raw = msgpack.unpackb(encode(msg))
    for field, value in (
        ("K", [[1.0, 0, 0]] * 4),
        ("K", [[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]),
        ("dist", [0.0] * 15),
        ("T_cam_lidar", [[1.0, 0, 0, 0]] * 3),
        ("sensor_frame", "f" * 129),
    ):
        bad = {**raw, field: value}
        assert _reason(msgpack.packb(bad), CameraCalibration) == "invalid", field
    names = {**msgpack.unpackb(encode(detections_message("f", 1))), "names": ["n"] * 4097}
    assert _reason(msgpack.packb(names)) == "invalid"


def test_parse_limit():
    lim = parse_limit(["max_boxes=5", "max_payload_bytes=2MiB"])
    assert lim.max_boxes == 5 and lim.max_payload_bytes == 2 << 20
    for bad in ("max_boxes", "nope=3", "max_boxes=-1", "max_boxes=lots"):
        with pytest.raises(ConfigError, match="--limit"):
            parse_limit([bad])


def _png(w: int, h: int) -> bytes:
    return Image.depth(np.zeros((h, w), np.uint16), png=True).data


def test_image_headers_are_read_before_decoding():
    assert png_header(_png(64, 48))[:2] == (64, 48)
    jpg = Image.rgb(np.zeros((48, 64, 3), np.uint8), jpeg_quality=90).data
    assert jpeg_header(jpg) == (64, 48, 3)
    b = bytearray(jpg)
    sof = b.index(b"\xff\xc0")
    b[sof + 5 : sof + 9] = struct.pack(">HH", 16000, 16000)  # the bomb: a header that lies
    with pytest.raises(ValueError, match="header says 16000x16000, announced 64x48"):
        Image(encoding="jpeg", width=64, height=48, data=bytes(b)).to_numpy()
    with pytest.raises(ValueError, match="header says 64x48, announced 640x480"):
        Image(encoding="png", width=640, height=480, data=_png(64, 48)).to_numpy()
    grey8 = Image.rgb(np.zeros((8, 8, 3), np.uint8))  # a PNG of 8-bit RGB is no z16 depth
    import cv2

    ok, buf = cv2.imencode(".png", grey8.to_numpy())
    with pytest.raises(ValueError, match="expected 16-bit grey"):
        Image(encoding="png", width=8, height=8, data=buf.tobytes()).to_numpy()
    ok, prog = cv2.imencode(
        ".jpg", np.zeros((8, 8, 3), np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]
    )
    many = prog.tobytes()[:-2] + b"\xff\xda\x00\x02" * 70 + b"\xff\xd9"
    with pytest.raises(ValueError, match="scans"):
        Image(encoding="jpeg", width=8, height=8, data=many).to_numpy()


@pytest.mark.parametrize(
    "params, match",
    [
        ({"shrink": "nan"}, "finite"),
        ({"shrink": "1"}, r"\[0, 1\)"),
        ({"min_score": "-0.1"}, r"\[0, 1\]"),
        ({"max_age": "-1"}, "must be in"),
        ({"max_age": "inf"}, "finite"),
        ({"min_score": "x" * 10_000}, "longer than"),
        ({"y" * 10_000: "1"}, "unknown query parameter"),
    ],
)
def test_query_parameters_are_refused_quoting_at_most_80_characters(params, match):
    with pytest.raises(InputError, match=match) as e:
        parse_query_params(params)
    for text in (*params, *params.values()):
        assert text[:81] not in str(e.value) or len(text) <= 80
    assert len(str(e.value)) < 250
    assert len(quote("z" * 1000)) == 80
    parse_query_params({"shrink": "0.3", "min_score": "1", "max_age": "0", "method": "median"})


def test_stamp_window():
    w = StampWindow(ahead_ns=10**9, behind_ns=10 * 10**9)
    now = time.time_ns()
    assert w.refuse(now, now) is None and w.refuse(now - 9 * 10**9, now) is None
    assert "ahead" in w.refuse(now + 86_400 * 10**9, now)
    assert "behind" in w.refuse(now - 3_600 * 10**9, now)


def test_frame_ids_are_taken_once_and_history_bounded_in_bytes():
    h = FrameHistory(10, max_bytes=250)
    assert h.add(FrameEntry("a", 0, 1, None, 0.001, nbytes=100))
    assert not h.add(FrameEntry("a", 0, 1, None, 0.001, nbytes=1))  # the first wins
    for i in range(3):
        h.add(FrameEntry(f"b{i}", i, 2 + i, None, 0.001, nbytes=100))
    assert len(h) == 2 and h.nbytes() == 200 and h.get("a") is None
    assert not h.add(FrameEntry("a", 0, 9, None, 0.001))  # still remembered once evicted


def _calib(fx: float):
    msg = calibration_to_msg("r", make_calibration(), small_lidar(), 1)
    K = [row[:] for row in msg.K]
    K[0][0] = fx
    return msg.model_copy(update={"K": K})


def test_calibration_from_the_pinned_ingest_only():
    real, fake = _calib(600.0), _calib(1200.0)
    assert choose_calibration([("a", real)], None) == ("a", real)
    assert choose_calibration([("a", real), ("b", fake)], None) is None  # disagree: neither
    assert choose_calibration([("a", real), ("b", fake)], "a") == ("a", real)
    assert choose_calibration([("b", fake)], "a") == ("b", fake)  # restarted ingest: re-pin
    assert choose_calibration([("a", real), ("b", real.model_copy(update={"stamp_ns": 9}))], None)
    assert choose_calibration([], "a") is None


def test_the_queue_is_bounded_per_detector_and_takes_one_detection_per_frame():
    q = DetectionQueue(max_waiting=3)
    assert q.put(detections_message("real-1", 10), 0, frame_known=True) is None
    for i in range(50):  # made-up frame ids under the same detector id
        q.put(detections_message(f"flood-{i}", 20 + i), 0, frame_known=False)
    assert q.put(detections_message("real-1", 10), 0) == "duplicate"
    items = q.take(0)
    ids = [p.det.frame_id for p in items]
    assert "real-1" in ids and len(ids) == 1 + 3, ids
