"""Rewrite references to the modules that issue 23's layout step moved: imports, dotted paths in
strings and docs (``-m wastedepth.x``, ``monkeypatch.setattr("wastedepth.x.f", ...)``), file paths
(``wastedepth/x.py``), and the wire models renamed so that they no longer share a class name with
the numpy containers (``schemas.Detections`` -> ``DetectionsMsg``, ...).

    python tools/relayout.py wastedepth services schemas tests benchmarks tools docs README.md
    python tools/relayout.py --check .        # list what would change (exit 1 if any)
    python tools/relayout.py --git-mv         # move the files themselves (as the layout commit did)
    python tools/relayout.py --ruff PATHS...  # then ruff's import order and format on what changed
    python tools/relayout.py --resolve        # in a conflicted merge: the mechanical conflicts

Arguments are files or folders (walked for ``.py .md .toml .json5 .yaml .yml .txt .cfg .ini .sh``
and extension-less scripts such as ``.ci/run``). Idempotent: text already on the new layout is left
as it is, so it can be run on a branch made before or after the move, before or after a merge.

What it rewrites, and what it does not:

- ``from P import a, b as c``: each name that is an old module (``from wastedepth import viz``) is
  imported from its new home under its old local name (``from wastedepth.viz import draw as viz``);
  names imported from an old module move with it (``from wastedepth.rosmsg import f``). A statement
  may be split in two; run ``ruff check --select I --fix`` on the changed files to re-sort.
- dotted paths ``wastedepth.rosmsg[.name]`` anywhere (code, strings, comments, prose), matched on
  whole dotted names: ``wastedepth.rosmsgs`` or ``x.wastedepth.rosmsg`` are not touched. The two
  old modules whose path is now a package (``wastedepth.viz``, ``wastedepth.recording``) are
  rewritten where the old module is meant without doubt (imports, ``wastedepth.viz.colorize``) but
  not as a bare word (a doc naming the package ``wastedepth.viz`` is right as it is);
  ``--check`` lists those bare mentions for a person to read.
- file paths ``wastedepth/rosmsg.py`` (and the renamed doc ``docs/recording.md``).
- the renamed classes, in Python only and only as names (tokenize): in the module that defines
  them, and in a file that imports them from their module (``from wastedepth.schemas.messages
  import Detections``), or reaches them through it (``messages.Detections``,
  ``wastedepth.schemas.Detections``). The wire ``type`` strings (``"Detections"``) are the wire
  format and stay. A file that binds one such name from two places is reported, not rewritten.
"""

from __future__ import annotations

import argparse
import io
import re
import shutil
import subprocess
import sys
import tokenize
from pathlib import Path


def _root() -> Path:
    """The work tree this is run in (the script may be a copy taken from another branch)."""
    out = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True)
    return Path(out.stdout.strip()) if out.returncode == 0 else Path.cwd()


