"""Class maps: a COCO detector reports the waste classes on a real image, the rest dropped."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from wastedepth.detect import Detector
from wastedepth.detect.classmap import ClassMap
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
