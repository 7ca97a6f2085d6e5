"""A parser for the flat YAML subset of OpenCV/ROS calibration files (no PyYAML dependency)."""

from __future__ import annotations

import re
from typing import Any

from wastedepth.errors import CalibrationError


def _yaml_scalar(s: str) -> Any:
    """A YAML plain or quoted scalar as None, bool, int, float (incl. ``.nan``/``.inf``) or str."""
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
        return s[1:-1]
    low = s.lower()
    if low in ("null", "~", ""):
        return None
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    if low in (".nan", "nan"):
        return float("nan")
    if low in (".inf", "inf", "+.inf"):
        return float("inf")
    if low in ("-.inf", "-inf"):
        return float("-inf")
    return s


def _strip_comment(line: str) -> str:
    """``line`` without its ``# comment`` (a ``#`` inside quotes is kept) and trailing spaces."""
    out, quote = [], None
    for ch in line:
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out).rstrip()


def parse_simple_yaml(text: str, *, source: str | None = None) -> dict[str, Any]:
    """Parse the flat YAML subset of OpenCV/ROS calibration files into nested dicts and lists.

    Supports indentation-nested mappings, scalars, flow lists ``[a, b, ...]`` (also spanning
    lines), block lists of scalars (``- a``), comments, the ``%YAML`` directive, ``---`` and
    ``!!tags`` (ignored). Anything else raises :class:`CalibrationError`.
    """
    lines: list[tuple[int, str, int]] = []
    raw = text.splitlines()
    i = 0
    while i < len(raw):
        line = _strip_comment(raw[i])
        lineno = i + 1
        i += 1
        if not line.strip() or line.lstrip().startswith("%") or line.strip() in ("---", "..."):
            continue
        # join a flow list that spans lines
        while line.count("[") > line.count("]") and i < len(raw):
            line += " " + _strip_comment(raw[i]).strip()
            i += 1
        if "\t" in line[: len(line) - len(line.lstrip())]:
            raise CalibrationError(f"line {lineno}: tabs in indentation", source=source)
        lines.append((len(line) - len(line.lstrip()), line.strip(), lineno))

    def value_of(s: str, lineno: int) -> Any:
        s = re.sub(r"^!!?[\w:.-]+\s*", "", s.strip())
        if s.startswith("["):
            if not s.endswith("]"):
                raise CalibrationError(f"line {lineno}: unterminated list", source=source)
            body = s[1:-1].strip()
            return [] if not body else [_yaml_scalar(x) for x in body.split(",") if x.strip()]
        if s.startswith("{"):
            raise CalibrationError(
                f"line {lineno}: flow mappings {{...}} are not supported", source=source
            )
        return _yaml_scalar(s)

    def block(pos: int, indent: int) -> tuple[Any, int]:
        if lines[pos][1].startswith("- ") or lines[pos][1] == "-":
            items = []
            while pos < len(lines) and lines[pos][0] == indent and lines[pos][1].startswith("-"):
                items.append(value_of(lines[pos][1][1:], lines[pos][2]))
                pos += 1
            return items, pos
        mapping: dict[str, Any] = {}
        while pos < len(lines) and lines[pos][0] == indent:
            ind, content, lineno = lines[pos]
            m = re.match(r"""^("[^"]*"|'[^']*'|[^:]+?)\s*:(\s+(.*))?$""", content)
            if not m:
                raise CalibrationError(
                    f"line {lineno}: expected 'key: value', got {content!r}", source=source
                )
            key = m.group(1).strip("\"'")
            rest = (m.group(3) or "").strip()
            pos += 1
            if re.fullmatch(r"(!!?[\w:.-]+)?", rest):  # nested block (maybe tagged)
                if pos < len(lines) and lines[pos][0] > ind:
                    mapping[key], pos = block(pos, lines[pos][0])
                elif pos < len(lines) and lines[pos][0] == ind and lines[pos][1].startswith("-"):
                    mapping[key], pos = block(pos, ind)
                else:
                    mapping[key] = None
            else:
                mapping[key] = value_of(rest, lineno)
        if pos < len(lines) and lines[pos][0] > indent:
            raise CalibrationError(f"line {lines[pos][2]}: unexpected indentation", source=source)
        return mapping, pos

    if not lines:
        raise CalibrationError("empty file", source=source)
    doc, pos = block(0, lines[0][0])
    if pos != len(lines) or not isinstance(doc, dict):
        raise CalibrationError(
            f"line {lines[min(pos, len(lines) - 1)][2]}: cannot parse", source=source
        )
    return doc
