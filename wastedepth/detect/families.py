"""Model families: which one a model is (from its output shapes and metadata), and how to run it.

A :class:`Layout` is everything the detector needs to know about one model: its family, class
count, input size, pre-processing, and which output holds what. :func:`resolve_layout` builds it
from the tensor descriptions of an open session, either detecting the family or checking the
one named, and raises :class:`~wastedepth.errors.ModelError` saying what was expected and what
the model has when the layout is not one we know.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from wastedepth.detect import decode
from wastedepth.detect.classmap import ScoreMap
from wastedepth.detect.preprocess import LETTERBOX_CENTRE, LETTERBOX_TOPLEFT, RESIZE, PreprocessSpec
from wastedepth.errors import ModelError

FAMILIES = ("yolov5", "yolov5-seg", "yolov8", "yolov8-seg", "yolo-end2end", "yolox", "nanodet")
ULTRALYTICS = ("yolov5", "yolov5-seg", "yolov8", "yolov8-seg", "yolo-end2end")
EXPECTED = {
    "yolov5": "one output [B, N, 5+C] (cx, cy, w, h, obj, C class scores), N = 3 x grid cells",
    "yolov5-seg": "outputs [B, N, 5+C+nm] and prototypes [B, nm, H/4, W/4]",
    "yolov8": "one output [B, 4+C, N] (cx, cy, w, h, C scores), N = grid cells (strides 8/16/32)",
    "yolov8-seg": "outputs [B, 4+C+nm, N] and prototypes [B, nm, H/4, W/4]",
    "yolo-end2end": "one output [B, K, 6] (x1, y1, x2, y2, score, class), NMS done in the model",
    "yolox": "one output [B, N, 5+C] (tx, ty, tw, th, obj, C scores), N = grid cells (8/16/32)",
    "nanodet": "per stride s: class scores [B, N_s, C] and distance logits [B, N_s, 4*(R+1)]",
}
NANODET_MEAN = (103.53, 116.28, 123.675)
NANODET_STD = (57.375, 57.12, 58.395)


@dataclass(frozen=True)
class Layout:
    """How to feed one model and read its outputs.

    Attributes:
        family: one of :data:`FAMILIES`.
        num_classes: C.
        input_hw: (h, w) network input size.
        preprocess: the family's :class:`PreprocessSpec` at ``input_hw``.
        det_output: index of the detection output (YOLO families), else -1.
        proto_output: index of the mask prototypes (seg families), else -1.
        cls_outputs, dis_outputs: NanoDet's per-stride outputs, in stride order.
        strides: the strides of the grid (YOLOX, NanoDet).
        nms: whether post-processing runs NMS (not for end-to-end models, which did it already).
    """

    family: str
    num_classes: int
    input_hw: tuple[int, int]
    preprocess: PreprocessSpec
    det_output: int = -1
    proto_output: int = -1
    cls_outputs: tuple[int, ...] = ()
    dis_outputs: tuple[int, ...] = ()
    strides: tuple[int, ...] = decode.STRIDES
    nms: bool = True

    @property
    def has_masks(self) -> bool:
        return self.proto_output >= 0

    def decode(
        self,
        outs: Sequence[np.ndarray],
        conf_threshold: float,
        score_map: ScoreMap | None = None,
    ):
        """One image's outputs (batch dimension removed) -> (Candidates, prototypes or None);
        with a ``score_map``, candidates of the map's classes (see :mod:`decode`)."""
        f, c, m = self.family, self.num_classes, score_map
        protos = outs[self.proto_output] if self.has_masks else None
        if f in ("yolov5", "yolov5-seg"):
            return decode.decode_yolov5(outs[self.det_output], c, conf_threshold, m), protos
        if f in ("yolov8", "yolov8-seg"):
            return decode.decode_yolov8(outs[self.det_output], c, conf_threshold, m), protos
        if f == "yolo-end2end":
            return decode.decode_end2end(outs[self.det_output], c, conf_threshold, m), None
        if f == "yolox":
            return decode.decode_yolox(
                outs[self.det_output], c, conf_threshold, self.input_hw, self.strides, m
            ), None
        cls = [outs[i] for i in self.cls_outputs]
        dis = [outs[i] for i in self.dis_outputs]
        return decode.decode_nanodet(cls, dis, conf_threshold, self.input_hw, self.strides, m), None

    def decode_batch(
        self,
        outs: Sequence[np.ndarray],
        conf_threshold: float,
        score_map: ScoreMap | None = None,
    ) -> list:
        """A batch's outputs (batch dimension first) -> per image (Candidates, prototypes or
        None), as :meth:`decode` gives image by image; the YOLO layouts' score pre-filter runs
        over the whole batch at once."""
        f, c, n, m = self.family, self.num_classes, len(outs[0]), score_map
        protos = outs[self.proto_output] if self.has_masks else [None] * n
        if f in ("yolov5", "yolov5-seg"):
            cands = decode.decode_yolov5_batch(outs[self.det_output], c, conf_threshold, m)
        elif f in ("yolov8", "yolov8-seg"):
            cands = decode.decode_yolov8_batch(outs[self.det_output], c, conf_threshold, m)
        else:
            return [self.decode([o[b] for o in outs], conf_threshold, m) for b in range(n)]
        return list(zip(cands, protos, strict=True))


