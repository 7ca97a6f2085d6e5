"""What ``wastedepth eval`` writes besides the results folder: the summary and the results page.

The two outputs live in their own modules; this one is the import path the CLI uses:

- :mod:`~wastedepth.eval.report.console`: :func:`print_summary`, the headline table on stdout;
- :mod:`~wastedepth.eval.report.page`: :func:`write_report`, the Markdown page
  (``docs/results.md``) and its pictures, with its sections in
  :mod:`~wastedepth.eval.report.sim` and :mod:`~wastedepth.eval.report.real`;
- :mod:`~wastedepth.eval.report.markdown`: :func:`md_table` and the cell format both share;
- :mod:`~wastedepth.eval.report.template`: the page's prose, the named blocks of
  ``results.md.tmpl`` that the section modules fill with the run's tables and numbers.

The paper's own numbers that the page quotes are in :mod:`wastedepth.eval.paper_reported`.
"""

from __future__ import annotations

from wastedepth.eval.report.console import print_summary
from wastedepth.eval.report.markdown import md_table
from wastedepth.eval.report.page import write_report
from wastedepth.eval.results import KITTI_GOAL_RATIO, PAPER_AVERAGE_40, SIM_GOAL_M

__all__ = [
    "KITTI_GOAL_RATIO",
    "PAPER_AVERAGE_40",
    "SIM_GOAL_M",
    "md_table",
    "print_summary",
    "write_report",
]
