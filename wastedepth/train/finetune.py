"""Train a detector on labelled real images (a YOLO data.yaml or a COCO json), optionally mixed
with simulator frames, from a pretrained start; choose the checkpoint on the validation split.

This is what ``wastedepth train`` runs, and the recipe of the bundled model (see its model card):

- **model**: :class:`~wastedepth.train.yolox.WasteDetX` started from YOLOX-Nano's COCO weights
  (``--init`` a YOLOX-Nano ONNX export), or from an exported WasteDetX (the bundled model: its
  convolutions are read back from the ONNX file, so the bundled model is its own checkpoint), or
  from a ``last.pt`` of this trainer;
- **data**: each batch holds ``real_fraction`` real samples (the labelled set's ``train`` split,
  its classes renamed by ``class_map`` into the model's classes; unmapped classes are dropped) and
  the rest simulator frames (a cache of ``python -m wastedepth.train.data``), each augmented as in
  :func:`wastedepth.train.data.augment` at a scale matching how the runtime letterboxes it into
  ``imgsz``, half the real samples as 2 x 2 mosaics (objects at half size: small litter), and
  CLAHE applied at random to simulator frames and withheld from none (the real photos all come
  CLAHE-equalised; see the data set's SOURCE.md), so the model meets both looks;
- **validation**: every ``val_every`` epochs the EMA weights are exported to ONNX and measured
  through the project's own runtime (:class:`wastedepth.detect.Detector`) on the ``val`` split
  with the COCO metric (class-agnostic AP50, :mod:`wastedepth.eval.coco_metrics`);
  ``best.pt`` keeps the best, ``last.pt`` the latest, and ``--resume`` continues a stopped run
  exactly where it was (model, EMA, optimiser, schedule position and random state).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from wastedepth.datasets import LabelledSet
from wastedepth.detect.classmap import ClassMap
from wastedepth.errors import InputError
from wastedepth.train.data import CachedSet, augment, collate
from wastedepth.train.export import export_onnx
from wastedepth.train.loss import DetectionLoss
from wastedepth.train.model import flatten, make_anchors
from wastedepth.train.train import EMA, adamw, lr_at
from wastedepth.train.yolox import WasteDetX, activation_of, from_onnx, set_activation

WASTE_CLASSES = ("plastic", "carton", "glass", "metal")


@dataclass
class FinetuneConfig:
    """Everything a run depends on (saved in its checkpoints)."""

    out: str
    init: str | None = None
    names: tuple[str, ...] = WASTE_CLASSES
    class_map: str | None = None
    sim_cache: str | None = None
    real_fraction: float = 0.5
    imgsz: tuple[int, int] = (384, 512)
    crop: int = 0  # square training crops of this side; 0: the export height
    batch: int = 16
    epochs: int = 30
    steps_per_epoch: int = 0
    time_budget_min: float = 0.0
    lr: float = 1e-3
    wd: float = 5e-4
    mosaic: float = 0.5
    val_every: int = 1
    conf: float = 0.25
    threads: int = 2
    seed: int = 0
    log_every: int = 10
    activation: str | None = None  # None: the start's (silu for YOLOX-Nano's COCO weights)
    extra: dict = field(default_factory=dict)


class RealSamples:
    """A labelled split in memory: RGB images, boxes and labels in the model's classes."""

    def __init__(self, images, dataset_names, model_names, class_map: ClassMap | None):
        target = dict(class_map.pairs) if class_map is not None else {n: n for n in dataset_names}
        lookup = np.array([model_names.index(target[n]) if target.get(n) in model_names else -1
                           for n in dataset_names], np.int64)  # fmt: skip
        self.images, self.boxes, self.labels = [], [], []
        for item in images:
            lab = lookup[item.labels] if len(item.labels) else item.labels
            keep = lab >= 0
            self.images.append(item.read_rgb())
            self.boxes.append(item.boxes[keep])
            self.labels.append(lab[keep])

    def __len__(self) -> int:
        return len(self.images)


