"""Class maps: a COCO detector reports the waste classes on a real image, the rest dropped."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from wastedepth.boxes import box_iou
from wastedepth.detect import Detector, decode
from wastedepth.detect.classmap import ClassMap
from wastedepth.detect.families import resolve_layout
from wastedepth.errors import ConfigError
from wastedepth.io import read_image_rgb
from wastedepth.types import Detections

WASTE = "bottle=plastic,cup=carton,wine glass=glass"


def test_parse_and_apply_keep_only_mapped_classes_with_their_masks():
    m = ClassMap.parse(" bottle = plastic ,cup=carton, vase=plastic")
    assert m.names == ("plastic", "carton")
    masks = np.zeros((3, 4, 4), bool)
    masks[1, 0, 0] = masks[2, 1, 1] = True
    dets = Detections(
        np.array([[0, 0, 1, 1], [1, 1, 2, 2], [2, 2, 3, 3]], np.float32),
        np.array([0.9, 0.8, 0.7], np.float32),
        np.array([0, 1, 2], np.int32),
        ("person", "vase", "cup"),
        masks,
    )
    out = m.apply(dets)
    assert out.labels == ["plastic", "carton"] and out.names == ("plastic", "carton")
    np.testing.assert_array_equal(out.xyxy, dets.xyxy[1:])
    np.testing.assert_array_equal(out.masks, masks[1:])
    assert len(m.apply(Detections.empty(("cup",)))) == 0


@pytest.mark.parametrize(
    "text, message",
    [("bottle", "expected MODEL_CLASS=CLASS"), ("a=b,a=c", "mapped twice"), ("=x", "expected")],
)
def test_bad_maps_are_refused(text, message):
    with pytest.raises(ConfigError, match=message):
        ClassMap.parse(text)


def test_a_coco_model_reports_waste_classes_on_a_real_image(shared_data):
    d = shared_data / "onnx_yolox_nano"
    img = read_image_rgb(shared_data / "rgbd_open3d_testdata" / "TUM_color.png")
    plain = Detector.load(d / "yolox_nano.onnx", names=d / "coco_classes.txt").detect(img)
    mapped = Detector.load(
        d / "yolox_nano.onnx", names=d / "coco_classes.txt", class_map=WASTE
    ).detect(img)
    bottles = plain[np.array([lb == "bottle" for lb in plain.labels], bool)]
    assert len(bottles) >= 3  # the TUM desk has several bottles (SOURCE.md: 6 at conf 0.3)
    wanted = {"bottle", "cup", "wine glass"}
    keep = np.array([lb in wanted for lb in plain.labels], bool)
    assert set(mapped.labels) <= {"plastic", "carton", "glass"}
    assert mapped.labels.count("plastic") == len(bottles)
    np.testing.assert_allclose(mapped.xyxy, plain.xyxy[keep], atol=1e-4)
    with pytest.raises(ConfigError, match="no class 'botle'"):
        Detector.load(d / "yolox_nano.onnx", names=d / "coco_classes.txt", class_map="botle=x")


def test_detect_command_takes_a_class_map(shared_data):
    d = shared_data / "onnx_yolox_nano"
    base = [sys.executable, "-m", "wastedepth", "detect", "--model", str(d / "yolox_nano.onnx")]
    base += ["--names", str(d / "coco_classes.txt")]
    base += ["--image", str(shared_data / "rgbd_open3d_testdata" / "TUM_color.png")]
    out = subprocess.run([*base, "--class-map", WASTE, "--json"], capture_output=True, text=True)
    assert out.returncode == 0 and '"label": "plastic"' in out.stdout, out.stderr
    bad = subprocess.run([*base, "--class-map", "nothing"], capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_a_target_that_misspells_a_waste_class_is_one_line_and_exit_2(shared_data):
    """``bottle=plastik`` used to report "plastik" detections; a target of the user's own
    (``cup=mug``) or one of the model's classes is still taken as given."""
    from harness import cli

    d = shared_data / "onnx_yolox_nano"
    argv = ["detect", "--model", str(d / "yolox_nano.onnx"), "--names", str(d / "coco_classes.txt")]
    argv += ["--image", str(shared_data / "rgbd_open3d_testdata" / "TUM_color.png")]
    bad = cli(*argv, "--class-map", "bottle=plastik,cup=carton")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "target 'plastik' is not a waste class; did you mean 'plastic'?" in bad.stderr
    m = ClassMap.parse("bottle=plastic,cup=mug,vase=bottle")
    m.check(("bottle", "cup", "vase"))
    with pytest.raises(ConfigError, match="'glas' is not a waste class; did you mean 'glass'"):
        ClassMap.parse("wine glass=glas").check(("wine glass",))


# --- the map on the scores, through each family's real decoder -------------------------------