# old dotted module -> new dotted module (the complete list of the layout step).
MODULES: dict[str, str] = {
    # sources/ takes the decoders that only it uses
    "wastedepth.rosmsg": "wastedepth.sources.rosmsg",
    "wastedepth.velodyne": "wastedepth.sources.velodyne_packets",
    "wastedepth.realsense_frames": "wastedepth.sources.realsense_frames",
    "wastedepth.clock": "wastedepth.sources.clock",
    # used by calib_formats (json_intrinsics) and sources alike, and a calibration format itself
    "wastedepth.realsense_calib": "wastedepth.calib_formats.realsense",
    # recording/: one name each
    "wastedepth.recording": "wastedepth.recording.core",
    "wastedepth.recording_mcap": "wastedepth.recording.mcap_file",
    "wastedepth.foxglove": "wastedepth.recording.foxglove_views",
    "wastedepth.io.recording": "wastedepth.io.recorded_folder",
    # trust/: certificates, access control, TLS
    "wastedepth.certs": "wastedepth.trust.certs",
    "wastedepth.acl": "wastedepth.trust.acl",
    "wastedepth.secure": "wastedepth.trust.secure",
    "wastedepth.tls_defaults": "wastedepth.trust.tls_defaults",
    # commands/up/: the command (its __init__, so `wastedepth.commands.up` stays) and its helpers
    "wastedepth.live_table": "wastedepth.commands.up.live_table",
    "wastedepth.rivals": "wastedepth.commands.up.rivals",
    # viz/: the pictures of the pipeline and the figure helpers of the eval
    "wastedepth.viz": "wastedepth.viz.draw",
    "wastedepth.eval.figures": "wastedepth.viz.figures",
    # eval/ grouped: report/ (the page; report.py is the package's __init__), plots/ (plots.py is
    # its __init__), real/ (the real data sets: KITTI, the litter frames, RGB-D; not "datasets",
    # which is wastedepth.datasets, the labelled image sets)
    "wastedepth.eval.report_account": "wastedepth.eval.report.account",
    "wastedepth.eval.report_console": "wastedepth.eval.report.console",
    "wastedepth.eval.report_detector": "wastedepth.eval.report.detector",
    "wastedepth.eval.report_format": "wastedepth.eval.report.markdown",
    "wastedepth.eval.report_page": "wastedepth.eval.report.page",
    "wastedepth.eval.report_real": "wastedepth.eval.report.real",
    "wastedepth.eval.report_sim": "wastedepth.eval.report.sim",
    "wastedepth.eval.plot_draw": "wastedepth.eval.plots.draw",
    "wastedepth.eval.plot_heatmap": "wastedepth.eval.plots.heatmap",
    "wastedepth.eval.kitti": "wastedepth.eval.real.kitti",
    "wastedepth.eval.kitti_files": "wastedepth.eval.real.kitti_files",
    "wastedepth.eval.kitti_truth": "wastedepth.eval.real.kitti_truth",
    "wastedepth.eval.kitti_cv": "wastedepth.eval.real.kitti_cv",
    "wastedepth.eval.lidar_rings": "wastedepth.eval.real.lidar_rings",
    "wastedepth.eval.litter": "wastedepth.eval.real.litter",
    "wastedepth.eval.chessboard": "wastedepth.eval.real.chessboard",
    "wastedepth.eval.rgbd_real": "wastedepth.eval.real.rgbd",
}

# old file -> new file, for every module above and the files that moved without a new dotted name.
FILES: dict[str, str] = {
    **{o.replace(".", "/") + ".py": n.replace(".", "/") + ".py" for o, n in MODULES.items()},
    "wastedepth/commands/up.py": "wastedepth/commands/up/__init__.py",
    "docs/recording.md": "docs/recorded_folder.md",
    "wastedepth/eval/report.py": "wastedepth/eval/report/__init__.py",
    "wastedepth/eval/plots.py": "wastedepth/eval/plots/__init__.py",
    # pyproject's per-file ignore of the page's prose
    "wastedepth/eval/report_{page,sim,real,account}.py": (
        "wastedepth/eval/report/{page,sim,real,account}.py"
    ),
}

# new packages and their __init__.py (commands/up's is the command itself, moved there).
PACKAGES = {
    "wastedepth/recording": '''
"""Wire recordings: what ``wastedepth record`` writes and a replay reads back.

:mod:`.core` says what a recording is and how a replay rewrites its messages (no I/O),
:mod:`.mcap_file` writes and reads it as an MCAP file (the ``record`` extra), and
:mod:`.foxglove_views` turns wire messages into Foxglove's JSON messages for ``--view`` channels
and the live view. A recorded simulator folder is something else:
:mod:`wastedepth.io.recorded_folder`.
"""
'''.lstrip("\n"),
    "wastedepth/trust": '''
"""Who may talk to whom: certificates (:mod:`.certs`), the router's access control generated from
the roles (:mod:`.acl`), and the TLS settings laid over a Zenoh config (:mod:`.secure`);
:mod:`.tls_defaults` holds the names and defaults that ``--help`` needs without ``cryptography``
(the ``secure`` extra).
"""
'''.lstrip("\n"),
    "wastedepth/viz": '''
"""Pictures for people: :mod:`.draw` draws the pipeline (projected and fused depth, boxes with
their depth, colour bars), :mod:`.figures` composes figures from them (labels, overlays, stacks).
Images in and out, nothing written to files.
"""
'''.lstrip("\n"),
    "wastedepth/commands/up": None,
    "wastedepth/eval/report": None,
    "wastedepth/eval/plots": None,
    "wastedepth/eval/real": '''
"""The real data sets of the evaluation: the KITTI object samples (:mod:`.kitti_files` on disk,
:mod:`.kitti_truth` their labels, :mod:`.lidar_rings` rings for scans without them, :mod:`.kitti`
the LiDAR-only depth, :mod:`.kitti_cv` leave-one-frame-out), the litter frame and the chessboard
seen by a VLP-16 (:mod:`.litter`, :mod:`.chessboard`) and the RGB-D frames (:mod:`.rgbd`).
"""
'''.lstrip("\n"),
}

