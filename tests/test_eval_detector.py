"""``wastedepth eval --part detector``: the COCO metric through pycocotools on real labelled
photos, the figures, and bad data or flags refused in one line."""

from __future__ import annotations

import contextlib
import io
import json
import shutil

import numpy as np
import pytest
from harness import cli

from wastedepth.datasets import load_labelled
from wastedepth.detect import Detector
from wastedepth.detect.detector import default_model_path
from wastedepth.eval import detector as deteval
from wastedepth.eval.coco_metrics import ImageDetections, ImageTruth
from wastedepth.types import Detections


def _pycocotools_direct(items, dets) -> np.ndarray:
    """COCOeval's 12 numbers, class-agnostic, from the images and detections as COCO dicts
    written here (not through the project's wrapper)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, anns, res = [], [], []
    for i, (it, d) in enumerate(zip(items, dets, strict=True), 1):
        images.append({"id": i, "width": it.width, "height": it.height})
        for x1, y1, x2, y2 in it.boxes.tolist():
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i,
                    "category_id": 1,
                    "iscrowd": 0,
                    "bbox": [x1, y1, x2 - x1, y2 - y1],
                    "area": (x2 - x1) * (y2 - y1),
                }
            )
        for (x1, y1, x2, y2), s in zip(d.xyxy.tolist(), d.score.tolist(), strict=True):
            res.append(
                {"image_id": i, "category_id": 1, "score": s, "bbox": [x1, y1, x2 - x1, y2 - y1]}
            )
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = {
            "images": images,
            "annotations": anns,
            "categories": [{"id": 1, "name": "waste"}],
        }
        gt.createIndex()
        ev = COCOeval(gt, gt.loadRes(res), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return np.asarray(ev.stats)


def test_eval_on_the_real_test_split_gives_pycocotools_ap(tmp_path, shared_data):
    data = deteval.litter_data_yaml(shared_data, tmp_path)
    n = deteval.QUICK_IMAGES
    got = deteval.evaluate(deteval.DetectorEvalConfig(data=data, splits=("test",), limit=n))
    assert len(got.pop("_frames")) == n
    items = load_labelled(data).split("test")[:n]
    det = Detector.load(default_model_path(), conf_threshold=deteval.AP_CONF)
    dets = [det.detect(it.read_rgb()) for it in items]
    ref = _pycocotools_direct(items, dets)
    a = got["agnostic"]
    assert (got["images"], got["objects"]) == (n, sum(len(it.boxes) for it in items))
    assert a["AP50"] == pytest.approx(ref[1], abs=1e-12)
    assert a["AP50_95"] == pytest.approx(ref[0], abs=1e-12)
    for k, size in ((3, "small"), (4, "medium"), (5, "large")):  # NaN: no object of the size
        assert a[f"AP_{size}"] == pytest.approx(ref[k], abs=1e-12) or (ref[k] < 0)
    assert sum(v["objects"] for v in got["by_size"].values()) == got["objects"]
    # the PR curve's mean precision is the AP50 (COCO's 101-point interpolation)
    prec = np.nan_to_num(np.array(got["pr_curve"]["precision"], float))
    assert prec.mean() == pytest.approx(ref[1], abs=1e-9)
    # per class: the data.yaml's own class map renames the litter classes into the model's
    assert got["class_map"] == load_labelled(data).class_map is not None
    assert {c["class"] for c in got["per_class"]} <= set(det.output_names)
    json.dumps(got)  # JSON-ready (NaN aside, which write_json turns into null)


def test_measure_without_detections_and_with_a_perfect_one():
    t = [ImageTruth(np.array([[10, 10, 50, 60]], np.float32), np.array([0]), 100, 100)]
    none = [ImageDetections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int))]
    m = deteval.measure(t, none, ("plastic",), 0.25)
    assert m["agnostic"]["AP50"] == 0 and m["agnostic"]["recall"] == 0
    assert m["agnostic"]["false_per_image"] == 0
    one = [ImageDetections(t[0].boxes, np.array([0.9]), np.array([0]))]
    m = deteval.measure(t, one, ("plastic",), 0.25)
    assert m["agnostic"]["AP50"] == pytest.approx(1.0) and m["agnostic"]["recall"] == 1.0
    assert m["per_class"][0]["class"] == "plastic" and m["per_class"][0]["AP50"] == pytest.approx(1)
    assert m["by_size"]["medium"] == {"objects": 1, "recall": 1.0, "AP": pytest.approx(1.0)}


def test_label_lookup_maps_data_set_classes_into_the_model_s():
    lut = deteval.label_lookup(
        ("bottle", "cans", "foam"), ("plastic", "metal"), "bottle=plastic,cans=metal"
    )
    assert lut.tolist() == [0, 1, -1]
    assert deteval.label_lookup(("plastic", "x"), ("glass", "plastic"), None).tolist() == [1, -1]
    assert deteval.label_lookup(("bottle",), ("plastic",), None) is None


def test_contact_sheet_is_a_grid_of_the_frames():
    rgb = np.zeros((60, 80, 3), np.uint8)
    truth = ImageTruth(np.zeros((0, 4)), np.zeros(0, int), 80, 60)
    frames = [(rgb, truth, Detections.empty(("plastic",)))] * 5
    sheet = deteval.contact_sheet(frames, 0.25, cols=2, width=40)
    assert sheet.shape == (3 * 30 + 2 * 4, 2 * 40 + 4, 3)


def _litter_copy(tmp_path, shared_data, label_text: str):
    """A one-image YOLO set (a real litter photo) with ``label_text`` as its label file."""
    src = sorted((shared_data / "litter_trash_collection" / "test" / "images").glob("*.jpg"))[0]
    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    shutil.copy(src, tmp_path / "images" / "a.jpg")
    (tmp_path / "labels" / "a.txt").write_text(label_text)
    yaml = tmp_path / "data.yaml"
    yaml.write_text("path: .\ntest: images\nnames: [bottle, cups]\n")
    return yaml


def _eval_test_split(data, tmp_path, *flags):
    return cli("eval", "--part", "detector", "--data", str(data), "--split", "test",
               "--no-progress", "--out", str(tmp_path / "out"), *flags)  # fmt: skip


def test_a_bad_label_file_is_one_line_naming_it_and_exit_2(tmp_path, shared_data):
    data = _litter_copy(tmp_path, shared_data, "0 0.5 0.5 0.2 0.2\n1 0.5 0.5 0.2\n")
    r = _eval_test_split(data, tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "a.txt:2:" in lines[0] and "expected 5 numbers" in lines[0], lines


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--conf", "1.5"], "--conf"),
        (["--split", "test,everything"], "--split"),
        (["--class-map", "bottle"], "--class-map"),
        (["--model-class-map", "=x"], "--model-class-map"),
        (["--model", "no_such_model.onnx"], "no_such_model.onnx"),
        (["--class-map", "bottel=plastic"], "the data set has no class 'bottel'"),
        (["--class-map", "bottle=plasticc"], "'plasticc' is not a waste class"),
    ],
)
def test_bad_flags_are_one_line_and_exit_2(tmp_path, shared_data, flags, message):
    data = _litter_copy(tmp_path, shared_data, "0 0.5 0.5 0.2 0.2\n")
    r = _eval_test_split(data, tmp_path, *flags)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr


def test_a_bad_data_yaml_is_one_line_naming_it(tmp_path):
    yaml = tmp_path / "data.yaml"
    yaml.write_text("test: images\nnames: []\n")
    r = cli(
        "eval",
        "--part",
        "detector",
        "--data",
        str(yaml),
        "--no-progress",
        "--out",
        str(tmp_path / "out"),
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "data.yaml" in lines[0], r.stderr
    missing = cli("eval", "--part", "detector", "--data", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and "nope.yaml" in missing.stderr
