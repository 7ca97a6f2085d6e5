"""No function over 80 lines outside ``benchmarks/`` (issue 23), checked on every default run."""

from __future__ import annotations

import importlib.util
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Long functions left in files that other work edits heavily; each is to be split by its owner.
# The test fails when one of these is no longer long, so the list only shrinks (now empty).
KNOWN: set[str] = set()


def _tool():
    spec = importlib.util.spec_from_file_location(
        "long_functions", REPO / "tools/long_functions.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, mod)  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


def test_no_new_function_over_80_lines():
    tool = _tool()
    found = tool.long_functions([REPO / r for r in tool.ROOTS], base=REPO)
    keys = {x.key for x in found}
    new = [f"{x.lines} lines: {x.path}:{x.line} {x.qualname}" for x in found if x.key not in KNOWN]
    assert not new, "split these by job (python tools/long_functions.py):\n" + "\n".join(new)
    assert not KNOWN - keys, f"no longer over 80 lines, drop from KNOWN: {sorted(KNOWN - keys)}"


def test_counts_def_to_last_line_with_methods_and_nested(tmp_path):
    def body(n: int) -> str:
        return "".join(f"    x{i} = {i}\n" for i in range(n))

    src = (
        "def short():\n"
        + body(79)  # 80 lines: at the limit, not over
        + "@decorator\ndef long():\n"
        + body(80)  # 81 lines from the def
        + "class C:\n"
        + textwrap.indent("def method():\n" + body(81), "    ")
        + "def outer():\n    def inner():\n"
        + textwrap.indent(body(81), "    ")
    )
    (tmp_path / "m.py").write_text(src)
    found = _tool().long_functions([tmp_path], base=tmp_path)
    assert [(x.qualname, x.lines) for x in found] == [
        ("outer", 83),
        ("C.method", 82),
        ("outer.inner", 82),
        ("long", 81),
    ]
    assert found[-1].key == "m.py::long" and found[-1].line == 82


def test_cli_exit_status(tmp_path, capsys):
    (tmp_path / "ok.py").write_text("def f():\n    return 1\n")
    tool = _tool()
    assert tool.main([str(tmp_path)]) == 0
    assert tool.main(["--limit", "1", str(tmp_path)]) == 1
    assert "ok.py:1 f" in capsys.readouterr().out
