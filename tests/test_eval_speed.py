"""The evaluation's fast paths give what the plain ones give: the overall scenes scored in worker
processes equal the in-process run, one set of bootstrap resamples per row equals one per
statistic, the CSV writer equals ``csv.DictWriter``, and the renderer's octave skipping equals
the full fractal sum; the overall's progress bar counts from when its workers started."""

from __future__ import annotations

import csv
import io
import math
import os
import time

import numpy as np
import pytest

from wastedepth.eval import overall
from wastedepth.eval.bootstrap import bootstrap_ci, bootstrap_cis
from wastedepth.eval.metrics import _fmt, write_csv
from wastedepth.eval.progress import Progress
from wastedepth.eval.sim import load_detector
from wastedepth.simulate.textures import fbm, value_noise


def _same(a, b) -> bool:
    """Equal values, NaN equal to NaN (records carry NaN for "no depth")."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return a == b


def _same_rows(xs: list[dict], ys: list[dict]) -> bool:
    return len(xs) == len(ys) and all(
        x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
        for x, y in zip(xs, ys, strict=True)
    )


# Three random scenes, one viewpoint each, in chunks of one scene: three chunks over two worker
# processes that spawn, load the detector and render (about 15 s on a quiet machine, a minute
# when the machine is shared): slow.
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_workers_give_the_in_process_records_in_plan_order():
    tasks = overall.scene_tasks([], 1, 3, 1000, 1)
    methods = ("median", "centre_cluster")
    detector, note = load_detector()
    assert detector is not None, note
    here = overall.run_overall(tasks, methods, detector=detector, n_workers=1)
    before = os.environ.get("OPENBLAS_NUM_THREADS")
    run = overall.start_overall(tasks, methods, detector=detector, n_workers=2, chunk_scenes=1)
    try:
        assert run.executor is not None and len(run.futures) == 3
        # The workers were started with one BLAS thread; this process keeps its setting.
        assert run.executor.submit(os.getenv, "OPENBLAS_NUM_THREADS").result() == "1"
        assert os.environ.get("OPENBLAS_NUM_THREADS") == before
        pooled = overall.finish_overall(run)
    finally:
        run.cancel()
    assert run.executor is None
    assert here["records"] and _same_rows(here["records"], pooled["records"])
    assert _same_rows(here["detections"], pooled["detections"])
    assert [r["scene"] for r in pooled["records"]] == [r["scene"] for r in here["records"]]
    assert {r["scene"] for r in pooled["records"]} == {"random_1000", "random_1001", "random_1002"}


def test_cancel_stops_a_started_run():
    tasks = overall.scene_tasks([], 1, 4, 2000, 1)
    run = overall.start_overall(tasks, ("median",), n_workers=2, chunk_scenes=1)
    assert run.executor is not None
    run.cancel()
    assert run.executor is None
    run.cancel()  # twice is harmless


@pytest.mark.parametrize("grouped", [False, True])
def test_one_set_of_resamples_gives_each_statistic_its_own_interval(grouped):
    rng = np.random.default_rng(5)
    x = np.abs(rng.standard_t(3, 600))
    x[::37] = np.nan
    groups = np.repeat(np.arange(60), 10).astype(str) if grouped else None
    stats = ("median", "p90", "p95", "p99", "std", "mean")
    many = bootstrap_cis(x, stats, groups=groups, seed=3)
    for st in stats:
        assert many[st] == bootstrap_ci(x, st, groups=groups, seed=3), st
    assert all(math.isnan(v) for v in bootstrap_cis([math.nan], ("p99",))["p99"])
    with pytest.raises(ValueError, match="mode"):
        bootstrap_cis(x, ("median", "mode"))


def test_csv_writer_writes_what_dictwriter_writes(tmp_path):
    rows = [
        {"a": 1, "b": 0.123456789, "c": math.nan},
        {"b": np.float64(2.5e-7), "a": None, "d": True},  # other order, a new column
        {"c": "text, with comma", "a": 3},
        {},
    ]
    path = write_csv(rows, tmp_path / "t.csv")
    fields = list(dict.fromkeys(k for r in rows for k in r))
    ref = io.StringIO(newline="")
    w = csv.DictWriter(ref, fieldnames=fields)
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(v) for k, v in r.items()})
    assert path.read_bytes() == ref.getvalue().encode()


def test_fbm_skips_only_octaves_that_fade_to_nothing():
    """The fractal sum with a footprint against the plain formula: all octaves computed for
    every point, each weighted by its footprint fade (far points fade the fine octaves out)."""
    rng = np.random.default_rng(1)
    n = 5000
    x, y = rng.uniform(-20, 20, n), rng.uniform(0, 40, n)
    fp = np.concatenate([np.full(n // 2, 1e-4), rng.uniform(0.0, 0.05, n - n // 2)])
    fp = fp.astype(np.float32)
    for freq, octaves, seed in ((90.0, 2, 7), (6.0, 3, 8), (0.4, 3, 9)):
        ref = np.zeros(n, np.float32)
        amp, total = 1.0, 0.0
        for k in range(octaves):
            f = freq * 2.0**k
            noise = value_noise(x * f, y * f, seed + 7919 * k) - 0.5
            ref += amp * (noise * np.clip(1.5 - 2.0 * fp * f, 0.0, 1.0))
            total += amp
            amp *= 0.5
        got = fbm(x, y, seed, freq, octaves, fp)
        np.testing.assert_array_equal(got, ref / total)
    assert np.array_equal(fbm(x, y, 3, 1.0, 2), fbm(x, y, 3, 1.0, 2, np.zeros(n, np.float32)))


def test_progress_counts_from_when_the_background_work_began():
    """A bar opened after its work started in the background reports the time since then."""
    out = io.StringIO()
    with Progress(4, "overall", stream=out, t0=time.monotonic() - 100.0) as bar:
        bar.update(4)
    first, done = out.getvalue().splitlines()
    assert first == "overall: 4 steps ..."
    assert done.startswith("overall: done, 4 steps in 10") and done.endswith(" s")
