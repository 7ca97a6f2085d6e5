"""What a run of ``wastedepth eval`` is asked to do (:class:`EvalConfig`) and what it produced
(:class:`Results`), with the goals its headline numbers are held to.

Its own module so that the suite and its parts (``suite_paper``, ``suite_kitti``,
``suite_litter``) and the report modules all import it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wastedepth.eval.metrics import write_csv
from wastedepth.eval.paper_reported import PAPER
from wastedepth.eval.plots import save_png

PARTS = ("paper", "kitti", "litter", "rgbd", "detector")
PAPER_AVERAGE_40 = PAPER["table3"].median_m  # the paper's Table 3: average of the 40 % box
SIM_GOAL_M = 0.02
KITTI_GOAL_RATIO = 5.0
# Issue 13's tail goals (simulation, detector boxes, fused, default method, 40 % box).
SIM_MEDIAN_GOAL_M = 0.007
SIM_P99_GOAL_M = 0.05
SIM_STD_GOAL_M = 0.02
KITTI_MEDIAN_RATIO_GOAL = 1.5  # the default against the plain median of the 40 % box


@dataclass
class EvalConfig:
    """What to run and where to write it."""

    out: Path = Path("results")
    data: Path = Path("../shared/data")
    parts: tuple[str, ...] = PARTS
    quick: bool = False
    progress: bool = True
    use_detector: bool = True
    model: Path | None = None  # detector for the simulation (default: the bundled model)
    # the detector part's evaluation (a DetectorEvalConfig; default: the litter set's test +
    # valid under ``data`` with ``model``)
    detector: Any = None


@dataclass
class Results:
    """What a run produced; files are written as they are added."""

    out: Path
    summary: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    tables: dict[str, Path] = field(default_factory=dict)
    figures: dict[str, Path] = field(default_factory=dict)
    data: dict[str, list[dict]] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    wall_s: float | None = None  # the whole run: wall clock, and CPU of it and its workers
    cpu_s: float | None = None

    def merge(self, other: Results) -> None:
        """Append ``other``'s headlines, notes, tables, figures and timings (a part run apart)."""
        self.summary += other.summary
        self.notes += other.notes
        self.tables.update(other.tables)
        self.figures.update(other.figures)
        self.data.update(other.data)
        self.timings_s.update(other.timings_s)

    def table(self, name: str, rows: list[dict], keep: bool = True) -> None:
        self.tables[name] = write_csv(rows, self.out / f"{name}.csv")
        if keep:
            self.data[name] = rows

    def figure(self, name: str, img: np.ndarray) -> None:
        self.figures[name] = save_png(img, self.out / f"{name}.png")

    def headline(
        self,
        name: str,
        value: float,
        *,
        unit: str = "m",
        goal: str = "",
        met: bool | None = None,
        detail: str = "",
        ci: tuple[float, float] | None = None,
    ) -> None:
        """Add a headline number; ``ci`` is its bootstrap 95 % interval (``ci95`` in JSON)."""
        row = {"name": name, "value": value, "unit": unit, "goal": goal, "met": met}
        row["ci95"] = list(ci) if ci is not None else None
        row["detail"] = detail
        self.summary.append(row)
