"""Tracking and the waste map measured on simulated drives (:mod:`.drive`), against the
simulator's identities, with motmetrics (the py-motmetrics reference implementation of CLEAR MOT
and IDF1; the ``dev`` extra).

Detections come from the truth (a simulated detector: boxes jittered by ``box_sd_px``, a share
``miss`` of objects missed at random, objects under ``min_pixels`` or ``min_visible`` not
detected), depths from the project's pipeline on the rendered camera depth and LiDAR scan, so
the tracker sees the estimator's real errors. Ground truth: each object's index, its depth
(median visible Z) and its world-frame centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wastedepth.eval.drive import DriveFrame
from wastedepth.pipeline import DepthPipeline
from wastedepth.track import Tracker, TrackerConfig, WasteMap
from wastedepth.types import Detections


@dataclass(frozen=True)
class SimDetector:
    """Detections from the simulator's truth (seeded)."""

    box_sd_px: float = 2.0
    miss: float = 0.05
    min_pixels: int = 150
    min_visible: float = 0.25
    seed: int = 0

    def __call__(self, frame, k: int) -> tuple[Detections, np.ndarray]:
        """(detections, (N,) object index of each) of one SimFrame (its ``k``-th)."""
        rng = np.random.default_rng([self.seed, 0x7DE7, k])
        keep = [
            t
            for t in frame.truth
            if t.n_pixels >= self.min_pixels
            and t.visible_fraction >= self.min_visible
            and rng.random() >= self.miss
        ]
        h, w = frame.depth_raw.shape
        boxes = np.array([t.xyxy for t in keep], np.float64).reshape(-1, 4)
        boxes = boxes + rng.normal(0, self.box_sd_px, boxes.shape)
        boxes = np.clip(boxes, 0, [w, h, w, h])
        ok = (boxes[:, 2] - boxes[:, 0] > 2) & (boxes[:, 3] - boxes[:, 1] > 2)
        ids = np.array([t.id for t in keep], np.int64)[ok]
        dets = Detections(
            boxes[ok].astype(np.float32),
            np.full(int(ok.sum()), 0.8, np.float32),
            np.array([t.class_id for t in keep], np.int32)[ok],
        )
        return dets, ids


@dataclass
class DriveLog:
    """Per object-frame rows of a tracked drive (all (R,) arrays once :meth:`arrays` is
    called): frame k, truth id, track id, truth depth, single-frame depth, tracked depth, the
    track's world position (R, 3) and sigma; plus the timings of the tracker, ms per frame."""

    rows: list = field(default_factory=list)
    track_ms: list = field(default_factory=list)
    frames: list = field(default_factory=list)  # (k, visible truth ids, detected ids, tracks)
    waste_map: WasteMap | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        cols = ("k", "gt", "track", "depth_true", "depth_single", "depth_track", "sigma")
        a = {c: np.array([r[i] for r in self.rows]) for i, c in enumerate(cols)}
        a["xyz_world"] = np.array([r[7] for r in self.rows]).reshape(-1, 3)
        a["cls"] = np.array([r[8] for r in self.rows], np.int64)
        return a


def track_drive(
    frames,
    detector: SimDetector | None = None,
    config: TrackerConfig | None = None,
    use_pose: bool = True,
) -> DriveLog:
    """Run the pipeline and a :class:`Tracker` over a drive's :class:`DriveFrame` s."""
    import time

    detector = detector or SimDetector()
    log = DriveLog(waste_map=WasteMap(frame="world" if use_pose else "camera"))
    pipe = tracker = None
    for d in frames:
        d: DriveFrame
        f = d.frame
        if pipe is None:
            pipe = DepthPipeline(f.calib)
            cam = f.calib.camera
            tracker = Tracker(config or TrackerConfig(image_size=cam.size), K=cam.K)
        dets, ids = detector(f, d.k)
        fused = pipe.fuse(f.depth_raw, f.depth_scale, f.scan)
        est = pipe.estimate(fused, dets)
        xyz = np.where(np.asarray(est.valid)[:, None], est.xyz_m, np.nan)
        t0 = time.perf_counter()
        tf = tracker.update(
            d.stamp_ns, dets.xyxy, dets.class_id, xyz, d.T_world_cam if use_pose else None
        )
        log.track_ms.append((time.perf_counter() - t0) * 1e3)
        log.waste_map.update(
            d.stamp_ns, tf.track_id, dets.class_id, tf.xyz_ref, tf.cov_ref, tf.frames_seen
        )
        truth = {t.id: t for t in f.truth}
        for i, g in enumerate(ids):
            log.rows.append(
                (
                    d.k,
                    int(g),
                    int(tf.track_id[i]),
                    truth[int(g)].depth_m,
                    float(est.depth_m[i]) if est.valid[i] else np.nan,
                    float(tf.depth_m[i]),
                    float(tf.sigma_m[i]),
                    tf.xyz_ref[i],
                    int(dets.class_id[i]),
                )
            )
        log.frames.append((d.k, [t.id for t in f.truth], ids, tf.track_id))
    return log


