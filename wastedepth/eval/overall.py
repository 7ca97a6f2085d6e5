"""The overall simulated evaluation (the paper's Table 3 row), spread over the machine's cores.

Scenes: the paper's three scenarios (the fixed layouts of its experiments, ``frames_per_scenario``
frames that differ by sensor noise) and ``random_scenes`` seeded random scenes, each seen from
``frames_per_random`` viewpoints that change from frame to frame
(:func:`~wastedepth.eval.viewpoints.moved`). Every frame is rendered, run through the bundled
detector and scored on fused depth with every method and box shrink, and with the other
sensor sets at the 40 % box (:func:`score_frame`).

Scenes are independent, so they are scored in worker processes (``spawn``, one per core),
in chunks that each load the detector once; the records come back in the order of the plan, so
a run gives the same tables whatever the number of workers.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from wastedepth import simulate
from wastedepth.estimate import DEFAULT_METHOD
from wastedepth.eval.metrics import PAPER_RANGE_M, range_bin
from wastedepth.eval.runner import CAMERA_ONLY, FUSED, FUSED_RAW, LIDAR_ONLY, Modality
from wastedepth.eval.sim import OperatingPoint, load_detector, run_detector, score_frame
from wastedepth.eval.viewpoints import moved

OVERALL_MODALITIES: tuple[Modality, ...] = (FUSED, FUSED_RAW, CAMERA_ONLY, LIDAR_ONLY)
# Fused depth gets the whole sweep; the other sensor sets (the ablation) the 40 % box only, with
# the paper's average and median, the default method and frustum.
ABLATION_METHODS = tuple(dict.fromkeys(("average", "median", DEFAULT_METHOD, "frustum")))
OVERALL_SHRINKS = (0.0, 0.2, 0.4, 0.6)
HEADLINE_OP = OperatingPoint("conf 0.25", conf=0.25)
# Scenes per job sent to a worker: small, so that the two workers finish within a scene or two of
# each other (a job's overhead, loading the detector, is 0.02 s).
CHUNK_SCENES = 2
# Scenes scored with the whole shrink sweep (the paper's scenarios and the first random seeds);
# the others at the 40 % box and the masks only, which is what every table of them but the
# shrink columns of Table 3 reads (a third of the scoring time of the run).
SWEEP_SCENES = 16
# One BLAS thread per worker process: with OpenBLAS's default of one thread per core, the workers'
# many small matrix products (the renderer's ray transforms) spin-wait on each other's cores,
# 18 % more CPU for the same renders. OpenBLAS splits a product's rows, never its sums, among
# threads, so the results are the same bits.
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1"}


@dataclass(frozen=True)
class SceneTask:
    """One scene of the overall evaluation: a paper scenario by name, or a random scene's seed;
    ``frames`` frames of it (viewpoints for a random scene, noise draws for a scenario)."""

    scenario: str | None
    seed: int
    frames: int
    sweep: bool = True  # the whole shrink sweep, else the 40 % box (and the masks) only


@dataclass(frozen=True)
class ChunkJob:
    """What a worker needs to score some scenes (picklable: paths and names, no sessions)."""

    tasks: tuple[SceneTask, ...]
    methods: tuple[str, ...]
    use_detector: bool
    model: Path | None


def scene_tasks(
    scenarios: Sequence[str], n_frames: int, n_random: int, first_seed: int, random_frames: int
) -> list[SceneTask]:
    """The plan's scenes in order: the scenarios, then seeds ``first_seed ...`` (the first
    :data:`SWEEP_SCENES` of them with the whole shrink sweep)."""
    tasks = [SceneTask(name, 0, n_frames) for name in scenarios]
    tasks += [
        SceneTask(None, first_seed + k, random_frames, sweep=k < SWEEP_SCENES)
        for k in range(n_random)
    ]
    return tasks


def _frames(task: SceneTask):
    """(scene name, frame index, SimFrame, LiDAR model) of every frame of ``task``."""
    if task.scenario is not None:
        scene = simulate.load_scenario(task.scenario)
        sim = simulate.Simulator(scene, simulate.SimRig.default())
        for i in range(task.frames):
            yield scene.name, i, sim.frame(i), sim.rig.lidar
        return
    base = simulate.random_scene(task.seed)
    for k in range(task.frames):
        sim = simulate.Simulator(moved(base, k), simulate.SimRig.default())
        yield base.name, k, sim.frame(k), sim.rig.lidar


def score_chunk(job: ChunkJob, detector=None) -> tuple[list[dict], list[dict]]:
    """Records and detection rows of the scenes of ``job`` (in a worker, or in-process with an
    already loaded ``detector``)."""
    if detector is None and job.use_detector:
        detector, _ = load_detector(job.model)
    recs: list[dict] = []
    det_rows: list[dict] = []
    for task in job.tasks:
        for name, i, fr, model in _frames(task):
            dets = (
                {}
                if detector is None
                else {HEADLINE_OP.name: run_detector(detector, fr.rgb, HEADLINE_OP)}
            )
            r, d = score_frame(
                fr,
                model,
                meta={"experiment": "overall", "scene": name, "frame": i},
                modalities=OVERALL_MODALITIES[:1],
                ablation=OVERALL_MODALITIES[1:],
                ablation_methods=tuple(m for m in ABLATION_METHODS if m in job.methods),
                methods=job.methods,
                shrinks=OVERALL_SHRINKS if task.sweep else (0.4,),
                masks=True,
                detections=dets,
                det_shrinks=(0.4,),
            )
            recs += r
            det_rows += d
    return recs, det_rows


def workers() -> int:
    """Worker processes: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass
