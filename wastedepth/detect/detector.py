"""The detector interface: RGB images in, :class:`~wastedepth.types.Detections` out.

One :class:`Detector` wraps one ONNX model of any known family (see
:mod:`wastedepth.detect.families`): it pre-processes with the model's own conventions, runs
onnxruntime (:mod:`wastedepth.detect.runtime`, imported only when a model is loaded) and decodes
with :mod:`wastedepth.detect.decode`, so every model gives boxes in original-image pixels.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import wastedepth
from wastedepth.detect import decode
from wastedepth.detect import names as names_mod
from wastedepth.detect.classmap import ClassMap
from wastedepth.detect.families import Layout, resolve_layout
from wastedepth.detect.preprocess import Transform, prepare_batch
from wastedepth.errors import InputError, ModelError
from wastedepth.types import Detections

BUNDLED_MODEL = "wastedet.onnx"
# How much slower an image (fraction) a smaller session call may be and still be chosen over a
# bigger one (Detector.tune_session_batch). A bigger call delays its first frames' results, and
# the timing at start-up is noisy on a shared machine: on this 2-core CPU (one intra-op thread,
# where batch 1 is the fastest an image when quiet) calls of 2 were chosen at start-up under
# load 7 (8 robots 1.12x unbatched, p50 78-89 ms, against 1.29x and 53-58 ms with calls of 1),
# and timing two calls at once chose calls of 8 under load 13 (0.97x, p50 200-419 ms). A GPU,
# several times faster an image in a batch of 8, still gets its batch.
SESSION_BATCH_SLACK = 0.25


def default_model_path(*, must_exist: bool = True) -> Path:
    """The bundled waste detector, ``wastedepth/models/wastedet.onnx``.

    Raises :class:`ModelError` when it is missing (unless ``must_exist=False``), so a caller
    that falls back to it fails at start-up with a message saying how to get one.
    """
    p = Path(wastedepth.__file__).resolve().parent / "models" / BUNDLED_MODEL
    if must_exist and not p.is_file():
        raise ModelError(
            f"the bundled model {p} is missing: train and export it "
            "(see wastedepth/models/README.md) "
            "or pass another ONNX model (any Ultralytics YOLOv5/v8/11 export, YOLOX or NanoDet)"
        )
    return p


def resolve_model_path(spec: str | Path) -> Path:
    """The ONNX file ``spec`` names: an existing path, else a bundled model by its file name.

    ``wastedet.onnx`` (or ``wastedet``) means the bundled model from any working directory, as
    the README writes it; a path with folders is taken as given. ModelError when neither exists.
    """
    p = Path(spec)
    if p.is_file():
        return p
    if p.is_dir():
        raise ModelError(f"{spec}: is a folder, expected an .onnx model file")
    bundled_dir = default_model_path(must_exist=False).parent
    if p.parent == Path("."):
        for name in (p.name, f"{p.name}.onnx"):
            if name == BUNDLED_MODEL:
                return default_model_path()  # raises the bundled model's own message if missing
            cand = bundled_dir / name
            if name.endswith(".onnx") and cand.is_file():
                return cand
    bundled = sorted(q.name for q in bundled_dir.glob("*.onnx"))
    raise ModelError(
        f"{spec}: model file not found (bundled models, usable by name: "
        f"{', '.join(bundled) or 'none'})"
    )


def check_postprocess(conf_threshold: float, iou_threshold: float, max_det: int) -> None:
    """InputError unless 0 <= conf, iou <= 1 and max_det >= 1 (a threshold above 1 keeps
    nothing, silently)."""
    for name, v in (("conf_threshold", conf_threshold), ("iou_threshold", iou_threshold)):
        if not 0.0 <= float(v) <= 1.0:
            raise InputError(f"{name}: expected a value in [0, 1], got {v}")
    if int(max_det) < 1:
        raise InputError(f"max_det: expected at least 1, got {max_det}")


def file_model_id(path: Path) -> str:
    """``<file stem>@<first 12 hex of the file's sha256>``: the exact weights a result came from."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return f"{path.stem}@{h.hexdigest()[:12]}"


@dataclass
class PreparedBatch:
    """A batch of images ready for the session (:meth:`Detector.prepare`).

    Attributes:
        tensor: (n_slots, 3, h, w) float32 network input; a fixed-batch model's padding slots
            (past ``n``) are zero.
        n: how many images it holds.
        chunk: images per session call.
        transforms: each image's original -> network-input pixel :class:`Transform`.
        timing_ms: {"pre", "infer", "post"} milliseconds, filled as its stages run.
    """

    tensor: np.ndarray
    n: int
    chunk: int
    transforms: list[Transform]
    timing_ms: dict[str, float] = field(default_factory=dict)


