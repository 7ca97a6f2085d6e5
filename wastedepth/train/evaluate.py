"""Measure an ONNX detector on held-out simulator scenes, through the project's runtime.

    python -m wastedepth.train.evaluate --model wastedepth/models/wastedet.onnx --n 300 \
        --json runs/eval.json

Scenes ``EVAL_SEED0 + seed + i`` (never used for training). The model runs through
``wastedepth.detect.Detector`` exactly as the services run it (letterbox, decode, class-aware NMS);
only numpy, OpenCV and onnxruntime are needed, never torch.

Metrics (all at IoU 0.5, a detection must have the object's class):

- AP per class: COCO-style 101-point interpolated precision-recall area, from detections down to
  score 0.001. Ground-truth objects whose visible box is under ``--min-px`` (12) pixels tall are
  "ignore" regions, as COCO treats crowds: a detection on one is neither a true nor a false
  positive, and missing one costs nothing. ``mAP50_all`` repeats the measurement with every
  visible object counted.
- At the operating threshold (``--conf``, the runtime's default 0.25): precision, and recall of
  objects at least ``--min-px`` tall, overall, per height bin and per depth bin.
- The same precision and recall at the thresholds of ``SWEEP``, to choose an operating point.
- Speed: median / p90 milliseconds per frame of ``Detector.detect`` (pre + inference + post).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from wastedepth.boxes import box_iou, greedy_match
from wastedepth.detect import Detector
from wastedepth.simulate import SimRig, Simulator, random_scene
from wastedepth.train.data import EVAL_SEED0

HEIGHT_BINS = ((12, 24), (24, 48), (48, 96), (96, 10_000))
DEPTH_BINS = ((0.3, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.5), (4.5, 6.0))
SWEEP = (0.05, 0.10, 0.15, 0.20, 0.25, 0.30, 0.40, 0.50)


def match(det_xyxy, det_score, gt_xyxy, gt_ignore, iou_thr: float = 0.5):
    """Greedy COCO matching of one image and class, detections in descending score.

    Returns: det_state (N,) int (1 = true positive, 0 = false positive, -1 = on an ignored object),
    gt_hit (M,) bool.
    """
    state = np.zeros(len(det_score), np.int8)
    hit = np.zeros(len(gt_xyxy), bool)
    if len(gt_xyxy) == 0:
        return state, hit
    ious = box_iou(det_xyxy, gt_xyxy)
    gt_of = greedy_match(ious, iou_thr, score=det_score, available=~gt_ignore)
    state[gt_of >= 0] = 1
    hit[gt_of[gt_of >= 0]] = True
    on_ignored = (ious[:, gt_ignore] >= iou_thr).any(axis=1)
    state[(gt_of < 0) & on_ignored] = -1
    return state, hit


def average_precision(scores: np.ndarray, tp: np.ndarray, n_gt: int) -> float:
    """COCO 101-point interpolated AP from scores, true-positive flags and the object count."""
    if n_gt == 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    o = np.argsort(-scores, kind="stable")
    tps = np.cumsum(tp[o])
    fps = np.cumsum(~tp[o])
    rec = tps / n_gt
    prec = tps / np.maximum(tps + fps, 1e-9)
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    idx = np.searchsorted(rec, np.linspace(0, 1, 101), side="left")
    return float(np.mean([prec[i] if i < len(prec) else 0.0 for i in idx]))


def load_frames(n: int, seed: int, cache: Path | None, seed0: int = EVAL_SEED0):
    """(rgb, boxes, labels, depth_m) of scenes ``seed0 + seed + i``, rendered or from ``cache``."""
    frames = []
    for i in range(n):
        s = seed0 + seed + i
        f = cache / f"{s}.npz" if cache else None
        if f is not None and f.exists():
            z = np.load(f)
            frames.append(
                (
                    cv2.imdecode(z["png"], cv2.IMREAD_COLOR)[..., ::-1].copy(),
                    z["boxes"],
                    z["labels"],
                    z["depth"],
                )
            )
            continue
        fr = Simulator(random_scene(s), SimRig.default()).frame(0)
        objs = [t for t in fr.truth if t.xyxy is not None and t.visible_fraction > 0]
        boxes = np.array([t.xyxy for t in objs], np.float32).reshape(-1, 4)
        labels = np.array([t.class_id for t in objs], np.int64)
        depth = np.array([np.nan if t.depth_m is None else t.depth_m for t in objs], np.float32)
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            ok, png = cv2.imencode(".png", fr.rgb[..., ::-1])
            np.savez(f, png=png, boxes=boxes, labels=labels, depth=depth)
        frames.append((fr.rgb, boxes, labels, depth))
    return frames


class _Tally:
    """What :func:`evaluate` counts over the frames, one frame at a time (:meth:`add`)."""

    def __init__(self, n_classes: int, conf: float, min_px: float) -> None:
        self.conf, self.min_px = conf, min_px
        self.per_class = [
            {"scores": [], "tp": [], "n_gt": 0, "scores_all": [], "tp_all": [], "n_all": 0}
            for _ in range(n_classes)
        ]
        self.n_det_op = self.n_tp_op = 0
        # per threshold of SWEEP: detections, true positives, hits
        self.sweep = np.zeros((len(SWEEP), 3), np.int64)
        self.rec_rows: list[tuple[float, float, bool]] = []  # (height, depth, hit at conf)

    def add(self, d, boxes: np.ndarray, labels: np.ndarray, depth: np.ndarray) -> None:
        """One frame's detections ``d`` against its objects, class by class."""
        h = boxes[:, 3] - boxes[:, 1]
        ignore = h < self.min_px
        for c, pc in enumerate(self.per_class):
            dm, gm = d.class_id == c, labels == c
            self._add_ap(pc, d, dm, boxes[gm], ignore[gm])
            # operating point
            op = dm & (d.score >= self.conf)
            state, hit = match(d.xyxy[op], d.score[op], boxes[gm], ignore[gm])
            self.n_det_op += int((state >= 0).sum())
            self.n_tp_op += int((state == 1).sum())
            for hh, dd, ht, ig in zip(h[gm], depth[gm], hit, ignore[gm], strict=True):
                if not ig:
                    self.rec_rows.append((float(hh), float(dd), bool(ht)))
            for k, t in enumerate(SWEEP):
                op = dm & (d.score >= t)
                state, hit = match(d.xyxy[op], d.score[op], boxes[gm], ignore[gm])
                self.sweep[k] += (
                    (state >= 0).sum(),
                    (state == 1).sum(),
                    (hit & ~ignore[gm]).sum(),
                )

    @staticmethod
    def _add_ap(pc: dict, d, dm: np.ndarray, gt: np.ndarray, ignore: np.ndarray) -> None:
        """The AP's scored matches of one class, with small objects ignored and with all."""
        for all_mode in (False, True):
            ign = np.zeros(len(gt), bool) if all_mode else ignore
            state, _ = match(d.xyxy[dm], d.score[dm], gt, ign)
            keep = state >= 0
            key = "_all" if all_mode else ""
            pc["scores" + key].extend(d.score[dm][keep].tolist())
            pc["tp" + key].extend((state[keep] == 1).tolist())
            pc["n_gt" if not all_mode else "n_all"] += int((~ign).sum())

    def ap(self, names, suffix: str = "") -> dict:
        """AP50 per class name (None: no object of the class)."""
        out = {}
        for pc, name in zip(self.per_class, names, strict=True):
            v = average_precision(
                np.array(pc["scores" + suffix]),
                np.array(pc["tp" + suffix], bool),
                pc["n_gt" if not suffix else "n_all"],
            )
            out[name] = None if np.isnan(v) else v
        return out


