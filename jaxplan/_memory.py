"""How numpy asks the kernel for the memory of big arrays (a process-wide setting, made once).

numpy advises the kernel to back every array of 4 MiB or more with transparent huge pages
(``madvise(MADV_HUGEPAGE)``). Where the kernel then compacts memory synchronously on the first touch
of such a region (``/sys/kernel/mm/transparent_hugepage/defrag`` set to ``madvise`` or ``always``, the
usual default, and the machine's memory fragmented), each fresh big array stalls on its first touch
(BENCHMARKS.md, issue 17, the idle re-measurement after ``speed3``; ``benchmarks/bench_prepare.py``). A cloud's
preparation allocates a few such arrays per stage, so jaxplan turns the advice off when it first
prepares a cloud, unless ``JAXPLAN_HUGEPAGES=1`` asks to keep numpy's default.
"""

from __future__ import annotations

import os

_done = False


def _defrag_stalls() -> bool:
    """True when the kernel compacts synchronously for madvised regions (or cannot be asked)."""
    try:
        with open("/sys/kernel/mm/transparent_hugepage/defrag") as f:
            mode = f.read().split("[", 1)[1].split("]", 1)[0]
    except (OSError, IndexError):
        return False  # not Linux, or no THP: numpy's advice is a no-op there
    return mode in ("always", "madvise")


def no_hugepage_advice() -> bool:
    """Turn numpy's huge-page advice off once per process where it stalls; returns whether it is off."""
    global _done
    if _done:
        return True
    _done = True
    if os.environ.get("JAXPLAN_HUGEPAGES", "") == "1" or not _defrag_stalls():
        return False
    import numpy as np

    setter = getattr(getattr(getattr(np, "_core", None), "multiarray", None), "_set_madvise_hugepage", None)
    if setter is None:  # numpy < 2
        setter = getattr(getattr(getattr(np, "core", None), "multiarray", None), "_set_madvise_hugepage", None)
    if setter is None:
        return False
    setter(False)
    return True