class OverallRun:
    """The overall evaluation under way: its chunks, and their futures in the worker processes
    (``executor`` None = scored in-process by :func:`finish_overall`, with ``detector``)."""

    chunks: list[ChunkJob]
    futures: dict[Future, int]
    executor: ProcessPoolExecutor | None
    detector: object | None
    started: float

    def cancel(self) -> None:
        """Stop the worker processes (the chunks not yet scored are dropped)."""
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None


def start_overall(
    tasks: Sequence[SceneTask],
    methods: tuple[str, ...],
    *,
    detector=None,
    model: Path | None = None,
    n_workers: int | None = None,
    chunk_scenes: int = CHUNK_SCENES,
) -> OverallRun:
    """Submit ``tasks`` to ``n_workers`` processes (one per core by default) and return at once,
    so the caller can do other work while they score; :func:`finish_overall` collects them.

    ``detector`` is the loaded detector (None = ground-truth boxes only); workers load their own
    from ``model``. Scenes go out in chunks of ``chunk_scenes`` (each loads the detector once).
    With one worker (or one chunk) nothing starts: the scenes are scored in-process when
    finished.
    """
    n_workers = workers() if n_workers is None else n_workers
    use_det = detector is not None
    step = max(int(chunk_scenes), 1)
    chunks = [
        ChunkJob(tuple(tasks[k : k + step]), tuple(methods), use_det, model)
        for k in range(0, len(tasks), step)
    ]
    t0 = time.monotonic()
    if n_workers <= 1 or len(chunks) <= 1:
        return OverallRun(chunks, {}, None, detector, t0)
    with _environ(WORKER_ENV):  # the workers spawn during the submits and inherit it
        ex = ProcessPoolExecutor(
            max_workers=min(n_workers, len(chunks)), mp_context=get_context("spawn")
        )
        futures = {ex.submit(score_chunk, job): k for k, job in enumerate(chunks)}
    return OverallRun(chunks, futures, ex, detector, t0)


@contextmanager
def _environ(values: dict[str, str]):
    """Set environment variables for the processes started inside the block, then restore."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def finish_overall(run: OverallRun, on_frames: Callable[[int], None] | None = None) -> dict:
    """The records and detection rows of a started run, in the order of its tasks whatever the
    order the chunks finished in; ``on_frames(n)`` is called as chunks of n frames finish."""
    results: list[tuple[list[dict], list[dict]] | None] = [None] * len(run.chunks)
    try:
        if run.executor is None:
            for k, job in enumerate(run.chunks):
                results[k] = score_chunk(job, run.detector)
                if on_frames:
                    on_frames(sum(t.frames for t in job.tasks))
        else:
            for fut in as_completed(run.futures):
                k = run.futures[fut]
                results[k] = fut.result()
                if on_frames:
                    on_frames(sum(t.frames for t in run.chunks[k].tasks))
    finally:
        run.cancel()
    recs = [r for res in results for r in res[0]]
    det_rows = [d for res in results for d in res[1]]
    lo, hi = PAPER_RANGE_M
    for r in recs:
        r["range_bin"] = range_bin(r["true_m"])
        r["in_paper_range"] = lo <= r["true_m"] <= hi
    return {"records": recs, "detections": det_rows}


def run_overall(
    tasks: Sequence[SceneTask],
    methods: tuple[str, ...],
    *,
    detector=None,
    model: Path | None = None,
    n_workers: int | None = None,
    on_frames: Callable[[int], None] | None = None,
    chunk_scenes: int = CHUNK_SCENES,
) -> dict:
    """Score ``tasks`` (in ``n_workers`` processes; in-process when 1) -> records, detections:
    :func:`start_overall` then :func:`finish_overall`."""
    run = start_overall(
        tasks,
        methods,
        detector=detector,
        model=model,
        n_workers=n_workers,
        chunk_scenes=chunk_scenes,
    )
    return finish_overall(run, on_frames)
