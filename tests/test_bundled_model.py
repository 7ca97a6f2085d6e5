"""The committed bundled detector, ``wastedepth/models/wastedet.onnx``: onnxruntime only, no torch.

It must load like any Ultralytics YOLOv8 export (layout and ``names`` metadata), find the objects
of simulator scenes it never saw in training (held-out seeds ``TEST_SEED0 + i``) and the litter
of real photos it never saw (the litter set's test split, never chosen on).
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

import wastedepth
from wastedepth.boxes import box_iou
from wastedepth.train.data import TEST_SEED0

MODEL = Path(wastedepth.__file__).resolve().parent / "models" / "wastedet.onnx"
CLASSES = ("plastic", "carton", "glass", "metal")


def test_bundled_model_is_committed_and_small():
    assert MODEL.is_file(), f"{MODEL} is missing"
    assert MODEL.stat().st_size <= 8 * 1024 * 1024  # issue 19's bound


def test_bundled_model_has_the_yolov8_layout_and_metadata():
    sess = ort.InferenceSession(str(MODEL), providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    assert ast.literal_eval(meta["names"]) == dict(enumerate(CLASSES))
    assert ast.literal_eval(meta["imgsz"]) == [384, 512]
    assert meta["stride"] == "32" and meta["task"] == "detect"
    assert meta["arch"] == "wastedetx" and meta["agnostic_nms"] == "true"
    (inp,) = sess.get_inputs()
    assert inp.name == "images" and inp.shape == ["batch", 3, 384, 512]  # dynamic batch axis
    assert meta["batch"] == "dynamic"
    out = sess.run(None, {"images": np.full((2, 3, 384, 512), 114 / 255, np.float32)})[0]
    n = 48 * 64 + 24 * 32 + 12 * 16
    assert out.shape == (2, 4 + len(CLASSES), n)
    assert (out[0, 4:] >= 0).all() and (out[0, 4:] <= 1).all()


def test_bundled_model_finds_held_out_simulated_objects():
    detect = pytest.importorskip("wastedepth.detect")
    from wastedepth.simulate import SimRig, Simulator, random_scene

    det = detect.Detector.load(MODEL)
    assert det.family == "yolov8" and det.names == CLASSES
    found = total = 0
    for i in range(10):
        f = Simulator(random_scene(TEST_SEED0 + i), SimRig.default()).frame(0)
        truth = [
            t
            for t in f.truth
            if t.xyxy is not None and t.visible_fraction > 0 and t.xyxy[3] - t.xyxy[1] >= 12
        ]
        d = det.detect(f.rgb)
        for t in truth:
            same = d.class_id == t.class_id
            gt = np.asarray(t.xyxy, np.float32)[None]
            total += 1
            found += bool(same.any() and box_iou(d.xyxy[same], gt).max() >= 0.5)
    assert total >= 30
    # Measured 61 / 74 = 0.82 with stage 2's model (MODEL_CARD.md) at the runtime's default
    # threshold 0.25 (held-out 300-scene recall 0.88 now, see MODEL_CARD.md: below issue 19's
    # 0.90, small distant objects are what it misses; the sim-only model before it had 0.93); the
    # floor leaves room for onnxruntime versions and for the 74 objects being few.
    assert found / total >= 0.75, f"recall {found}/{total} at IoU 0.5 on objects >= 12 px tall"


def test_bundled_model_finds_real_litter_it_never_saw(shared_data, tmp_path):
    """The litter set's test split (69 real photos, never trained or chosen on), measured as
    ``wastedepth eval --part detector`` measures it: class-agnostic COCO AP50 and the recall and
    false boxes per image at the runtime's default threshold."""
    pytest.importorskip("pycocotools")
    from wastedepth.eval import detector as deteval

    data = deteval.litter_data_yaml(shared_data, tmp_path)
    got = deteval.evaluate(deteval.DetectorEvalConfig(data=data, splits=("test",), model=MODEL))
    a = got["agnostic"]
    # Measured AP50 0.927, recall 0.937, 0.49 false boxes per image (MODEL_CARD.md); the floors
    # leave room for onnxruntime versions. The sim-only model before it: AP50 0.011.
    assert a["AP50"] >= 0.75 and a["recall"] >= 0.75 and a["false_per_image"] <= 1.0, a
