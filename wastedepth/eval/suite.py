"""``wastedepth eval``: run the evaluation parts, write the results folder, return the summary.

The results folder (``results/`` by default) holds:

- ``summary.json``: the headline numbers with their goals, the notes, the configuration;
- ``*.csv``: long-format records (one row per object and estimator setting) and the grouped
  tables derived from them (``metrics.ErrorStats`` columns);
- ``*.png``: the plots and annotated frames.

Parts: ``paper`` (experiments 1-3 and the overall Table 3 in simulation), ``kitti`` (real
LiDAR on KITTI), ``litter`` (the real VLP-16 litter frame), ``rgbd`` (camera-only depth on the
real RealSense and TUM frames, hand-labelled boxes, no ground truth), ``detector`` (the
detector's COCO metrics on real labelled photos). ``--quick`` runs every
code path on a tiny subset (for the tests); its numbers are not meant to be quoted.

The parts live in :mod:`~wastedepth.eval.suite_paper`, :mod:`~wastedepth.eval.suite_kitti`,
:mod:`~wastedepth.eval.suite_litter`, :mod:`~wastedepth.eval.suite_rgbd` and
:mod:`~wastedepth.eval.suite_detector`: each runs its
experiment and adds its tables, figures and headline numbers to the :class:`Results`.
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable

from wastedepth.eval.metrics import write_json
from wastedepth.eval.results import PARTS, EvalConfig, Results
from wastedepth.eval.runner import methods_available
from wastedepth.eval.suite_detector import detector_part
from wastedepth.eval.suite_kitti import kitti_part
from wastedepth.eval.suite_litter import litter_part
from wastedepth.eval.suite_paper import paper_part, start_paper
from wastedepth.eval.suite_rgbd import rgbd_part

__all__ = ["PARTS", "EvalConfig", "Results", "run"]


def run(cfg: EvalConfig) -> Results:
    """Run the parts of ``cfg`` and write ``cfg.out``; the summary is also in ``summary.json``.

    The paper part's overall evaluation (most of the run's time) starts first, in worker
    processes; the other parts run in this process meanwhile, each into its own
    :class:`Results`, merged in the order of ``cfg.parts`` so the outputs do not depend on
    which finished first.
    """
    cfg.out.mkdir(parents=True, exist_ok=True)
    t_run, cpu0 = time.monotonic(), _cpu_s()
    paper_m, robust_m, default = methods_available()
    methods = paper_m + robust_m
    parts: dict[str, Callable] = {
        "paper": paper_part,
        "kitti": kitti_part,
        "litter": litter_part,
        "rgbd": rgbd_part,
        "detector": detector_part,
    }
    started = start_paper(cfg, methods) if "paper" in cfg.parts else None
    by_part: dict[str, Results] = {}
    try:
        # The paper part last: it waits for the worker processes.
        for name in sorted(cfg.parts, key=lambda n: n == "paper"):
            t0 = time.monotonic()
            part = by_part[name] = Results(cfg.out)
            if name == "paper":
                paper_part(cfg, part, methods, default, started)
            else:
                parts[name](cfg, part, methods, default)
            part.timings_s[name] = round(time.monotonic() - t0, 1)
    finally:
        if started is not None:
            started.cancel()
    res = Results(cfg.out)
    for name in cfg.parts:
        res.merge(by_part[name])
    wall_s, cpu_s = round(time.monotonic() - t_run, 1), round(_cpu_s() - cpu0, 1)
    write_json(
        {
            "summary": res.summary,
            "notes": res.notes,
            "default_method": default,
            "methods": list(methods),
            "quick": cfg.quick,
            "parts": list(cfg.parts),
            "timings_s": res.timings_s,
            "wall_s": wall_s,
            "cpu_s": cpu_s,
            "tables": {k: v.name for k, v in res.tables.items()},
            "figures": {k: v.name for k, v in res.figures.items()},
        },
        cfg.out / "summary.json",
    )
    res.wall_s, res.cpu_s = wall_s, cpu_s
    return res


def _cpu_s() -> float:
    """User + system CPU seconds of this process and its finished worker processes."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