def preprocess_for(family: str, input_hw: tuple[int, int]) -> PreprocessSpec:
    """The pre-processing a family's reference exports were trained with."""
    if family in ULTRALYTICS:
        return PreprocessSpec(input_hw, LETTERBOX_CENTRE, 114, bgr=False, scale=1 / 255)
    if family == "yolox":
        return PreprocessSpec(input_hw, LETTERBOX_TOPLEFT, 114, bgr=True, scale=1.0)
    if family == "nanodet":
        return PreprocessSpec(
            input_hw, RESIZE, 0, bgr=True, scale=1.0, mean=NANODET_MEAN, std=NANODET_STD
        )
    raise ModelError(f"family: expected one of {FAMILIES} or 'auto', got {family!r}")


def _shape(s) -> str:
    return "[" + ", ".join("?" if d is None else str(d) for d in s) + "]"


def _input_hw(input_shape, metadata: Mapping[str, str], input_size) -> tuple[int, int]:
    if input_size is not None:
        hw = (input_size, input_size) if isinstance(input_size, int) else tuple(input_size)
        if len(hw) != 2:
            raise ModelError(f"input_size: expected (h, w) or an int, got {input_size!r}")
        fixed = input_shape[2:]
        if all(d is not None for d in fixed) and tuple(fixed) != tuple(hw):
            raise ModelError(
                f"input_size: the model's input is fixed at {tuple(fixed)}, got {tuple(hw)}"
            )
        return int(hw[0]), int(hw[1])
    h, w = input_shape[2], input_shape[3]
    if h is not None and w is not None:
        return int(h), int(w)
    if "imgsz" in metadata:
        try:
            v = ast.literal_eval(metadata["imgsz"])
            hw = (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))
            return int(hw[0]), int(hw[1])
        except (ValueError, SyntaxError, TypeError, IndexError) as e:
            raise ModelError(f"metadata 'imgsz': expected [h, w], got {metadata['imgsz']!r}") from e
    raise ModelError(
        f"the input {_shape(input_shape)} has a dynamic size and there is no 'imgsz' metadata: "
        "pass input_size"
    )


def is_ultralytics(metadata: Mapping[str, str]) -> bool:
    """Whether the metadata looks like an Ultralytics export (it writes names and stride)."""
    return "Ultralytics" in metadata.get("author", "") or (
        "names" in metadata and "stride" in metadata
    )


def _guess_by_names(outs, metadata, num_names: int | None) -> str | None:
    """The single-output family whose class count matches the names, where exactly one does.

    This settles exports whose grid size does not tell (a dynamic or unusual input size): an
    ``[B, 4+C, N]`` output is YOLOv8, an ``[B, N, 5+C]`` one YOLOv5 (Ultralytics) or YOLOX."""
    if num_names is None or len(outs) != 1 or len(outs[0]) != 3:
        return None
    _, a, b = outs[0]
    v8 = a is not None and a == 4 + num_names
    v5 = b is not None and b == 5 + num_names
    if v8 == v5:
        return None
    if v8:
        return "yolov8"
    return "yolov5" if is_ultralytics(metadata) else "yolox"


