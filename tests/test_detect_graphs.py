"""Ultralytics layouts (YOLOv5, YOLOv8, YOLOv8-seg) through real onnxruntime sessions.

Each test builds a small ONNX graph whose outputs are known constants (plus, for the batch
tests, a term proportional to the image's mean so that different images give different boxes),
so that decoding, letterbox mapping, NMS and masks are checked exactly, end to end.
"""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from wastedepth.detect import Detector
from wastedepth.detect.decode import n_cells
from wastedepth.errors import InputError, ModelError

IN = 64  # network input size of the test graphs
G = n_cells((IN, IN))  # 84 grid cells over strides 8/16/32
NAMES = ("plastic", "carton", "glass")
META = {
    "names": str(dict(enumerate(NAMES))),
    "stride": "32",
    "task": "detect",
    "imgsz": f"[{IN}, {IN}]",
}
# A 128 x 64 (w x h) image letterboxed into 64 x 64: scale 0.5, 16 px of padding on top and bottom.
IMG_HW = (64, 128)
SCALE, PAD_Y = 0.5, 16.0


def build_model(
    path, outputs, *, meta=None, batch=1, input_hw=(IN, IN), shift=None, fp16_input=False, opset=17
):
    """Write an ONNX model: input ``images`` [batch, 3, h, w]; each output = T + mean(images) * D.

    Args:
        outputs: {name: T} constant arrays with a leading batch dimension of 1.
        batch: an int for a fixed batch, or a string for a dynamic one.
        input_hw: ints, or strings for dynamic sizes.
        fp16_input: declare the image input float16 (cast to float32 inside the graph).
        shift: {name: D} arrays like T (default zero): how each output moves with the image mean.
    """
    shift = shift or {}
    inits = [numpy_helper.from_array(np.array([-1], np.int64), "flat")]
    nodes = [
        helper.make_node("Cast", ["images"], ["x32"], to=TensorProto.FLOAT),
        helper.make_node("ReduceMean", ["x32"], ["m4"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["m4", "flat"], ["m1"]),
    ]
    outs = []
    for name, t in outputs.items():
        t = np.asarray(t, np.float32)
        d = np.asarray(shift.get(name, np.zeros_like(t)), np.float32)
        inits += [
            numpy_helper.from_array(t, f"{name}_T"),
            numpy_helper.from_array(d, f"{name}_D"),
            numpy_helper.from_array(np.array([-1] + [1] * (t.ndim - 1), np.int64), f"{name}_shape"),
        ]
        nodes += [
            helper.make_node("Reshape", ["m1", f"{name}_shape"], [f"{name}_m"]),
            helper.make_node("Mul", [f"{name}_m", f"{name}_D"], [f"{name}_md"]),
            helper.make_node("Add", [f"{name}_md", f"{name}_T"], [name]),
        ]
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [batch, *t.shape[1:]]))
    graph = helper.make_graph(
        nodes,
        "test",
        [
            helper.make_tensor_value_info(
                "images",
                TensorProto.FLOAT16 if fp16_input else TensorProto.FLOAT,
                [batch, 3, *input_hw],
            )
        ],
        outs,
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    for k, v in (meta or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def to_input_xywh(xyxy):
    """Original-image (x1, y1, x2, y2) -> network-input (cx, cy, w, h) under the test letterbox."""
    x1, y1, x2, y2 = xyxy
    return [
        (x1 + x2) / 2 * SCALE,
        (y1 + y2) / 2 * SCALE + PAD_Y,
        (x2 - x1) * SCALE,
        (y2 - y1) * SCALE,
    ]


def v8_output(dets, nc=3, nm=0, coeffs=None):
    """[1, 4 + nc + nm, G]: ``dets`` = [(original xyxy, class, score)] in the first columns."""
    out = np.zeros((1, 4 + nc + nm, G), np.float32)
    out[0, :4, :] = [[32.0], [32.0], [4.0], [4.0]]  # the other cells: small boxes, score 0
    for j, (box, c, s) in enumerate(dets):
        out[0, :4, j] = to_input_xywh(box)
        out[0, 4 + c, j] = s
        if coeffs is not None:
            out[0, 4 + nc :, j] = coeffs[j]
    return out


def v5_output(dets, nc=3):
    """[1, 3G, 5 + nc]: ``dets`` = [(original xyxy, class, obj, cls score)]."""
    out = np.zeros((1, 3 * G, 5 + nc), np.float32)
    for j, (box, c, obj, s) in enumerate(dets):
        out[0, j, :4] = to_input_xywh(box)
        out[0, j, 4] = obj
        out[0, j, 5 + c] = s
    return out


def image(value=100):
    return np.full((*IMG_HW, 3), value, np.uint8)


A = (16.0, 8.0, 112.0, 56.0)
B = (20.0, 10.0, 110.0, 54.0)  # IoU with A ~0.86: suppressed by A when of the same class
C = (70.0, 30.0, 100.0, 60.0)  # IoU with A < 0.45


def load(path, **kw):
    kw.setdefault("intra_op_threads", 1)
    return Detector.load(path, **kw)


def test_yolov8_boxes_come_back_in_original_pixels(tmp_path):
    out = v8_output([(A, 0, 0.9), (C, 2, 0.6)])
    det = load(build_model(tmp_path / "v8.onnx", {"output0": out}, meta=META))
    assert (det.family, det.names, det.input_size) == ("yolov8", NAMES, (IN, IN))
    assert det.provider == "CPUExecutionProvider"
    assert det.model_id.startswith("v8@") and len(det.model_id) == len("v8@") + 12
    d = det.detect(image())
    np.testing.assert_allclose(d.xyxy, [A, C], atol=1e-3)
    np.testing.assert_allclose(d.score, [0.9, 0.6], atol=1e-6)
    assert d.class_id.tolist() == [0, 2]
    assert d.labels == ["plastic", "glass"]
    assert d.masks is None


def test_yolov8_with_symbolic_output_dims_is_told_by_the_grid_and_names(tmp_path):
    # Exporters with dynamic axes leave [batch, 4+C, N] partly symbolic: ORT then reports
    # [?, ?, N]. The grid size says YOLOv8 (not YOLOv5) and the names give the class count.
    out = v8_output([(A, 0, 0.9), (C, 2, 0.6)])
    path = build_model(tmp_path / "v8.onnx", {"output0": out}, meta=META, batch="batch")
    m = onnx.load(path)
    dims = m.graph.output[0].type.tensor_type.shape.dim
    dims[1].ClearField("dim_value")
    dims[1].dim_param = "rows"
    onnx.save(m, path)
    det = load(path)
    assert det.family == "yolov8" and det.names == NAMES
    np.testing.assert_allclose(det.detect(image()).xyxy, [A, C], atol=1e-3)


def test_yolov8_nms_is_class_aware_and_max_det_keeps_the_best(tmp_path):
    out = v8_output([(A, 0, 0.9), (B, 0, 0.8), (B, 1, 0.7), (C, 0, 0.5), (C, 1, 0.2)])
    path = build_model(tmp_path / "v8.onnx", {"output0": out}, meta=META)
    d = load(path).detect(image())
    # B of class 0 overlaps A of class 0: suppressed. B of class 1 stays. C's 0.2 is below 0.25.
    np.testing.assert_allclose(d.xyxy, [A, B, C], atol=1e-3)
    assert d.class_id.tolist() == [0, 1, 0]
    np.testing.assert_allclose(d.score, [0.9, 0.7, 0.5], atol=1e-6)
    top2 = load(path, max_det=2).detect(image())
    assert top2.score.tolist() == pytest.approx([0.9, 0.7])
    high = load(path, conf_threshold=0.75).detect(image())
    np.testing.assert_allclose(high.score, [0.9], atol=1e-6)  # B class 0 (0.8) is suppressed by A
    loose = load(path, iou_threshold=0.9).detect(image())
    assert loose.class_id.tolist() == [0, 0, 1, 0]  # IoU(A, B) = 0.86 < 0.9: B of class 0 kept


def test_yolov8_empty_output_gives_empty_detections(tmp_path):
    det = load(build_model(tmp_path / "v8.onnx", {"output0": v8_output([])}, meta=META))
    d = det.detect(image())
    assert len(d) == 0 and d.xyxy.shape == (0, 4) and d.names == NAMES


def test_yolov5_objectness_times_class_score(tmp_path):
    out = v5_output([(A, 1, 0.9, 0.9), (C, 2, 0.5, 0.4), (B, 1, 0.95, 0.8)])
    det = load(build_model(tmp_path / "v5.onnx", {"output0": out}, meta=META))
    assert det.family == "yolov5"
    d = det.detect(image())
    # scores: A 0.81, B 0.76 (suppressed by A, same class), C 0.2 (below 0.25)
    np.testing.assert_allclose(d.xyxy, [A], atol=1e-3)
    np.testing.assert_allclose(d.score, [0.81], atol=1e-6)
    assert d.labels == ["carton"]


def test_yolov8_seg_masks_in_original_pixels(tmp_path):
    nm = 2
    protos = np.full((1, nm, IN // 4, IN // 4), -10.0, np.float32)
    protos[0, 0, :, :8] = 10.0  # left half of the network input
    protos[0, 1, :8, :] = 10.0  # top half of the network input
    out = v8_output([(A, 0, 0.9), (B, 1, 0.8)], nm=nm, coeffs=[[1, 0], [0, 1]])
    meta = dict(META, task="segment")
    det = load(build_model(tmp_path / "seg.onnx", {"output0": out, "output1": protos}, meta=meta))
    assert det.family == "yolov8-seg"
    d = det.detect(image())
    assert d.masks is not None and d.masks.shape == (2, *IMG_HW)
    # Left half of the input = x < 64 in the original; top half = y < 32 (the 16 px pad removed).
    want_a = np.zeros(IMG_HW, bool)
    want_a[8:56, 16:64] = True  # cropped to A
    want_b = np.zeros(IMG_HW, bool)
    want_b[10:32, 20:110] = True  # cropped to B
    np.testing.assert_array_equal(d.masks[0], want_a)
    np.testing.assert_array_equal(d.masks[1], want_b)


def test_dynamic_batch_runs_one_call_and_equals_single_images(tmp_path):
    out = v8_output([(A, 0, 0.9), (C, 2, 0.6)])
    shift = np.zeros_like(out)
    shift[0, 0, :2] = 40.0  # cx moves with the image mean (0..1 after /255)
    path = build_model(
        tmp_path / "dyn.onnx", {"output0": out}, meta=META, batch="batch", shift={"output0": shift}
    )
    det = load(path)
    assert det.batch_size is None
    imgs = [image(0), image(128), image(255), np.full((40, 50, 3), 60, np.uint8)]
    batch = det.detect_batch(imgs)
    singles = [det.detect(im) for im in imgs]
    assert len(batch) == len(imgs)
    for b, s in zip(batch, singles, strict=True):
        np.testing.assert_allclose(b.xyxy, s.xyxy, atol=1e-4)
        np.testing.assert_allclose(b.score, s.score)
        np.testing.assert_array_equal(b.class_id, s.class_id)
    assert not np.allclose(batch[0].xyxy, batch[2].xyxy)  # the images did give different outputs
    assert det.detect_batch([]) == []


def test_dynamic_input_size_from_imgsz_metadata(tmp_path):
    out = v8_output([(A, 0, 0.9)])
    path = build_model(
        tmp_path / "dyn.onnx", {"output0": out}, meta=META, batch="b", input_hw=("h", "w")
    )
    det = load(path)
    assert det.input_size == (IN, IN)
    np.testing.assert_allclose(det.detect(image()).xyxy, [A], atol=1e-3)
    no_imgsz = {k: v for k, v in META.items() if k != "imgsz"}
    path2 = build_model(
        tmp_path / "dyn2.onnx", {"output0": out}, meta=no_imgsz, batch="b", input_hw=("h", "w")
    )
    with pytest.raises(ModelError, match="dynamic size"):
        load(path2)
    assert load(path2, input_size=(IN, IN)).input_size == (IN, IN)


def test_names_from_sidecar_or_argument_and_ids_without_names(tmp_path):
    out = v8_output([(A, 1, 0.9)])
    no_names = {k: v for k, v in META.items() if k != "names"}
    path = build_model(tmp_path / "plain.onnx", {"output0": out}, meta=no_names)
    assert load(path).names == ("0", "1", "2")
    assert load(path, names=["a", "b", "c"]).detect(image()).labels == ["b"]
    (tmp_path / "plain.names").write_text("x\ny\nz\n")
    assert load(path).names == ("x", "y", "z")


def test_names_that_do_not_match_the_class_count(tmp_path):
    out = v8_output([(A, 0, 0.9)])
    bad = dict(META, names="{0: 'plastic', 1: 'carton'}")
    path = build_model(tmp_path / "v8.onnx", {"output0": out}, meta=bad)
    with pytest.raises(ModelError, match="the model has 3 classes .* got 2 names"):
        load(path)
    ok = build_model(tmp_path / "ok.onnx", {"output0": out}, meta=META)
    with pytest.raises(ModelError, match="3 classes .* got 4 names"):
        load(ok, names=["a", "b", "c", "d"])


def test_not_an_onnx_file(tmp_path):
    p = tmp_path / "model.onnx"
    p.write_text("this is not a model\n" * 4)
    with pytest.raises(ModelError, match="not an ONNX model"):
        load(p)
    q = tmp_path / "broken.onnx"
    q.write_bytes(b"\x08\x07" + b"\xff" * 64)
    with pytest.raises(ModelError, match="cannot load"):
        load(q)
    with pytest.raises(ModelError, match="not found"):
        load(tmp_path / "missing.onnx")


def test_unknown_output_layout(tmp_path):
    path = build_model(tmp_path / "odd.onnx", {"out": np.zeros((1, 7, 13), np.float32)})
    with pytest.raises(
        ModelError,
        match=r"unknown output layout \['\[1, 7, 13\]'\].*yolov8: one output \[B, 4\+C, N\]",
    ):
        load(path)


def test_explicit_family_that_does_not_fit(tmp_path):
    path = build_model(tmp_path / "v8.onnx", {"output0": v8_output([(A, 0, 0.9)])}, meta=META)
    with pytest.raises(
        ModelError,
        match="family 'yolov8-seg': expected outputs .* got outputs 'output0' \\[1, 7, 84\\]",
    ):
        load(path, family="yolov8-seg")
    with pytest.raises(ModelError, match="family: expected one of"):
        load(path, family="detr")


def test_end_to_end_layout_skips_nms(tmp_path):
    """YOLOv10 / YOLO26 NMS-free exports: [1, K, 6] boxes already in xyxy, no NMS afterwards."""
    out = np.zeros((1, 300, 6), np.float32)
    for j, (box, c, sc) in enumerate([(A, 0, 0.9), (B, 0, 0.8), (C, 2, 0.2)]):
        x1, y1, x2, y2 = box
        out[0, j] = [x1 * SCALE, y1 * SCALE + PAD_Y, x2 * SCALE, y2 * SCALE + PAD_Y, sc, c]
    out[0, 3] = [0, 0, 10, 10, 0.95, 7]  # a class the model does not have: dropped
    det = load(build_model(tmp_path / "e2e.onnx", {"output0": out}, meta=META))
    assert det.family == "yolo-end2end" and det.names == NAMES
    d = det.detect(image())
    np.testing.assert_allclose(d.xyxy, [A, B], atol=1e-3)  # B overlaps A but the model kept it
    assert d.class_id.tolist() == [0, 0]
    no_names = {k: v for k, v in META.items() if k != "names"}
    with pytest.raises(ModelError, match="does not give the class count"):
        load(build_model(tmp_path / "e2e2.onnx", {"output0": out}, meta=no_names))


def test_fp16_is_reported_truthfully(tmp_path):
    out = v8_output([(A, 0, 0.9)])
    det = load(build_model(tmp_path / "v8.onnx", {"output0": out}, meta=META), fp16=True)
    if det.provider == "CPUExecutionProvider":
        assert det.precision == "fp32" and "GPU provider" in det.precision_note
    half = load(build_model(tmp_path / "h.onnx", {"output0": out}, meta=META, fp16_input=True))
    assert half.precision == "fp16"
    np.testing.assert_allclose(half.detect(image()).xyxy, [A], atol=1e-2)


def test_unavailable_provider_is_an_error(tmp_path):
    import onnxruntime as ort

    path = build_model(tmp_path / "v8.onnx", {"output0": v8_output([(A, 0, 0.9)])}, meta=META)
    assert load(path, providers=["CPUExecutionProvider"]).provider == "CPUExecutionProvider"
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        with pytest.raises(ModelError, match="'CUDAExecutionProvider': not available"):
            load(path, providers=["CUDAExecutionProvider"])


def test_image_views_and_bad_images(tmp_path):
    det = load(build_model(tmp_path / "v8.onnx", {"output0": v8_output([(A, 0, 0.9)])}, meta=META))
    bgr_view = image()[..., ::-1]  # negative strides
    np.testing.assert_allclose(det.detect(bgr_view).xyxy, [A], atol=1e-3)
    with pytest.raises(InputError, match=r"expected shape \(H, W, 3\)"):
        det.detect(np.zeros((64, 64), np.uint8))
    with pytest.raises(InputError, match="a list of"):
        det.detect_batch(image())
