"""What the benchmarks in this folder share: the line each published number is printed on, the
machine's load, ``--quick``, and the processes a benchmark measures (its *subjects*), whose exit
fails the benchmark at once instead of leaving it to wait out its timeouts.

Each benchmark prints its detail as it likes and, for every number it publishes, one line::

    result NAME: min A  median B  p99 C UNIT  ratio R (WHAT R IS)

(:func:`result`), which ``run_all.py`` and ``tests/test_benchmarks.py`` read with
:data:`RESULT_LINE`. R compares the number with a baseline measured in the same run, so that it
means something on a busy machine. A benchmark that cannot measure exits non-zero with one
``FAILED:`` line on stderr (:func:`run_main`); with a subject's exit, its status and the last
lines it wrote.

The scripts import this module as a sibling (``python benchmarks/bench_x.py`` puts the
script's folder first on ``sys.path``), from any working directory.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

# The project's real data beside the checkout (../shared/data), or where WASTEDEPTH_SHARED_DATA
# says (as for the tests: tests/conftest.py).
_BESIDE = Path(__file__).resolve().parents[2] / "shared" / "data"
DATA = Path(os.environ.get("WASTEDEPTH_SHARED_DATA", _BESIDE))

RESULT_LINE = re.compile(
    r"^result (?P<name>\S+): min (?P<min>\S+)  median (?P<median>\S+)  p99 (?P<p99>\S+) "
    r"(?P<unit>\S+)  ratio (?P<ratio>\S+)x \((?P<what>.*)\)$",
    re.M,
)


def result(name: str, values: Sequence[float], unit: str, ratio: float, what: str) -> str:
    """Print (and return) the published line of ``values`` (in ``unit``) and their ``ratio`` to
    the same run's baseline, described by ``what`` (e.g. ``"frame / copy, medians"``)."""
    v = np.asarray(values, float)
    if v.size:
        lo, med, p99 = v.min(), np.median(v), np.percentile(v, 99)
    else:
        lo = med = p99 = math.nan
    line = (
        f"result {name}: min {lo:.4g}  median {med:.4g}  p99 {p99:.4g} {unit}  "
        f"ratio {ratio:.3g}x ({what})"
    )
    print(line, flush=True)
    return line


def load() -> str:
    """The 1, 5 and 15 minute load averages, for printing beside a number."""
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def add_quick(parser: argparse.ArgumentParser) -> None:
    """The ``--quick`` flag: few iterations and small sizes, seconds in all, the same lines."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a run of seconds (few iterations, small sizes) that prints the same lines; "
        "for checking that the benchmark works, not for its numbers",
    )


class BenchFailed(RuntimeError):
    """The benchmark could not measure what it measures; the message says why."""


class TimedOut(BenchFailed):
    """What a benchmark waited for did not come in time (every subject still running)."""


class SubjectExited(BenchFailed):
    """A process the benchmark measures ended while the benchmark still needed it."""

    def __init__(self, name: str, returncode: int, tail: str):
        self.name, self.returncode, self.tail = name, returncode, tail
        super().__init__(f"{name} exited with status {returncode}; its last lines:\n{tail}")


def tail(path: Path, lines: int = 12) -> str:
    """The last ``lines`` lines of the file at ``path`` (indented), or a note that it is empty."""
    try:
        text = Path(path).read_text(errors="replace").rstrip()
    except OSError as e:
        return f"    (cannot read {path}: {e})"
    if not text:
        return f"    ({path} is empty)"
    return "\n".join("    " + s for s in text.splitlines()[-lines:])


class Subjects:
    """The processes a benchmark measures: started with their stderr (and stdout, unless piped)
    in ``log_dir/NAME.log``, and watched: :meth:`check`, :meth:`wait_for` and :meth:`sleep`
    raise :class:`SubjectExited` as soon as one ends that was not :meth:`release` d.
    :meth:`close` (or leaving the ``with``) stops those still running with SIGINT, then SIGKILL."""

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._procs: list[tuple[str, subprocess.Popen, Path]] = []
        self._watched: set[int] = set()

    def start(
        self, name: str, argv: Sequence[str], *, stdout: int | None = None, **popen
    ) -> subprocess.Popen:
        """Start ``argv`` as subject ``name``; ``stdout=subprocess.PIPE`` keeps its stdout for
        the caller (its stderr still goes to the log). Other keywords go to ``Popen``."""
        log_path = self.log_dir / f"{name}.log"
        n = 1
        while log_path.exists():  # a second process of the same name keeps its own log
            n += 1
            log_path = self.log_dir / f"{name}-{n}.log"
        log = open(log_path, "wb")  # noqa: SIM115 (the child holds it; closed below)
        popen.setdefault("stdin", subprocess.DEVNULL)
        try:
            p = subprocess.Popen(
                list(argv),
                stdout=log if stdout is None else stdout,
                stderr=log,
                **popen,
            )
        finally:
            log.close()
        self._procs.append((name, p, log_path))
        self._watched.add(p.pid)
        return p

    def log_of(self, p: subprocess.Popen) -> Path:
        return next(path for _, q, path in self._procs if q is p)

    def release(self, p: subprocess.Popen) -> None:
        """Stop watching ``p``: it is about to end on purpose (killed, or told to finish)."""
        self._watched.discard(p.pid)

    def watch(self, p: subprocess.Popen) -> None:
        """Watch ``p`` again."""
        self._watched.add(p.pid)

    def check(self) -> None:
        """Raise :class:`SubjectExited` for the first watched subject that has ended."""
        for name, p, log_path in self._procs:
            if p.pid in self._watched and p.poll() is not None:
                self._watched.discard(p.pid)
                raise SubjectExited(name, p.returncode, tail(log_path))

    def wait_for(
        self, predicate: Callable[[], object], timeout: float, what: str, period: float = 0.05
    ):
        """Poll ``predicate`` until truthy (returned); raise :class:`SubjectExited` when a
        subject ends first, :class:`TimedOut` naming ``what`` (and every subject's last lines)
        after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            v = predicate()
            if v:
                return v
            self.check()
            left = deadline - time.monotonic()
            if left <= 0:
                logs = "\n".join(f"  {n}:\n{tail(path, 6)}" for n, _, path in self._procs)
                raise TimedOut(f"timed out after {timeout:.0f} s waiting for {what}\n{logs}")
            time.sleep(min(period, left))

    def sleep(self, seconds: float) -> None:
        """``time.sleep(seconds)``, raising :class:`SubjectExited` as soon as a subject ends."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.check()
            time.sleep(min(0.05, left))
        self.check()

    def close(self, timeout: float = 10.0) -> None:
        """SIGINT to every subject still running, then SIGKILL to those not gone in
        ``timeout`` s."""
        for _, p, _ in self._procs:
            self._watched.discard(p.pid)
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for _, p, _ in self._procs:
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def __enter__(self) -> Subjects:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_main(main: Callable[[], int | None]) -> int:
    """Run a benchmark's ``main``; a :class:`BenchFailed` becomes one ``FAILED:`` message on
    stderr and exit status 3 (argparse's bad flags stay 2)."""
    try:
        return main() or 0
    except BenchFailed as e:
        print(f"{Path(sys.argv[0]).name}: FAILED: {e}", file=sys.stderr, flush=True)
        return 3
