"""Export a trained WasteDet to ONNX in the Ultralytics YOLOv8 layout, with its metadata.

The graph takes ``images`` float32 (1, 3, H, W) (a fixed batch of 1, as Ultralytics exports by
default), RGB in [0, 1] (the runtime letterboxes with pad 114 and divides by 255, as for any
YOLOv8 export) and gives ``output0`` float32 (1, 4 + C, N): cx, cy, w, h in input pixels, then C
sigmoid class scores (optionally recalibrated, see ``ExportWrapper``). Metadata as Ultralytics
writes it
(``names``, ``imgsz``, ``stride``, ``task``) so the runtime needs nothing else.

    python -m wastedepth.train.export --checkpoint runs/wastedet/last.pt \
        --out wastedepth/models/wastedet.onnx --calibrate 40
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np
import onnx
import torch

from wastedepth.detect.runtime import OnnxModel
from wastedepth.train.data import VAL_SEED0
from wastedepth.train.evaluate import best_threshold, load_frames
from wastedepth.train.model import ExportWrapper, WasteDet

AUTHOR = "wastedepth project"
LICENSE = "Apache-2.0"


def names_string(names: tuple[str, ...]) -> str:
    """The Ultralytics ``names`` metadata string, e.g. "{0: 'plastic', 1: 'carton'}"."""
    return "{" + ", ".join(f"{i}: '{n}'" for i, n in enumerate(names)) + "}"


def export_onnx(
    model: WasteDet,
    names: tuple[str, ...],
    out: Path,
    imgsz: tuple[int, int] = (480, 640),
    description: str = "WasteDet: tiny anchor-free waste detector trained on simulator scenes",
    extra_meta: dict[str, str] | None = None,
    score_power: float = 1.0,
    dynamic_batch: bool = False,
) -> Path:
    """Write ``model`` as an opset-17 ONNX graph at ``out``; check it (onnx.checker, onnxruntime).

    ``dynamic_batch``: the batch axis of ``images`` and ``output0`` is symbolic (``batch``), so
    the fleet detector runs several frames in one session call (metadata ``batch`` = dynamic).

    Returns ``out``. Raises AssertionError if onnxruntime's output differs from torch's.
    """
    model = model.eval()
    wrapper = ExportWrapper(model, imgsz, score_power).eval()
    x = torch.rand(1, 3, *imgsz, generator=torch.Generator().manual_seed(0))
    buf = io.BytesIO()
    torch.onnx.export(
        wrapper,
        (x,),
        buf,
        input_names=["images"],
        output_names=["output0"],
        opset_version=17,
        do_constant_folding=True,
        dynamo=False,
        dynamic_axes={"images": {0: "batch"}, "output0": {0: "batch"}} if dynamic_batch else None,
    )
    proto = onnx.load_from_string(buf.getvalue())
    meta = {
        "names": names_string(names),
        "imgsz": f"[{imgsz[0]}, {imgsz[1]}]",
        "stride": str(max(model.strides)),
        "task": "detect",
        "description": description,
        "license": LICENSE,
        "author": AUTHOR,
        "batch": "dynamic" if dynamic_batch else "1",
        "score_power": f"{score_power:.4f}",
    }
    meta.update(extra_meta or {})
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    proto.producer_name = "wastedepth.train"
    onnx.checker.check_model(proto, full_check=True)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(proto.SerializeToString())
    check_against_torch(wrapper, out, x)
    return out


def check_against_torch(
    wrapper: torch.nn.Module, path: Path, x: torch.Tensor, box_atol: float = 0.05,
    score_atol: float = 2e-3,
) -> float:  # fmt: skip
    """Run ``path`` in onnxruntime (the detector's own runtime, on the CPU) on ``x``, compare
    with ``wrapper(x)`` (YOLOv8 layout: 4 box rows in pixels, then the class scores): boxes
    within ``box_atol`` pixels, scores within ``score_atol``. Both are far below what changes a
    detection, and above float32's drift between the two runtimes' kernels (onnxruntime fuses
    ReLU into its convolutions: 0.0025 px seen). Returns the max diff."""
    got = OnnxModel(path, providers=["CPUExecutionProvider"]).run(x.numpy())[0]
    with torch.no_grad():
        want = wrapper(x).numpy()
    assert got.shape == want.shape, f"onnxruntime output shape {got.shape} != torch {want.shape}"
    box = float(np.abs(got[:, :4] - want[:, :4]).max())
    score = float(np.abs(got[:, 4:] - want[:, 4:]).max()) if got.shape[1] > 4 else 0.0
    assert box <= box_atol, f"onnxruntime boxes differ from torch by {box} px (> {box_atol})"
    assert score <= score_atol, f"onnxruntime scores differ from torch by {score} (> {score_atol})"
    return max(box, score)


def load_checkpoint(path: Path) -> tuple[WasteDet, dict]:
    """A WasteDet and its checkpoint dict (``config``, ``names``, ...) from ``train.py``'s file."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    cfg = ckpt["config"]
    model = WasteDet(len(ckpt["names"]), tuple(cfg["widths"]), tuple(cfg["neck"]))
    model.load_state_dict(ckpt["ema"] if ckpt.get("ema") is not None else ckpt["model"])
    return model.eval(), ckpt


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("wastedepth/models/wastedet.onnx"))
    p.add_argument("--imgsz", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument(
        "--calibrate",
        type=int,
        default=0,
        metavar="N",
        help="choose score_power on N validation scenes (VAL_SEED0 + i) so that the "
        "best F-beta threshold lands on 0.25",
    )
    p.add_argument(
        "--beta",
        type=float,
        default=1.0,
        help="F-beta of the calibration: 1 balances precision and recall, 2 weights recall "
        "twice (a missed object costs a litter-picking robot more than a false alarm)",
    )
    p.add_argument(
        "--val-cache", type=Path, default=None, help="keep rendered validation frames here"
    )
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    model, ckpt = load_checkpoint(a.checkpoint)
    names = tuple(ckpt["names"])
    meta = {
        "train_images": str(ckpt.get("images", "")),
        "train_steps": str(ckpt.get("total_steps", ckpt.get("steps", ""))),
    }
    out = export_onnx(model, names, a.out, tuple(a.imgsz), extra_meta=meta)
    if a.calibrate:
        frames = load_frames(a.calibrate, 0, a.val_cache, seed0=VAL_SEED0)
        t, fb = best_threshold(out, frames, threads=a.threads, beta=a.beta)
        gamma = float(np.log(0.25) / np.log(min(max(t, 1e-3), 0.999)))
        print(
            f"validation ({len(frames)} scenes): best F{a.beta:g} {fb:.4f} at raw score {t:.4f}"
            f" -> score_power {gamma:.4f}"
        )
        meta["score_calibration"] = (
            f"best F{a.beta:g} threshold on {len(frames)} validation scenes moved to 0.25"
        )
        out = export_onnx(model, names, a.out, tuple(a.imgsz), extra_meta=meta, score_power=gamma)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
