"""The results page's template (``wastedepth/eval/report/results.md.tmpl``) and the paper's
numbers (``wastedepth/eval/paper_reported.py``): strict filling, every block used, every number
of the paper written once."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from wastedepth.eval import paper_reported
from wastedepth.eval.paper_reported import PAPER
from wastedepth.eval.report import real, sim
from wastedepth.eval.report.template import PageTemplate
from wastedepth.eval.results import PAPER_AVERAGE_40, Results

REPO = Path(__file__).resolve().parents[1]
REPORT = REPO / "wastedepth/eval/report"


def test_fill_is_strict_both_ways():
    t = PageTemplate("notes\n%% a\nx $one, ${two}$$\n%% b\nline one\nline two\n")
    assert t.fill("a", one=1, two="2") == "x 1, 2$\n"
    with pytest.raises(KeyError, match=r"missing \['two'\]"):
        t.fill("a", one=1)
    with pytest.raises(KeyError, match=r"unused \['three'\]"):
        t.fill("a", one=1, two=2, three=3)
    with pytest.raises(ValueError, match="one line"):
        t.phrase("b")
    with pytest.raises(ValueError, match="defined twice"):
        PageTemplate("%% a\nx\n%% a\ny\n")


def test_blocks_keep_their_blank_lines_and_the_notes_stay_out():
    t = PageTemplate("a note\n%% head\n# Title\n\n$body\n\n%% tail\nend\n")
    assert set(t.blocks) == {"head", "tail"}
    assert t.fill("head", body="text") + t.fill("tail") == "# Title\n\ntext\n\nend\n"


def test_every_block_of_the_page_is_used_and_every_used_block_exists():
    t = PageTemplate.load()
    code = "\n".join(p.read_text() for p in REPORT.glob("*.py") if p.name != "template.py")
    used = set(re.findall(r"""t\.(?:fill|phrase)\(\s*"(\w+)\"""", code))
    for a, b in re.findall(r't\.phrase\("(\w+)" if [^"]+ else "(\w+)"\)', code):
        used |= {a, b}
    used |= {f"worst_{k}" for k in real.WORST_SETS}  # t.phrase(f"worst_{key}")
    assert used - set(t.blocks) == set(), "blocks the code fills but the template lacks"
    assert set(t.blocks) - used == set(), "blocks of the template nothing fills"


def _results(tmp_path, **tables) -> Results:
    res = Results(tmp_path)
    res.data.update(tables)
    return res


def test_experiment_sections_quote_the_paper_from_its_table(tmp_path):
    t = PageTemplate.load()
    row = {"variant": "mask", "median_m": 0.01, "mean_m": 0.02, "std_m": 0.003, "n": 6}
    e2 = sim._experiment2(t, _results(tmp_path, exp2_summary=[dict(row, coverage=1.0)]), {})
    assert e2 == (
        "### Experiment 2 (6 objects): mask vs 40 %-box average\n\n"
        "| variant | median | mean | std | n | coverage |\n"
        "|---|---|---|---|---|---|\n"
        "| mask | 0.0100 | 0.0200 | 0.0030 | 6 | 1.0000 |\n\n"
        "Paper: 0.0218 ± 0.0079 m (mask) vs 0.0219 ± 0.0078 m (YOLOv5-small box).\n\n\n"
    )
    assert sim._experiment2(t, _results(tmp_path), {}) == ""
    e3 = {"operating_point": "conf 0.25", "method": "average", "recall": 1.0}
    text = sim._experiment3(t, _results(tmp_path, exp3_summary=[e3]), {"exp3_fig11": "img/x.png"})
    assert f"YOLOv5-small {PAPER['exp3_small'].text()};" in text
    assert text.endswith("![Fig 11](img/x.png)\n\n")


def test_the_paper_numbers_are_written_once():
    """Each number of the paper's table appears in code only in paper_reported.py."""
    assert PAPER_AVERAGE_40 == PAPER["table3"].median_m == 0.0298
    numbers = {f"{v:.4f}" for r in PAPER.values() for v in (r.median_m, r.std_m) if v is not None}
    home = Path(paper_reported.__file__).resolve()
    hits = []
    for root in ("wastedepth", "services", "schemas", "benchmarks", "tools"):
        for f in (REPO / root).rglob("*"):
            if f.suffix not in (".py", ".tmpl") or f.resolve() == home:
                continue
            text = f.read_text(encoding="utf-8")
            hits += [f"{f.relative_to(REPO)}: {n}" for n in numbers if n in text]
    assert not hits, "the paper's numbers belong in wastedepth/eval/paper_reported.py"
