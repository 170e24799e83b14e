"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# The suite runs XLA:CPU's loops op by op (jaxplan/_xla.py's option off): a single walk compiled into one kernel
# takes ~1.5x longer to compile, and the suite compiles hundreds of shapes on a cold cache (14:21 against 11:29
# cold, BENCHMARKS.md issue 17). The arithmetic is the same code either way; tests/test_planner.py::
# test_one_kernel_walk runs a process with the option on and compares its paths with these.
os.environ.setdefault("JAXPLAN_XLA_FLAGS", "off")


def pytest_configure(config):
    """The tests share compiled kernels through the persistent compile cache, as the ``jaxplan`` command does.

    Without it only tests that go through ``jaxplan.cli.main`` turned the cache on (in their own process),
    and each pytest-xdist worker compiled every kernel shape it met itself: most of the suite's time in CI,
    where the cache (``$JAXPLAN_CACHE_DIR``, ``.ci/run``: ``.jax-cache`` in the checkout) starts empty.
    A cache hit returns the same executable, so no result depends on it.
    """
    from jaxplan.aot import enable_compile_cache

    enable_compile_cache()
    # pytest-xdist's --dist loadfile hands out whole files, by default the files with the most tests first: the
    # slowest files (few, long tests: test_golden.py has one) then started last and one worker ran them alone at
    # the end. The files keep the order pytest_collection_modifyitems gives them (SLOWEST_FIRST).
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


#: The slowest test files, slowest first (seconds of a cold ``make test`` with --durations, summed per file:
#: BENCHMARKS.md "Test suite time"); the others follow in pytest's order. Starting the long files first lets the
#: two xdist workers end together. test_wound.py runs before test_golden.py: the golden murine plan then finds its
#: kernels compiled (the same model, tests/golden/record.py MURINE).
SLOWEST_FIRST = ("test_walk.py", "test_diff.py", "test_al.py", "test_layers.py", "test_planner.py", "test_wound.py",
                 "test_wound_scans.py", "test_tune.py", "test_reference.py", "test_experiments.py", "test_golden.py",
                 "test_toolpath.py", "test_robustness.py")


def pytest_collection_modifyitems(config, items):
    """Order the test files by :data:`SLOWEST_FIRST` (stable: within a file, and among the rest, pytest's order)."""
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))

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
