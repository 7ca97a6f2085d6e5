"""The tail of the error distribution, with error bars: percentiles per method and by confidence.

Over evaluation records (see :mod:`~wastedepth.eval.metrics`), one row per group with the
coverage and the 50th/90th/95th/99th percentiles and standard deviation of ``|est - true|``,
each percentile with its bootstrap 95 % interval, objects resampled by scene
(:func:`~wastedepth.eval.bootstrap.bootstrap_cis`, one set of resamples per row).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np

from wastedepth.eval.bootstrap import bootstrap_cis
from wastedepth.eval.metrics import as_float, group_rows

TAIL_STATS = ("median", "p90", "p95", "p99", "std")
CONFIDENCE_BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0001))


def abs_errors(records: Iterable[dict]) -> tuple[np.ndarray, np.ndarray, int]:
    """(|errors| of the records with an estimate, their scenes, records without one)."""
    err, scene, missing = [], [], 0
    for r in records:
        e = as_float(r["est_m"])
        if np.isfinite(e):
            err.append(abs(e - float(r["true_m"])))
            scene.append(str(r.get("scene", "")))
        else:
            missing += 1
    return np.array(err, np.float64), np.array(scene, dtype=object), missing


def stat_value(err: np.ndarray, stat: str) -> float:
    """``stat`` (``median``, ``pNN``, ``mean``, ``std``) of ``err``; NaN when empty."""
    if len(err) == 0:
        return float("nan")
    if stat == "median":
        return float(np.median(err))
    if stat == "mean":
        return float(np.mean(err))
    if stat == "std":
        return float(np.std(err))
    return float(np.percentile(err, float(stat[1:])))


def tail_row(records: Sequence[dict], stats: Sequence[str] = TAIL_STATS, seed: int = 0) -> dict:
    """n, coverage and each of ``stats`` with ``<stat>_lo``/``<stat>_hi`` (95 % CI), metres."""
    err, scene, missing = abs_errors(records)
    n = len(err)
    row: dict = {"n": n, "coverage": n / (n + missing) if n + missing else float("nan")}
    cis = bootstrap_cis(err, stats, groups=scene, seed=seed) if n else {}
    for st in stats:
        row[f"{st}_m"] = stat_value(err, st)
        row[f"{st}_lo"], row[f"{st}_hi"] = cis.get(st, (np.nan, np.nan))
    return row


def tail_table(
    records: Iterable[dict],
    by: Sequence[str],
    *,
    where: Callable[[dict], bool] | None = None,
    stats: Sequence[str] = TAIL_STATS,
) -> list[dict]:
    """One :func:`tail_row` per distinct value of the ``by`` fields (first-seen order)."""
    out = []
    for key, rows in group_rows(records, by, where=where).items():
        out.append({**dict(zip(by, key, strict=True)), **tail_row(rows, stats)})
    return out


def confidence_table(records: Sequence[dict]) -> list[dict]:
    """The tail per confidence bin: does a low confidence mark the large errors?"""
    out = []
    for lo, hi in CONFIDENCE_BINS:
        sel = [r for r in records if lo <= as_float(r.get("confidence")) < hi]
        if sel:
            label = f"{lo:.2f}-{min(hi, 1.0):.2f}"
            out.append({"confidence": label, **tail_row(sel, ("median", "p95", "p99"))})
    return out
