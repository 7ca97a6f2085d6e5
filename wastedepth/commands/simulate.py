"""``wastedepth simulate``: render a scenario's frames into a folder that ``wastedepth fuse`` reads
(layout in ``docs/recorded_folder.md``)."""

from __future__ import annotations

import argparse
import json
import time

from wastedepth.errors import InputError

NAME = "simulate"
HELP = "render a simulated scenario (RGB, depth, LiDAR, calibration, ground truth) to a folder"
DESCRIPTION = (
    "Renders a shipped scenario (paper_exp1, paper_exp2, paper_exp3, park, street), a scenario "
    "file (.toml or .json) or a random scene, and writes its frames to --out: NNNNNN.rgb.png, "
    "NNNNNN.depth.png (16-bit, mm), NNNNNN.lidar.pcd, NNNNNN.truth.json, NNNNNN.mask.png, "
    "NNNNNN.boxes.json (the --boxes of wastedepth fuse), calibration.json, scene.json and "
    "frames.jsonl. See docs/recorded_folder.md."
)
ORDER = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|PATH",
        help="shipped scenario name or .toml/.json file (default: paper_exp1)",
    )
    src.add_argument("--random", type=int, metavar="SEED", help="a random scene from this seed")
    src.add_argument(
        "--random-sequence",
        type=int,
        metavar="N",
        help="N frames, each from a different random scene (seeds --seed .. --seed + N - 1), "
        "so that objects, classes and depths change every frame",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="with --random-sequence: the first seed (default 0)"
    )
    parser.add_argument(
        "--objects", type=int, metavar="N", help="with --random: number of objects (1-12)"
    )
    parser.add_argument(
        "--frames", type=int, default=1, metavar="N", help="frames to write (default 1)"
    )
    parser.add_argument(
        "--start", type=int, default=0, metavar="I", help="first frame index (default 0)"
    )
    parser.add_argument("--out", required=True, metavar="FOLDER", help="output folder (created)")


def run(args: argparse.Namespace) -> int:
    # the simulator (and cv2 under it) loads here: `wastedepth --help` imports every command
    from wastedepth.simulate import SimRig, Simulator, load_scenario, random_scene, write_recording

    if args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.random_sequence is not None:
        return _run_sequence(args)
    if args.random is not None:
        scene = random_scene(args.random, n_objects=args.objects)
    else:
        if args.objects is not None:
            raise InputError("--objects only applies with --random")
        scene = load_scenario(args.scenario or "paper_exp1")
    t0 = time.perf_counter()
    sim = Simulator(scene, SimRig.default())
    t1 = time.perf_counter()
    folder = write_recording(args.out, sim, args.frames, start=args.start)
    t2 = time.perf_counter()
    print(
        f"{scene.name}: {len(scene.objects)} objects, {len(sim.truth)} visible; rendered in "
        f"{t1 - t0:.2f} s, wrote {args.frames} frame(s) to {folder} in {t2 - t1:.2f} s"
    )
    for t in sim.truth:
        x1, y1, x2, y2 = (int(v) for v in t.xyxy)
        print(
            f"  #{t.id:<2d} {t.class_name:8s} depth {t.depth_m:6.3f} m"
            f"  box [{x1}, {y1}, {x2}, {y2}]"
            f"  visible {t.visible_fraction:4.0%}"
        )
    return 0


def _run_sequence(args: argparse.Namespace) -> int:
    from wastedepth.simulate import read_recording, write_random_sequence

    if args.random_sequence < 1:
        raise InputError(f"--random-sequence must be at least 1, got {args.random_sequence}")
    t0 = time.perf_counter()
    folder = write_random_sequence(
        args.out, args.random_sequence, seed=args.seed, n_objects=args.objects
    )
    rec = read_recording(folder)
    print(
        f"random sequence: {len(rec)} frames (seeds {args.seed}..{args.seed + len(rec) - 1}) "
        f"written to {folder} in {time.perf_counter() - t0:.2f} s"
    )
    for e in rec.entries:
        doc = json.loads((folder / e["truth"]).read_text())
        objs = ", ".join(f"{o['class']} {o['depth_m']:.2f} m" for o in doc["objects"])
        print(f"  frame {e['index']}: {len(doc['objects'])} objects: {objs}")
    return 0
