"""Depth-error statistics over evaluation records.

An evaluation produces *records*: one dict per (object, estimator setting), with at least the
ground-truth depth ``true_m`` and the estimate ``est_m`` (NaN where the estimator returned
"no depth"). Everything here is pure numpy over lists of such dicts, so the same code scores the
simulator, KITTI and any later data set.

Error conventions (kept identical on every table and plot):

- the error of one object is ``|est_m - true_m|`` in metres (the paper's "error");
- ``median_m +- std_m`` is the paper's Table 3 form: the median absolute error and the standard
  deviation of the absolute errors over all objects that got a depth;
- objects without a depth are *not* errors: they are counted in ``n_missing`` and reported as
  ``coverage`` (fraction of objects that got a depth), so a method cannot look accurate by
  declining to answer without the table showing it.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

# The range bins of the issue (metres, [lo, hi) except the last, which is closed).
RANGE_BINS_M: tuple[tuple[float, float], ...] = (
    (0.3, 1.0),
    (1.0, 2.0),
    (2.0, 3.0),
    (3.0, 4.5),
    (4.5, 6.0),
)
PAPER_RANGE_M = (0.3, 6.0)


@dataclass(frozen=True)
class ErrorStats:
    """Summary of absolute depth errors of a set of objects.

    Attributes:
        n: objects with an estimate (the statistics are over these).
        n_missing: objects whose estimator returned no depth.
        median_m, mean_m, std_m: median, mean and standard deviation of ``|est - true|`` (m).
        p90_m, p95_m, p99_m, max_m: 90th, 95th, 99th percentile and maximum of
            ``|est - true|`` (m).
        rmse_m: root mean square error (m).
        bias_m: mean signed error ``est - true`` (m); negative = estimates too near.
        rel_median: median of ``|est - true| / true`` (dimensionless).
    """

    n: int
    n_missing: int
    median_m: float
    mean_m: float
    std_m: float
    p90_m: float
    p95_m: float
    p99_m: float
    max_m: float
    rmse_m: float
    bias_m: float
    rel_median: float

    @property
    def coverage(self) -> float:
        """Fraction of objects that got a depth (NaN for an empty set)."""
        total = self.n + self.n_missing
        return self.n / total if total else math.nan

    def as_dict(self) -> dict:
        d = asdict(self)
        d["coverage"] = self.coverage
        return d

    def paper_form(self, digits: int = 4) -> str:
        """``"0.0062 ± 0.0141"``: the paper's median ± std notation (metres)."""
        if self.n == 0:
            return "n/a"
        return f"{self.median_m:.{digits}f} ± {self.std_m:.{digits}f}"


