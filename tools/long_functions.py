"""List the functions and methods longer than 80 lines (issue 23: none outside ``benchmarks/``).

    python tools/long_functions.py                 # wastedepth/ services/ schemas/ tools/
    python tools/long_functions.py --limit 60 wastedepth/eval

A function's length is from its ``def`` line to its last line (docstring and nested functions
included, decorators not). Prints one ``lines path:line qualname`` row per function over the limit,
longest first; exits 1 if there is any. ``tests/test_long_functions.py`` runs it on every default
test run, so a new long function fails the tests.
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOTS = ("wastedepth", "services", "schemas", "tools")
LIMIT = 80


@dataclass(frozen=True)
class LongFunction:
    """A function over the limit: its file (as given), first line, dotted name and length."""

    path: str
    line: int
    qualname: str
    lines: int

    @property
    def key(self) -> str:
        """``path::qualname``, stable across edits that move the function."""
        return f"{self.path}::{self.qualname}"


def functions(tree: ast.AST) -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """Every function and method of ``tree`` with its dotted name (``Class.method``,
    ``outer.inner``), in source order."""
    out = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                out.append((prefix + child.name, child))
                walk(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                walk(child, f"{prefix}{child.name}.")
            else:
                walk(child, prefix)

    walk(tree, "")
    return out


def long_functions(paths: list[Path], limit: int = LIMIT, base: Path | None = None) -> list:
    """The :class:`LongFunction` of the ``.py`` files under ``paths`` (files or folders) longer
    than ``limit`` lines, longest first; paths are relative to ``base`` when given."""
    files = sorted(f for p in paths for f in ([p] if p.is_file() else p.rglob("*.py")))
    found = []
    for f in files:
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        name = (f.relative_to(base) if base else f).as_posix()
        for qual, node in functions(tree):
            n = node.end_lineno - node.lineno + 1
            if n > limit:
                found.append(LongFunction(name, node.lineno, qual, n))
    return sorted(found, key=lambda x: (-x.lines, x.path, x.line))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="*", type=Path, help=f"default: {' '.join(ROOTS)}")
    parser.add_argument("--limit", type=int, default=LIMIT, help=f"lines (default {LIMIT})")
    args = parser.parse_args(argv)
    found = long_functions(args.paths or [Path(r) for r in ROOTS], args.limit)
    for x in found:
        print(f"{x.lines:4d} {x.path}:{x.line} {x.qualname}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
