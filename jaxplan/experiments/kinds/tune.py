"""Kind ``tune``: the step size tuned by gradient (``jaxplan.tune_stp``) beside Eq. 5 and the paper's Table 1.

One case tunes ``stp`` (mm) for one planar zigzag (``spacing`` x ``length`` x ``width`` mm, centred on the
surface) on one built-in surface at ``density`` points/mm²: it minimises ``F = J + W L / stp`` by gradient
(``iterations`` value-and-gradient evaluations at most) and, for comparison, evaluates F at ``sweep``
log-spaced steps between the bounds in one vmapped call. The row holds the tuned stp, F and J, the number
of evaluations, Eq. 5's stp, the sweep's best stp and F, and how far the tuned F is above the sweep's
best (%): the issue's "within 1 %" criterion.

``report``: the optimal stp by gradient beside Eq. 5's and the paper's Table 1, and F against stp.
"""

from __future__ import annotations

import time
from typing import Literal

from pydantic import Field, field_validator

from ..report import fmt, md_table, saver
from ..schema import CaseParams, PaperRef, fixed, known_surface
from . import mapping

DISTRIBUTE = True


class Params(CaseParams):
    surface: str = Field("semi-ellipsoid", description="built-in surface (jaxplan.surfaces.SURFACES)")
    density: float | None = Field(None, gt=0, description="points per mm² (None: the surface's default)")
    noise: float = Field(0.0, ge=0, description="Gaussian noise along the normals, mm")
    spacing: float = Field(1.5, gt=0, description="zigzag pass spacing, mm")
    length: float = Field(6.0, gt=0, description="zigzag pass length, mm")
    width: float = Field(6.0, gt=0, description="zigzag extent across the passes, mm")
    offset_x: float = Field(0.0, description="the zigzag's centre from the surface's centre along x, mm")
    offset_y: float = Field(0.0, description="... along y, mm")
    weight: float | None = Field(None, gt=0, description="price W of one step (default jaxplan.tune.DEFAULT_WEIGHT)")
    solver: Literal["exact", "al"] = Field("exact", description="step solver")
    iterations: int = Field(30, ge=1, description="objective+gradient evaluations at most")
    min_stp: float | None = Field(None, gt=0, description="lower bound of stp, mm (default half Eq. 5's)")
    max_stp: float | None = Field(None, gt=0, description="upper bound of stp, mm (default twice Eq. 5's)")
    sweep: int = fixed(40, "F evaluated at this many log-spaced stp in the bounds, for comparison", ge=2)
    report: Literal["tune"] = fixed("tune", "the analysis drawn")

    @field_validator("surface")
    @classmethod
    def _known_surface(cls, v):
        return known_surface(v)


class Paper(PaperRef):
    table1: dict[str, mapping.Table1Row] = Field(default_factory=dict, description="Table 1 per surface name")


def group(p: Params):
    return (p.surface, p.density, p.noise, p.seed)


def run(cases: list[Params]) -> list[dict]:
    from ... import patterns, tune

    out = []
    for p in cases:
        cloud = mapping._cloud(p.surface, p.density, p.noise, p.seed)
        cx, cy = mapping._centre(cloud)
        uv = patterns.zigzag(p.spacing, p.length, p.width, center=(cx + p.offset_x, cy + p.offset_y))
        cfg = tune.TuneConfig(solver=p.solver, iterations=p.iterations, sweep=p.sweep, min_stp=p.min_stp,
                              max_stp=p.max_stp,
                              **({} if p.weight is None else {"weight": p.weight}))
        t0 = time.perf_counter()
        res = tune.tune_stp(cloud, uv, cfg)
        elapsed = time.perf_counter() - t0
        best = min(res.sweep, key=lambda r: r["objective"])
        out.append(dict(stp=res.stp, objective=res.objective, J=res.J, n_steps=res.n_steps,
                        evaluations=res.iterations, weight=res.weight, eq5_stp=res.eq5_stp,
                        bounds_mm=list(res.bounds), sweep_best_stp=best["stp"],
                        sweep_best_objective=best["objective"],
                        above_sweep_best_pct=100.0 * (res.objective / best["objective"] - 1.0),
                        density=cloud.density(), n_points=cloud.n, time_s=elapsed, sweep=res.sweep))
    return out


# ------------------------------------------------------------------------------------- reports
def report(config, rows):
    paper = config.paper
    tab = []
    for r in rows:
        p, m = r["params"], r["metrics"]
        ref = paper.table1.get(p["surface"])
        tab.append([p["surface"], f"{m['density']:.0f}", p["solver"], f"{m['stp']:.3f}", f"{m['eq5_stp']:.3f}",
                    f"{m['sweep_best_stp']:.3f}", fmt(ref.stp_mm if ref else None, ".3f"),
                    f"{m['objective']:.3e}", f"{m['sweep_best_objective']:.3e}",
                    f"{m['above_sweep_best_pct']:+.2f}", str(m["evaluations"]), f"{m['time_s']:.1f}"])
    out = ["## The optimal stp by gradient, beside Eq. 5 and the paper's Table 1", "",
           "F(stp) = J(stp) + W L / stp minimised by Adam on log stp (`jaxplan.tune_stp`), against the best of a "
           "dense sweep of F in the same bounds (vmapped, 12 stp per call); "
           f"W = {fmt(rows[0]['metrics']['weight'], 'g')} "
           "(jaxplan.tune.DEFAULT_WEIGHT unless the config sets it). The issue's criterion: the tuned F within 1% "
           "of the sweep's best, in at most 30 evaluations.", "",
           md_table(["surface", "points/mm²", "solver", "tuned stp (mm)", "Eq. 5 stp (mm)", "sweep best stp (mm)",
                     "paper stp (mm)", "tuned F", "sweep best F", "F above best (%)", "evaluations", "time (s)"],
                    tab)]
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]
    figs = {"tune_F.png": saver(lambda fig: _draw(fig, rows, paper), figsize=(4.4 * len(rows), 3.6))}
    return "\n".join(out), figs


def _draw(fig, rows, paper):
    for k, r in enumerate(rows):
        p, m = r["params"], r["metrics"]
        ax = fig.add_subplot(1, len(rows), k + 1)
        sw = sorted(m["sweep"], key=lambda x: x["stp"])
        s = [x["stp"] for x in sw]
        ax.plot(s, [x["objective"] for x in sw], "-", color="k", label="F (sweep)")
        ax.plot(s, [x["J"] for x in sw], "--", color="tab:blue", label="J")
        ax.plot([m["stp"]], [m["objective"]], "o", color="tab:red", label=f"tuned {m['stp']:.3g}")
        ax.axvline(m["eq5_stp"], color="tab:green", lw=1, label=f"Eq. 5 {m['eq5_stp']:.3g}")
        ref = paper.table1.get(p["surface"])
        if ref:
            ax.axvline(ref.stp_mm, color="0.3", ls="-.", lw=0.8, label=f"paper {ref.stp_mm:.3g}")
        ax.set_xscale("log")
        ax.set_xlabel("stp (mm)")
        ax.set_ylabel("F = J + W L / stp")
        ax.set_title(f"{p['surface']} ({m['density']:.0f} points/mm²)")
        ax.legend(fontsize=7)