def evaluate(
    model: Path, frames, conf: float = 0.25, min_px: float = 12.0, threads: int = 2
) -> dict:
    """All metrics of ``model`` on ``frames`` (see the module docstring), as a JSON-able dict."""
    det = Detector.load(
        model, conf_threshold=0.001, iou_threshold=0.6, max_det=100, intra_op_threads=threads
    )
    names = det.names
    det.warmup(3)
    tally = _Tally(len(names), conf, min_px)
    times = []
    for rgb, boxes, labels, depth in frames:
        t = time.perf_counter()
        d = det.detect(rgb)
        times.append((time.perf_counter() - t) * 1e3)
        tally.add(d, boxes, labels, depth)
    ap, ap_all = tally.ap(names), tally.ap(names, "_all")
    rows = np.array(tally.rec_rows, np.float64).reshape(-1, 3)
    valid = [v for v in ap.values() if v is not None]
    valid_all = [v for v in ap_all.values() if v is not None]
    return {
        "model": str(model),
        "model_id": det.model_id,
        "frames": len(frames),
        "objects_counted": int(len(rows)),
        "min_px": min_px,
        "ap_method": "COCO 101-point interpolated, IoU 0.5",
        "mAP50": float(np.mean(valid)) if valid else None,
        "AP50": ap,
        "mAP50_all": float(np.mean(valid_all)) if valid_all else None,
        "AP50_all": ap_all,
        "conf": conf,
        "recall": _recall(rows, np.ones(len(rows), bool))["recall"],
        "precision": tally.n_tp_op / tally.n_det_op if tally.n_det_op else None,
        "sweep": [
            {
                "conf": t,
                "recall": float(hits / len(rows)) if len(rows) else None,
                "precision": float(tp / nd) if nd else None,
            }
            for t, (nd, tp, hits) in zip(SWEEP, tally.sweep, strict=True)
        ],
        "recall_by_height": {
            f"{lo}-{hi}px": _recall(rows, (rows[:, 0] >= lo) & (rows[:, 0] < hi))
            for lo, hi in HEIGHT_BINS
        },
        "recall_by_depth": {
            f"{lo}-{hi}m": _recall(rows, (rows[:, 1] >= lo) & (rows[:, 1] < hi))
            for lo, hi in DEPTH_BINS
        },
        "ms_median": float(np.median(times)),
        "ms_p90": float(np.percentile(times, 90)),
        "threads": threads,
    }


