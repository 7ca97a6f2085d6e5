"""One labelled image set: images with boxes in pixels and the set's class names, per split.

Two layouts are read (``load_labelled`` picks by the path):

- **Ultralytics / YOLO**: a ``data.yaml`` with ``names`` (a list or ``{index: name}``), optional
  ``path`` (the root the split paths are relative to; default the file's folder) and ``train``,
  ``val`` (or ``valid``), ``test``, each a folder of images (or a list of folders, or a ``.txt``
  list of image paths), optional ``class_map`` (a wastedepth key: the set's classes in the waste
  classes, ``bottle=plastic,cups=carton``, the default of ``train`` and ``eval``); each image's
  labels are the ``.txt`` of the same stem in the sibling
  ``labels/`` folder (``.../images/x.jpg`` -> ``.../labels/x.txt``), one box a line,
  ``class cx cy w h`` normalised to [0, 1] (a segment's polygon, ``class x1 y1 x2 y2 ...``, is
  read as its bounding box). An image without a label file has no objects.
- **COCO json**: ``images``, ``annotations`` (``bbox`` = x, y, w, h in pixels) and
  ``categories``; one split, named by the file's stem (``instances_val2017.json`` -> ``val``
  when the stem holds train/val/test, else ``all``). Image paths are relative to the json's
  folder, or to its ``images/`` sibling.

Errors name the file and line: ``labels/x.txt:3: expected 5 numbers (class cx cy w h), got 4``.
Boxes are float32 xyxy pixels, exclusive right/bottom, as everywhere in the project.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from wastedepth.errors import InputError
from wastedepth.yaml_text import YamlError, load_yaml

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")
SPLIT_KEYS = {"train": ("train",), "val": ("val", "valid", "validation"), "test": ("test",)}


class DatasetError(InputError):
    """A data file, label file or image that cannot be read: the file, the line and the problem."""

    def __init__(self, problem: str, *, source: str | Path | None = None, line: int | None = None):
        self.source, self.line, self.problem = source, line, problem
        where = f"{source}:{line}" if source is not None and line else (source or "")
        super().__init__(f"{where}: {problem}" if where else problem)


@dataclass(frozen=True)
class LabelledImage:
    """One image and its boxes: ``boxes`` (N, 4) float32 xyxy pixels, ``labels`` (N,) int64 class
    ids into the set's ``names``; ``width`` x ``height`` the image's size."""

    path: Path
    width: int
    height: int
    boxes: np.ndarray
    labels: np.ndarray

    def read_rgb(self) -> np.ndarray:
        """The image as (H, W, 3) uint8 RGB."""
        img = cv2.imread(str(self.path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError("cannot decode the image", source=self.path)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class LabelledSet:
    """A labelled set: its class ``names`` and its images per split (``train``, ``val``,
    ``test``, or ``all``)."""

    names: tuple[str, ...]
    splits: dict[str, tuple[LabelledImage, ...]] = field(default_factory=dict)
    source: Path | None = None
    class_map: str | None = None  # the set's own classes in the waste classes, where it says

    def split(self, *names: str) -> tuple[LabelledImage, ...]:
        """The images of the splits ``names`` together (``"test", "val"``); an unknown or empty
        split is a DatasetError naming the splits there are."""
        out: list[LabelledImage] = []
        for n in names:
            if n not in self.splits:
                have = ", ".join(self.splits) or "none"
                raise DatasetError(f"no split {n!r} (splits: {have})", source=self.source)
            out.extend(self.splits[n])
        return tuple(out)


def load_labelled(path: str | Path, splits: tuple[str, ...] | None = None) -> LabelledSet:
    """A ``data.yaml`` (or a folder holding one), or a COCO ``.json``, read whole.

    ``splits`` restricts which splits are read (default: every split the file names)."""
    p = Path(path)
    if p.is_dir():
        found = [q for q in (p / "data.yaml", p / "data.yml") if q.is_file()]
        if not found:
            raise DatasetError("a folder without a data.yaml", source=p)
        p = found[0]
    if not p.is_file():
        raise DatasetError("no such file", source=p)
    if p.suffix.lower() == ".json":
        return _load_coco(p)
    if p.suffix.lower() in (".yaml", ".yml"):
        return _load_yolo(p, splits)
    raise DatasetError("expected a data.yaml (YOLO layout) or a COCO .json", source=p)


def _image_size(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError("cannot decode the image", source=path)
    return int(img.shape[1]), int(img.shape[0])


# -- YOLO layout -----------------------------------------------------------------------------


def _yolo_names(obj, source: Path) -> tuple[str, ...]:
    names = obj.get("names")
    if isinstance(names, dict):
        try:
            items = sorted((int(k), str(v)) for k, v in names.items())
        except (TypeError, ValueError):
            raise DatasetError("names: expected integer keys", source=source) from None
        if [k for k, _ in items] != list(range(len(items))):
            raise DatasetError(f"names: expected keys 0..{len(items) - 1}", source=source)
        names = [v for _, v in items]
    if not isinstance(names, list) or not names:
        raise DatasetError("names: expected a non-empty list of class names", source=source)
    nc = obj.get("nc")
    if nc is not None and nc != len(names):
        raise DatasetError(f"nc is {nc} but names has {len(names)} entries", source=source)
    return tuple(str(n) for n in names)


def _split_images(entry, root: Path, source: Path, key: str) -> list[Path]:
    """The image files of one split entry: a folder, a .txt list, or a list of either."""
    entries = entry if isinstance(entry, list) else [entry]
    images: list[Path] = []
    for e in entries:
        if not isinstance(e, str):
            raise DatasetError(f"{key}: expected a path or a list of paths", source=source)
        q = Path(e) if Path(e).is_absolute() else root / e
        if q.is_dir():
            images += sorted(f for f in q.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        elif q.is_file() and q.suffix == ".txt":
            for line in q.read_text().splitlines():
                if line.strip():
                    f = Path(line.strip())
                    images.append(f if f.is_absolute() else q.parent / f)
        else:
            raise DatasetError(f"{key}: {q} is neither a folder of images nor a .txt list",
                               source=source)  # fmt: skip
    return images


def label_path(image: Path) -> Path:
    """``.../images/x.jpg`` -> ``.../labels/x.txt`` (the last ``images`` part of the path)."""
    parts = list(image.parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            return Path(*parts).with_suffix(".txt")
    return image.with_suffix(".txt")


def parse_yolo_labels(
    text: str, width: int, height: int, nc: int, source: Path | str
) -> tuple[np.ndarray, np.ndarray]:
    """A YOLO label file's text -> boxes (N, 4) float32 xyxy pixels, labels (N,) int64.

    >>> b, c = parse_yolo_labels("1 0.5 0.5 0.2 0.4\\n", 100, 50, 2, "x.txt")
    >>> b.tolist(), c.tolist()
    ([[40.0, 15.0, 60.0, 35.0]], [1])
    """
    boxes, labels = [], []
    for n, line in enumerate(text.splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) < 5 or (len(f) > 5 and len(f) % 2 == 0):
            raise DatasetError(
                f"expected 5 numbers (class cx cy w h) or a polygon (class x1 y1 x2 y2 ...), "
                f"got {len(f)}", source=source, line=n)  # fmt: skip
        try:
            cls_f = float(f[0])
            vals = [float(v) for v in f[1:]]
        except ValueError:
            raise DatasetError(f"not a number in {line.strip()[:60]!r}", source=source,
                               line=n) from None  # fmt: skip
        if not cls_f.is_integer() or not 0 <= cls_f < nc:
            raise DatasetError(f"class {f[0]} outside 0..{nc - 1} (the names of data.yaml)",
                               source=source, line=n)  # fmt: skip
        if not all(math.isfinite(v) for v in vals):
            raise DatasetError("a coordinate is not finite", source=source, line=n)
        if len(vals) == 4:
            cx, cy, w, h = vals
            if w <= 0 or h <= 0:
                raise DatasetError(f"box of size {w} x {h}: expected > 0", source=source, line=n)
            x1, y1, x2, y2 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
        else:
            xs, ys = vals[0::2], vals[1::2]
            x1, y1, x2, y2 = min(xs), min(ys), max(xs), max(ys)
        if x1 < -0.01 or y1 < -0.01 or x2 > 1.01 or y2 > 1.01:
            raise DatasetError(
                "coordinates outside [0, 1]: YOLO labels are normalised to the image size",
                source=source, line=n)  # fmt: skip
        boxes.append([max(0.0, x1) * width, max(0.0, y1) * height,
                      min(1.0, x2) * width, min(1.0, y2) * height])  # fmt: skip
        labels.append(int(cls_f))
    return np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(labels, np.int64)


def _load_yolo(path: Path, only: tuple[str, ...] | None) -> LabelledSet:
    try:
        obj = load_yaml(path.read_text())
    except YamlError as e:
        raise DatasetError(e.problem, source=path, line=e.line) from None
    if not isinstance(obj, dict):
        raise DatasetError("expected a mapping with names and train/val/test", source=path)
    names = _yolo_names(obj, path)
    root = path.parent  # split paths are relative to ``path:`` (itself relative to the file)
    if isinstance(obj.get("path"), str):
        root = root / obj["path"]  # an absolute ``path:`` replaces the folder
    splits: dict[str, tuple[LabelledImage, ...]] = {}
    for split, keys in SPLIT_KEYS.items():
        key = next((k for k in keys if obj.get(k)), None)
        if key is None or (only is not None and split not in only):
            continue
        items = []
        for img in _split_images(obj[key], root, path, key):
            w, h = _image_size(img)
            lab = label_path(img)
            text = lab.read_text() if lab.is_file() else ""
            boxes, labels = parse_yolo_labels(text, w, h, len(names), lab)
            items.append(LabelledImage(img, w, h, boxes, labels))
        splits[split] = tuple(items)
    if not splits:
        raise DatasetError("names no split: expected train, val or test", source=path)
    cmap = obj.get("class_map")
    if cmap is not None and not isinstance(cmap, str):
        raise DatasetError("class_map: expected DATA_CLASS=CLASS pairs in one string", source=path)
    return LabelledSet(names, splits, path, cmap)


# -- COCO json --------------------------------------------------------------------------------


def _load_coco(path: Path) -> LabelledSet:
    try:
        obj = json.loads(path.read_text())
    except ValueError as e:
        raise DatasetError(f"not JSON: {e}", source=path) from None
    if not isinstance(obj, dict) or not all(k in obj for k in ("images", "annotations",
                                                               "categories")):  # fmt: skip
        raise DatasetError("expected a COCO json with images, annotations and categories",
                           source=path)  # fmt: skip
    try:
        cats = sorted(obj["categories"], key=lambda c: int(c["id"]))
        cat_index = {int(c["id"]): i for i, c in enumerate(cats)}
        names = tuple(str(c["name"]) for c in cats)
        per_image: dict[int, list] = {int(im["id"]): [] for im in obj["images"]}
        for i, a in enumerate(obj["annotations"]):
            x, y, w, h = (float(v) for v in a["bbox"])
            if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
                raise DatasetError(f"annotations[{i}]: bbox {a['bbox']} is not a box",
                                   source=path)  # fmt: skip
            if int(a["category_id"]) not in cat_index:
                raise DatasetError(f"annotations[{i}]: unknown category_id {a['category_id']}",
                                   source=path)  # fmt: skip
            if a.get("iscrowd"):
                continue
            per_image[int(a["image_id"])].append(
                ([x, y, x + w, y + h], cat_index[int(a["category_id"])])
            )
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, DatasetError):
            raise
        raise DatasetError(f"malformed COCO json ({type(e).__name__}: {e})", source=path) from None
    items = []
    for im in obj["images"]:
        f = Path(str(im["file_name"]))
        cands = [f] if f.is_absolute() else [path.parent / f, path.parent / "images" / f]
        img = next((c for c in cands if c.is_file()), None)
        if img is None:
            raise DatasetError(f"image {im['file_name']!r} not found beside the json", source=path)
        anns = per_image[int(im["id"])]
        boxes = np.asarray([b for b, _ in anns], np.float32).reshape(-1, 4)
        labels = np.asarray([c for _, c in anns], np.int64)
        w, h = int(im.get("width") or 0), int(im.get("height") or 0)
        if not w or not h:
            w, h = _image_size(img)
        items.append(LabelledImage(img, w, h, boxes, labels))
    stem = path.stem.lower()
    split = next((s for s, keys in SPLIT_KEYS.items() if any(k in stem for k in keys)), "all")
    return LabelledSet(names, {split: tuple(items)}, path)
