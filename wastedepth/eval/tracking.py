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


@dataclass(frozen=True, eq=False)
class FrameInput:
    """What the tracker is given for one frame of a drive, and the truth to score it: the
    detections' boxes (N, 4), classes (N,), estimated camera-frame positions (N, 3) (NaN: no
    depth) and single-frame depths (N,), their object ids (N,), the pose, and the truth
    (object id -> (depth m, (3,) world-frame centre)). Picklable: a drive is rendered once."""

    k: int
    stamp_ns: int
    boxes: np.ndarray
    class_ids: np.ndarray
    xyz_cam: np.ndarray
    depth_m: np.ndarray
    ids: np.ndarray
    T_world_cam: np.ndarray
    truth: dict
    K: np.ndarray
    image_size: tuple[int, int]


def drive_inputs(frames, detector=None) -> list[FrameInput]:
    """The pipeline run over a drive's :class:`DriveFrame` s: detections (``detector(frame, k)
    -> (Detections, ids)``, default :class:`SimDetector`) and their estimated depths."""
    detector = detector or SimDetector()
    out, pipe = [], None
    for d in frames:
        d: DriveFrame
        f = d.frame
        pipe = pipe or DepthPipeline(f.calib)
        dets, ids = detector(f, d.k)
        est = pipe.estimate(pipe.fuse(f.depth_raw, f.depth_scale, f.scan), dets)
        valid = np.asarray(est.valid, bool)
        T = d.T_world_cam
        truth = {
            t.id: (t.depth_m, T[:3, :3] @ np.asarray(t.center_cam) + T[:3, 3]) for t in f.truth
        }
        out.append(
            FrameInput(
                d.k,
                d.stamp_ns,
                dets.xyxy.astype(np.float64),
                dets.class_id.astype(np.int64),
                np.where(valid[:, None], est.xyz_m, np.nan),
                np.where(valid, est.depth_m, np.nan),
                np.asarray(ids, np.int64),
                T,
                truth,
                f.calib.camera.K,
                f.calib.camera.size,
            )
        )
    return out


def track_drive(
    frames,
    detector=None,
    config: TrackerConfig | None = None,
    use_pose: bool = True,
) -> DriveLog:
    """Run the pipeline and a :class:`Tracker` over a drive's :class:`DriveFrame` s (or its
    :class:`FrameInput` s, already estimated)."""
    frames = list(frames)
    if frames and not isinstance(frames[0], FrameInput):
        frames = drive_inputs(frames, detector)
    return track_inputs(frames, config, use_pose)


def track_inputs(
    inputs: list[FrameInput], config: TrackerConfig | None = None, use_pose: bool = True
) -> DriveLog:
    """A :class:`Tracker` and a map over a drive's :class:`FrameInput` s."""
    import time

    log = DriveLog(waste_map=WasteMap(frame="world" if use_pose else "camera"))
    tracker = None
    for d in inputs:
        if tracker is None:
            tracker = Tracker(config or TrackerConfig(image_size=d.image_size), K=d.K)
        t0 = time.perf_counter()
        tf = tracker.update(
            d.stamp_ns, d.boxes, d.class_ids, d.xyz_cam, d.T_world_cam if use_pose else None
        )
        log.track_ms.append((time.perf_counter() - t0) * 1e3)
        log.waste_map.update(
            d.stamp_ns, tf.track_id, d.class_ids, tf.xyz_ref, tf.cov_ref, tf.frames_seen
        )
        for i, g in enumerate(d.ids):
            log.rows.append(
                (
                    d.k,
                    int(g),
                    int(tf.track_id[i]),
                    d.truth[int(g)][0],
                    float(d.depth_m[i]),
                    float(tf.depth_m[i]),
                    float(tf.sigma_m[i]),
                    tf.xyz_ref[i],
                    int(d.class_ids[i]),
                )
            )
        log.frames.append((d.k, list(d.truth), d.ids, tf.track_id))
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


