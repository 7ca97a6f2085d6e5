"""``wastedepth fuse``: the paper's depth pipeline once, on files (an image, its depth, a scan).

Reads an RGB image, optionally the aligned camera depth and a LiDAR scan, a calibration in any
supported format and a list of boxes; fuses the depths and prints each box's depth, as a table
or (``--json``) a JSON array with one object per input box, in input order. The boxes are a
JSON list of ``{"xyxy": [x1, y1, x2, y2], "label": "..."}`` (what ``wastedepth detect --json``
prints), given inline, as a file, or ``-`` for stdin.

    wastedepth fuse --image 000003.png --lidar 000003.bin --calib 000003.txt \\
        --boxes '[{"xyxy": [614, 181, 727, 284], "label": "car"}]' --json --overlay out.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from wastedepth.errors import InputError
from wastedepth.estimate import DEFAULT_METHOD, DEFAULT_SHRINK, METHODS
from wastedepth.fusion_options import add_fusion_arguments
from wastedepth.sensors import VLP16, LidarModel

NAME = "fuse"
HELP = "fuse camera depth and LiDAR on files and print the depth of each box"
DESCRIPTION = __doc__
ORDER = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--image", required=True, help="RGB image (PNG/JPEG); gives the image size")
    parser.add_argument(
        "--depth",
        help="camera depth aligned to the image: 16-bit PNG (see --depth-scale) or .npy metres",
    )
    parser.add_argument(
        "--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001: mm)"
    )
    parser.add_argument(
        "--lidar", help="LiDAR scan: KITTI .bin (float32 Nx4), .pcd (ASCII/binary) or .npy (Nx3+)"
    )
    parser.add_argument(
        "--calib",
        required=True,
        help="calibration: project JSON, OpenCV/ROS YAML, KITTI calib txt, RealSense/Open3D JSON",
    )
    parser.add_argument(
        "--boxes",
        default="[]",
        help='JSON list of {"xyxy": [x1, y1, x2, y2], "label": "..."}, a file of it, or - (stdin)',
    )
    parser.add_argument(
        "--method",
        default=DEFAULT_METHOD,
        choices=METHODS + ("center", "mean", "closest"),
        help=f"depth estimator (default {DEFAULT_METHOD})",
    )
    parser.add_argument(
        "--shrink",
        type=float,
        default=DEFAULT_SHRINK,
        help=f"fraction removed from each box side about its centre (default {DEFAULT_SHRINK})",
    )
    parser.add_argument(
        "--lidar-model",
        default="vlp16",
        help="beam elevations for densification: vlp16 (default), auto (from the scan), "
        "a ring count (evenly spread over the scan's elevations) or a comma list of degrees",
    )
    add_fusion_arguments(parser)
    parser.add_argument(
        "--json", action="store_true", help="print a JSON array: one object per input box, in order"
    )
    parser.add_argument(
        "--overlay", metavar="PNG", help="write the image with projected depth and labelled boxes"
    )
    parser.add_argument(
        "--sources", metavar="PNG", help="write the fused depth coloured by sensor (camera / LiDAR)"
    )


BOX_KEYS = ("xyxy", "label", "class", "score", "class_id", "id", "depth_m")
"""The keys a ``--boxes`` entry may have: what ``detect --json`` prints and a recording's
``NNNNNN.boxes.json`` holds; any other key is a typo, refused rather than ignored."""


def _box_entry(item, i: int) -> tuple[list[float], str]:
    """One ``--boxes`` entry (a dict, or a bare [x1, y1, x2, y2]) as (xyxy, label)."""
    want = '{"xyxy": [x1, y1, x2, y2], "label": ...}'
    if isinstance(item, dict):
        unknown = sorted(set(item) - set(BOX_KEYS))
        if unknown:
            raise InputError(
                f"--boxes: entry {i}: unknown key(s) {', '.join(map(repr, unknown))} "
                f"(known: {', '.join(BOX_KEYS)})"
            )
        xyxy = item.get("xyxy")
    else:
        xyxy = item
    try:
        ok = isinstance(xyxy, list | tuple) and len(xyxy) == 4
        xyxy = [float(v) for v in xyxy] if ok else None
    except (TypeError, ValueError):
        xyxy = None
    if xyxy is None:
        raise InputError(f"--boxes: entry {i}: expected {want}, got {item!r}")
    if not all(math.isfinite(v) for v in xyxy):
        raise InputError(f"--boxes: entry {i}: non-finite coordinate in {xyxy}")
    x1, y1, x2, y2 = xyxy
    if x2 < x1 or y2 < y1:
        raise InputError(
            f"--boxes: entry {i}: corners in the wrong order, {xyxy}: expected x1 <= x2 and "
            "y1 <= y2 (pixels: x1, y1 the top-left corner)"
        )
    label = item.get("label", item.get("class", "")) if isinstance(item, dict) else ""
    return xyxy, str(label) if label is not None else ""


def parse_boxes(text: str) -> tuple[list[list[float]], list[str]]:
    """Boxes and labels from the ``--boxes`` JSON; InputError naming the bad entry."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"--boxes: not valid JSON ({e})") from None
    if isinstance(doc, dict) and "boxes" in doc:
        doc = doc["boxes"]
    if not isinstance(doc, list):
        raise InputError(f"--boxes: expected a JSON list of boxes, got {type(doc).__name__}")
    entries = [_box_entry(item, i) for i, item in enumerate(doc)]
    return [b for b, _ in entries], [lab for _, lab in entries]