def _recall(rows: np.ndarray, sel: np.ndarray) -> dict:
    """Objects selected and the fraction hit at the operating point (rows: height, depth, hit)."""
    n = int(sel.sum())
    return {"n": n, "recall": float(rows[sel, 2].mean()) if n else None}


def _f(v) -> str:
    return "-" if v is None else f"{v:.4f}"


def best_threshold(
    model: Path, frames, min_px: float = 12.0, threads: int = 2, beta: float = 1.0
) -> tuple[float, float]:
    """The score threshold of highest F-beta (objects >= ``min_px`` tall, IoU 0.5, right class)
    on ``frames``; returns (threshold, F-beta). ``beta`` > 1 weights recall more (F2: recall
    counts twice). Used on *validation* scenes to calibrate the export."""
    det = Detector.load(
        model, conf_threshold=0.001, iou_threshold=0.6, max_det=100, intra_op_threads=threads
    )
    scores, tps, n_gt = [], [], 0
    for rgb, boxes, labels, _ in frames:
        d = det.detect(rgb)
        ignore = (boxes[:, 3] - boxes[:, 1]) < min_px
        for c in range(len(det.names)):
            dm, gm = d.class_id == c, labels == c
            state, _ = match(d.xyxy[dm], d.score[dm], boxes[gm], ignore[gm])
            scores.extend(d.score[dm][state >= 0].tolist())
            tps.extend((state[state >= 0] == 1).tolist())
            n_gt += int((~ignore[gm]).sum())
    o = np.argsort(-np.array(scores))
    sc, tp = np.array(scores)[o], np.array(tps, bool)[o]
    ctp = np.cumsum(tp)
    prec = ctp / np.arange(1, len(tp) + 1)
    rec = ctp / max(n_gt, 1)
    b2 = beta * beta
    fb = (1 + b2) * prec * rec / np.maximum(b2 * prec + rec, 1e-9)
    i = int(np.argmax(fb))
    return float(sc[i]), float(fb[i])


def print_table(r: dict) -> None:
    """The metrics as a plain-text table."""
    print(
        f"model {r['model_id']}  frames {r['frames']}  "
        f"objects >= {r['min_px']:g} px: {r['objects_counted']}"
    )
    print(
        f"mAP@0.5 ({r['ap_method']}): {_f(r['mAP50'])}   "
        f"(every visible object counted: {_f(r['mAP50_all'])})"
    )
    print("class      AP50    AP50(all)")
    for name, v in r["AP50"].items():
        print(f"{name:<10} {_f(v)}  {_f(r['AP50_all'][name])}")
    print(
        f"at conf {r['conf']}: recall (>= {r['min_px']:g} px) {_f(r['recall'])}  "
        f"precision {_f(r['precision'])}"
    )
    print("threshold  " + "  ".join(f"{x['conf']:>6.2f}" for x in r["sweep"]))
    for k in ("recall", "precision"):
        print(f"{k:<10} " + "  ".join(f"{_f(x[k]):>6.6}" for x in r["sweep"]))
    for title, key in (("height", "recall_by_height"), ("depth", "recall_by_depth")):
        for b, v in r[key].items():
            print(f"  recall {title} {b:<10} n={v['n']:<5} {_f(v['recall'])}")
    print(
        f"detect() per frame: median {r['ms_median']:.2f} ms, p90 {r['ms_p90']:.2f} ms "
        f"({r['threads']} threads)"
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--model", type=Path, default=Path("wastedepth/models/wastedet.onnx"))
    p.add_argument("--n", type=int, default=300, help="held-out scenes")
    p.add_argument("--seed", type=int, default=0, help="offset of the held-out scene seeds")
    p.add_argument("--conf", type=float, default=0.25, help="operating threshold")
    p.add_argument("--min-px", type=float, default=12.0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cache", type=Path, default=None, help="keep rendered held-out frames here")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    frames = load_frames(a.n, a.seed, a.cache)
    r = evaluate(a.model, frames, a.conf, a.min_px, a.threads)
    print_table(r)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(r, indent=2))


if __name__ == "__main__":
    main()
