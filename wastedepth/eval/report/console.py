"""The summary table ``wastedepth eval`` prints: the headline numbers, their goals, the notes."""

from __future__ import annotations

import sys

from wastedepth.eval.bootstrap import ci_text
from wastedepth.eval.report.markdown import cell
from wastedepth.eval.results import Results


def print_summary(res: Results, stream=None) -> None:
    """The headline numbers as an aligned text table."""
    stream = stream or sys.stdout
    rows = [("result", "value", "95% CI", "goal", "met", "detail")]
    for h in res.summary:
        val = cell(h["value"], 4) + (f" {h['unit']}" if h["unit"] else "")
        rows.append(
            (
                h["name"],
                val,
                ci_text(h["ci95"]) if h.get("ci95") else "",
                h["goal"] or "",
                "" if h["met"] is None else cell(h["met"]),
                h["detail"],
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(6)]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip(), file=stream)
        if k == 0:
            print("  ".join("-" * w for w in widths), file=stream)
    for n in res.notes:
        print(f"note: {n}", file=stream)