class Detector:
    """An ONNX detector. Create with :meth:`load`; call :meth:`detect` / :meth:`detect_batch`.

    Attributes:
        model_id: ``<file stem>@<sha256 prefix>``.
        names: the model's class names (index = class id); with a ``class_map`` the detections
            carry the map's names instead (:attr:`output_names`).
        family: the model family (``"yolov5"``, ``"yolov8"``, ``"yolov8-seg"``, ``"yolox"``, ...).
        provider: the onnxruntime execution provider actually used.
        precision: ``"fp32"`` or ``"fp16"`` as really computed (``precision_note``: why not fp16).
        input_size: (h, w) network input.
        conf_threshold, iou_threshold, max_det: post-processing settings (may be changed).
        last_timing_ms: {"pre", "infer", "post"} of the last call, milliseconds.
    """

    def __init__(
        self,
        model,
        layout: Layout,
        names: tuple[str, ...],
        model_id: str,
        *,
        conf_threshold,
        iou_threshold,
        max_det,
    ):
        self._model = model
        self.layout = layout
        self.names = names
        self.model_id = model_id
        self.conf_threshold = float(conf_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_det = int(max_det)
        self.last_timing_ms: dict[str, float] = {}
        self._class_map: ClassMap | None = None
        self._score_map = None
        # One box an object whatever its class (the model's ``agnostic_nms`` metadata, or
        # ``load(agnostic_nms=...)``): see decode.select.
        self.agnostic_nms = False
        # Batch tensors, reused (each grown to the largest batch it held): a fresh 3.7 MB an
        # image costs its page faults on every call (pre-processing 2.9-4.0 ms an image at
        # batch 8 fresh against 2.2-2.7 reused, measured here). A pool, not one tensor, so
        # that a batch can be prepared while another is in the session; the lock guards it.
        self._free: list[np.ndarray] = []
        self._lock = threading.Lock()
        # A dynamic-batch model's most images per session call (None: all in one call); see
        # tune_session_batch.
        self.session_batch: int | None = None

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        family: str = "auto",
        names: Sequence[str] | str | Path | None = None,
        providers=None,
        conf_threshold: float = 0.25,
        iou_threshold: float = 0.45,
        max_det: int = 100,
        fp16: bool = False,
        input_size=None,
        intra_op_threads: int | None = None,
        spinning: bool = False,
        class_map: ClassMap | str | None = None,
        agnostic_nms: bool | None = None,
    ) -> Detector:
        """Open an ONNX detector.

        Args:
            path: the .onnx file, or a bundled model's file name (:func:`resolve_model_path`).
            family: "auto" (from output shapes and metadata) or one of ``families.FAMILIES``.
            names: class names (a list, or a names file); default: metadata, then a sidecar file.
            providers: onnxruntime providers, in order; default: TensorRT, CUDA, CPU where present.
            conf_threshold, iou_threshold, max_det: post-processing.
            fp16: compute in fp16 where the provider and installed tools allow (else fp32, noted).
            input_size: (h, w) for models with a dynamic input size and no ``imgsz`` metadata.
            intra_op_threads: onnxruntime threads per operator (default: onnxruntime's choice).
            spinning: let idle intra-op threads spin between operators (off: they sleep; see
                :class:`~wastedepth.detect.runtime.OnnxModel`).
            class_map: rename the model's classes (``"bottle=plastic,cup=carton"`` or a
                :class:`ClassMap`) and drop the classes it does not name; it acts on each box's
                class scores before its top class and NMS (:mod:`wastedepth.detect.classmap`).
        """
        # onnxruntime (under runtime) loads with the first model, not with wastedepth.detect:
        # decoding, names and the CLI's parser need none of it.
        from wastedepth.detect.runtime import OnnxModel

        check_postprocess(conf_threshold, iou_threshold, max_det)
        path = resolve_model_path(path)
        model = OnnxModel(path, providers=providers, fp16=fp16, intra_op_threads=intra_op_threads,
                          spinning=spinning)  # fmt: skip
        found, source = names_mod.resolve_names(names, model.metadata, path)
        try:
            layout = resolve_layout(
                [o.name for o in model.outputs],
                [o.shape for o in model.outputs],
                model.input.shape,
                model.metadata,
                family=family,
                input_size=input_size,
                num_names=None if found is None else len(found),
                names_source=source,
            )
        except ModelError as e:
            raise ModelError(f"{path}: {e}") from e
        if found is None:
            found = tuple(str(i) for i in range(layout.num_classes))
        class_map = ClassMap.parse(class_map) if isinstance(class_map, str) else class_map
        if class_map is not None:
            class_map.check(tuple(found))
        det = cls(
            model,
            layout,
            tuple(found),
            file_model_id(path),
            conf_threshold=conf_threshold,
            iou_threshold=iou_threshold,
            max_det=max_det,
        )
        det.class_map = class_map
        if agnostic_nms is None:
            agnostic_nms = model.metadata.get("agnostic_nms", "").lower() in ("1", "true")
        det.agnostic_nms = bool(agnostic_nms)
        return det

    @property
    def class_map(self) -> ClassMap | None:
        """The class map acting on the scores (None: the model's own classes)."""
        return self._class_map

    @class_map.setter
    def class_map(self, class_map: ClassMap | None) -> None:
        self._class_map = class_map
        self._score_map = None if class_map is None else class_map.score_map(self.names)

    @property
    def output_names(self) -> tuple[str, ...]:
        """The class names of the detections: the class map's, else the model's."""
        return self.names if self._class_map is None else self._class_map.names

    @property
    def family(self) -> str:
        return self.layout.family

    @property
    def input_size(self) -> tuple[int, int]:
        return self.layout.input_hw

    @property
    def provider(self) -> str:
        return self._model.provider

    @property
    def precision(self) -> str:
        return self._model.precision

    @property
    def precision_note(self) -> str:
        return self._model.precision_note

    @property
    def batch_size(self) -> int | None:
        """The model's fixed batch size, or None when it takes any batch."""
        return self._model.batch_size

    @property
    def batching(self) -> str:
        """``"dynamic"`` (any batch in one session call) or ``"fixed N"`` (chunks of N), for
        status lines: which kind of model this runtime serves."""
        return "dynamic" if self.batch_size is None else f"fixed {self.batch_size}"

    def __repr__(self) -> str:
        return (
            f"Detector({self.model_id}, family={self.family}, input={self.input_size}, "
            f"classes={len(self.names)}, batch={self.batching}, provider={self.provider}, "
            f"{self.precision})"
        )

    def warmup(self, n: int = 2, batch: int = 1) -> None:
        """Run ``n`` inferences on a grey image (and, given ``batch`` > 1, one on a batch of that
        many) so that the first real frames pay no start-up costs."""
        h, w = self.input_size
        img = np.full((h, w, 3), 114, np.uint8)
        for _ in range(n):
            self.detect(img)
        if batch > 1:
            self.detect_batch([img] * batch)

    def release_memory(self) -> None:
        """Give back the memory onnxruntime's arena holds for the tensors of a run (one
        inference on a grey input, whose end shrinks the arena): a spare waiting to take over
        keeps the session and not its activations (``services/detector.py``)."""
        h, w = self.input_size
        grey = np.full((self.batch_size or 1, 3, h, w), 0.5, self._model.input_dtype)
        self._model.run(grey, release_memory=True)

    def tune_session_batch(self, max_batch: int, rounds: int = 3) -> int:
        """Choose, by timing, how many images of a dynamic-batch model go into one session call.

        Runs batches of 1, 2, 4, ... and ``max_batch`` grey images, ``rounds`` times interleaved,
        and keeps the smallest size within :data:`SESSION_BATCH_SLACK` of the least time an image
        (each size's best round: the machine is shared); a bigger call delays its first frames'
        results, so it has to pay for that. On a GPU that is the whole batch; on this 2-core
        CPU the bundled model at 640 x 480 costs more an image in bigger batches (1 thread: 9.9,
        10.5, 11.4 and 13.1 ms CPU an image at batch 1, 2, 4 and 8), so there a batch of robots'
        frames runs in smaller calls. A fixed-batch model keeps its size. Returns the size
        chosen (also ``session_batch``).
        """
        if self.batch_size is not None:
            return self.batch_size
        sizes = sorted({1 << k for k in range(max_batch.bit_length())} | {max_batch})
        h, w = self.input_size
        x = np.full((max(sizes), 3, h, w), 114 / 255, np.float32)
        best = {b: float("inf") for b in sizes}
        for _ in range(rounds):
            for b in sizes:
                t0 = time.perf_counter()
                self._model.run(x[:b])
                best[b] = min(best[b], (time.perf_counter() - t0) / b)
        fastest = min(best.values())
        self.session_batch = min(b for b in sizes if best[b] <= fastest * (1 + SESSION_BATCH_SLACK))
        return self.session_batch

    def detect(self, rgb: np.ndarray) -> Detections:
        """Detect objects in one (H, W, 3) uint8 RGB image; boxes in its pixels."""
        return self.detect_batch([rgb])[0]

    def detect_batch(self, images: Sequence[np.ndarray]) -> list[Detections]:
        """Detect objects in several (H, W, 3) uint8 RGB images (of any sizes).

        A model with a dynamic batch runs all of them in one session call (or in calls of
        ``session_batch`` images, when :meth:`tune_session_batch` found that faster); a
        fixed-batch model runs in chunks of its batch size (the last chunk padded). Each image
        is converted straight into its slot of a reused batch tensor; decoding pre-filters
        the whole batch's scores at once; NMS runs per image. Each image's boxes are those
        :meth:`detect` gives it alone (up to the session's float rounding for another batch
        size). The three stages are :meth:`prepare`, :meth:`infer` and :meth:`finish`, which
        :class:`~wastedepth.detect.stages.StagedBatches` runs on threads of their own.
        """
        if isinstance(images, np.ndarray) and images.ndim == 3:
            raise InputError(
                "images: expected a list of (H, W, 3) images, got one image: use detect()"
            )
        if len(images) == 0:
            return []
        batch = self.prepare(images)
        outs = self.infer(batch)
        results = self.finish(batch, outs)
        self.last_timing_ms = dict(batch.timing_ms)
        return results

    def prepare(self, images: Sequence[np.ndarray]) -> PreparedBatch:
        """Pre-process (H, W, 3) uint8 RGB images (at least one) into a batch tensor for
        :meth:`infer`. The tensor comes from a pool that :meth:`infer` gives it back to, so
        that one batch can be prepared while another is in the session (thread-safe)."""
        t0 = time.perf_counter()
        n = len(images)
        chunk = self.batch_size or min(n, self.session_batch or n)
        n_slots = -(-n // chunk) * chunk if self.batch_size else n
        tensor = self._take_tensor(n_slots)
        transforms = prepare_batch(images, self.layout.preprocess, tensor)
        tensor[n:] = 0  # a fixed-batch model's padding slots
        pre_ms = (time.perf_counter() - t0) * 1e3
        return PreparedBatch(tensor, n, chunk, transforms, {"pre": pre_ms})

    def infer(self, batch: PreparedBatch) -> list[np.ndarray]:
        """The session's outputs for a :meth:`prepare` d batch (batch dimension first, its
        images only), in session calls of ``batch.chunk`` images; onnxruntime releases the GIL
        meanwhile. The batch's tensor goes back to the pool: call once per batch."""
        t0 = time.perf_counter()
        x = batch.tensor
        try:
            outs = [self._model.run(x[i : i + batch.chunk]) for i in range(0, len(x), batch.chunk)]
        finally:
            with self._lock:
                self._free.append(x.base if x.base is not None else x)
        if len(outs) == 1:
            outs = outs[0]
        else:
            outs = [np.concatenate(o) for o in zip(*outs, strict=True)]
        batch.timing_ms["infer"] = (time.perf_counter() - t0) * 1e3
        return [o[: batch.n] for o in outs]

    def finish(self, batch: PreparedBatch, outs: Sequence[np.ndarray]) -> list[Detections]:
        """Decode :meth:`infer` 's outputs into each image's detections, boxes in its pixels."""
        t0 = time.perf_counter()
        decoded = self.layout.decode_batch(list(outs), self.conf_threshold, self._score_map)
        results = [
            self._postprocess(cands, protos, tf)
            for (cands, protos), tf in zip(decoded, batch.transforms, strict=True)
        ]
        batch.timing_ms["post"] = (time.perf_counter() - t0) * 1e3
        return results

    def reserve(self, tensors: int, batch: int) -> None:
        """Fill the pool with ``tensors`` batch tensors of ``batch`` images (3.7 MB an image at
        640 x 480; smaller ones dropped), so that a staged detector holding that many batches
        at once under load allocates none beyond what it took at start-up."""
        with self._lock:
            self._free = [b for b in self._free if len(b) >= batch]
            while len(self._free) < tensors:
                self._free.append(np.zeros((batch, 3, *self.layout.input_hw), np.float32))

    def _take_tensor(self, n: int) -> np.ndarray:
        """(n, 3, h, w) float32: the first ``n`` slots of a pooled batch tensor (the largest
        free one, grown when too small)."""
        with self._lock:
            biggest = max(range(len(self._free)), key=lambda i: len(self._free[i]), default=None)
            buf = None if biggest is None else self._free.pop(biggest)
        if buf is None or len(buf) < n:
            buf = np.zeros((n, 3, *self.layout.input_hw), np.float32)
        return buf[:n]

    def _postprocess(self, cands, protos, tf: Transform) -> Detections:
        kept = decode.select(cands, self.iou_threshold, self.max_det, nms=self.layout.nms,
                             agnostic=self.agnostic_nms)  # fmt: skip
        return decode.to_detections(kept, tf, self.output_names, protos)
