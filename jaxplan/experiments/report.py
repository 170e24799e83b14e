"""Helpers for the kinds' reports: markdown tables, number formats, matplotlib figures written whole."""

from __future__ import annotations

import math


def fmt(v, spec: str = ".3g") -> str:
    """A number for a table ('-' for None)."""
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    if isinstance(v, (int, float)):
        return format(v, spec)
    return str(v)


def md_table(header: list[str], rows: list[list]) -> str:
    """A markdown table (cells are already strings or are formatted with :func:`fmt`)."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(c if isinstance(c, str) else fmt(c) for c in r) + " |")
    return "\n".join(out) + "\n"


def plt():
    """matplotlib.pyplot on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot

    return pyplot


def saver(draw, figsize=(8, 4)):
    """A figure writer ``writer(path)`` for the runner: ``draw(fig)`` fills a new figure, then PNG to ``path``."""

    def write(path):
        p = plt()
        fig = p.figure(figsize=figsize)
        try:
            draw(fig)
            fig.tight_layout()
            fig.savefig(path, dpi=110, format="png")
        finally:
            p.close(fig)

    return write


def ratio(ours, paper) -> str:
    """'0.5x' style ratio of ours to the paper's figure."""
    if ours is None or paper in (None, 0):
        return "-"
    return f"{ours / paper:.2g}x"
