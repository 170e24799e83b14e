"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_configure(config):
    """The tests share compiled kernels through the persistent compile cache, as the ``jaxplan`` command does.

    Without it only tests that go through ``jaxplan.cli.main`` turned the cache on (in their own process),
    and each pytest-xdist worker compiled every kernel shape it met itself: most of the suite's time in CI,
    where the cache (``$JAXPLAN_CACHE_DIR``, ``.ci/run``: ``.jax-cache`` in the checkout) starts empty.
    A cache hit returns the same executable, so no result depends on it.
    """
    from jaxplan.aot import enable_compile_cache

    enable_compile_cache()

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
