"""``wastedepth eval``: the paper's experiments in simulation, depth accuracy on real data, and
the detector's COCO metrics on real labelled images.

Writes a results folder (CSV/JSON tables, PNG plots) and prints a summary table; with
``--report`` also writes the results page (Markdown) and copies its pictures next to it.
``--part detector --data DATA.yaml`` measures a detector (``--model``, default the bundled one)
on a user's own labelled images (YOLO data.yaml or COCO json): ``detector.json``, the
precision-recall plot and an overlay contact sheet in the results folder.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from wastedepth.errors import WastedepthError

NAME = "eval"
HELP = (
    "evaluate depth accuracy (the paper's experiments in simulation, KITTI, the litter frame, "
    "the real RGB-D frames) and the detector on labelled images (--part detector)"
)
ORDER = 60
SUITES = {
    "all": ("paper", "kitti", "litter", "rgbd", "detector"),
    "paper": ("paper",),
    "kitti": ("kitti",),
    "litter": ("litter",),
    "rgbd": ("rgbd",),
    "detector": ("detector",),
    "real": ("kitti", "litter", "rgbd", "detector"),
}
SPLITS = ("train", "val", "valid", "test")


def _default_data() -> Path:
    env = os.environ.get("WASTEDEPTH_SHARED_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The run's flags, then the detector part's in their own group."""
    _add_run_arguments(parser)
    _add_detector_arguments(parser.add_argument_group("detector part (--part detector)"))


def _add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Which parts, on which data, into which folder, with which detector, and the page."""
    parser.add_argument(
        "--part",
        "--suite",
        dest="suite",
        choices=sorted(SUITES),
        default="all",
        help="which parts to run (default: all)",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("results"), help="results folder (default: results/)"
    )
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        help="shared data folder with kitti_object_samples/ and vlp16_camera_epvelasco/ "
        "(default: $WASTEDEPTH_SHARED_DATA or ../shared/data beside the checkout); with "
        "--part detector: the labelled images, a data.yaml (YOLO layout) or a COCO .json "
        "(default: the litter photos of the shared data folder)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a tiny subset of every part (smoke test; minutes -> seconds)",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        help="detector ONNX for the simulated experiments (default: the bundled wastedet.onnx)",
    )
    parser.add_argument(
        "--no-detector",
        action="store_true",
        help="ground-truth boxes only (skip the bundled detector)",
    )
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="PAGE.md",
        help="also write the results page here, its pictures in an img/ folder beside it",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")


def _add_detector_arguments(det: argparse._ArgumentGroup) -> None:
    """The detector part's splits, operating point and class maps."""
    det.add_argument(
        "--split",
        default="test,val",
        help="the splits measured together, comma-separated (default: test,val)",
    )
    det.add_argument(
        "--conf",
        type=float,
        default=0.25,
        help="operating confidence of recall, precision and false boxes per image (default "
        "0.25); the AP uses every detection down to 0.001",
    )
    det.add_argument(
        "--class-map",
        default=None,
        metavar="DATA_CLASS=MODEL_CLASS,...",
        help="the data set's classes renamed into the model's, for the per-class numbers "
        "(default for the litter photos: the map of wastedepth.eval.detector; else the classes "
        "both name; class-agnostic numbers need none)",
    )
    det.add_argument(
        "--names", default=None, help="the model's class names, where its file has none"
    )
    det.add_argument(
        "--model-class-map",
        default=None,
        metavar="MODEL_CLASS=CLASS,...",
        help="the detector's own class map, as `wastedepth detect --class-map` (a COCO model's "
        "classes renamed into waste classes, acting on the scores)",
    )
    det.add_argument(
        "--combine",
        choices=("max", "sum"),
        default="max",
        help="how --model-class-map combines the scores of classes mapped together (default max)",
    )


def detector_config(args: argparse.Namespace, shared: Path, data: Path | None):
    """The detector part's :class:`~wastedepth.eval.detector.DetectorEvalConfig` from the flags,
    each checked before any work (InputError / ConfigError naming the flag): on ``data``, else
    the litter photos of the ``shared`` folder (None when they are not there and the part runs
    with others: it is skipped with a note)."""
    from wastedepth.detect.classmap import ClassMap
    from wastedepth.detect.detector import resolve_model_path
    from wastedepth.errors import InputError
    from wastedepth.eval import detector as deteval

    if not 0.0 < args.conf <= 1.0:
        raise InputError(f"--conf: expected a confidence in (0, 1], got {args.conf:g}")
    splits = tuple(s.strip() for s in args.split.split(",") if s.strip())
    bad = [s for s in splits if s not in SPLITS]
    if not splits or bad:
        raise InputError(f"--split: expected splits of {', '.join(SPLITS)}, got {args.split!r}")
    for flag, text in (
        ("--class-map", args.class_map),
        ("--model-class-map", args.model_class_map),
    ):
        if text is not None:
            try:
                ClassMap.parse(text)
            except WastedepthError as e:
                raise type(e)(str(e).replace("--class-map", flag)) from None
    if args.model is not None:
        resolve_model_path(args.model)
    if data is None:
        if not (shared / deteval.LITTER_FOLDER).is_dir():
            if args.suite != "detector":
                return None
            raise InputError(
                f"--data: no data.yaml given and {shared / deteval.LITTER_FOLDER} is not there"
            )
        data = deteval.litter_data_yaml(shared, args.out)
    elif not data.exists():
        raise InputError(f"--data: {data}: no such file")
    class_map = args.class_map  # None: the data set's own (its data.yaml's class_map)
    return deteval.DetectorEvalConfig(
        data=data,
        model=args.model,
        splits=splits,
        conf=args.conf,
        class_map=class_map,
        names=args.names,
        model_class_map=args.model_class_map,
        combine=args.combine,
        limit=deteval.QUICK_IMAGES if args.quick else None,
        class_map_default=args.class_map is None,
    )


def run(args: argparse.Namespace) -> int:
    # the evaluation (and matplotlib, cv2) loads here: `wastedepth --help` imports every command
    from wastedepth.eval.report import print_summary, write_report
    from wastedepth.eval.suite import EvalConfig
    from wastedepth.eval.suite import run as run_suite

    detector_only = args.suite == "detector"
    shared = _default_data() if detector_only else (args.data or _default_data())
    detector = None
    if "detector" in SUITES[args.suite]:
        detector = detector_config(args, shared, args.data if detector_only else None)
    cfg = EvalConfig(
        out=args.out,
        data=shared,
        parts=SUITES[args.suite],
        quick=args.quick,
        progress=not args.no_progress,
        use_detector=not args.no_detector,
        model=args.model,
        detector=detector,
    )
    res = run_suite(cfg)
    print_summary(res)
    if args.report is not None:
        page = write_report(res, args.report)
        print(f"results page: {page}")
    print(f"results folder: {cfg.out}")
    return 0
