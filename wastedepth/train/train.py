"""Train WasteDet on simulator frames, on the CPU.

    python -m wastedepth.train --data /work/cache/simdata --epochs 30 --out runs/wastedet \
        --export wastedepth/models/wastedet.onnx

Frames come from a cache folder written by ``python -m wastedepth.train.data`` (``--render N``
renders missing scenes first). Training samples are random crops of scale-jittered frames
(``--crop``), which is three times cheaper than whole frames and the network is fully
convolutional, so it runs on whole 480 x 640 frames afterwards. AdamW, linear warm-up then cosine
decay, weight EMA (the EMA weights are the ones exported). With ``--time-budget-min`` the schedule
follows wall-clock progress instead of epochs, so that a run ends on time on a shared machine (not
bit-reproducible then; the epoch schedule is, for a given seed and thread count).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from wastedepth.simulate.scene import CLASSES  # the model learns the simulator's classes
from wastedepth.train.data import EVAL_SEED0, TRAIN_SEED0, CachedSet, augment, collate, render_cache
from wastedepth.train.export import export_onnx
from wastedepth.train.loss import DetectionLoss
from wastedepth.train.model import WasteDet, decode_xyxy, flatten, make_anchors


class EMA:
    """Exponential moving average of a model's weights, with a warm-up of the decay."""

    def __init__(self, model: torch.nn.Module, decay: float = 0.999, tau: float = 300.0):
        self.model = copy.deepcopy(model).eval()
        self.decay, self.tau, self.updates = decay, tau, 0
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        for k, v in self.model.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


def lr_at(progress: float, base: float, warmup: float = 0.03, final: float = 0.05) -> float:
    """Linear warm-up over the first ``warmup`` of training, then cosine decay to ``final``*base."""
    if progress < warmup:
        return base * (0.1 + 0.9 * progress / warmup)
    p = min(1.0, (progress - warmup) / (1 - warmup))
    return base * (final + (1 - final) * 0.5 * (1 + math.cos(math.pi * p)))


def _training_data(args: argparse.Namespace) -> CachedSet:
    """The cached training frames (rendering ``--render`` scenes first); training seeds only,
    even if someone renders held-out scenes into the same folder."""
    if args.render:
        render_cache(args.data, range(TRAIN_SEED0, TRAIN_SEED0 + args.render))
    data = CachedSet(
        args.data, max_images=args.max_images, seed_range=range(TRAIN_SEED0, EVAL_SEED0)
    )
    if len(data) == 0:
        raise SystemExit(
            f"no frames in {args.data}: render some with python -m wastedepth.train.data"
        )
    return data


def _initial_model(args: argparse.Namespace) -> tuple[WasteDet, int]:
    """A fresh WasteDet, or ``--init``'s EMA weights, and the steps behind them (recorded as a
    total; ``--init-steps`` overrides what the checkpoint says)."""
    model = WasteDet(len(CLASSES), tuple(args.widths), tuple(args.neck))
    steps_before = 0
    if args.init:
        init = torch.load(args.init, map_location="cpu", weights_only=False)
        model.load_state_dict(init["ema"])
        steps_before = int(init.get("total_steps", init.get("steps", 0)))
    if args.init_steps is not None:
        steps_before = args.init_steps
    return model, steps_before


def adamw(model: torch.nn.Module, args) -> torch.optim.Optimizer:
    """AdamW at ``args.lr`` with weight decay ``args.wd`` on the weights only (not on biases and
    norm parameters); ``args`` is this trainer's flags or a ``finetune.FinetuneConfig``."""
    decay, no_decay = [], []
    for p in model.parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": args.wd}, {"params": no_decay, "weight_decay": 0.0}],
        lr=args.lr,
        betas=(0.9, 0.99),
    )


def _step(model, ema, opt, crit, anchors, data, idx, rng, crop) -> tuple[float, dict]:
    """One optimisation step on the frames ``idx`` (augmented with ``rng``): the loss value and
    its parts."""
    points, stride = anchors
    items = [augment(data.images[i], data.boxes[i], data.labels[i], rng, crop) for i in idx]
    x, gb, gl, gv = collate(items)
    cls, raw, _ = flatten(model(x))
    loss, parts = crit(cls, decode_xyxy(raw, points, stride), points, stride, gb, gl, gv)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
    opt.step()
    ema.update(model)
    return float(loss.detach()), parts


def _log(log, rec: dict) -> None:
    """One record to stdout and to ``log.jsonl``."""
    print(json.dumps(rec), flush=True)
    log.write(json.dumps(rec) + "\n")
    log.flush()


def _config(args: argparse.Namespace) -> dict:
    """The run's flags as JSON-able values (tuples as lists, paths as text), for the checkpoint."""
    config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()}
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in config.items()}


def _checkpoint(
    path: Path, model, ema, config: dict, progress: dict, images: int, train_s: float
) -> None:
    """Both weights, the class names, the flags and where training is (``progress``: epoch,
    steps, total_steps) to ``path``, from which ``--init`` continues."""
    torch.save(
        {
            "model": model.state_dict(),
            "ema": ema.model.state_dict(),
            "names": CLASSES,
            "config": config,
            **progress,
            "images": images,
            "train_s": train_s,
        },
        path,
    )