# (modules that export the class, old name, new name); the first module is where it is defined.
_WIRE = ("wastedepth.schemas.messages", "wastedepth.schemas", "schemas.messages", "schemas")
CLASSES: list[tuple[tuple[str, ...], str, str]] = [
    (_WIRE, "Detections", "DetectionsMsg"),
    (_WIRE, "LidarScan", "LidarScanMsg"),
    (_WIRE, "ObjectDepths", "ObjectDepthsMsg"),
    (("wastedepth.io.recorded_folder", "wastedepth.io.recording"), "Recording", "RecordedFolder"),
]
# files that define a renamed class (every bare use there is the class)
DEFINED_IN = {
    "Detections": "schemas/messages.py",
    "LidarScan": "schemas/messages.py",
    "ObjectDepths": "schemas/messages.py",
    "Recording": "wastedepth/io/recording.py",
}

SUFFIXES = {".py", ".md", ".toml", ".json5", ".yaml", ".yml", ".txt", ".cfg", ".ini", ".sh", ""}
SKIP_DIRS = {".git", ".venv", "__pycache__", "node_modules", ".mypy_cache", ".ruff_cache"}

# Old paths that are now packages: the children of the new package, never to be rewritten again.
_CHILDREN: dict[str, set[str]] = {}
for _old in MODULES:
    _CHILDREN[_old] = {
        n[len(_old) + 1 :].split(".")[0] for n in MODULES.values() if n.startswith(_old + ".")
    }
PACKAGED = {o for o, c in _CHILDREN.items() if c}  # wastedepth.viz, wastedepth.recording

_ID = r"[A-Za-z_][A-Za-z0-9_]*"


def _dotted_re(old: str) -> re.Pattern[str]:
    """``old`` as a whole dotted name, optionally followed by ``.attr`` (group 2)."""
    return re.compile(rf"(?<![\w.])({re.escape(old)})(?:\.({_ID}))?(?![\w])")


_DOTTED = [(old, _dotted_re(old)) for old in sorted(MODULES, key=len, reverse=True)]


def _new_dotted(old: str, attr: str | None, bare_ok: bool) -> str | None:
    """The new text for ``old[.attr]``, or None to leave it."""
    if attr is not None and attr in _CHILDREN[old]:
        return None  # already the new layout: wastedepth.viz.draw
    if attr is None and old in PACKAGED and not bare_ok:
        return None  # a bare wastedepth.viz may name the new package
    new = MODULES[old]
    return new if attr is None else f"{new}.{attr}"


def rewrite_dotted(text: str, bare_ok: bool = False) -> str:
    for old, pat in _DOTTED:

        def sub(m: re.Match[str], old: str = old) -> str:
            attr = m.group(2)
            new = _new_dotted(old, attr, bare_ok)
            return m.group(0) if new is None else new

        text = pat.sub(sub, text)
    return text


def rewrite_paths(text: str) -> str:
    for old, new in sorted(FILES.items(), key=lambda kv: len(kv[0]), reverse=True):
        text = re.sub(rf"(?<![\w.]){re.escape(old)}(?![\w])", new, text)
    return text


# --- from P import ... -------------------------------------------------------------------------

_FROM = re.compile(
    rf"^(?P<indent>[ \t]*)from[ \t]+(?P<mod>{_ID}(?:\.{_ID})*)[ \t]+import[ \t]+"
    r"(?P<names>\((?:[^()]*)\)|(?:[^\n\\#]|\\\n)+)(?P<comment>[ \t]*#[^\n]*)?$",
    re.M,
)
_IMPORT = re.compile(r"^(?P<indent>[ \t]*)import[ \t]+(?P<rest>[^\n#]+)", re.M)


