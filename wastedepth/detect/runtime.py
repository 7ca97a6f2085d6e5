"""ONNX Runtime sessions: provider choice, precision, input/output description, batched runs.

The only module of wastedepth that imports onnxruntime. Execution providers are tried in order
of preference (TensorRT, CUDA, CPU) among those the installed onnxruntime offers; the provider
the session really got is reported, since onnxruntime silently falls back to the CPU when a GPU
provider fails to initialise.
"""

from __future__ import annotations

import importlib.util
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from wastedepth.errors import ModelError

log = logging.getLogger(__name__)

PREFERRED_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
_ORT_DTYPES = {
    "tensor(float)": np.float32,
    "tensor(float16)": np.float16,
    "tensor(uint8)": np.uint8,
}


@dataclass(frozen=True)
class TensorInfo:
    """Name, shape (ints for fixed dims, None for symbolic ones) and element type of a tensor."""

    name: str
    shape: tuple[int | None, ...]
    type: str

    def describe(self) -> str:
        return f"{self.name!r} [{', '.join('?' if d is None else str(d) for d in self.shape)}]"


def _info(arg) -> TensorInfo:
    shape = tuple(d if isinstance(d, int) and d > 0 else None for d in (arg.shape or ()))
    return TensorInfo(arg.name, shape, arg.type)


def available_providers() -> list[str]:
    """Execution providers of the installed onnxruntime that we know how to use, best first."""
    have = ort.get_available_providers()
    return [p for p in PREFERRED_PROVIDERS if p in have]


def choose_providers(requested=None) -> list:
    """Providers to open a session with: ``requested`` (checked) or the preferred available ones."""
    have = ort.get_available_providers()
    if requested is None:
        return available_providers() or ["CPUExecutionProvider"]
    chosen = []
    for p in requested:
        name = p[0] if isinstance(p, tuple) else p
        if name not in have:
            raise ModelError(
                f"execution provider {name!r}: not available; this onnxruntime offers {have}"
            )
        chosen.append(p)
    return chosen