def error_stats(
    est_m: Sequence[float] | np.ndarray, true_m: Sequence[float] | np.ndarray
) -> ErrorStats:
    """Statistics of ``|est_m - true_m|`` over the pairs whose estimate is finite.

    Args:
        est_m: (N,) estimated depths, metres; NaN (or inf) = no depth.
        true_m: (N,) ground-truth depths, metres, all finite.

    >>> s = error_stats([1.0, 2.5, float("nan")], [1.1, 2.0, 3.0])
    >>> (s.n, s.n_missing, round(s.median_m, 3), round(s.mean_m, 3))
    (2, 1, 0.3, 0.3)
    """
    est = np.asarray(est_m, dtype=np.float64).reshape(-1)
    true = np.asarray(true_m, dtype=np.float64).reshape(-1)
    if est.shape != true.shape:
        raise ValueError(
            f"est_m and true_m must have the same length, got {est.size} and {true.size}"
        )
    if not np.all(np.isfinite(true)):
        raise ValueError("true_m contains NaN or infinity")
    ok = np.isfinite(est)
    signed = est[ok] - true[ok]
    n, missing = int(ok.sum()), int((~ok).sum())
    if n == 0:
        nan = math.nan
        return ErrorStats(0, missing, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    err = np.abs(signed)
    p90, p95, p99 = np.percentile(err, (90, 95, 99))
    return ErrorStats(
        n=n,
        n_missing=missing,
        median_m=float(np.median(err)),
        mean_m=float(err.mean()),
        std_m=float(err.std()),
        p90_m=float(p90),
        p95_m=float(p95),
        p99_m=float(p99),
        max_m=float(err.max()),
        rmse_m=float(np.sqrt(np.mean(signed**2))),
        bias_m=float(signed.mean()),
        rel_median=float(np.median(err / np.maximum(true[ok], 1e-9))),
    )


def records_stats(records: Iterable[dict], est: str = "est_m", true: str = "true_m") -> ErrorStats:
    """:func:`error_stats` over the ``est`` and ``true`` fields of ``records``."""
    rows = list(records)
    return error_stats([as_float(r[est]) for r in rows], [float(r[true]) for r in rows])


def range_bin(depth_m: float, bins: Sequence[tuple[float, float]] = RANGE_BINS_M) -> str | None:
    """The label ``"lo-hi"`` of the bin holding ``depth_m`` (last bin closed), or None outside all.

    >>> range_bin(0.3), range_bin(2.0), range_bin(6.0), range_bin(6.01)
    ('0.3-1', '2-3', '4.5-6', None)
    """
    for i, (lo, hi) in enumerate(bins):
        if lo <= depth_m < hi or (i == len(bins) - 1 and depth_m == hi):
            return bin_label(lo, hi)
    return None


def bin_label(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}"


def group_rows(
    records: Iterable[dict],
    by: Sequence[str],
    *,
    where: Callable[[dict], bool] | None = None,
) -> dict[tuple, list[dict]]:
    """The records (those ``where`` accepts) by the tuple of their ``by`` fields.

    Groups keep the order in which they first appear in ``records`` (so a sweep stays sorted
    as it was run); a missing field counts as None.
    """
    groups: dict[tuple, list[dict]] = {}
    by = tuple(by)
    for r in records:
        if where is None or where(r):
            key = tuple([r.get(k) for k in by])
            rows = groups.get(key)
            if rows is None:
                groups[key] = [r]
            else:
                rows.append(r)
    return groups


def group_stats(
    records: Iterable[dict],
    by: Sequence[str],
    *,
    est: str = "est_m",
    true: str = "true_m",
    where: Callable[[dict], bool] | None = None,
) -> list[dict]:
    """One row per distinct value of the ``by`` fields: those fields plus :class:`ErrorStats`.

    Groups are those of :func:`group_rows`, in its order.
    """
    out = []
    for key, rows in group_rows(records, by, where=where).items():
        row = dict(zip(by, key, strict=True))
        row.update(records_stats(rows, est, true).as_dict())
        out.append(row)
    return out


def pivot(
    rows: Iterable[dict], index: str, columns: str, value: str
) -> tuple[list, list, np.ndarray]:
    """A (len(index values), len(column values)) matrix of ``value`` from long-format rows.

    Returns (row keys, column keys, matrix) with keys in first-seen order; missing cells are NaN.
    """
    rows = list(rows)
    ikeys = list(dict.fromkeys(r[index] for r in rows))
    ckeys = list(dict.fromkeys(r[columns] for r in rows))
    m = np.full((len(ikeys), len(ckeys)), np.nan)
    ii = {k: i for i, k in enumerate(ikeys)}
    cc = {k: i for i, k in enumerate(ckeys)}
    for r in rows:
        m[ii[r[index]], cc[r[columns]]] = as_float(r[value])
    return ikeys, ckeys, m


def as_float(v) -> float:
    """``v`` as a float, ``None`` as NaN (table cells may be empty)."""
    return math.nan if v is None else float(v)


def write_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Write long-format rows as CSV (the union of the keys as header, first-seen order)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fields: dict[str, None] = {}
    for r in rows:
        if not r.keys() <= fields.keys():
            fields.update(dict.fromkeys(r))
    names = list(fields)
    with path.open("w", newline="") as f:
        w = csv.writer(f)  # what csv.DictWriter writes (excel dialect, "" for a missing key)
        w.writerow(names)
        fmt = _fmt
        w.writerows([fmt(r[k]) if k in r else "" for k in names] for r in rows)
    return path


def write_json(obj, path: str | Path) -> Path:
    """Write ``obj`` as indented JSON; NaN becomes null so other tools can read it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(obj), indent=1) + "\n")
    return path


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def _clean(o):
    if isinstance(o, float):
        return None if not math.isfinite(o) else o
    if isinstance(o, np.generic):
        return _clean(o.item())
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o