NAMES = ("bird", "bottle", "cup")
SCORES = (0.9, 0.4, 0.3)  # the box's top class (bird) is unmapped; its waste classes are weaker


def _raw_outputs(family: str, hw=(64, 64)):
    """One image's raw outputs (batch of 1) holding one box at (24, 24)-(40, 40) with SCORES,
    and the output names and shapes ``resolve_layout`` reads, for ``family``."""
    n = decode.n_cells(hw)
    cell = 8 * 3 + 4  # stride 8, grid (4, 3): centre (36, 28) for the anchor-offset families
    if family == "yolov8":
        out = np.zeros((1, 4 + 3, n), np.float32)
        out[0, :4, cell] = (32, 32, 16, 16)
        out[0, 4:, cell] = SCORES
        return [out]
    if family in ("yolov5", "yolox"):
        rows = 3 * n if family == "yolov5" else n
        out = np.zeros((1, rows, 5 + 3), np.float32)
        out[0, cell, :5] = (32, 32, 16, 16, 1.0) if family == "yolov5" else (0, 0, 0.69, 0.69, 1)
        out[0, cell, 5:] = SCORES
        return [out]
    if family == "nanodet":
        cls = [np.zeros((1, n_s, 3), np.float32) for n_s in (64, 16, 4)]
        dis = [np.zeros((1, n_s, 4 * 8), np.float32) for n_s in (64, 16, 4)]
        cls[0][0, cell] = SCORES
        return cls + dis
    out = np.zeros((1, 2, 6), np.float32)  # yolo-end2end: one box a row, its class chosen
    out[0, 0] = (24, 24, 40, 40, 0.9, 0)  # bird
    out[0, 1] = (24, 24, 40, 40, 0.4, 1)  # bottle
    return [out]


@pytest.mark.parametrize("family", ["yolov8", "yolov5", "yolox", "nanodet", "yolo-end2end"])
@pytest.mark.parametrize("combine, expected", [("max", 0.4), ("sum", 0.7)])
def test_a_score_map_keeps_a_box_whose_top_class_is_unmapped(family, combine, expected):
    outs = _raw_outputs(family)
    names = [f"o{i}" for i in range(len(outs))]
    if family == "nanodet":
        names = [f"cls_pred_stride_{s}" for s in (8, 16, 32)]
        names += [f"dis_pred_stride_{s}" for s in (8, 16, 32)]
    lay = resolve_layout(
        names, [o.shape for o in outs], (1, 3, 64, 64), {}, family=family, num_names=3
    )
    cmap = ClassMap.parse("bottle=plastic, cup=plastic", combine=combine)
    smap = cmap.score_map(NAMES)
    ((plain, _),) = lay.decode_batch(outs, 0.25)
    ((mapped, _),) = lay.decode_batch(outs, 0.25, smap)
    # Renaming the top class (the runtime before) loses the box; the score map keeps it.
    top = plain.take(np.argsort(-plain.score)[:1])
    assert NAMES[int(top.class_id[0])] == "bird" and smap.classes(top.class_id).tolist() == [-1]
    assert mapped.class_id.tolist() == [0]
    # An NMS-free model chose its classes: the bottle row is renamed, scores cannot combine.
    want = 0.4 if family == "yolo-end2end" else expected
    np.testing.assert_allclose(mapped.score, [want], rtol=1e-6)
    np.testing.assert_allclose(mapped.xyxy[0], top.xyxy[0], atol=0.1)
    ((none, _),) = lay.decode_batch(outs, 0.75, smap)  # above every mapped score: nothing
    assert len(none) == 0


def test_score_map_keeps_real_boxes_that_renaming_the_top_class_drops(shared_data):
    """YOLOX-nano on real litter photos (at the AP's conf 0.001): every box the old renaming of
    the top class keeps has a box of its class there (itself, or a better-scored one that took
    it in NMS), and the boxes whose top class is unmapped (truck, boat) are added."""
    d = shared_data / "onnx_yolox_nano"
    imgs = sorted((shared_data / "litter_trash_collection" / "test" / "images").glob("*.jpg"))
    model = Detector.load(d / "yolox_nano.onnx", names=d / "coco_classes.txt", conf_threshold=1e-3)
    cmap = ClassMap.parse("bottle=plastic,cup=carton")
    renamed = scored = 0
    for path in imgs[:2]:
        img = read_image_rgb(path)
        model.class_map = None
        old = cmap.apply(model.detect(img))
        model.class_map = cmap
        new = model.detect(img)
        assert new.names == ("plastic", "carton")
        renamed, scored = renamed + len(old), scored + len(new)
        for b, c in zip(old.xyxy, old.class_id, strict=True):
            same = new.xyxy[new.class_id == c]
            assert len(same) and np.max(box_iou(b[None], same)) > model.iou_threshold
    assert scored >= renamed + 4, (renamed, scored)  # 2 -> 9 measured