def _split_names(raw: str) -> list[tuple[str, str | None]] | None:
    body = raw.strip()
    if body.startswith("("):
        body = body[1:-1]
    body = re.sub(r"#[^\n]*", "", body).replace("\\\n", " ")
    out = []
    for item in body.split(","):
        item = item.strip()
        if not item:
            continue
        parts = item.split()
        if len(parts) == 1:
            out.append((parts[0], None))
        elif len(parts) == 3 and parts[1] == "as":
            out.append((parts[0], parts[2]))
        else:
            return None
    return out


def _fmt_from(indent: str, mod: str, names: list[tuple[str, str | None]], comment: str) -> str:
    items = [n if a is None or a == n else f"{n} as {a}" for n, a in names]
    line = f"{indent}from {mod} import {', '.join(items)}{comment}"
    if len(line) <= 100:
        return line
    body = "".join(f"{indent}    {i},\n" for i in items)
    return f"{indent}from {mod} import ({comment}\n{body}{indent})"


def _target(mod: str, name: str) -> tuple[str, str]:
    """Where ``from mod import name`` comes from on the new layout: (module, name)."""
    full = f"{mod}.{name}"
    if full in MODULES:  # the name is an old module
        pkg, _, leaf = MODULES[full].rpartition(".")
        return pkg, leaf
    if mod in MODULES and not (mod in PACKAGED and name in _CHILDREN[mod]):
        return MODULES[mod], name  # a name of an old module
    return mod, name


def rewrite_from_imports(text: str) -> str:
    def sub(m: re.Match[str]) -> str:
        names = _split_names(m.group("names"))
        if names is None:
            return m.group(0)
        mod = m.group("mod")
        groups: dict[str, list[tuple[str, str | None]]] = {}
        changed = False
        for name, alias in names:
            tmod, tname = _target(mod, name)
            if (tmod, tname) != (mod, name):
                changed = True
                if tname != name and alias is None:
                    alias = name  # keep the local name the code uses
            groups.setdefault(tmod, []).append((tname, alias))
        if not changed:
            return m.group(0)
        comment = f"  {m.group('comment').strip()}" if m.group("comment") else ""
        return "\n".join(
            _fmt_from(m.group("indent"), tm, ns, comment if i == 0 else "")
            for i, (tm, ns) in enumerate(groups.items())
        )

    return _FROM.sub(sub, text)


def rewrite_imports(text: str) -> str:
    """``import wastedepth.viz`` (a bare old path that is now a package, in an import statement)."""

    def sub(m: re.Match[str]) -> str:
        return m.group("indent") + "import " + rewrite_dotted(m.group("rest"), bare_ok=True)

    return _IMPORT.sub(sub, text)


# --- class renames (Python, by token) ----------------------------------------------------------


def _bindings(tree_text: str, exporters: tuple[str, ...], old: str) -> tuple[bool, bool, set[str]]:
    """(binds the old name from an exporter, binds it from elsewhere too, module aliases)."""
    ours = other = False
    aliases: set[str] = set()
    for m in _FROM.finditer(tree_text):
        names = _split_names(m.group("names")) or []
        mod = m.group("mod")
        for name, alias in names:
            if mod in exporters and name == old and (alias is None or alias == old):
                ours = True
            elif name == old and (alias is None or alias == old):
                other = True
            if f"{mod}.{name}" in exporters:
                aliases.add(alias or name)
    for m in _IMPORT.finditer(tree_text):
        for part in m.group("rest").split(","):
            bits = part.split()
            if bits and bits[0] in exporters:
                aliases.add(bits[2] if len(bits) == 3 else bits[0])
    return ours, other, aliases


def rename_classes(text: str, rel: str, warn) -> str:
    for exporters, old, new in CLASSES:
        if old not in text:
            continue
        defining = rel.endswith(DEFINED_IN[old]) or rel.endswith(FILES.get(DEFINED_IN[old], "#"))
        ours, other, aliases = _bindings(text, exporters, old)
        if defining:
            ours, other = True, False
        if ours and other:
            warn(
                f"{rel}: binds {old} from two modules; rename its uses of the one from "
                f"{exporters[0]} to {new} by hand"
            )
            continue
        # an aliased import (`import LidarScan as Wire`) has only the imported name renamed
        text = _rename_tokens(text, old, new, ours, aliases, exporters)
    return text


