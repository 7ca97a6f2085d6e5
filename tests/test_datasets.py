"""Labelled image sets (wastedepth.datasets): the YOLO layout and COCO json, on the real litter
photos of shared data and on small sets written by the tests; bad files are one line naming the
file and line, and `wastedepth train` checks its flags and data before anything trains."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from harness import cli

from wastedepth.datasets import DatasetError, load_labelled
from wastedepth.datasets.core import label_path, parse_yolo_labels

LITTER = "litter_trash_collection"
NAMES = ["bottle", "cups", "drink-cans", "drink-packets", "styrofoam", "wrappers", "plastic-trash"]


def small_yolo_set(shared: Path, tmp: Path, n_train: int = 3, n_val: int = 2) -> Path:
    """A data.yaml over copies of real litter photos and their labels (test split)."""
    src = shared / LITTER / "test"
    images = sorted((src / "images").iterdir())[: n_train + n_val]
    for split, chunk in (("train", images[:n_train]), ("val", images[n_train:])):
        (tmp / split / "images").mkdir(parents=True)
        (tmp / split / "labels").mkdir(parents=True)
        for img in chunk:
            shutil.copy(img, tmp / split / "images" / img.name)
            shutil.copy(label_path(img), tmp / split / "labels" / (img.stem + ".txt"))
    (tmp / "data.yaml").write_text(
        f"train: train/images\nval: val/images\nnames: {json.dumps(NAMES)}\n"
    )
    return tmp / "data.yaml"


def coco_json(items, first_category: int) -> dict:
    """A COCO json of ``items`` (LabelledImage), categories numbered from ``first_category``."""
    anns = []
    for k, i in enumerate(items):
        for b, c in zip(i.boxes.tolist(), i.labels.tolist(), strict=True):
            anns.append({"id": len(anns) + 1, "image_id": k, "iscrowd": 0,
                         "category_id": c + first_category,
                         "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]]})  # fmt: skip
    return {
        "images": [
            {"id": k, "file_name": str(i.path), "width": i.width, "height": i.height}
            for k, i in enumerate(items)
        ],  # fmt: skip
        "annotations": anns,
        "categories": [{"id": k + first_category, "name": n} for k, n in enumerate(NAMES)],
    }


def test_the_real_litter_test_split_reads_as_its_source_says(shared_data, tmp_path):
    root = shared_data / LITTER
    (tmp_path / "data.yaml").write_text(
        f"path: {root}\ntest: test/images\nval: valid/images\nnames: {json.dumps(NAMES)}\n"
    )
    s = load_labelled(tmp_path / "data.yaml")
    assert s.names == tuple(NAMES)
    assert len(s.split("test")) == 69 and len(s.split("val")) == 65  # SOURCE.md's counts
    assert sum(len(i.boxes) for i in s.split("test", "val")) == 270 + 332
    for item in s.split("test"):
        assert item.width == 640 and item.height == 640
        b = item.boxes
        assert (b[:, 2] > b[:, 0]).all() and (b[:, 3] > b[:, 1]).all()
        assert b.min() >= 0 and b.max() <= 640
    with pytest.raises(DatasetError, match="no split 'train'"):
        s.split("train")


def test_yolo_labels_in_pixels_and_polygons_as_their_box():
    b, c = parse_yolo_labels("0 0.5 0.5 0.5 0.25\n\n2 0.1 0.2 0.3 0.2 0.2 0.6\n", 200, 100, 3, "x")
    assert c.tolist() == [0, 2]
    np.testing.assert_allclose(b, [[50, 37.5, 150, 62.5], [20, 20, 60, 60]])
    b, c = parse_yolo_labels("", 10, 10, 1, "x")
    assert b.shape == (0, 4) and c.shape == (0,)


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ("0 0.5 0.5 0.2", "expected 5 numbers"),
        ("7 0.5 0.5 0.2 0.2", "class 7 outside 0..6"),
        ("0 0.5 nan 0.2 0.2", "not finite"),
        ("0 0.5 0.5 x 0.2", "not a number"),
        ("0 50 50 20 20", "outside \\[0, 1\\]"),
        ("0 0.5 0.5 0 0.2", "size"),
    ],
)
def test_a_broken_label_line_names_the_file_and_line(shared_data, tmp_path, line, problem):
    data = small_yolo_set(shared_data, tmp_path)
    lab = next((tmp_path / "train" / "labels").iterdir())
    lab.write_text(lab.read_text() + line + "\n")
    n = len(lab.read_text().splitlines())
    with pytest.raises(DatasetError, match=problem) as e:
        load_labelled(data)
    assert str(e.value).startswith(f"{lab}:{n}: ")


def test_coco_json_reads_as_the_same_boxes(shared_data, tmp_path):
    yolo = load_labelled(small_yolo_set(shared_data, tmp_path))
    items = yolo.split("val")
    coco = coco_json(items, first_category=1)
    (tmp_path / "instances_val.json").write_text(json.dumps(coco))
    s = load_labelled(tmp_path / "instances_val.json")
    assert s.names == tuple(NAMES) and list(s.splits) == ["val"]
    for a, b in zip(items, s.split("val"), strict=True):
        np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-4)
        assert a.labels.tolist() == b.labels.tolist()


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("train: train/images\n", "names: expected a non-empty list"),
        ("train: nowhere/images\nnames: [a]\n", "neither a folder of images"),
        ("names: [a]\n", "no split"),
        ("names: [a, b]\nnc: 3\ntrain: train/images\n", "nc is 3"),
        ("names: [a\ntrain: x\n", ""),
    ],
)
def test_a_bad_data_yaml_is_one_line_and_exit_2(tmp_path, text, problem):
    (tmp_path / "train" / "images").mkdir(parents=True)
    (tmp_path / "data.yaml").write_text(text)
    r = cli("train", "--data", str(tmp_path / "data.yaml"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "data.yaml" in r.stderr and problem in r.stderr


@pytest.mark.parametrize(
    ("flags", "problem"),
    [
        (["--epochs", "0"], "--epochs must be at least 1"),
        (["--imgsz", "300", "400"], "--imgsz: expected multiples of 32"),
        (["--real-fraction", "1.5"], "--real-fraction"),
        (["--init", "/nonexistent.onnx"], "--init: no such file"),
        (["--lr", "0"], "--lr must be > 0"),
    ],
)
def test_train_checks_its_flags_before_it_starts(tmp_path, flags, problem):
    r = cli("train", "--data", str(tmp_path / "data.yaml"), *flags)
    assert r.returncode == 2 and problem in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_split_paths_are_relative_to_a_relative_data_yaml(shared_data, tmp_path, monkeypatch):
    small_yolo_set(shared_data, tmp_path / "set")
    monkeypatch.chdir(tmp_path)  # data.yaml given as set/data.yaml, no path: key
    s = load_labelled(Path("set") / "data.yaml")
    assert len(s.split("train")) == 3 and len(s.split("val")) == 2