class OnnxModel:
    """An open onnxruntime session over one model file, with what the detector needs to know of it.

    Attributes:
        path: the model file.
        inputs, outputs: :class:`TensorInfo` of the graph's (non-initialiser) inputs and outputs.
        metadata: the model's ``metadata_props`` (custom metadata map), str -> str.
        provider: the execution provider the session runs on (``session.get_providers()[0]``).
        precision: ``"fp32"`` or ``"fp16"``, what the session really computes in.
        precision_note: why fp16 was not used, when it was asked for and is not.

    ``spinning``: let idle intra-op threads spin between operators (onnxruntime's default; a
    little less latency on a dedicated host, whole cores burnt on a shared one).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        providers=None,
        fp16: bool = False,
        intra_op_threads: int | None = None,
        spinning: bool = False,
    ):
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: model file not found")
        data = self.path.read_bytes()
        if not _looks_like_onnx(data):
            raise ModelError(
                f"{self.path}: not an ONNX model (expected a serialised onnx.ModelProto, "
                f"got {len(data)} bytes starting {data[:8]!r})"
            )
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3  # initialisers-as-inputs warnings of old exports are noise
        opts.inter_op_num_threads = 1
        if intra_op_threads:
            opts.intra_op_num_threads = int(intra_op_threads)
        # Idle intra-op threads sleep instead of spinning for the next operator (onnxruntime's
        # default): on a host whose cores the other services share, spinning threads burn them.
        # Measured on 2 loaded cores, bundled model at 640x480, 2 threads: 22.5-23.6 ms CPU an
        # image spinning against 12.9-14.9 not (and no slower in wall time).
        opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
        chosen = choose_providers(providers)
        self.precision, self.precision_note = "fp32", ""
        if fp16:
            data, chosen = self._fp16(data, chosen)
        try:
            self.session = ort.InferenceSession(data, sess_options=opts, providers=chosen)
        except Exception as e:  # onnxruntime raises its own Fail/InvalidGraph/... types
            raise ModelError(f"{self.path}: onnxruntime cannot load the model: {e}") from e
        self.provider = self.session.get_providers()[0]
        self.inputs = tuple(_info(a) for a in self.session.get_inputs())
        self.outputs = tuple(_info(a) for a in self.session.get_outputs())
        self.output_names = [o.name for o in self.outputs]
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        if len(self.inputs) != 1:
            raise ModelError(
                f"{self.path}: expected one image input, got {len(self.inputs)}: "
                + ", ".join(i.describe() for i in self.inputs)
            )
        self.input = self.inputs[0]
        if self.input.type not in _ORT_DTYPES or len(self.input.shape) != 4:
            raise ModelError(
                f"{self.path}: expected an image input [N, 3, H, W] of float, "
                f"got {self.input.describe()} {self.input.type}"
            )
        self.input_dtype = _ORT_DTYPES[self.input.type]
        if self.input_dtype == np.float16:
            self.precision = "fp16"
        log.info(
            "%s: provider %s, %s, input %s",
            self.path.name,
            self.provider,
            self.precision,
            self.input.describe(),
        )

    def _fp16(self, data: bytes, chosen: list) -> tuple[bytes, list]:
        """Ask for fp16 where a provider can do it; never pretend (see ``precision_note``)."""
        names = [p[0] if isinstance(p, tuple) else p for p in chosen]
        if "TensorrtExecutionProvider" in names:
            i = names.index("TensorrtExecutionProvider")
            chosen = list(chosen)
            chosen[i] = ("TensorrtExecutionProvider", {"trt_fp16_enable": True})
            self.precision = "fp16"
            return data, chosen
        if "CUDAExecutionProvider" in names:
            if importlib.util.find_spec("onnxconverter_common") is None:
                self.precision_note = (
                    "fp16 on CUDA needs onnxconverter-common (not installed): running fp32"
                )
                log.warning("%s: %s", self.path.name, self.precision_note)
                return data, chosen
            import onnx
            from onnxconverter_common import float16

            model16 = float16.convert_float_to_float16(
                onnx.load_from_string(data), keep_io_types=True
            )
            self.precision = "fp16"
            return model16.SerializeToString(), chosen
        self.precision_note = f"fp16 needs a GPU provider; available: {names}: running fp32"
        log.warning("%s: %s", self.path.name, self.precision_note)
        return data, chosen

    @property
    def batch_size(self) -> int | None:
        """The fixed batch size of the input, or None when it is dynamic."""
        return self.input.shape[0]

    def run(self, batch: np.ndarray, release_memory: bool = False) -> list[np.ndarray]:
        """Run on an (N, 3, H, W) float32 batch; returns the outputs in graph order. With
        ``release_memory``, the CPU arena gives back, once the run ends, the memory of the run's
        tensors (the activations: 27 MB for the bundled model at 384x512) beyond its first
        chunk; the next run takes it again (no slower, measured: 14 against 15 ms)."""
        if batch.dtype != self.input_dtype:
            batch = batch.astype(self.input_dtype)
        options = None
        if release_memory:
            options = ort.RunOptions()
            options.add_run_config_entry("memory.enable_memory_arena_shrinkage", "cpu:0")
        try:
            return self.session.run(self.output_names, {self.input.name: batch}, options)
        except Exception as e:  # onnxruntime's InvalidArgument etc. for a wrong input shape
            raise ModelError(f"{self.path}: inference failed on input {batch.shape}: {e}") from e


def _looks_like_onnx(data: bytes) -> bool:
    """Cheap check that ``data`` is a protobuf ModelProto: starts with field 1 (ir_version, varint)
    or another ModelProto field tag. Rejects text, images and archives with a clear message.
    """
    if len(data) < 16:
        return False
    # ModelProto field tags: ir_version=1 (0x08), opset_import=8 (0x42), producer_name=2 (0x12),
    # producer_version=3 (0x1a), domain=4 (0x22), model_version=5 (0x28), doc_string=6 (0x32),
    # graph=7 (0x3a), metadata_props=14 (0x72).
    return data[0] in (0x08, 0x12, 0x1A, 0x22, 0x28, 0x32, 0x3A, 0x42, 0x72)
