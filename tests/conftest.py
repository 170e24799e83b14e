"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

#: The real scans live beside the checkout (../shared/data/wounds); never copied into the repo.
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "wounds"


@pytest.fixture
def real_scan_path():
    """``real_scan_path(name)`` -> path of a real scan, or skip when ../shared/data is absent."""

    def get(name: str) -> str:
        path = DATA / name
        if not path.exists():
            pytest.skip(f"real scan {name} not found under {DATA} (../shared/data is absent)")
        return str(path)

    return get