def depth_p95(log: DriveLog, min_frames: int = 5, drift_frames: int = 7) -> dict[str, float]:
    """p95 of |depth error| (m), single-frame vs tracked, over the object-frames of tracks seen
    ``min_frames`` times or more before (all objects of the drive are static), and two floors:
    ``floor_ratio``, the ratio a smoother would reach that removed every object's frame-to-frame
    noise but kept its persistent error (the estimator's bias for that object and the truth's
    own change with the view: the median visible Z is not a fixed point's depth), and
    ``drift_floor_ratio``, that of one which kept only the error's slow part: each object-frame's
    error the median of its object's within ``drift_frames`` frames either side (future ones
    too, which no tracker has), since the estimator's bias drifts with the view."""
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
    # The floor of smoothing: each object's single-frame error replaced by its median over the
    # drive (all frame-to-frame noise gone, the object's persistent bias kept).
    signed = (a["depth_single"] - a["depth_true"])[ok]
    gt = a["gt"][ok]
    floor = np.zeros_like(signed)
    for g in np.unique(gt):
        floor[gt == g] = np.median(signed[gt == g])
    pf = float(np.percentile(np.abs(floor), 95))
    drift = np.zeros_like(signed)
    k = a["k"][ok]
    for i in range(len(signed)):
        near = (gt == gt[i]) & (np.abs(k - k[i]) <= drift_frames)
        drift[i] = np.median(signed[near])
    return {
        "n": int(ok.sum()),
        "single_p95_m": p1,
        "tracked_p95_m": pt,
        "ratio": pt / p1,
        "floor_ratio": pf / p1,
        "drift_floor_ratio": float(np.percentile(np.abs(drift), 95)) / p1,
    }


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


def world_centres_of(inputs: list[FrameInput]) -> dict[int, np.ndarray]:
    """Object id -> (3,) world-frame centre, from the inputs' truth."""
    out: dict[int, np.ndarray] = {}
    for d in inputs:
        for g, (_, c) in d.truth.items():
            out.setdefault(g, c)
    return out


def measure(seeds=(3, 4, 5), n_frames: int = 90, width: int = 640, cache=None) -> None:
    """Print tracking (motmetrics), depth and map numbers over drives of ``seeds``; ``cache``
    (a folder) keeps each drive's :class:`FrameInput` s, so that a change of the tracker is
    measured again without rendering."""
    import pickle
    from pathlib import Path

    from wastedepth.calib import Calibration, CameraIntrinsics
    from wastedepth.eval.drive import drive, drive_poses, waste_field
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
        path = None if cache is None else Path(cache) / f"drive_{seed}_{n_frames}_{width}.pkl"
        if path is not None and path.exists():
            inputs = pickle.loads(path.read_bytes())
        else:
            frames = drive(scene, drive_poses(scene, n_frames), rig)
            inputs = drive_inputs(frames, SimDetector(seed=seed))
            if path is not None:
                path.write_bytes(pickle.dumps(inputs))
        centres = world_centres_of(inputs)
        for use_pose in (True, False):
            log = track_inputs(inputs, use_pose=use_pose)
            mot = mot_summary(log)
            dep = depth_p95(log)
            ms = np.asarray(log.track_ms)
            line = (
                f"seed {seed} pose {use_pose!s:5} objects {len(scene.objects)}: "
                f"IDF1 {mot['idf1']:.4f} switches {mot['switches']} / {mot['object_frames']} "
                f"object-frames; depth p95 {dep['single_p95_m']:.3f} -> {dep['tracked_p95_m']:.3f}"
                f" m (x{dep['ratio']:.2f}, floors x{dep['floor_ratio']:.2f} still, "
                f"x{dep['drift_floor_ratio']:.2f} drifting); track ms min "
                f"{ms.min():.3f} median {np.median(ms):.3f} p99 {np.percentile(ms, 99):.3f}"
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