def _clahe(img: np.ndarray) -> np.ndarray:
    lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB)
    lab[..., 0] = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(lab[..., 0])
    return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)


def _fit_scale(h: int, w: int, imgsz: tuple[int, int]) -> float:
    """The runtime's letterbox scale of an h x w image into ``imgsz``."""
    return min(imgsz[0] / h, imgsz[1] / w)


def _crop(cfg: FinetuneConfig) -> int:
    return cfg.crop or cfg.imgsz[0]


def real_sample(data: RealSamples, rng, cfg: FinetuneConfig):
    """One augmented real sample (a mosaic of four with probability ``cfg.mosaic``)."""
    c = _crop(cfg)
    if rng.random() >= cfg.mosaic:
        i = int(rng.integers(len(data)))
        s0 = _fit_scale(*data.images[i].shape[:2], cfg.imgsz)
        return augment(data.images[i], data.boxes[i], data.labels[i], rng, (c, c),
                       scale=(0.7 * s0, 1.5 * s0))  # fmt: skip
    half = c // 2
    canvas = np.empty((c, c, 3), np.uint8)
    boxes, labels = [], []
    for k in range(4):
        i = int(rng.integers(len(data)))
        s0 = _fit_scale(*data.images[i].shape[:2], cfg.imgsz)
        im, b, lab = augment(data.images[i], data.boxes[i], data.labels[i], rng, (half, half),
                             scale=(0.4 * s0, 0.9 * s0))  # fmt: skip
        oy, ox = (k // 2) * half, (k % 2) * half
        canvas[oy : oy + half, ox : ox + half] = im
        boxes.append(b + np.array([ox, oy, ox, oy], np.float32))
        labels.append(lab)
    return canvas, np.concatenate(boxes).reshape(-1, 4), np.concatenate(labels)


def sim_sample(sim: CachedSet, rng, cfg: FinetuneConfig):
    i = int(rng.integers(len(sim)))
    s0 = _fit_scale(*sim.images[i].shape[:2], cfg.imgsz)
    img, b, lab = augment(sim.images[i], sim.boxes[i], sim.labels[i], rng, (_crop(cfg),) * 2,
                          scale=(0.75 * s0, 1.4 * s0))  # fmt: skip
    if rng.random() < 0.4:
        img = _clahe(img)
    return img, b, lab


def read_checkpoint(path: str | Path, flag: str) -> dict:
    """A ``.pt`` of this trainer, or an InputError naming ``flag`` and the file."""
    import pickle

    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(ck, dict) or not {"config", "ema", "names"} <= set(ck):
            raise ValueError("not a dict with config, ema and names")
    except (OSError, EOFError, RuntimeError, ValueError, pickle.UnpicklingError) as e:
        raise InputError(f"{flag} {path}: not a checkpoint of wastedepth train ({e})") from None
    return ck


def load_init(init: str | None, names: tuple[str, ...],
              activation: str | None = None) -> tuple[WasteDetX, int]:  # fmt: skip
    """The start: an ONNX file (a YOLOX-Nano COCO export, or an exported WasteDetX such as the
    bundled model) or a ``.pt`` checkpoint of this trainer; the class layers are fresh unless the
    start already has exactly ``names``; its activation replaced by ``activation`` where given
    (the weights kept: the network then learns to run with it). Returns the model and the
    training steps behind it."""
    if init is None:
        model, have, steps = WasteDetX(len(names)), tuple(names), 0
    elif str(init).endswith(".pt"):
        ck = read_checkpoint(init, "--init")
        model = set_activation(WasteDetX(len(ck["names"])), checkpoint_activation(ck))
        model.load_state_dict(ck["ema"])
        have, steps = tuple(ck["names"]), int(ck.get("total_steps", 0))
    else:
        model, have, steps = from_onnx(init)
    if have != tuple(names):
        model.reset_classes(len(names))
    if activation:
        set_activation(model, activation)
    return model, steps


def checkpoint_activation(ck: dict) -> str:
    """The activation a checkpoint's weights were trained with (checkpoints before the
    ``activation`` key: silu)."""
    return ck.get("activation") or "silu"


@torch.no_grad()
def detect_on(model: WasteDetX, cfg: FinetuneConfig, items, purpose: str):
    """``model`` exported (as it will be, class-agnostic NMS) and run through the runtime on
    ``items`` ((LabelledImage, rgb) pairs) down to conf 0.01: their truths and detections."""
    from wastedepth.detect import Detector
    from wastedepth.eval.coco_metrics import ImageDetections, ImageTruth

    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(model.eval(), tuple(cfg.names), Path(tmp) / f"{purpose}.onnx",
                           tuple(cfg.imgsz), description=purpose,
                           extra_meta={"agnostic_nms": "true"})  # fmt: skip
        det = Detector.load(path, conf_threshold=0.01, intra_op_threads=cfg.threads)
        truths, dets = [], []
        for item, img in items:
            d = det.detect(img)
            truths.append(ImageTruth(item.boxes, item.labels, item.width, item.height))
            dets.append(ImageDetections(d.xyxy, d.score, d.class_id))
    return truths, dets


def validate(model: WasteDetX, cfg: FinetuneConfig, val_items, val_names) -> dict:
    """``model`` measured through the runtime on the validation images (class-agnostic)."""
    from wastedepth.eval.coco_metrics import detection_metrics

    truths, dets = detect_on(model, cfg, val_items, "validation")
    return detection_metrics(truths, dets, len(val_names), conf=cfg.conf, agnostic=True)


class Progress:
    """One status line on a terminal (epoch, step, loss, the last validation AP50), a plain
    line per epoch otherwise."""

    def __init__(self, total_epochs: int | None):
        self.total = total_epochs
        self.tty = sys.stderr.isatty()

    def step(self, epoch: int, i: int, n: int, loss: float, ap50: float | None) -> None:
        if not self.tty:
            return
        done = int(20 * (i + 1) / max(1, n))
        ap = "-" if ap50 is None else f"{ap50:.3f}"
        ep = f"{epoch + 1}/{self.total}" if self.total else f"{epoch + 1}"
        sys.stderr.write(f"\repoch {ep} [{'#' * done}{'.' * (20 - done)}] "
                         f"loss {loss:.3f} val AP50 {ap}   ")  # fmt: skip
        sys.stderr.flush()

    def epoch(self, rec: dict) -> None:
        if self.tty:
            sys.stderr.write("\n")
        ap = rec.get("val_AP50")
        sys.stderr.write(f"epoch {rec['epoch']}: loss {rec['mean_loss']:.4f}"
                         + (f", val AP50 {ap:.4f}" if ap is not None else "")
                         + f" ({rec['t_s']:.0f} s)\n")  # fmt: skip


def _resume(path: str, model, ema: EMA, opt, rng) -> tuple[dict, int]:
    """Restore a stopped run into ``model``, ``ema``, ``opt`` and ``rng``; its state and the
    steps behind its start."""
    ck = read_checkpoint(path, "--resume")
    model.load_state_dict(ck["model"])
    ema.model.load_state_dict(ck["ema"])
    ema.updates = ck["ema_updates"]
    opt.load_state_dict(ck["opt"])
    rng.bit_generator.state = ck["rng"]
    torch.set_rng_state(ck["torch_rng"])
    return ck["state"], ck["steps_before"]


def _optimise(model, ema: EMA, opt, crit, anchors, items) -> tuple[float, dict]:
    """One step on the augmented ``items``: the loss and its parts."""
    points, stride = anchors
    x, gb, gl, gv = collate(items)
    cls, raw, _ = flatten(model(x))
    loss, parts = crit(cls, model.decode(raw, points, stride), points, stride, gb, gl, gv)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
    opt.step()
    ema.update(model)
    return float(loss.detach()), parts


def _checkpoint(model, ema: EMA, opt, rng, state: dict, steps_before: int, cfg) -> dict:
    """Everything ``--resume`` needs to go on exactly, and what export and ``--init`` read."""
    return {"model": model.state_dict(), "ema": ema.model.state_dict(),
            "ema_updates": ema.updates, "opt": opt.state_dict(),
            "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "state": state, "steps_before": steps_before,
            "total_steps": steps_before + state["step"], "names": list(cfg.names),
            "config": asdict(cfg), "arch": "wastedetx",
            "activation": activation_of(model)}  # fmt: skip


def _save(out: Path, ck: dict, is_best: bool) -> None:
    torch.save(ck, out / "last.pt.tmp")
    (out / "last.pt.tmp").replace(out / "last.pt")  # never a half-written last.pt
    if is_best:
        torch.save(ck, out / "best.pt")


def finetune(cfg: FinetuneConfig, data: LabelledSet, resume: str | None = None) -> Path:
    """Train as configured; returns the path of ``best.pt`` (or ``last.pt`` without a ``val``)."""
    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cmap = ClassMap.parse(cfg.class_map) if cfg.class_map else None
    real = RealSamples(data.split("train"), data.names, list(cfg.names), cmap)
    sim = CachedSet(Path(cfg.sim_cache)) if cfg.sim_cache else None
    sim = sim if sim is not None and len(sim) else None
    val_items = [(item, item.read_rgb()) for item in data.splits.get("val", ())]
    model, steps_before = load_init(cfg.init, tuple(cfg.names), cfg.activation)
    ema = EMA(model, tau=200.0)
    opt = adamw(model, cfg)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    state = {"epoch": 0, "step": 0, "train_s": 0.0, "best": -1.0, "history": []}
    if resume:
        state, steps_before = _resume(resume, model, ema, opt, rng)
    crit = DetectionLoss(w_cls=1.0, w_box=5.0)
    c = _crop(cfg)
    anchors = make_anchors([(c // s, c // s) for s in model.strides], model.strides)
    n_real = max(1, round(cfg.batch * cfg.real_fraction)) if sim is not None else cfg.batch
    spe = cfg.steps_per_epoch or max(1, math.ceil(len(real) / n_real))
    budget_s = cfg.time_budget_min * 60 if cfg.time_budget_min else None
    total = spe * cfg.epochs
    progress = Progress(None if budget_s else cfg.epochs)
    last_ap = state["history"][-1].get("val_AP50") if state["history"] else None
    t_start = time.time() - state["train_s"]
    done = False
    with open(out / "log.jsonl", "a") as log:
        while not done:
            if sim is not None:
                sim.refresh()  # a cache still being rendered grows
            ep_loss, t_ep = [], time.time()
            for i in range(spe):
                frac = (time.time() - t_start) / budget_s if budget_s else state["step"] / total
                if frac >= 1.0:
                    done = True
                    break
                for g in opt.param_groups:
                    g["lr"] = lr_at(frac, cfg.lr, warmup=0.05)
                items = [real_sample(real, rng, cfg) for _ in range(n_real)]
                if sim is not None:
                    items += [sim_sample(sim, rng, cfg) for _ in range(cfg.batch - n_real)]
                loss, parts = _optimise(model, ema, opt, crit, anchors, items)
                state["step"] += 1
                ep_loss.append(loss)
                progress.step(state["epoch"], i, spe, loss, last_ap)
                if state["step"] % cfg.log_every == 0:
                    t_s = round(time.time() - t_start, 1)
                    lr = opt.param_groups[0]["lr"]
                    row = {"step": state["step"], "lr": lr, "loss": loss, **parts, "t_s": t_s}
                    log.write(json.dumps(row) + "\n")
                    log.flush()
            if not ep_loss:
                break
            state["epoch"] += 1
            state["train_s"] = time.time() - t_start
            rec = {"epoch": state["epoch"], "steps": state["step"],
                   "mean_loss": float(np.mean(ep_loss)), "epoch_s": round(time.time() - t_ep, 1),
                   "t_s": round(state["train_s"], 1)}  # fmt: skip
            is_best = False
            if val_items and (state["epoch"] % cfg.val_every == 0 or done):
                m = validate(ema.model, cfg, val_items, data.names)
                rec.update({f"val_{k}": float(v) for k, v in m.items()})
                last_ap = rec["val_AP50"]
                is_best = rec["val_AP50"] > state["best"]
                state["best"] = max(state["best"], rec["val_AP50"])
            state["history"].append(rec)
            log.write(json.dumps(rec) + "\n")
            log.flush()
            progress.epoch(rec)
            _save(out, _checkpoint(model, ema, opt, rng, state, steps_before, cfg), is_best)
            if not budget_s and state["step"] >= total:
                done = True
    return out / ("best.pt" if (out / "best.pt").exists() else "last.pt")


def choose_score_power(
    model: WasteDetX, cfg: FinetuneConfig, val_items, max_false_per_image: float = 0.4
) -> tuple[float, dict]:
    """The exported ``score ** gamma`` that puts the validation split's best operating point on
    the runtime's default threshold 0.25: the threshold of highest recall with at most
    ``max_false_per_image`` false boxes per image (class-agnostic), else the best F1.

    A monotonic recalibration (no ranking, AP or NMS result changes); returns gamma and the
    chosen raw operating point's numbers."""
    from wastedepth.eval.coco_metrics import operating_point

    truths, dets = detect_on(model, cfg, val_items, "calibration")
    best, best_f1 = None, None
    for t in np.arange(0.05, 0.951, 0.01):
        op = operating_point(truths, dets, float(t))
        f1 = 2 * op["precision"] * op["recall"] / max(1e-9, op["precision"] + op["recall"])
        if op["false_per_image"] <= max_false_per_image and (
            best is None or op["recall"] > best[1]["recall"]
        ):
            best = (float(t), op)
        if best_f1 is None or f1 > best_f1[2]:
            best_f1 = (float(t), op, f1)
    t, op = best if best is not None else best_f1[:2]
    return float(np.log(0.25) / np.log(t)), {"raw_threshold": t, **op}


def export_checkpoint(ckpt_path: str | Path, out: str | Path, val_items=None,
                      description: str | None = None, imgsz: tuple[int, int] | None = None,
                      score_power: float | None = None) -> Path:  # fmt: skip
    """Export a checkpoint's EMA weights to ``out`` (ONNX, YOLOv8 layout, a dynamic batch axis,
    ``names``/``imgsz``/``arch`` metadata) at ``imgsz`` (default: the training's), with the score
    calibration chosen on ``val_items`` where given (or ``score_power`` as given)."""
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    cfg = FinetuneConfig(**{k: (tuple(v) if k in ("names", "imgsz") else v)
                            for k, v in ck["config"].items()})  # fmt: skip
    model = set_activation(WasteDetX(len(ck["names"])), checkpoint_activation(ck))
    model.load_state_dict(ck["ema"])
    meta = {"arch": "wastedetx", "activation": activation_of(model), "agnostic_nms": "true",
            "train_steps": str(ck["total_steps"]),
            "train_epochs": str(ck["state"]["epoch"]),
            "train_init": Path(cfg.init).name if cfg.init else "scratch"}  # fmt: skip
    gamma = 1.0 if score_power is None else float(score_power)
    if val_items and score_power is None:
        gamma, op = choose_score_power(model, cfg, val_items)
        meta["score_calibration"] = (
            f"raw threshold {op['raw_threshold']:.2f} (validation recall {op['recall']:.3f}, "
            f"{op['false_per_image']:.2f} false boxes/image) moved to 0.25"
        )
    desc = description or "WasteDetX: YOLOX-Nano fine-tuned on labelled waste images"
    return export_onnx(model.eval(), tuple(ck["names"]), Path(out), tuple(imgsz or cfg.imgsz),
                       description=desc, extra_meta=meta, score_power=gamma,
                       dynamic_batch=True)  # fmt: skip
