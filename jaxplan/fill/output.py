"""The fill's outputs: per wound a CSV, a JSON and a figure, a summary, a table, and the demo (mm)."""

from __future__ import annotations

from ..results import metrics_json
from ..toolpath import clean_json
from .plan import plan_wound
from .result import WoundPlan


def write_outputs(plans: list[WoundPlan], out_dir, figures: bool = True, extra: dict | None = None) -> dict:
    """Write DIR/wound_k.csv, wound_k.ply (the tool path), wound_k.json, wound_k.png and summary.json;
    returns the summary."""
    from pathlib import Path

    from .._atomic import write_json
    from ..toolpath import from_wound_plan, write_toolpath, write_toolpath_ply

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for plan in plans:
        k = plan.wound.index
        m = dict(plan.metrics)
        if plan.skipped is None:
            tp = from_wound_plan(plan)  # the one tool-path record: CSV + PLY (jaxplan.toolpath)
            write_toolpath(out / f"wound_{k}.csv", tp, json_sidecar=False)
            write_toolpath_ply(out / f"wound_{k}.ply", tp)
            m.update(csv=f"wound_{k}.csv", ply=f"wound_{k}.ply", toolpath=tp.header())
            if figures:
                from ..wound_figures import plot_wound

                plot_wound(plan, out / f"wound_{k}.png")
                m["figure"] = f"wound_{k}.png"
        write_json(out / f"wound_{k}.json", metrics_json(m))
        rows.append({key: m.get(key) for key in ("wound", "label", "area_mm2", "coverage", "gap_area_mm2",
                                                 "overfill_area_mm2", "n_waypoints", "n_passes", "n_strokes",
                                                 "time_s", "skipped", "csv", "figure")})
    summary = dict(units="mm", n_wounds=len(plans), n_planned=sum(1 for p in plans if p.skipped is None),
                   wounds=rows)
    if plans and plans[0].params is not None:
        summary["parameters"] = plans[0].params.as_dict()
    if extra:
        summary.update(extra)
    write_json(out / "summary.json", clean_json(summary))
    return summary


def table(plans: list[WoundPlan]) -> str:
    """A printable table of the plans."""
    head = f"{'wound':>5} {'area mm2':>9} {'coverage':>9} {'gap mm2':>8} {'overfill':>9} {'passes':>6} {'waypts':>7} {'time s':>7}"
    lines = [head]
    for p in plans:
        m = p.metrics
        if p.skipped:
            lines.append(f"{p.wound.index:>5} skipped: {p.skipped}")
            continue
        lines.append(
            f"{p.wound.index:>5} {m['area_mm2']:9.1f} {100 * (m['coverage'] or 0):8.2f}% {m['gap_area_mm2']:8.2f} "
            f"{m['overfill_area_mm2']:9.2f} {m['n_passes']:6d} {m['n_waypoints']:7d} {m['time_s']:7.2f}"
        )
    return "\n".join(lines)


def demo_wounds(out_dir, density: float = 6.0, width: float = 0.5, seed: int = 0) -> str:
    """Plan every wound of the murine-back model, write the outputs under ``out_dir``, return a table.

    The demo uses a 0.5 mm filament (line_space 0.5 mm) so that it runs in a
    few seconds; the outputs are those of ``jaxplan fill --layers 1`` (CSV, JSON and a
    figure per wound, summary.json).
    """
    from ..murine import murine_back

    cloud, info = murine_back(density=density, noise=0.02, seed=seed)
    plans = plan_wound(cloud, width=width)
    write_outputs(plans, out_dir, extra=dict(model="murine-back", density=density, noise=0.02))
    return f"murine-back wounds (conformal zigzag, width {width:.2f} mm):\n" + table(plans)
