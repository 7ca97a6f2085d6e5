"""``wastedepth train``: fine-tune the bundled detector (or another start) on your own labelled
frames, and export the result as an ONNX model the runtime loads with its class names."""

from __future__ import annotations

import argparse
from pathlib import Path

from wastedepth.errors import ConfigError, InputError

NAME = "train"
HELP = "fine-tune the detector on labelled images (a YOLO data.yaml or a COCO json)"
DESCRIPTION = (
    "Fine-tunes a detector on labelled frames in the Ultralytics / YOLO layout (a data.yaml with "
    "names and train/val/test folders of images, YOLO .txt labels beside them in labels/) or a "
    "COCO json; starts from the bundled model unless --init names another (a YOLOX-Nano ONNX "
    "export, an exported WasteDetX, or a last.pt of an earlier run), keeps the checkpoint of "
    "best validation AP50 (the val split, measured through the runtime with pycocotools), "
    "resumes with --resume, and exports an ONNX model with its class names. Needs the train "
    "extra (pip install 'wastedepth[train]'); a CPU is enough for a few hundred images."
)
ORDER = 36


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="DATA.yaml|COCO.json", help="labelled images")
    p.add_argument(
        "--init", metavar="MODEL.onnx|last.pt", help="the start (default: the bundled model)"
    )
    p.add_argument(
        "--resume",
        metavar="RUN/last.pt",
        help="continue a stopped run exactly, with its own settings (--epochs, "
        "--time-budget-min and --threads may extend it)",
    )
    p.add_argument(
        "--class-map",
        metavar="DATA=MODEL,...",
        help="rename the data set's classes into the model's (bottle=plastic,...);"
        " unnamed classes are not trained on (default: the data set's names)",
    )
    p.add_argument(
        "--names",
        metavar="A,B,...",
        help="the model's classes (default: the --class-map targets if they are all "
        "the start's classes, else the targets in order; without a map the data "
        "set's names)",
    )
    p.add_argument(
        "--sim-cache",
        metavar="DIR",
        help="mix in simulator frames of this cache (python -m wastedepth.train.data)",
    )
    p.add_argument(
        "--real-fraction",
        type=float,
        default=0.5,
        help="share of each batch from --data when --sim-cache is given (0.5)",
    )
    p.add_argument("--epochs", type=int, default=30, help="passes over --data's train (30)")
    p.add_argument(
        "--time-budget-min",
        type=float,
        default=0.0,
        metavar="M",
        help="schedule by wall-clock and stop after M minutes instead of --epochs",
    )
    p.add_argument("--batch", type=int, default=16)
    p.add_argument(
        "--imgsz",
        type=int,
        nargs=2,
        default=(384, 512),
        metavar=("H", "W"),
        help="the exported model's input, multiples of 32 (384 512)",
    )
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--activation",
        choices=("silu", "relu"),
        default=None,
        help="train with this activation instead of the start's (relu: faster to run on a "
        "CPU, onnxruntime fuses it into the convolutions; the start's weights are re-learnt)",
    )
    p.add_argument("--val-every", type=int, default=1, metavar="N", help="epochs between checks")
    p.add_argument("--threads", type=int, default=2, help="torch threads (2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="checkpoints, log.jsonl and the exported model (runs/train; with --resume, the "
        "resumed run's folder)",
    )
    p.add_argument(
        "--export", metavar="MODEL.onnx", help="the exported model (default: OUT/model.onnx)"
    )


def _check(a: argparse.Namespace) -> None:
    """Flags checked before anything loads: one line naming the flag."""
    if a.epochs < 1:
        raise ConfigError(f"--epochs must be at least 1, got {a.epochs}")
    if a.time_budget_min < 0:
        raise ConfigError(f"--time-budget-min must be >= 0, got {a.time_budget_min}")
    if a.batch < 1:
        raise ConfigError(f"--batch must be at least 1, got {a.batch}")
    if not 0.0 < a.real_fraction <= 1.0:
        raise ConfigError(f"--real-fraction must be in (0, 1], got {a.real_fraction}")
    if any(v < 32 or v % 32 for v in a.imgsz):
        raise ConfigError(f"--imgsz: expected multiples of 32, got {a.imgsz[0]} {a.imgsz[1]}")
    if not a.lr > 0:
        raise ConfigError(f"--lr must be > 0, got {a.lr}")
    if a.val_every < 1 or a.threads < 1:
        raise ConfigError("--val-every and --threads must be at least 1")
    for flag, path in (("--init", a.init), ("--resume", a.resume)):
        if path and not Path(path).is_file():
            raise InputError(f"{flag}: no such file: {path}")
    if a.sim_cache and not Path(a.sim_cache).is_dir():
        raise InputError(f"--sim-cache: no such folder: {a.sim_cache}")


def model_names(a, data_names, init_names) -> tuple[tuple[str, ...], str | None]:
    """The model's classes and the class map text, checked against the data set's names."""
    from wastedepth.detect.classmap import ClassMap

    cmap = ClassMap.parse(a.class_map) if a.class_map else None
    if cmap is not None:
        unknown = [s for s, _ in cmap.pairs if s not in data_names]
        if unknown:
            raise ConfigError(
                f"--class-map: the data set has no class "
                f"{', '.join(map(repr, unknown))} (its classes: "
                f"{', '.join(data_names)})"
            )
    if a.names:
        names = tuple(n.strip() for n in a.names.split(",") if n.strip())
    elif cmap is not None:
        names = init_names if init_names and set(cmap.names) <= set(init_names) else cmap.names
    else:
        names = tuple(data_names)
    if cmap is not None and not set(cmap.names) <= set(names):
        missing = sorted(set(cmap.names) - set(names))
        raise ConfigError(
            f"--class-map: target {', '.join(map(repr, missing))} is not one of "
            f"the model's classes ({', '.join(names)})"
        )
    if len(set(names)) != len(names) or not names:
        raise ConfigError(f"--names: expected distinct class names, got {','.join(names)}")
    return names, a.class_map


def resumed_config(a: argparse.Namespace):
    """A stopped run's own settings (classes, class map, data mix, sizes, learning rate: what
    its weights and optimiser state were made with), extended by this call's --epochs,
    --time-budget-min and --threads, and written to --out."""
    import dataclasses

    from wastedepth.train.finetune import FinetuneConfig, read_checkpoint

    saved = dict(read_checkpoint(a.resume, "--resume")["config"])
    known = {f.name for f in dataclasses.fields(FinetuneConfig)}
    cfg = FinetuneConfig(**{k: v for k, v in saved.items() if k in known})
    return dataclasses.replace(
        cfg, names=tuple(cfg.names), imgsz=tuple(cfg.imgsz), out=a.out, epochs=a.epochs,
        time_budget_min=a.time_budget_min, threads=a.threads,
    )  # fmt: skip


def run(a: argparse.Namespace) -> int:
    _check(a)
    if a.out is None:
        a.out = str(Path(a.resume).parent) if a.resume else "runs/train"
    from wastedepth.datasets import load_labelled

    data = load_labelled(a.data)  # a broken data set is reported before torch is looked for
    if not data.splits.get("train"):
        raise InputError(f"{a.data}: no train images")
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ConfigError(
            "wastedepth train needs the train extra: pip install 'wastedepth[train]'"
        ) from None
    from wastedepth.detect import Detector
    from wastedepth.detect.detector import default_model_path
    from wastedepth.train.finetune import FinetuneConfig, export_checkpoint, finetune

    if a.resume:
        cfg = resumed_config(a)
        names = cfg.names
    else:
        init = a.init or str(default_model_path())
        init_names = Detector.load(init).names if init.endswith(".onnx") else None
        if a.class_map is None:
            a.class_map = data.class_map  # the data set's own, where its data.yaml has one
        names, cmap = model_names(a, data.names, init_names)
        cfg = FinetuneConfig(
            out=a.out,
            init=init,
            names=names,
            class_map=cmap,
            sim_cache=a.sim_cache,
            real_fraction=a.real_fraction,
            imgsz=tuple(a.imgsz),
            batch=a.batch,
            epochs=a.epochs,
            time_budget_min=a.time_budget_min,
            lr=a.lr,
            val_every=a.val_every,
            threads=a.threads,
            seed=a.seed,
            activation=a.activation,
        )
    init = cfg.init
    print(
        f"training {', '.join(names)} on {len(data.splits['train'])} images of {a.data}"
        f" (val: {len(data.splits.get('val', ()))}), from {init}, into {a.out}"
    )
    ckpt = finetune(cfg, data, resume=a.resume)
    val = [(i, i.read_rgb()) for i in data.splits.get("val", ())]
    out = export_checkpoint(ckpt, a.export or Path(a.out) / "model.onnx", val)
    print(f"exported {out} ({out.stat().st_size / 1e6:.1f} MB) from {ckpt}")
    return 0