def _rename_tokens(text, old, new, bare, aliases, exporters) -> str:
    try:
        toks = list(tokenize.generate_tokens(io.StringIO(text).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError):
        return text
    lines = text.splitlines(keepends=True)
    edits: list[tuple[int, int, int]] = []  # (row, col, end col)
    for i, t in enumerate(toks):
        if t.type != tokenize.NAME or t.string != old:
            continue
        prev = toks[i - 1] if i else None
        if prev is not None and prev.string == ".":
            chain = _chain_before(toks, i - 1)
            if chain in aliases or chain in exporters:
                edits.append((t.start[0], t.start[1], t.end[1]))
            continue
        where = _import_from_module(toks, i)
        if where is not None:  # an imported name: ours only from its own module
            if where in exporters:
                edits.append((t.start[0], t.start[1], t.end[1]))
        elif bare and not (i + 1 < len(toks) and toks[i + 1].string == "=" and _in_call(toks, i)):
            edits.append((t.start[0], t.start[1], t.end[1]))
    for row, c0, c1 in reversed(edits):
        s = lines[row - 1]
        lines[row - 1] = s[:c0] + new + s[c1:]
    out = "".join(lines)
    # `from schemas.messages import LidarScanMsg as LidarScanMsg` -> `... import LidarScanMsg`
    return re.sub(rf"\b{new} as {new}\b", new, out)


def _chain_before(toks, dot_index: int) -> str:
    parts: list[str] = []
    j = dot_index - 1
    while j >= 0 and toks[j].type == tokenize.NAME:
        parts.append(toks[j].string)
        if j >= 1 and toks[j - 1].string == ".":
            j -= 2
        else:
            break
    return ".".join(reversed(parts))


def _import_from_module(toks, i: int) -> str | None:
    """The module of `from <module> import ..., <token i>, ...`, or None if token i is not one."""
    j = i - 1
    while j >= 0 and toks[j].string != "import":
        if toks[j].type in (tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
            return None
        if toks[j].type == tokenize.NAME and toks[j].string in ("from", "def", "class"):
            return None
        j -= 1
    k = j - 1
    parts: list[str] = []
    while k >= 0 and toks[k].string != "from":
        if toks[k].type in (tokenize.NEWLINE, tokenize.NL, tokenize.INDENT, tokenize.DEDENT):
            return None
        parts.append(toks[k].string)
        k -= 1
    return "".join(reversed(parts)) if k >= 0 and j >= 1 else None


def _in_call(toks, i: int) -> bool:
    depth = 0
    for j in range(i - 1, -1, -1):
        s = toks[j].string
        if s in ")]}":
            depth += 1
        elif s in "([{":
            if depth == 0:
                return s == "("
            depth -= 1
        elif toks[j].type == tokenize.NEWLINE:
            return False
    return False


_QUALIFIED_CLASS = [
    (re.compile(rf"(?<![\w.])((?:wastedepth\.)?schemas(?:\.messages)?\.){old}(?![\w])"), new)
    for _, old, new in CLASSES[:3]
] + [
    (
        re.compile(r"(?<![\w.])(wastedepth\.io\.(?:recording|recorded_folder)\.)Recording(?!\w)"),
        "RecordedFolder",
    )
]


def rename_qualified(text: str) -> str:
    """``schemas.Detections`` / ``wastedepth.schemas.messages.Detections`` in any text."""
    for pat, new in _QUALIFIED_CLASS:
        text = pat.sub(lambda m, new=new: m.group(1) + new, text)
    return text


# --- files -------------------------------------------------------------------------------------


def rewrite(text: str, rel: str, warn=lambda s: None) -> str:
    if rel.endswith(".py"):
        text = rename_classes(text, rel, warn)
        text = rewrite_from_imports(text)
        text = rewrite_imports(text)
    text = rewrite_dotted(text)
    text = rewrite_paths(text)
    return rename_qualified(text)


def bare_mentions(text: str) -> list[str]:
    """Bare ``wastedepth.viz`` / ``wastedepth.recording`` left (the package, or the old module?)."""
    out = []
    for old in PACKAGED:
        for m in _dotted_re(old).finditer(text):
            if m.group(2) is None:
                out.append(f"{text.count(chr(10), 0, m.start()) + 1}: {old}")
    return out


def iter_files(args: list[str]):
    for a in args:
        p = Path(a)
        if p.is_file():
            yield p
        elif p.is_dir():
            for f in sorted(p.rglob("*")):
                if f.is_file() and not SKIP_DIRS & set(f.parts) and f.suffix in SUFFIXES:
                    if f.suffix == "" and not _is_script(f):
                        continue
                    yield f
        else:
            print(f"relayout: no such file or folder: {a}", file=sys.stderr)


def _is_script(f: Path) -> bool:
    try:
        return f.open("rb").read(2) == b"#!"
    except OSError:
        return False


def git_mv() -> None:
    """The moves of the layout commit, and the new packages' __init__.py, in this work tree."""
    root = _root()
    for pkg in PACKAGES:
        (root / pkg).mkdir(parents=True, exist_ok=True)
    for old, new in FILES.items():
        if (root / old).exists() and not (root / new).exists():
            subprocess.run(["git", "-C", str(root), "mv", old, new], check=True)
            print(f"moved {old} -> {new}")
    for pkg, text in PACKAGES.items():
        init = root / pkg / "__init__.py"
        if text is not None and not init.exists():
            init.write_text(text, encoding="utf-8")
            subprocess.run(["git", "-C", str(root), "add", str(init)], check=True)
            print(f"wrote {pkg}/__init__.py")


def _ruff(files: list[str]) -> None:
    """The project's import order and format on what was rewritten (a split import, a longer
    name); lines still over the limit are then listed by ``ruff check``."""
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    subprocess.run([ruff, "check", "--select", "I", "--fix", "-q", *files], check=False)
    subprocess.run([ruff, "format", "-q", *files], check=False)
    out = subprocess.run(
        [ruff, "check", "-q", "--select", "E501", "--output-format", "concise", *files],
        capture_output=True,
        text=True,
    ).stdout
    _wrap_long_lines(out)
    subprocess.run([ruff, "check", "-q", *files], check=False)


def _wrap_long_lines(report: str) -> None:
    """Lines of text (a docstring's, a comment's) that a longer module path pushed past the
    limit: the words past it onto a line of their own, at the same indent."""
    rows: dict[str, list[int]] = {}
    for line in report.splitlines():
        m = re.match(r"(.+?):(\d+):\d+: E501", line)
        if m:
            rows.setdefault(m.group(1), []).append(int(m.group(2)))
    for name, nums in rows.items():
        text = Path(name).read_text(encoding="utf-8")
        prose = _prose_rows(text)
        lines = text.split("\n")
        for r in sorted(nums, reverse=True):
            s = lines[r - 1]
            if r not in prose:
                continue  # code or a one-line string: left for a person
            cut = s.rfind(" ", 0, 100)
            if cut <= len(s) - len(s.lstrip()):
                continue
            indent = " " * (len(s) - len(s.lstrip()))
            prefix = indent + ("# " if s.lstrip().startswith("# ") else "")
            lines[r - 1 : r] = [s[:cut], prefix + s[cut + 1 :]]
        Path(name).write_text("\n".join(lines), encoding="utf-8")


def _prose_rows(text: str) -> set[int]:
    """Rows that are a comment of their own or inside a triple-quoted string (not its first)."""
    rows: set[int] = set()
    try:
        for t in tokenize.generate_tokens(io.StringIO(text).readline):
            if t.type == tokenize.COMMENT and not t.line[: t.start[1]].strip():
                rows.add(t.start[0])
            elif t.type == tokenize.STRING and t.string.lstrip("rbuRBU").startswith(('"""', "'''")):
                rows.update(range(t.start[0] + 1, t.end[0] + 1))
                if t.start[0] != t.end[0]:
                    rows.add(t.start[0])  # a docstring's first line, the quotes opening it
    except (tokenize.TokenError, SyntaxError):
        return set()
    return rows


def _ruff_text(text: str, rel: str) -> str:
    """:func:`_ruff`'s import order, format and wrapping on a text, as if it were file ``rel``."""
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))

    def run(*args: str) -> str:
        out = subprocess.run(
            [ruff, *args, "--stdin-filename", rel, "-"], input=text, capture_output=True, text=True
        )
        return out.stdout if out.returncode in (0, 1) and out.stdout else text

    text = run("check", "--select", "I", "--fix", "-q")
    text = run("format", "-q")
    report = subprocess.run(
        [
            ruff,
            "check",
            "-q",
            "--select",
            "E501",
            "--output-format",
            "concise",
            "--stdin-filename",
            rel,
            "-",
        ],
        input=text,
        capture_output=True,
        text=True,
    ).stdout
    lines, prose = text.split("\n"), _prose_rows(text)
    for r in sorted(
        (int(m.group(1)) for m in re.finditer(r":(\d+):\d+: E501", report)), reverse=True
    ):
        row = lines[r - 1]
        cut = row.rfind(" ", 0, 100)
        if r in prose and cut > len(row) - len(row.lstrip()):
            indent = " " * (len(row) - len(row.lstrip()))
            prefix = indent + ("# " if row.lstrip().startswith("# ") else "")
            lines[r - 1 : r] = [row[:cut], prefix + row[cut + 1 :]]
    return "\n".join(lines)