def train(args: argparse.Namespace) -> Path:
    """Run training as configured by ``args``; returns the checkpoint path.

    Epochs of ``steps_per_epoch`` steps (default: one pass over the frames) until ``--epochs``
    or ``--time-budget-min`` is used up, the learning rate following :func:`lr_at` over that
    progress; a checkpoint (``last.pt``) after every epoch, the frames re-read between epochs
    (a cache still being rendered grows), and an ONNX export of the EMA weights at the end.
    """
    if args.init_steps is not None and args.init is None:
        raise SystemExit("--init-steps counts the steps behind --init: give --init too")
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = _training_data(args)
    model, steps_before = _initial_model(args)
    ema = EMA(model)
    opt = adamw(model, args)
    crit = DetectionLoss(w_cls=1.0, w_box=args.w_box)
    crop = tuple(args.crop)
    anchors = make_anchors([(crop[0] // s, crop[1] // s) for s in model.strides], model.strides)
    config = _config(args)
    t0 = time.time()
    budget_s = args.time_budget_min * 60 if args.time_budget_min else None
    steps_per_epoch = (
        max(1, len(data) // args.batch) if not args.steps_per_epoch else args.steps_per_epoch
    )
    total_steps = steps_per_epoch * args.epochs
    step, epoch, done = 0, 0, False
    ckpt_path = out / "last.pt"
    with open(out / "log.jsonl", "a") as log:
        while not done:
            added = data.refresh() if epoch else 0
            order = rng.permutation(len(data))
            ep_loss, ep_t = [], time.time()
            for bi in range(steps_per_epoch):
                progress = (time.time() - t0) / budget_s if budget_s else step / total_steps
                if progress >= 1.0:
                    done = True
                    break
                for g in opt.param_groups:
                    g["lr"] = lr_at(progress, args.lr)
                idx = order[(bi * args.batch + np.arange(args.batch)) % len(order)]
                loss, parts = _step(model, ema, opt, crit, anchors, data, idx, rng, crop)
                step += 1
                ep_loss.append(loss)
                if step % args.log_every == 0:
                    t_s = round(time.time() - t0, 1)
                    lr = opt.param_groups[0]["lr"]
                    _log(log, {"step": step, "epoch": epoch, "t_s": t_s, "lr": lr, "loss": loss,
                               **parts})  # fmt: skip
            epoch += 1
            _log(
                log,
                {
                    "epoch": epoch,
                    "images": len(data),
                    "added": added,
                    "steps": step,
                    "total_steps": steps_before + step,
                    "mean_loss": float(np.mean(ep_loss)) if ep_loss else None,
                    "epoch_s": round(time.time() - ep_t, 1),
                    "t_s": round(time.time() - t0, 1),
                },
            )
            progress = {"epoch": epoch, "steps": step, "total_steps": steps_before + step}
            _checkpoint(ckpt_path, model, ema, config, progress, len(data), time.time() - t0)
            if not budget_s and step >= total_steps:
                done = True
    if args.export:
        ema.model.eval()
        meta = {"train_images": str(len(data)), "train_steps": str(steps_before + step)}
        export_onnx(ema.model, CLASSES, Path(args.export), tuple(args.imgsz), extra_meta=meta)
        print(f"exported {args.export}")
    return ckpt_path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m wastedepth.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--data", type=Path, default=Path("/tmp/wastedepth-simdata"), help="cache folder"
    )
    p.add_argument("--render", type=int, default=0, help="render this many training scenes first")
    p.add_argument("--max-images", type=int, default=None, help="use at most this many frames")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--steps-per-epoch", type=int, default=0, help="0: frames // batch")
    p.add_argument(
        "--time-budget-min",
        type=float,
        default=0.0,
        help="schedule by wall-clock and stop after this many minutes (0: by epochs)",
    )
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--crop", type=int, nargs=2, default=(320, 416), metavar=("H", "W"))
    p.add_argument(
        "--imgsz",
        type=int,
        nargs=2,
        default=(480, 640),
        metavar=("H", "W"),
        help="export input size",
    )
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--wd", type=float, default=5e-4)
    p.add_argument("--w-box", type=float, default=5.0)
    p.add_argument("--widths", type=int, nargs=5, default=(16, 32, 48, 96, 128))
    p.add_argument("--neck", type=int, nargs=3, default=(48, 64, 64))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--init", type=Path, default=None, help="start from this checkpoint's EMA weights"
    )
    p.add_argument(
        "--init-steps",
        type=int,
        default=None,
        help="training steps behind --init, where its checkpoint does not record them all",
    )
    p.add_argument("--out", type=Path, default=Path("runs/wastedet"))
    p.add_argument("--export", type=Path, default=None, help="write the ONNX model here at the end")
    p.add_argument("--log-every", type=int, default=20)
    return p


def main(argv: list[str] | None = None) -> None:
    train(build_parser().parse_args(argv))


if __name__ == "__main__":
    main()