def _guess_family(outs, input_hw, metadata, num_names: int | None = None) -> str:
    """Family from output shapes (and metadata and the names count to break ties); raises when
    nothing fits."""
    g = decode.n_cells(input_hw)
    task = metadata.get("task", "")
    three_d = [s for s in outs if len(s) == 3]
    four_d = [s for s in outs if len(s) == 4]
    by_names = _guess_by_names(outs, metadata, num_names) if task != "segment" else None
    if by_names is not None and not (len(outs) == 1 and outs[0][2] == 6):
        return by_names
    if len(outs) == 2 and len(three_d) == 1 and len(four_d) == 1:
        _, a, b = three_d[0]
        if b == g or (b is None and a is not None):
            return "yolov8-seg"
        if a == 3 * g or (a is None and b is not None):
            return "yolov5-seg"
        raise ModelError(
            f"outputs {[_shape(s) for s in outs]} look like a segmentation model, "
            "but the detection "
            f"output fits neither yolov8-seg [B, 4+C+nm, {g}] nor yolov5-seg [B, {3 * g}, 5+C+nm] "
            f"for a {input_hw[0]}x{input_hw[1]} input"
        )
    if len(outs) == 1 and len(three_d) == 1:
        _, a, b = three_d[0]
        if task == "segment":
            raise ModelError(
                "metadata task 'segment': expected a detection output and prototypes, "
                "got one output"
            )
        if b is not None and b == g and a is not None and a > 4 and a != g:
            return "yolov8"
        if a is not None and a == 3 * g:
            return "yolov5"
        if a is not None and a == g and not is_ultralytics(metadata):
            return "yolox"
        if b == 6 and a is not None and a not in (g, 3 * g):
            return "yolo-end2end"  # YOLOv10 / YOLO26 NMS-free exports
        if a is None and b is not None:
            if b == g:  # [B, ?, cells]: boxes and scores along dim 1, as YOLOv8 lays them out
                return "yolov8"
            return "yolov5" if is_ultralytics(metadata) else "yolox"
        if b is None and a is not None:
            return "yolov8"
    if len(outs) >= 2 and len(outs) % 2 == 0 and len(three_d) == len(outs):
        return "nanodet"
    raise ModelError(
        f"unknown output layout {[_shape(s) for s in outs]} "
        f"for a {input_hw[0]}x{input_hw[1]} input; "
        "expected one of: " + "; ".join(f"{k}: {v}" for k, v in EXPECTED.items())
    )


