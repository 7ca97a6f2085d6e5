"""Text building blocks of the run's outputs: one table cell, a Markdown table, an image link.

Shared by the console summary (:mod:`~wastedepth.eval.report.console`) and the results page
(:mod:`~wastedepth.eval.report.page`), so a number reads the same in both.
"""

from __future__ import annotations

import math

import numpy as np

from wastedepth.eval.results import Results


def cell(v, digits: int = 3) -> str:
    """One table cell: ``-`` for None and NaN, yes/no for booleans, floats to ``digits``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float | np.floating):
        return f"{v:.{digits}f}"
    return str(v)


def md_table(rows: list[dict], cols: list[tuple[str, str]], digits: int = 3) -> str:
    """A Markdown table of ``rows`` with (key, header) columns."""
    out = ["| " + " | ".join(h for _, h in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append(
            "| " + " | ".join(cell(r.get(k), digits).replace("|", "\\|") for k, _ in cols) + " |"
        )
    return "\n".join(out)


def per_class_table(rows: list[dict], methods: list[str], digits: int) -> str:
    """A Markdown table of ``median_m`` from rows grouped by method and class: a row per method,
    a column per class (in first-seen order)."""
    classes = list(dict.fromkeys(r["class"] for r in rows))
    tab = [
        {"method": m, **{r["class"]: r["median_m"] for r in rows if r["method"] == m}}
        for m in methods
    ]
    return md_table(tab, [("method", "method")] + [(c, c) for c in classes], digits)


def table_rows(res: Results, name: str) -> list[dict]:
    """The rows of table ``name`` of the run (empty when the run did not make it)."""
    return res.data.get(name, [])


def image(copied: dict, name: str, alt: str) -> str:
    """A Markdown image line for figure ``name`` if the page has it, else nothing."""
    return f"![{alt}]({copied[name]})\n" if name in copied else ""
