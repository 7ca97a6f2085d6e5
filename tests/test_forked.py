"""A function run in a forked child: its result or its error come back, its memory does not."""

from __future__ import annotations

import os

import pytest

from wastedepth.errors import CalibrationError, ConfigError
from wastedepth.forked import ForkedError, call_forked


def _rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def _load_and_measure(mb: int) -> tuple[int, float]:
    """The child's pid and how much its RSS grew (its own RSS at the start is not the parent's:
    a parent's regions marked not to be forked, such as a long test worker's, stay behind)."""
    at_start = _rss_mb()
    block = bytearray(os.urandom(1024)) * (mb * 1024)  # touched: in the RSS
    assert block[-1] == block[1023]
    return os.getpid(), _rss_mb() - at_start


def test_the_result_comes_back_and_the_memory_stays_in_the_child():
    before = _rss_mb()
    pid, child_grew = call_forked(_load_and_measure, 200)
    assert pid != os.getpid()
    assert child_grew > 150  # the child held the 200 MB ...
    assert _rss_mb() < before + 20  # ... this process never did


def _refuse(what: str):
    raise ConfigError(f"--flag: {what}")


def _refuse_calibration():
    raise CalibrationError("expected 9 numbers, got 8", source="calib.yaml", field="K")


def test_a_wastedepth_error_comes_back_as_itself_one_line():
    with pytest.raises(ConfigError, match=r"^--flag: bad value$"):
        call_forked(_refuse, "bad value")
    with pytest.raises(CalibrationError, match=r"^calib.yaml: K: expected 9 numbers, got 8$"):
        call_forked(_refuse_calibration)


def _bug():
    return {}["missing"]


def test_a_bug_comes_back_with_the_childs_traceback():
    with pytest.raises(ForkedError, match="(?s)_bug failed in its child.*KeyError: 'missing'"):
        call_forked(_bug)


def test_a_child_that_dies_is_named():
    with pytest.raises(ForkedError, match="ended without an answer .*killed by signal 9"):
        call_forked(_die)


def _die():
    os.kill(os.getpid(), 9)