def _read_boxes_arg(value: str) -> str:
    if value == "-":
        return sys.stdin.read()
    s = value.strip()
    if s.startswith(("[", "{")):
        return s
    p = Path(value)
    if p.is_file():
        return p.read_text(encoding="utf-8")
    raise InputError(f"--boxes: {value!r} is neither JSON nor a readable file")


def lidar_model_from_arg(spec: str, scan):
    """The LidarModel that ``--lidar-model`` names, for ``scan`` (which 'auto' and counts use)."""
    from wastedepth.pipeline import lidar_model_from_scan

    s = spec.strip().lower()
    if s in ("vlp16", "vlp-16"):
        return VLP16
    if s == "auto":
        return lidar_model_from_scan(scan)
    try:
        values = [float(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise InputError(
            "--lidar-model: expected vlp16, auto, a ring count or a comma list of degrees, "
            f"got {spec!r}"
        ) from None
    if len(values) == 1 and values[0].is_integer() and "," not in s:
        n = int(values[0])
        if n < 2:
            raise InputError(f"--lidar-model: a ring count must be >= 2, got {n}")
        inferred = lidar_model_from_scan(scan)
        lo, hi = min(inferred.elevations_deg), max(inferred.elevations_deg)
        return LidarModel(
            name=f"{n}-ring",
            elevations_deg=tuple(np.linspace(lo, hi, n).tolist()),
            azimuth_step_deg=inferred.azimuth_step_deg,
        )
    if len(values) < 2:
        raise InputError(f"--lidar-model: an elevation list needs at least 2 values, got {spec!r}")
    return LidarModel(name="custom", elevations_deg=tuple(values))


def _read_depth(args: argparse.Namespace, w: int, h: int):
    """``(raw uint16 (H, W) or None, metres per unit)`` of ``--depth``, aligned to the image."""
    from wastedepth import io

    if not args.depth:
        return None, args.depth_scale
    depth_raw, scale = io.read_depth(args.depth, args.depth_scale)
    if depth_raw.shape != (h, w):
        raise InputError(
            f"{args.depth}: the depth image is {depth_raw.shape[1]}x{depth_raw.shape[0]} but "
            f"{args.image} is {w}x{h}: the depth must be aligned to the colour image"
        )
    return depth_raw, scale


def _densify_model(args: argparse.Namespace, scan):
    """The LidarModel to densify ``scan`` with (None: no densification).

    A scan without a ring field (KITTI) gets its rings from elevations, so the named model must
    fit the sensor: when the elevations show a quite different beam count, the inferred model
    is used instead, with a note.
    """
    from wastedepth.pipeline import lidar_model_from_scan

    if scan is None or args.densify == 1 or not len(scan):
        return None
    model = lidar_model_from_arg(args.lidar_model, scan)
    if scan.ring is None and args.lidar_model.strip().lower() in ("vlp16", "vlp-16"):
        seen = lidar_model_from_scan(scan)
        if abs(seen.n_rings - model.n_rings) > 0.25 * model.n_rings:
            # The elevation histogram finds the beams to within a few (an HDL-64E scan shows
            # 61-66 peaks): name the sensor size it is nearest to, not the raw count.
            nominal = min((16, 32, 64, 128), key=lambda b: abs(b - seen.n_rings))
            print(
                f"wastedepth fuse: note: {args.lidar} has no ring field and looks like a "
                f"{nominal}-beam scan ({seen.n_rings} elevation peaks), not the "
                f"{model.n_rings} beams of {model.name}; densifying with the beams inferred from "
                "the scan (--lidar-model auto)",
                file=sys.stderr,
            )
            return seen
    return model


def _print_table(args, w: int, h: int, pipe, objs, recs, have_depth: bool, scan, model) -> None:
    """The human-readable answer: what went in, then one row per box."""
    st = pipe.stats
    print(
        f"{args.image} {w}x{h}: camera depth {'yes' if have_depth else 'no'}, "
        f"LiDAR {f'{st.points_in} points' if scan is not None else 'no'}"
        + (f" ({st.nonfinite_points} non-finite dropped)" if st.nonfinite_points else "")
        + (
            f", {st.points_projected} after x{args.densify} densification"
            if scan is not None and model is not None
            else ""
        )
    )
    print(f"method {objs.method}, shrink {objs.shrink:g}")
    print(
        f"{'#':>3}  {'label':<14} {'depth':>9} {'x':>7} {'y':>7} {'n':>6} {'spread':>7} "
        f"{'cam':>5} {'lidar':>5}"
    )
    for i, r in enumerate(recs):
        if r["valid"]:
            x, y, _ = r["xyz_m"]
            print(
                f"{i:>3}  {r['label']:<14} {r['depth_m']:>7.3f} m {x:>7.2f} {y:>7.2f} "
                f"{r['n_points']:>6} "
                f"{r['spread_m']:>7.3f} {r['frac_camera']:>5.2f} {r['frac_lidar']:>5.2f}"
            )
        else:
            print(
                f"{i:>3}  {r['label']:<14} {'-':>9} {'':>7} {'':>7} {r['n_points']:>6}  "
                f"{r['reason']}"
            )


def run(args: argparse.Namespace) -> int:
    # cv2 (under io, viz and the pipeline) loads here: `wastedepth --help` imports every command
    from wastedepth import io
    from wastedepth.calib_io import load_calibration
    from wastedepth.fusion_options import config_from_args
    from wastedepth.pipeline import DepthPipeline
    from wastedepth.viz import draw as viz

    cfg = config_from_args(args)  # a bad flag before any file is read
    boxes, labels = parse_boxes(_read_boxes_arg(args.boxes))  # before any file is read
    rgb = io.read_image_rgb(args.image)
    h, w = rgb.shape[:2]
    calib = load_calibration(
        args.calib, image_size=(w, h), require_extrinsics=args.lidar is not None
    )
    depth_raw, scale = _read_depth(args, w, h)
    scan = io.read_lidar(args.lidar, allow_empty=True) if args.lidar else None
    model = _densify_model(args, scan)
    pipe = DepthPipeline(calib, model, cfg)
    if depth_raw is None and scan is None:
        print(
            "wastedepth fuse: note: neither --depth nor --lidar given: no depth data",
            file=sys.stderr,
        )
    fused = pipe.fuse(depth_raw, scale, scan)
    xyxy = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    objs = pipe.estimate(fused, xyxy, method=args.method, shrink=args.shrink)
    recs = objs.to_dicts(labels)
    for rec, box in zip(recs, boxes, strict=True):
        rec["xyxy"] = box
    if args.json:
        print(json.dumps(recs))
    else:
        _print_table(args, w, h, pipe, objs, recs, depth_raw is not None, scan, model)
    if args.overlay:
        lidar_depth = pipe.last_lidar_depth if scan is not None else None
        img = viz.overlay(rgb, lidar_depth, xyxy, labels, objs, fused=fused)
        io.write_image_rgb(args.overlay, img)
    if args.sources:
        io.write_image_rgb(args.sources, viz.draw_sources(fused))
    return 0
