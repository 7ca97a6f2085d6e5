"""Pure pre- and post-processing: letterbox and its inverse, decoders per family, NMS, names."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.boxes import box_iou
from wastedepth.detect import decode, names
from wastedepth.detect.families import resolve_layout
from wastedepth.detect.preprocess import (
    LETTERBOX_CENTRE,
    LETTERBOX_TOPLEFT,
    RESIZE,
    PreprocessSpec,
    prepare,
)
from wastedepth.errors import InputError, ModelError

# --- pre-processing -------------------------------------------------------------------------


def test_centred_letterbox_pads_with_114_and_keeps_rgb_scaled():
    rgb = np.zeros((50, 100, 3), np.uint8)
    rgb[..., 0] = 255  # red
    x, tf = prepare(rgb, PreprocessSpec((64, 64), LETTERBOX_CENTRE))
    assert x.shape == (3, 64, 64) and x.dtype == np.float32
    assert (tf.sx, tf.sy, tf.pad_x, tf.pad_y) == (0.64, 0.64, 0.0, 16.0)
    assert np.allclose(x[:, :16], 114 / 255) and np.allclose(x[:, 48:], 114 / 255)
    assert np.allclose(x[0, 16:48], 1.0) and np.allclose(x[1:, 16:48], 0.0)


def test_topleft_letterbox_bgr_unscaled():
    rgb = np.zeros((50, 100, 3), np.uint8)
    rgb[..., 0] = 200  # red -> last channel in BGR
    x, tf = prepare(rgb, PreprocessSpec((64, 64), LETTERBOX_TOPLEFT, bgr=True, scale=1.0))
    assert (tf.pad_x, tf.pad_y) == (0.0, 0.0)
    assert (
        np.allclose(x[2, :32], 200) and np.allclose(x[:2, :32], 0) and np.allclose(x[:, 32:], 114)
    )


def test_resize_with_mean_std():
    rgb = np.full((10, 20, 3), (10, 20, 30), np.uint8)
    spec = PreprocessSpec(
        (8, 8), RESIZE, bgr=True, scale=1.0, mean=(1.0, 2.0, 3.0), std=(2.0, 4.0, 9.0)
    )
    x, tf = prepare(rgb, spec)
    assert (tf.sx, tf.sy) == (0.4, 0.8)
    np.testing.assert_allclose(x[:, 0, 0], [(30 - 1) / 2, (20 - 2) / 4, (10 - 3) / 9], rtol=1e-6)


def test_bad_images_are_rejected():
    spec = PreprocessSpec((32, 32))
    with pytest.raises(InputError, match=r"expected shape \(H, W, 3\)"):
        prepare(np.zeros((10, 10), np.uint8), spec)
    with pytest.raises(InputError, match="expected dtype uint8"):
        prepare(np.zeros((10, 10, 3), np.float32), spec)
    with pytest.raises(InputError, match="preprocess mode"):
        PreprocessSpec((32, 32), "crop")


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(8, 400),
    w=st.integers(8, 400),
    mode=st.sampled_from([LETTERBOX_CENTRE, LETTERBOX_TOPLEFT, RESIZE]),
    box=st.tuples(*(st.floats(0, 1) for _ in range(4))),
)
def test_boxes_round_trip_through_the_transform(h, w, mode, box):
    _, tf = prepare(np.zeros((h, w, 3), np.uint8), PreprocessSpec((64, 96), mode))
    x1, x2 = sorted((box[0] * w, box[2] * w))
    y1, y2 = sorted((box[1] * h, box[3] * h))
    orig = np.array([[x1, y1, x2, y2]], np.float32)
    inp = np.empty_like(orig)
    inp[:, 0::2] = orig[:, 0::2] * tf.sx + tf.pad_x
    inp[:, 1::2] = orig[:, 1::2] * tf.sy + tf.pad_y
    np.testing.assert_allclose(tf.boxes_to_original(inp), orig, atol=1e-3 * max(h, w))
    cx1, cy1, cx2, cy2 = tf.content_box()
    assert 0 <= cx1 and 0 <= cy1 and cx2 <= 96 + 1e-6 and cy2 <= 64 + 1e-6


# --- NMS -------------------------------------------------------------------------------------


def test_nms_keeps_best_and_drops_overlaps():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 9]], np.float32)
    scores = np.array([0.5, 0.9, 0.7, 0.4], np.float32)
    assert decode.nms(boxes, scores, 0.5).tolist() == [1, 2]
    assert decode.nms(boxes, scores, 0.95).tolist() == [1, 2, 0, 3]
    assert decode.nms(boxes, scores, 0.5, max_det=1).tolist() == [1]
    assert decode.nms(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), 0.5).tolist() == []


def test_batched_nms_never_suppresses_across_classes():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], np.float32)
    scores = np.array([0.9, 0.8, 0.7], np.float32)
    assert decode.batched_nms(boxes, scores, np.array([0, 1, 0]), 0.5).tolist() == [0, 1]


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 60), st.integers(0, 2**31 - 1))
def test_nms_result_has_no_overlapping_pair_of_one_class(n, seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 100, (n, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(1, 40, (n, 2))], 1).astype(np.float32)
    scores = rng.uniform(0, 1, n).astype(np.float32)
    cls = rng.integers(0, 3, n)
    keep = decode.batched_nms(boxes, scores, cls, 0.45)
    iou = box_iou(boxes[keep], boxes[keep])
    same = cls[keep][:, None] == cls[keep][None, :]
    np.fill_diagonal(same, False)
    assert (iou[same] <= 0.45 + 1e-6).all()
    # Every dropped box overlaps a kept, better box of its class.
    for i in set(range(n)) - set(keep.tolist()):
        k = keep[(cls[keep] == cls[i]) & (scores[keep] >= scores[i])]
        assert (box_iou(boxes[i : i + 1], boxes[k]) > 0.45).any()


# --- decoders --------------------------------------------------------------------------------


def test_yolox_grid_decoding():
    hw = (64, 96)
    cells, strides = decode.grid_cells(hw)
    assert len(cells) == decode.n_cells(hw) == 8 * 12 + 4 * 6 + 2 * 3
    out = np.zeros((len(cells), 5 + 2), np.float32)
    j = 8 * 12 + 4 * 6 + 1 * 3 + 2  # stride 32, gy = 1, gx = 2
    assert tuple(cells[j]) == (2, 1) and strides[j] == 32
    out[j] = [0.5, 0.25, np.log(2.0), 0.0, 0.8, 0.1, 0.9]
    c = decode.decode_yolox(out, 2, 0.25, hw)
    # cx = (0.5 + 2) * 32 = 80, cy = (0.25 + 1) * 32 = 40, w = 2 * 32, h = 32
    np.testing.assert_allclose(c.xyxy, [[48, 24, 112, 56]], atol=1e-4)
    np.testing.assert_allclose(c.score, [0.72], atol=1e-6)
    assert c.class_id.tolist() == [1]


def test_nanodet_distance_bins():
    hw = (32, 32)  # strides 8/16/32 -> 16, 4, 1 cells
    cls = [np.zeros((n, 3), np.float32) for n in (16, 4, 1)]
    dis = [np.full((n, 4 * 8), -50.0, np.float32) for n in (16, 4, 1)]
    cls[0][5, 2] = 0.6  # stride 8, gy = 1, gx = 1: centre (8 + 3.5, 8 + 3.5)
    d = dis[0][5].reshape(4, 8)
    d[0, 1] = d[1, 2] = d[2, 3] = 50.0  # l = 1 bin, t = 2 bins, r = 3 bins
    d[3, 0] = d[3, 2] = 50.0  # b = mean of bins 0 and 2 = 1 bin
    c = decode.decode_nanodet(cls, dis, 0.25, hw)
    cx = cy = 8 + 3.5
    np.testing.assert_allclose(c.xyxy, [[cx - 8, cy - 16, cx + 24, cy + 8]], atol=1e-3)
    assert c.class_id.tolist() == [2] and c.score.tolist() == pytest.approx([0.6])
    assert len(decode.decode_nanodet(cls, dis, 0.7, hw)) == 0


def test_yolov8_and_yolov5_decoders_agree_on_the_same_boxes():
    v8 = np.zeros((4 + 2, 5), np.float32)
    v8[:4, 1] = [50, 40, 20, 10]
    v8[5, 1] = 0.8
    v5 = np.zeros((5, 5 + 2), np.float32)
    v5[1, :4] = [50, 40, 20, 10]
    v5[1, 4], v5[1, 6] = 1.0, 0.8
    a, b = decode.decode_yolov8(v8, 2, 0.25), decode.decode_yolov5(v5, 2, 0.25)
    np.testing.assert_allclose(a.xyxy, [[40, 35, 60, 45]])
    np.testing.assert_allclose(a.xyxy, b.xyxy)
    np.testing.assert_allclose(a.score, b.score)
    assert a.class_id.tolist() == b.class_id.tolist() == [1]


# --- family detection ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "outs, meta, family",
    [
        ([(1, 84, 8400)], {}, "yolov8"),
        ([(1, 25200, 85)], {"names": "{}", "stride": "32"}, "yolov5"),
        ([(1, 8400, 85)], {}, "yolox"),
        ([(1, 116, 8400), (1, 32, 160, 160)], {}, "yolov8-seg"),
        ([(1, 25200, 117), (1, 32, 160, 160)], {}, "yolov5-seg"),
        ([(None, 84, None)], {}, "yolov8"),
    ],
)
def test_family_from_output_shapes(outs, meta, family):
    lay = resolve_layout([f"o{i}" for i in range(len(outs))], outs, (1, 3, 640, 640), meta)
    assert lay.family == family and lay.num_classes == 80


def test_nanodet_outputs_are_paired_by_grid_size():
    shapes = [(1, 100, 80), (1, 1600, 80), (1, 400, 80), (1, 1600, 32), (1, 100, 32), (1, 400, 32)]
    names_ = ["cls_32", "cls_8", "cls_16", "dis_8", "dis_32", "dis_16"]
    lay = resolve_layout(names_, shapes, (1, 3, 320, 320), {})
    assert lay.family == "nanodet" and lay.strides == (8, 16, 32)
    assert lay.cls_outputs == (1, 2, 0) and lay.dis_outputs == (3, 5, 4)


def test_yolox_with_the_wrong_anchor_count():
    with pytest.raises(ModelError, match="has 3549 grid cells"):
        resolve_layout(["output"], [(1, 3000, 85)], (1, 3, 416, 416), {}, family="yolox")


# --- names -----------------------------------------------------------------------------------


def test_ultralytics_metadata_names():
    assert names.parse_metadata_names("{0: 'person', 1: 'bicycle'}") == ("person", "bicycle")
    assert names.parse_metadata_names('{"0": "a", "1": "b"}') == ("a", "b")
    assert names.parse_metadata_names("['a', 'b']") == ("a", "b")
    with pytest.raises(ModelError, match="expected keys 0..1"):
        names.parse_metadata_names("{0: 'a', 2: 'b'}")
    with pytest.raises(ModelError, match="expected a dict or list literal"):
        names.parse_metadata_names("__import__('os').system('true')")


def test_names_files(tmp_path):
    (tmp_path / "a.txt").write_text("plastic\ncarton\n\nglass\nmetal\n")
    (tmp_path / "b.json").write_text(json.dumps({"0": "x", "1": "y"}))
    (tmp_path / "c.yaml").write_text("path: data\nnames:\n  0: plastic\n  1: 'carton'\ntrain: x\n")
    (tmp_path / "d.yaml").write_text("names: ['p', 'q']\n")
    (tmp_path / "e.yml").write_text("names:\n  - p\n  - q # comment\n")
    assert names.read_names_file(tmp_path / "a.txt") == ("plastic", "carton", "glass", "metal")
    assert names.read_names_file(tmp_path / "b.json") == ("x", "y")
    assert names.read_names_file(tmp_path / "c.yaml") == ("plastic", "carton")
    assert names.read_names_file(tmp_path / "d.yaml") == ("p", "q")
    assert names.read_names_file(tmp_path / "e.yml") == ("p", "q")
    with pytest.raises(ModelError, match="cannot read class names"):
        names.read_names_file(tmp_path / "missing.txt")
    (tmp_path / "f.yaml").write_text("path: data\nnames: [a, b\n")
    with pytest.raises(ModelError, match=r"f\.yaml: class names: line \d"):
        names.read_names_file(tmp_path / "f.yaml")
    (tmp_path / "g.yaml").write_text("path: data\nnc: 2\n")
    with pytest.raises(ModelError, match="expected a 'names:' entry"):
        names.read_names_file(tmp_path / "g.yaml")
    (tmp_path / "m.onnx").write_bytes(b"")
    (tmp_path / "coco_classes.txt").write_text("a\n")
    assert names.find_sidecar(tmp_path / "m.onnx") == tmp_path / "coco_classes.txt"
    (tmp_path / "m.names").write_text("b\n")
    assert names.find_sidecar(tmp_path / "m.onnx") == tmp_path / "m.names"


def test_agnostic_nms_keeps_one_box_of_an_object_seen_as_two_classes():
    c = decode.Candidates(
        np.array([[10, 10, 50, 80], [11, 9, 51, 82], [100, 100, 120, 130]], np.float32),
        np.array([0.8, 0.6, 0.5], np.float32),
        np.array([0, 2, 2], np.int64),
    )
    aware = decode.select(c, 0.45, 100)
    assert sorted(aware.score.tolist()) == pytest.approx([0.5, 0.6, 0.8])
    one = decode.select(c, 0.45, 100, agnostic=True)
    assert one.score.tolist() == pytest.approx([0.8, 0.5]) and one.class_id.tolist() == [0, 2]