def resolve() -> int:
    """After merging a branch made before the layout step: each conflicted file whose layout side
    is exactly this script's rewrite of the merge base (no hand edit there) is resolved as the
    rewrite of the other side, whole, and staged; the rest is listed for a person."""
    root = _root()
    out = subprocess.run(
        ["git", "-C", str(root), "diff", "--name-only", "--diff-filter=U"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    left = 0
    for rel in out:
        stages = {}
        for n in (1, 2, 3):
            r = subprocess.run(
                ["git", "-C", str(root), "show", f":{n}:{rel}"], capture_output=True, text=True
            )
            stages[n] = r.stdout if r.returncode == 0 else None
        base, ours, theirs = stages[1], stages[2], stages[3]
        if None in (base, ours, theirs):
            print(f"by hand: {rel} (added or deleted on one side)")
            left += 1
            continue

        def full(text: str, rel: str = rel) -> str:
            new = rewrite(text, str(root / rel))
            return _ruff_text(new, rel) if rel.endswith(".py") else new

        if full(base) != ours:
            print(f"by hand: {rel} (the layout side has edits of its own here)")
            left += 1
            continue
        (root / rel).write_text(full(theirs), encoding="utf-8")
        subprocess.run(["git", "-C", str(root), "add", rel], check=True)
        print(f"resolved {rel}")
    return 1 if left else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="*", help="files or folders to rewrite")
    ap.add_argument("--check", action="store_true", help="list what would change, write nothing")
    ap.add_argument("--git-mv", action="store_true", help="git mv the old files to the new places")
    ap.add_argument(
        "--ruff",
        action="store_true",
        help="then re-sort imports and format the rewritten .py files with ruff",
    )
    ap.add_argument(
        "--resolve",
        action="store_true",
        help="in a conflicted merge: resolve each file whose layout side is only "
        "this script's rewrite (see resolve()); list the others",
    )
    a = ap.parse_args(argv)
    if a.resolve:
        return resolve()
    if a.git_mv:
        git_mv()
    changed = 0
    rewritten: list[str] = []
    for f in iter_files(a.paths):
        if f.resolve() == Path(__file__).resolve():
            continue  # this file names every old path on purpose
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        rel = f.resolve().as_posix()
        new = rewrite(text, rel, warn=lambda s: print(f"relayout: {s}", file=sys.stderr))
        if a.check:
            for line in bare_mentions(new):
                print(f"{f}:{line} (bare: the package, or the old module?)")
        if new != text:
            changed += 1
            print(f"{'would rewrite' if a.check else 'rewrote'} {f}")
            if not a.check:
                f.write_text(new, encoding="utf-8")
                rewritten += [str(f)] if f.suffix == ".py" else []
    if a.ruff and rewritten:
        _ruff(rewritten)
    return 1 if a.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
