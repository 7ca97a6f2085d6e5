"""The benchmarks cannot rot silently: each runs for real in its ``--quick`` mode (slow tier) and
prints parseable ``result`` lines; a benchmark whose subject dies fails at once (default run).

The scripts are found by globbing ``benchmarks/``, so a new benchmark is tested without being
listed here; ``benchlib.py`` (their shared helper) and ``run_all.py`` (their runner) are not
benchmarks.
"""

from __future__ import annotations

import importlib.util
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import scaled

BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"
NOT_BENCHMARKS = {"benchlib.py", "run_all.py"}
SCRIPTS = sorted(p.name for p in BENCH_DIR.glob("*.py") if p.name not in NOT_BENCHMARKS)


def _benchlib():
    """``benchmarks/benchlib.py`` as a module (the folder is scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("benchlib", BENCH_DIR / "benchlib.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(argv: list[str], data: Path | None, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if data is not None:
        env["WASTEDEPTH_SHARED_DATA"] = str(data)
    return subprocess.run(
        [sys.executable, *argv], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_a_result_line_parses_back_to_what_was_printed(capsys):
    lib = _benchlib()
    line = lib.result("x_frame", [1.0, 2.0, 3.0, 4.0], "ms", 12.5, "frame / copy, medians")
    m = lib.RESULT_LINE.search(capsys.readouterr().out)
    assert m is not None and m.group(0) == line
    assert (m["name"], m["unit"], m["what"]) == ("x_frame", "ms", "frame / copy, medians")
    assert (float(m["min"]), float(m["median"]), float(m["ratio"])) == (1.0, 2.5, 12.5)


def test_a_subject_that_exits_fails_the_wait_at_once_naming_its_last_lines(tmp_path):
    lib = _benchlib()
    code = "import sys; print('starting'); sys.stderr.write('boom: bad flag\\n'); sys.exit(3)"
    with lib.Subjects(tmp_path) as subjects:
        subjects.start("subject", [sys.executable, "-c", code])
        t0 = time.monotonic()
        with pytest.raises(lib.SubjectExited) as e:
            subjects.wait_for(lambda: False, scaled(60), "something the subject never gives")
    assert time.monotonic() - t0 < scaled(30)  # not the 60 s wait: the exit ended it
    assert e.value.returncode == 3 and "boom: bad flag" in str(e.value)


def test_bench_restart_fails_fast_when_up_exits_on_a_bad_flag():
    """The bug of issue 25: up exited at once and the benchmark waited 180 s per round."""
    p = _run(
        [str(BENCH_DIR / "bench_restart.py"), "--quick", "--up-flag=--no-such-flag"],
        None,
        timeout=scaled(60),
    )
    assert p.returncode == 3, p.stderr
    assert "FAILED: up exited with status 2" in p.stderr
    assert "unrecognized arguments: --no-such-flag" in p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS)
def test_each_benchmark_runs_quick_and_prints_finite_ratios(script, shared_data):
    lib = _benchlib()
    p = _run([str(BENCH_DIR / script), "--quick"], shared_data, timeout=scaled(240))
    assert p.returncode == 0, (
        f"{script} exit {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    )
    results = list(lib.RESULT_LINE.finditer(p.stdout))
    assert results, f"{script} printed no result line:\n{p.stdout[-3000:]}"
    for m in results:
        assert math.isfinite(float(m["ratio"])), m.group(0)
        assert float(m["min"]) <= float(m["median"]) <= float(m["p99"]), m.group(0)


@pytest.mark.slow
def test_run_all_writes_a_table_of_the_medians_with_the_machine_and_load(tmp_path, shared_data):
    report = tmp_path / "b.md"
    argv = [str(BENCH_DIR / "run_all.py"), "--quick", "--rounds", "2", "--only", "bench_estimate"]
    p = _run([*argv, "--report", str(report)], shared_data, timeout=scaled(120))
    assert p.returncode == 0, p.stderr
    text = report.read_text()
    assert "quick mode" in text and f"on {os.cpu_count()} cores" in text
    row = next(s for s in text.splitlines() if s.startswith("| bench_estimate | estimate_"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert math.isfinite(float(cells[5].strip("*x")))  # the median ratio
    assert len(cells[6].split(", ")) == 2 and len(cells[7].split(", ")) == 2  # per run