def _stride_of(n: int, input_hw) -> int | None:
    h, w = input_hw
    for s in (4, 8, 16, 32, 64, 128):
        if -(-h // s) * -(-w // s) == n:
            return s
    return None


def resolve_layout(
    output_names: Sequence[str],
    output_shapes: Sequence[tuple],
    input_shape: tuple,
    metadata: Mapping[str, str],
    *,
    family: str = "auto",
    input_size=None,
    num_names: int | None = None,
    names_source: str = "names",
) -> Layout:
    """Detect (``family="auto"``) or check the model family and build its :class:`Layout`.

    Args:
        output_names, output_shapes: the graph outputs (shapes with None for symbolic dims).
        input_shape: the image input's shape [B, 3, H, W] (None for symbolic dims).
        metadata: the model's metadata props.
        family: a name from :data:`FAMILIES`, or "auto".
        input_size: (h, w) to use where the input size is dynamic.
        num_names: the number of class names found, to check against the class count (or None).
        names_source: where the names came from, for the error message.
    """
    input_hw = _input_hw(input_shape, metadata, input_size)
    outs = [tuple(s) for s in output_shapes]
    if family == "auto":
        family = _guess_family(outs, input_hw, metadata, num_names)
    elif family not in FAMILIES:
        raise ModelError(f"family: expected one of {FAMILIES} or 'auto', got {family!r}")
    listed = ", ".join(f"{n!r} {_shape(s)}" for n, s in zip(output_names, outs, strict=True))
    got = f"got outputs {listed}"

    def fail(why: str = "") -> ModelError:
        return ModelError(f"family {family!r}: expected {EXPECTED[family]}; {got}{why}")

    pre = preprocess_for(family, input_hw)
    if family == "nanodet":
        return _nanodet_layout(output_names, outs, input_hw, pre, num_names, names_source, fail)
    det, proto, nm = _detection_output(family, outs, fail)
    if family == "yolo-end2end":
        if outs[det][2] != 6:
            raise fail()
        if num_names is None:
            raise ModelError(
                "family 'yolo-end2end': the output does not give the class count: "
                "expected 'names' in the metadata, a names file or names="
            )
        return Layout(family, num_names, input_hw, pre, det_output=0, nms=False)
    nc = _class_count(family, outs[det], nm, input_hw, num_names, fail)
    _check_names(nc, num_names, names_source, family)
    return Layout(family, nc, input_hw, pre, det_output=det, proto_output=proto)


def _detection_output(family: str, outs: list[tuple], fail) -> tuple[int, int, int]:
    """(detection output index, prototype output index or -1, prototype count nm or 0) of a
    single-output family or a ``-seg`` one (its two outputs: the 3-D detections and the 4-D
    prototypes, in either order); raises ``fail()`` when the outputs are not so shaped."""
    if not family.endswith("-seg"):
        if len(outs) != 1 or len(outs[0]) != 3:
            raise fail()
        return 0, -1, 0
    if len(outs) != 2 or sorted(len(s) for s in outs) != [3, 4]:
        raise fail()
    det = [len(s) for s in outs].index(3)
    nm = outs[1 - det][1]
    if nm is None:
        raise fail(" (the prototype count is dynamic)")
    return det, 1 - det, nm


def _class_count(family: str, det: tuple, nm: int, input_hw, num_names: int | None, fail) -> int:
    """The class count C of a YOLOv8 [B, 4+C+nm, N] or YOLOv5 / YOLOX [B, N, 5+C+nm] detection
    output ``det`` (a symbolic channel dim: from the names found, ``num_names``); raises
    ``fail(...)`` when there is none, or when a YOLOX output's N is not the input's grid cells."""
    if family in ("yolov8", "yolov8-seg"):
        a = det[1]
        if a is None and num_names is not None:  # a symbolic dim: the names give the count
            a = 4 + nm + num_names
        if a is None or a - 4 - nm < 1:
            raise fail()
        return a - 4 - nm
    b = det[2]
    if b is None and num_names is not None:
        b = 5 + nm + num_names
    if b is None or b - 5 - nm < 1:
        raise fail()
    n = det[1]
    if family == "yolox" and n is not None and n != decode.n_cells(input_hw):
        raise fail(
            f" (a {input_hw[0]}x{input_hw[1]} input has {decode.n_cells(input_hw)} grid cells)"
        )
    return b - 5 - nm


def _nanodet_layout(names, outs, input_hw, pre, num_names, names_source, fail) -> Layout:
    """Pair NanoDet's per-stride class and distance outputs by grid size."""
    if (
        len(outs) < 2
        or len(outs) % 2
        or any(len(s) != 3 or s[1] is None or s[2] is None for s in outs)
    ):
        raise fail()
    lower = [n.lower() for n in names]
    if all(("cls" in n) != ("dis" in n or "reg" in n) for n in lower):
        cls_idx = [i for i, n in enumerate(lower) if "cls" in n]
        dis_idx = [i for i, n in enumerate(lower) if "cls" not in n]
    else:  # the reference export's order: all class outputs, then all distance outputs
        half = len(outs) // 2
        cls_idx, dis_idx = list(range(half)), list(range(half, len(outs)))
    if len(cls_idx) != len(dis_idx):
        raise fail(" (as many class as distance outputs)")
    by_n = {outs[i][1]: i for i in dis_idx}
    pairs = []
    for ci in cls_idx:
        n = outs[ci][1]
        s = _stride_of(n, input_hw)
        if s is None or n not in by_n:
            raise fail(f" (no stride gives {n} cells on a {input_hw[0]}x{input_hw[1]} input)")
        pairs.append((s, ci, by_n[n]))
    pairs.sort()
    ncs = {outs[ci][2] for _, ci, _ in pairs}
    bins = {outs[di][2] for _, _, di in pairs}
    if len(ncs) != 1 or len(bins) != 1 or next(iter(bins)) % 4:
        raise fail(" (class outputs must agree on C, distance outputs on 4*(R+1))")
    nc = ncs.pop()
    _check_names(nc, num_names, names_source, "nanodet")
    return Layout(
        "nanodet",
        nc,
        input_hw,
        pre,
        cls_outputs=tuple(p[1] for p in pairs),
        dis_outputs=tuple(p[2] for p in pairs),
        strides=tuple(p[0] for p in pairs),
    )


def _check_names(nc: int, num_names: int | None, source: str, family: str) -> None:
    if num_names is not None and num_names != nc:
        raise ModelError(
            f"class names from {source}: the model has {nc} classes ({family} output), "
            f"got {num_names} names"
        )
