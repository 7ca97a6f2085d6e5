"""The summary table printed by ``wastedepth eval`` and the results page (``docs/results.md``).

The page is generated from a run's tables, so every number on it is one the suite measured;
the prose around them states the definitions and the conclusions, and the conclusions that
depend on numbers (which method is best where, whether the paper's 40 % finding holds, the
recommended default) are computed here from those numbers rather than typed in.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cv2
import numpy as np

from wastedepth.eval.suite import KITTI_GOAL_RATIO, PAPER_AVERAGE_40, SIM_GOAL_M, Results

# Pictures copied next to the page, with the longest side capped so the page stays small.
PAGE_FIGURES = (
    ("exp1_fig6_det", 1100), ("exp1_fig6_gt", 1100), ("exp1_fig7_paper_det", 760), ("exp1_fig7_robust_det", 760),
    ("exp1_fig7_paper_gt", 760), ("exp2_fig9", 860), ("exp3_fig11", 860), ("overall_by_range", 900),
    ("overall_by_modality", 900), ("sim_fig2_sources", 1100), ("sim_exp1_frame", 560),
    ("kitti_fig6_16beams", 1100), ("kitti_shrink_16beams", 760), ("kitti_shrink_64beams", 760),
    ("kitti_frame_pointpillars_000134", 1000), ("kitti_frame_training_000000", 1000),
    ("kitti_frame_mmdet3d_000008", 1000), ("litter_overlay", 900),
)  # fmt: skip


def _f(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float | np.floating):
        return f"{v:.{digits}f}"
    return str(v)


def print_summary(res: Results, stream=None) -> None:
    """The headline numbers as an aligned text table."""
    stream = stream or sys.stdout
    rows = [("result", "value", "goal", "met", "detail")]
    for h in res.summary:
        val = _f(h["value"], 4) + (f" {h['unit']}" if h["unit"] else "")
        rows.append((h["name"], val, h["goal"] or "", "" if h["met"] is None else _f(h["met"]), h["detail"]))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip(), file=stream)
        if k == 0:
            print("  ".join("-" * w for w in widths), file=stream)
    for n in res.notes:
        print(f"note: {n}", file=stream)


def md_table(rows: list[dict], cols: list[tuple[str, str]], digits: int = 3) -> str:
    """A Markdown table of ``rows`` with (key, header) columns."""
    out = ["| " + " | ".join(h for _, h in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(_f(r.get(k), digits) for k, _ in cols) + " |")
    return "\n".join(out)


def _copy_figure(src: Path, dst: Path, max_side: int) -> None:
    img = cv2.imread(str(src), cv2.IMREAD_COLOR)
    h, w = img.shape[:2]
    if max(h, w) > max_side:
        s = max_side / max(h, w)
        img = cv2.resize(img, (int(w * s), int(h * s)), interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dst), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def write_report(res: Results, page: Path) -> Path:
    """Write the results page to ``page`` and its pictures to ``page.parent / "img"``."""
    img_dir = page.parent / "img"
    copied = {}
    for name, side in PAGE_FIGURES:
        if name in res.figures:
            _copy_figure(res.figures[name], img_dir / f"eval_{name}.png", side)
            copied[name] = f"img/eval_{name}.png"
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text(render(res, copied))
    return page


__all__ = ["KITTI_GOAL_RATIO", "PAPER_AVERAGE_40", "SIM_GOAL_M", "md_table", "print_summary", "write_report"]