def mot_summary(log: DriveLog) -> dict[str, float]:
    """IDF1, identity switches, MOTA and the object-frame count by motmetrics. Distances are 0
    for the tracker's own detection of an object and absent otherwise: the detections come from
    the truth, so what is measured is the identity a track keeps, not the localisation."""
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=True)
    for _k, _all, ids, tracks in log.frames:
        # Objects the detector could not see are not the tracker's to keep: truth = detected.
        gt = [int(g) for g in ids]
        dist = np.full((len(gt), len(tracks)), np.nan)
        for i in range(len(gt)):
            dist[i, i] = 0.0
        acc.update(gt, [int(t) for t in tracks], dist)
    mh = mm.metrics.create()
    s = mh.compute(acc, metrics=["idf1", "num_switches", "mota", "num_objects"], name="drive")
    row = s.loc["drive"]
    return {
        "idf1": float(row["idf1"]),
        "switches": int(row["num_switches"]),
        "mota": float(row["mota"]),
        "object_frames": int(row["num_objects"]),
    }


def depth_p95(log: DriveLog, min_frames: int = 5) -> dict[str, float]:
    """p95 of |depth error| (m), single-frame vs tracked, over the object-frames of tracks seen
    ``min_frames`` times or more before (all objects of the drive are static)."""
    a = log.arrays()
    seen: dict[int, int] = {}
    older = np.zeros(len(a["track"]), bool)
    for i, t in enumerate(a["track"]):
        seen[int(t)] = seen.get(int(t), 0) + 1
        older[i] = seen[int(t)] > min_frames
    ok = older & np.isfinite(a["depth_single"]) & np.isfinite(a["depth_track"])
    e1 = np.abs(a["depth_single"][ok] - a["depth_true"][ok])
    et = np.abs(a["depth_track"][ok] - a["depth_true"][ok])
    p1, pt = float(np.percentile(e1, 95)), float(np.percentile(et, 95))
    return {"n": int(ok.sum()), "single_p95_m": p1, "tracked_p95_m": pt, "ratio": pt / p1}


def map_summary(log: DriveLog, centres: dict[int, np.ndarray], min_detected: int = 3) -> dict:
    """The map against the truth: each entry stands for the object most of its object-frames
    were (by the simulator's identity); ``duplicates`` objects with more than one entry,
    ``missing`` objects detected ``min_detected`` times or more with none, ``error_m`` each
    entry's distance to its object's centre (world frame)."""
    a = log.arrays()
    gt_of_track: dict[int, list[int]] = {}
    for t, g in zip(a["track"], a["gt"], strict=True):
        gt_of_track.setdefault(int(t), []).append(int(g))
    detected = {
        int(g): int(n) for g, n in zip(*np.unique(a["gt"], return_counts=True), strict=True)
    }
    by_gt: dict[int, list] = {}
    for o in log.waste_map.objects(now_ns=0):
        votes = [g for t in o.track_ids for g in gt_of_track.get(t, [])]
        if not votes:
            continue
        g = max(set(votes), key=votes.count)
        by_gt.setdefault(g, []).append(o)
    errors = [
        float(np.linalg.norm(np.asarray(os_[0].xyz_m) - centres[g])) for g, os_ in by_gt.items()
    ]
    want = {g for g, n in detected.items() if n >= min_detected}
    return {
        "objects_detected": len(want),
        "entries": len(log.waste_map.entries),
        "duplicates": sum(len(v) - 1 for v in by_gt.values()),
        "missing": len(want - set(by_gt)),
        "median_error_m": float(np.median(errors)) if errors else float("nan"),
        "p90_error_m": float(np.percentile(errors, 90)) if errors else float("nan"),
    }


def measure(seeds=(3, 4, 5), n_frames: int = 90, width: int = 640) -> None:
    """Print tracking (motmetrics), depth and map numbers over drives of ``seeds``."""
    from wastedepth.calib import Calibration, CameraIntrinsics
    from wastedepth.eval.drive import drive, drive_poses, waste_field, world_centres
    from wastedepth.simulate import SimRig

    s = width / 640
    cam = CameraIntrinsics(
        K=np.array([[615.0 * s, 0, 320.0 * s], [0, 615.0 * s, 240.0 * s], [0, 0, 1]]),
        width=width,
        height=int(480 * s),
    )
    rig = SimRig.default(calib=Calibration(cam, SimRig.lidar_mount()))
    for seed in seeds:
        scene = waste_field(seed)
        frames = list(drive(scene, drive_poses(scene, n_frames), rig))
        centres = world_centres(scene, frames)
        for use_pose in (True, False):
            log = track_drive(frames, SimDetector(seed=seed), use_pose=use_pose)
            mot = mot_summary(log)
            dep = depth_p95(log)
            ms = np.asarray(log.track_ms)
            line = (
                f"seed {seed} pose {use_pose!s:5} objects {len(scene.objects)}: "
                f"IDF1 {mot['idf1']:.4f} switches {mot['switches']} / {mot['object_frames']} "
                f"object-frames; depth p95 {dep['single_p95_m']:.3f} -> {dep['tracked_p95_m']:.3f}"
                f" m (x{dep['ratio']:.2f}); track ms min {ms.min():.3f} median "
                f"{np.median(ms):.3f} p99 {np.percentile(ms, 99):.3f}"
            )
            if use_pose:
                line += f"; map {map_summary(log, centres)}"
            print(line, flush=True)


if __name__ == "__main__":
    import sys

    measure(
        n_frames=int(sys.argv[1]) if len(sys.argv) > 1 else 90,
        width=int(sys.argv[2]) if len(sys.argv) > 2 else 640,
    )
