"""The results page's prose as named blocks of ``results.md.tmpl``, filled with a run's values.

The format is the file's own, small enough to state here: a line ``%% name`` starts the block
``name``, which is every line after it up to the next ``%%`` line, exactly as written (blank
lines included), so what the file shows is what the page gets. ``$key`` / ``${key}`` inside a
block is a value the code computes (a table, a number, a picture line); ``$$`` is a dollar sign
(:class:`string.Template`). Lines before the first block are the file's notes.

Filling is strict both ways, so the code and the prose cannot drift apart silently: a key the
block names and the code does not give, or one the code gives and the block does not name, is a
``KeyError``.

>>> t = PageTemplate("notes\\n%% greet\\nHello, $who.\\n\\n%% word\\nthere\\n")
>>> t.fill("greet", who=t.phrase("word"))
'Hello, there.\\n\\n'
"""

from __future__ import annotations

import re
import string
from pathlib import Path

TEMPLATE = Path(__file__).with_name("results.md.tmpl")

_HEADER = re.compile(r"^%% (\w+)\n", re.MULTILINE)


class PageTemplate:
    """The blocks of one template text (see the module docstring)."""

    def __init__(self, text: str) -> None:
        parts = _HEADER.split(text)
        names, bodies = parts[1::2], parts[2::2]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"template: block(s) {', '.join(dup)} defined twice")
        self.blocks = {n: string.Template(b) for n, b in zip(names, bodies, strict=True)}

    @classmethod
    def load(cls, path: Path = TEMPLATE) -> PageTemplate:
        """The template of the results page (``results.md.tmpl`` beside this module)."""
        return cls(path.read_text(encoding="utf-8"))

    def fill(self, name: str, **values: object) -> str:
        """Block ``name`` with its ``$keys`` replaced by ``values`` (each given exactly once)."""
        block = self.blocks[name]
        wanted = set(block.get_identifiers())
        if wanted != set(values):
            missing, extra = sorted(wanted - set(values)), sorted(set(values) - wanted)
            raise KeyError(f"template block {name!r}: missing {missing}, unused {extra}")
        return block.substitute({k: str(v) for k, v in values.items()})

    def phrase(self, name: str, **values: object) -> str:
        """A one-line block filled, without its newline: a phrase to put inside a sentence."""
        text = self.fill(name, **values)
        if text.count("\n") != 1 or not text.endswith("\n"):
            raise ValueError(f"template block {name!r}: a phrase must be one line")
        return text[:-1]
