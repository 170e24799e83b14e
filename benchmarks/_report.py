"""What the benchmark scripts share: the machine line, markdown tables, printing and saving a report."""

from __future__ import annotations

import os
import platform


def machine() -> str:
    """``machine: <cpu>, <n> CPU cores, JAX <version> on <platform>:<device>`` (cores this process may use)."""
    import jax

    dev = jax.devices()[0]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (f"machine: {platform.processor() or platform.machine()}, {cores} CPU cores, "
            f"JAX {jax.__version__} on {dev.platform}:{dev.device_kind}")


def table(header: list[str], align: str, rows: list[list[str]]) -> list[str]:
    """Lines of a markdown table; ``align`` has one letter per column, ``l`` (left) or ``r`` (right)."""
    line = lambda cells: "| " + " | ".join(cells) + " |"
    rule = "|" + "|".join("---" if a == "l" else "---:" for a in align) + "|"
    return [line(header), rule] + [line(r) for r in rows]


def publish(text: str, out: str | None) -> None:
    """Print a report and, with ``out``, write it there atomically."""
    print(text)
    if out:
        from jaxplan._atomic import write_text

        write_text(out, text + "\n")
