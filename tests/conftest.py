"""Shared fixtures: where the real test data lives, and skips with a reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# The project's real data lies beside the checkout (../shared/data), on CI too.
SHARED_DATA = Path(os.environ.get("WASTEDEPTH_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared test data not found at {SHARED_DATA} (set WASTEDEPTH_SHARED_DATA)")
    return SHARED_DATA
