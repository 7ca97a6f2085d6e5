"""Run every benchmark in this folder several times and write its published numbers as one table.

Each benchmark prints its published numbers as ``result`` lines (``benchlib.RESULT_LINE``: min,
median, p99 and a ratio to a baseline measured in the same run). This runs each benchmark
``--rounds`` times (default 3) one after the other, and for every number writes the median over
the runs of its median, p99 and ratio, the ratio of each run, and the machine's 1-minute load
average as each run started and ended (the machine is shared: read the ratios, and the load
beside them). The header names the date, the commit, the machine (cores, CPU model) and whether
the runs were ``--quick`` (seconds each: they check that the benchmarks work; their numbers are
noisy and not for publishing).

A benchmark that fails (a non-zero exit: its subject died, it timed out, it printed no result)
gets a FAILED row naming why, the others still run, and this exits 1.

    python benchmarks/run_all.py --quick --rounds 1
    python benchmarks/run_all.py --report                  # docs/benchmarks.md
    python benchmarks/run_all.py --only bench_fusion,bench_restart --report /tmp/b.md
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from benchlib import RESULT_LINE

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DEFAULT_REPORT = REPO / "docs" / "benchmarks.md"


@dataclass(frozen=True)
class Bench:
    """One benchmark run: its label, script, flags of a full run and flags kept with --quick."""

    label: str
    script: str
    full: tuple[str, ...] = ()
    always: tuple[str, ...] = ()


# The full runs' flags are those that give the README's numbers (each benchmark's defaults
# unless noted); ``{work}`` is a folder kept for the whole run (depth_tail's frame cache).
BENCHMARKS = (
    Bench("bench_fusion", "bench_fusion.py"),
    Bench("bench_estimate", "bench_estimate.py"),
    Bench("bench_lidars", "bench_lidars.py"),
    Bench("bench_detect", "bench_detect.py"),
    Bench("bench_record", "bench_record.py"),
    Bench("bench_ingest", "bench_ingest.py"),
    Bench("bench_tls", "bench_tls.py"),
    Bench("bench_services", "bench_services.py", ("--seconds", "60")),
    Bench(
        "bench_services --query-rate-only",
        "bench_services.py",
        ("--query-seconds", "10"),
        ("--query-rate-only",),
    ),
    Bench("bench_tail", "bench_tail.py", ("--seconds", "60")),
    Bench("bench_tail --busy", "bench_tail.py", ("--seconds", "60"), ("--busy",)),
    Bench("bench_fleet", "bench_fleet.py"),
    Bench("bench_restart", "bench_restart.py", ("--rounds", "3", "--cold")),
    Bench("bench_memory", "bench_memory.py"),
    Bench("depth_tail", "depth_tail.py", ("--cache", "{work}/depth_tail")),
)


@dataclass
class Run:
    """One run of a benchmark: its results (name -> parsed fields), loads, seconds, failure."""

    results: dict[str, dict[str, str]] = field(default_factory=dict)
    load_start: float = float("nan")
    load_end: float = float("nan")
    seconds: float = 0.0
    failed: str | None = None


def run_once(bench: Bench, quick: bool, work: Path, timeout: float) -> Run:
    flags = ["--quick", *bench.always] if quick else [*bench.full, *bench.always]
    flags = [f.replace("{work}", str(work)) for f in flags]
    argv = [sys.executable, str(HERE / bench.script), *flags]
    run = Run(load_start=os.getloadavg()[0])
    t0 = time.monotonic()
    try:
        p = subprocess.run(
            argv,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
    except subprocess.TimeoutExpired:
        run.failed = f"no exit within {timeout:.0f} s"
        p = None
    run.seconds = time.monotonic() - t0
    run.load_end = os.getloadavg()[0]
    if p is not None:
        for m in RESULT_LINE.finditer(p.stdout):
            run.results[m["name"]] = m.groupdict()
        if p.returncode != 0:
            lines = [s for s in p.stderr.strip().splitlines() if s.strip()]
            why = next((s for s in lines if "FAILED" in s or "error" in s.lower()), None)
            run.failed = f"exit {p.returncode}: " + (why or (lines[-1] if lines else "no stderr"))
        elif not run.results:
            run.failed = "printed no result line"
    return run


def _num(runs: list[Run], name: str, key: str) -> float:
    v = [float(r.results[name][key]) for r in runs if name in r.results]
    return statistics.median(v) if v else float("nan")


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def table(all_runs: dict[str, list[Run]]) -> list[str]:
    rows = [
        "| benchmark | number | median | p99 | unit | ratio | ratio per run | "
        "load at each run (1 min, start-end) | ratio of what |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, runs in all_runs.items():
        loads = ", ".join(f"{r.load_start:.1f}-{r.load_end:.1f}" for r in runs)
        names = list(dict.fromkeys(n for r in runs for n in r.results))
        for name in names:
            per_run = ", ".join(
                _fmt(float(r.results[name]["ratio"])) if name in r.results else "-" for r in runs
            )
            first = next(r.results[name] for r in runs if name in r.results)
            rows.append(
                f"| {label} | {name} | {_fmt(_num(runs, name, 'median'))} | "
                f"{_fmt(_num(runs, name, 'p99'))} | {first['unit']} | "
                f"**{_fmt(_num(runs, name, 'ratio'))}x** | {per_run} | {loads} | "
                f"{first['what'].replace('|', '/')} |"
            )
        for i, r in enumerate(runs):
            if r.failed:
                why = r.failed.replace("|", "/")
                rows.append(f"| {label} | FAILED (run {i + 1}) | | | | | | {loads} | {why} |")
    return rows


def report(all_runs: dict[str, list[Run]], quick: bool, rounds: int, started: datetime) -> str:
    loads = " ".join(f"{x:.2f}" for x in os.getloadavg())
    cmd = "benchmarks/run_all.py" + (" --quick" if quick else "") + f" --rounds {rounds}"
    lines = [
        "# Benchmarks" + (" (quick mode: noisy, not for publishing)" if quick else ""),
        "",
        f"Written by `{cmd}` from {started:%Y-%m-%d %H:%M} to "
        f"{datetime.now(UTC):%H:%M} UTC at commit `{commit()}`, on {os.cpu_count()} cores "
        f"({cpu_model()}); load average at the end {loads}.",
        "",
    ]
    if quick:
        lines += [
            "**Quick mode**: every benchmark ran with `--quick` (few iterations, small sizes, "
            "seconds each), which checks that it works and prints its numbers. These numbers "
            "are noisy and on a shared machine; do not publish them. A full run: "
            "`benchmarks/run_all.py --report`.",
            "",
        ]
    lines += [
        f"Each number is the median over {rounds} run(s) of the benchmark of its median, its "
        "p99 and its ratio to a baseline measured in the same run (the last column says which); "
        "the ratio of each run and the 1-minute load average as each run started and ended "
        "stand beside it. See docs/DEVELOPING.md (Benchmarks).",
        "",
        *table(all_runs),
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="every benchmark with --quick")
    ap.add_argument("--rounds", type=int, default=3, help="runs of each benchmark (default 3)")
    ap.add_argument(
        "--report",
        nargs="?",
        type=Path,
        const=DEFAULT_REPORT,
        metavar="PATH",
        help=f"write the table there (default {DEFAULT_REPORT.relative_to(REPO)})",
    )
    ap.add_argument(
        "--only", help="comma-separated labels, of " + ", ".join(b.label for b in BENCHMARKS)
    )
    ap.add_argument(
        "--timeout", type=float, help="seconds a run may take (default 300 quick, 3600 full)"
    )
    args = ap.parse_args()
    chosen = BENCHMARKS
    if args.only:
        want = [s.strip() for s in args.only.split(",")]
        unknown = set(want) - {b.label for b in BENCHMARKS}
        if unknown:
            ap.error(f"unknown benchmarks {sorted(unknown)}")
        chosen = tuple(b for b in BENCHMARKS if b.label in want)
    timeout = args.timeout or (300.0 if args.quick else 3600.0)
    started = datetime.now(UTC)
    all_runs: dict[str, list[Run]] = {b.label: [] for b in chosen}
    with tempfile.TemporaryDirectory(prefix="run-all-") as tmp:
        for i in range(args.rounds):
            for b in chosen:
                r = run_once(b, args.quick, Path(tmp), timeout)
                all_runs[b.label].append(r)
                state = f"FAILED {r.failed}" if r.failed else f"{len(r.results)} results"
                print(
                    f"round {i + 1} {b.label}: {state} in {r.seconds:.0f} s "
                    f"(load {r.load_start:.1f}-{r.load_end:.1f})",
                    flush=True,
                )
    text = report(all_runs, args.quick, args.rounds, started)
    print("\n" + text)
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(text)
        print(f"written to {args.report}")
    return 1 if any(r.failed for runs in all_runs.values() for r in runs) else 0


if __name__ == "__main__":
    raise SystemExit(main())
