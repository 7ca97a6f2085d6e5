"""Bootstrap confidence intervals for the evaluation's headline numbers.

The objects of one simulated scene share its layout, light and clutter, and those of one KITTI
frame its street, so errors are correlated within a scene: resampling objects one by one would
pretend there are more independent draws than there are. :func:`bootstrap_ci` therefore
resamples whole *groups* (scenes) with replacement when groups are given, and objects otherwise,
and takes the percentile interval of the statistic over the resamples. Seeded, so a rerun of
the evaluation prints the same intervals.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

N_BOOT = 1000
LEVEL = 0.95


def _quantile_of(stat: str) -> float | None:
    """The quantile (0-1) a statistic's name stands for (``median`` 0.5, ``p95`` 0.95), or None."""
    if stat == "median":
        return 0.5
    if stat.startswith("p") and stat[1:].isdigit() and 0 < int(stat[1:]) < 100:
        return int(stat[1:]) / 100.0
    return None


def _weighted_stats(x: np.ndarray, w: np.ndarray, stat: str) -> np.ndarray:
    """``stat`` of the ascending sample ``x`` (n,) under each row of count weights ``w`` (B, n):
    the statistic of every resample at once (a resample is ``x[i]`` repeated ``w[b, i]`` times).
    Quantiles are the inverted empirical CDF of the resample."""
    return _weighted_many(x, w, (stat,))[stat]


def _weighted_many(x: np.ndarray, w: np.ndarray, stats: Sequence[str]) -> dict[str, np.ndarray]:
    """:func:`_weighted_stats` of several statistics over the same resamples ``w`` (B, n): the
    totals and the cumulative weights the quantiles invert are computed once for all."""
    tot = w.sum(axis=1)
    out: dict[str, np.ndarray] = {}
    cw = None
    for stat in stats:
        if stat == "mean":
            out[stat] = (w @ x) / tot
            continue
        if stat == "std":
            m = (w @ x) / tot
            out[stat] = np.sqrt(np.maximum((w @ (x * x)) / tot - m * m, 0.0))
            continue
        q = _quantile_of(stat)
        if q is None:
            raise ValueError(f"unknown statistic {stat!r}: expected median, mean, std or pNN")
        if cw is None:
            cw = np.cumsum(w, axis=1)
        idx = np.count_nonzero(cw < (q * tot)[:, None], axis=1)
        out[stat] = x[np.minimum(idx, len(x) - 1)]
    return out


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    stat: str = "median",
    *,
    groups: Sequence | None = None,
    n_boot: int = N_BOOT,
    level: float = LEVEL,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval ``(lo, hi)`` of ``stat`` over ``values`` (finite ones).

    Args:
        values: (n,) the sample, e.g. absolute errors in metres; NaN entries are left out.
        stat: ``median``, ``mean``, ``std`` or a percentile ``pNN`` (``p95``, ``p99``).
        groups: (n,) a label per value (scene name); when given, groups are resampled whole.
        n_boot: resamples; level: coverage of the interval (0.95 = 2.5 %..97.5 %).
        seed: of the resampling.

    Returns:
        (lo, hi); (NaN, NaN) for an empty sample.

    A resample draws the groups (or values) with replacement; it is represented by how many
    times each was drawn, so every resample's statistic is a weighted statistic of the one
    sorted sample, computed for all resamples at once.

    >>> lo, hi = bootstrap_ci(np.arange(100.0), "mean", seed=1)
    >>> bool(lo < 49.5 < hi), bool(hi - lo < 15)
    (True, True)
    """
    return bootstrap_cis(values, (stat,), groups=groups, n_boot=n_boot, level=level, seed=seed)[
        stat
    ]


def bootstrap_cis(
    values: Sequence[float] | np.ndarray,
    stats: Sequence[str],
    *,
    groups: Sequence | None = None,
    n_boot: int = N_BOOT,
    level: float = LEVEL,
    seed: int = 0,
) -> dict[str, tuple[float, float]]:
    """:func:`bootstrap_ci` of each of ``stats`` -> ``{stat: (lo, hi)}``, all from the same
    resamples: each interval equals the one :func:`bootstrap_ci` gives with the same seed, for
    the cost of drawing and weighting the resamples once.

    >>> cis = bootstrap_cis(np.arange(100.0), ("mean", "p90"), seed=1)
    >>> cis["mean"] == bootstrap_ci(np.arange(100.0), "mean", seed=1)
    True
    """
    stats = tuple(dict.fromkeys(stats))
    for st in stats:
        if st not in ("mean", "std") and _quantile_of(st) is None:
            raise ValueError(f"unknown statistic {st!r}: expected median, mean, std or pNN")
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    ok = np.isfinite(v)
    if not ok.any():
        return {st: (float("nan"), float("nan")) for st in stats}
    x = v[ok]
    if groups is None:
        gid = np.arange(len(x))
    else:
        g = np.asarray(groups, dtype=object).reshape(-1)[ok].astype(str)
        _, gid = np.unique(g, return_inverse=True)
    order = np.argsort(x, kind="stable")
    x, gid = x[order], gid[order]
    k = int(gid.max()) + 1
    rng = np.random.default_rng(seed)
    boots: dict[str, list[np.ndarray]] = {st: [] for st in stats}
    per = max(1, 4_000_000 // max(len(x), 1))  # resamples per block: bounded memory
    for start in range(0, n_boot, per):
        b = min(per, n_boot - start)
        picks = rng.integers(0, k, size=(b, k)) + (np.arange(b) * k)[:, None]
        counts = np.bincount(picks.ravel(), minlength=b * k).reshape(b, k).astype(np.float64)
        for st, val in _weighted_many(x, counts[:, gid], stats).items():
            boots[st].append(val)
    alpha = (1.0 - level) / 2.0
    out = {}
    for st in stats:
        lo, hi = np.quantile(np.concatenate(boots[st]), (alpha, 1.0 - alpha))
        out[st] = (float(lo), float(hi))
    return out


def bootstrap_ratio_ci(
    num: Sequence[float] | np.ndarray,
    den: Sequence[float] | np.ndarray,
    stat: str = "median",
    *,
    n_boot: int = N_BOOT,
    level: float = LEVEL,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of ``stat(num) / stat(den)`` over paired samples (one pair per object,
    resampled together: two methods' errors on the same objects). Pairs with a NaN are left out.

    >>> lo, hi = bootstrap_ratio_ci(np.arange(1.0, 101.0) * 2, np.arange(1.0, 101.0))
    >>> bool(lo <= 2.0 <= hi)
    True
    """
    a = np.asarray(num, dtype=np.float64).reshape(-1)
    b = np.asarray(den, dtype=np.float64).reshape(-1)
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return float("nan"), float("nan")
    a, b = a[ok], b[ok]
    oa, ob = np.argsort(a, kind="stable"), np.argsort(b, kind="stable")
    n = len(a)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n, size=(n_boot, n)) + (np.arange(n_boot) * n)[:, None]
    counts = np.bincount(picks.ravel(), minlength=n_boot * n).reshape(n_boot, n).astype(float)
    ra = _weighted_stats(a[oa], counts[:, oa], stat)
    rb = _weighted_stats(b[ob], counts[:, ob], stat)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = ra / rb
    alpha = (1.0 - level) / 2.0
    lo, hi = np.nanquantile(ratio, (alpha, 1.0 - alpha))
    return float(lo), float(hi)


def ci_text(ci: tuple[float, float], digits: int = 4) -> str:
    """``"[0.0051, 0.0063]"``: an interval as the page prints it."""
    lo, hi = ci
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "n/a"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"
