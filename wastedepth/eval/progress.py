"""A tiny progress bar on stderr (tqdm is not a dependency).

On a terminal it redraws one line in place; elsewhere (CI logs, pipes) it prints one line when a
task starts and one when it ends, so logs stay short.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress of ``total`` steps named ``desc``; use as a context manager.

    Args:
        total: number of steps (0 = unknown).
        desc: what is being done, shown before the bar.
        stream: where to write (default stderr).
        enabled: False = print nothing at all.
        t0: ``time.monotonic()`` when the work began (default: now), for work that started
            in the background before its bar opens.
    """

    def __init__(
        self,
        total: int,
        desc: str,
        *,
        stream: TextIO | None = None,
        enabled: bool = True,
        t0: float | None = None,
    ):
        self.total, self.desc, self.n = int(total), desc, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.monotonic() if t0 is None else float(t0)
        self._last = 0.0

    def __enter__(self) -> Progress:
        if self.enabled and not self.tty:
            print(f"{self.desc}: {self.total} steps ...", file=self.stream, flush=True)
        return self

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.tty and (time.monotonic() - self._last > 0.1 or self.n >= self.total):
            self._last = time.monotonic()
            self._draw()

    def _draw(self, end: str = "") -> None:
        el = time.monotonic() - self.t0
        if self.total:
            frac = min(self.n / self.total, 1.0)
            bar = "#" * int(frac * 28) + "-" * (28 - int(frac * 28))
            eta = el / frac - el if frac > 0 else 0.0
            line = f"\r{self.desc:<28} [{bar}] {self.n}/{self.total} {el:5.1f}s eta {eta:4.0f}s"
        else:
            line = f"\r{self.desc:<28} {self.n} {el:5.1f}s"
        self.stream.write(line + end)
        self.stream.flush()

    def __exit__(self, *exc) -> None:
        if not self.enabled:
            return
        if self.tty:
            self._draw("\n")
        else:
            print(
                f"{self.desc}: done, {self.n} steps in {time.monotonic() - self.t0:.1f} s",
                file=self.stream,
                flush=True,
            )
