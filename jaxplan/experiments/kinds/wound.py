"""Kind ``wound``: the zigzag fill generated directly on a wound (``jaxplan.plan_wounds``), mm, mm².

One case plans every wound of one cloud (or only wound ``wound``): the built-in ``murine-back`` model (four
labelled wounds), another built-in surface with a disc of radius ``disc_radius`` labelled as the wound, or a real scan
(``scan``: a file, or a name in the wound data folder: ``$JAXPLAN_WOUND_DATA``, else
``../shared/data/wounds`` beside the checkout). Cases with the same fill parameters are planned in
one batched call (all their wounds in one ``plan_wounds``). The row holds per-wound metrics and their
summary: coverage ``S_e/S_d``, gaps ``S_h``, overfill, pass spacing, the chord mismatch (largest
distance of a chord's midpoint from the surface: the paper's Fig. 11c), and with ``compare_projection``
the same for the projected bounding-box zigzag (``plan_projection``).

``report``: ``coverage`` (the fill against the projected zigzag per wound) or ``params``
(Fig. 11: the effect of point_space, line_space and indentation).
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from ..report import fmt, md_table, saver
from ..schema import CaseParams, PaperRef, fixed, known_surface

DISTRIBUTE = True


def data_dir() -> Path:
    """Where ``scan`` names are looked up (and the tests and benchmarks find the real scans):
    ``$JAXPLAN_WOUND_DATA``, else ``shared/data/wounds`` beside the checkout, in it, or beside a folder above it
    (a git worktree's checkout), the first that exists."""
    env = os.environ.get("JAXPLAN_WOUND_DATA")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[3]
    for d in (root.parent, root, *root.parents[1:]):
        if (d / "shared" / "data" / "wounds").is_dir():
            return d / "shared" / "data" / "wounds"
    return root.parent / "shared" / "data" / "wounds"


class Params(CaseParams):
    surface: str = Field("murine-back", description="built-in surface; ignored when scan is given")
    scan: str | None = Field(None, description="a scanned cloud: a file, or a file name in the wound data folder")
    disc_radius: float | None = Field(None, gt=0, description="label the disc of this xy radius (mm) about the "
                                      "surface's centre as the wound (surfaces without labels)")
    density: float | None = Field(None, gt=0, description="points per mm² of a built-in surface")
    noise: float = Field(0.0, ge=0, description="noise of a built-in surface, mm")
    wound: int | None = Field(None, ge=1, description="plan only the wound with this index (default: every wound)")
    point_space: float | Literal["auto"] = Field("auto", description="step along the passes, mm")
    line_space: float | None = Field(None, gt=0, description="spacing between passes, mm (default: width)")
    indentation: float | None = Field(None, ge=0, description="inward offset of the outline, mm (default width/2)")
    width: float = Field(0.5, gt=0, description="filament width, mm")
    perimeter: bool = Field(True, description="print the loop along the indented outline first")
    compare_projection: bool = Field(False, description="also plan and measure the projected zigzag")
    report: Literal["coverage", "params"] = fixed("coverage", "the analysis drawn")

    @field_validator("surface")
    @classmethod
    def _known_surface(cls, v):
        return known_surface(v)

    @field_validator("point_space")
    @classmethod
    def _positive(cls, v):
        if not isinstance(v, str) and not (v > 0 and math.isfinite(v)):
            raise ValueError("point_space must be a positive number of mm or 'auto'")
        return v


class Paper(PaperRef):
    coverage_conformal_pct: tuple[float, float] | None = None
    coverage_projected_pct: tuple[float, float] | None = None
    notes: dict[str, str] = Field(default_factory=dict, description="what the paper shows for a parameter value")


def _fill_key(p: Params):
    return (p.point_space, p.line_space, p.indentation, p.width, p.perimeter)


def group(p: Params):
    return _fill_key(p)


@functools.lru_cache(maxsize=4)
def _cloud(surface, scan, disc_radius, density, noise, seed):
    from ... import surfaces
    from ...cloud import PointCloud
    from ...errors import JaxplanError
    from ...io import load_cloud

    if scan is not None:
        f = Path(scan) if os.path.isabs(scan) or os.path.exists(scan) else data_dir() / scan
        if not f.is_file():
            raise JaxplanError(f"scan not found: {f}")
        return load_cloud(f)
    kw = {"noise": noise, "seed": seed}
    if density is not None:
        kw["density"] = density
    cloud = surfaces.make_surface(surface, **kw)
    if disc_radius is not None:
        lo, hi = cloud.points[:, :2].min(axis=0), cloud.points[:, :2].max(axis=0)
        c = 0.5 * (lo + hi)
        lab = (np.hypot(*(cloud.points[:, :2] - c).T) < disc_radius).astype(int)
        cloud = PointCloud(cloud.points, normals=cloud.normals, fields={"label": lab})
    return cloud


def _wounds(p: Params):
    from ...fill.select import select_wounds

    cloud = _cloud(p.surface if p.scan is None else None, p.scan, p.disc_radius, p.density, p.noise, p.seed)
    wounds, _ = select_wounds(cloud)
    if p.wound is not None:
        wounds = [w for w in wounds if w.index == p.wound]
    return cloud, wounds


def mismatch(points, stroke, cloud) -> float:
    """Largest distance (mm) from the midpoint of a printed chord to the surface (a local quadric fit of the
    cloud, :func:`jaxplan.planner.distance_to_surface`): where long chords cut through a curved wound."""
    from ...planner import distance_to_surface

    same = stroke[1:] == stroke[:-1]
    if not same.any():
        return 0.0
    d = distance_to_surface(0.5 * (points[1:] + points[:-1])[same], cloud)
    d = d[np.isfinite(d)]
    return float(d.max()) if len(d) else None


def _summary(plans, cloud) -> dict:
    ws = []
    for pl in plans:
        if pl.skipped:
            ws.append({"wound": pl.wound.index, "skipped": pl.skipped})
            continue
        m = pl.metrics
        ws.append({"wound": pl.wound.index, "area_mm2": m["area_mm2"], "coverage": m["coverage"],
                   "gap_area_mm2": m["gap_area_mm2"], "overfill_area_mm2": m["overfill_area_mm2"],
                   "n_waypoints": m["n_waypoints"], "n_passes": m["n_passes"],
                   "spacing_cv": m["pass_spacing"].get("cv"), "min_indent_margin_mm": m["min_indent_margin_mm"],
                   "mismatch_mm": mismatch(pl.points, pl.stroke, pl.wound.surface),
                   "point_space": m["point_space"], "line_space": m["line_space"],
                   "indentation": m["indentation"], "time_s": m["time_s"]})
    ok = [w for w in ws if "skipped" not in w]
    area = sum(w["area_mm2"] for w in ok)
    return {"wounds": ws, "n_wounds": len(ok), "n_skipped": len(ws) - len(ok), "area_mm2": area,
            "coverage": sum(w["coverage"] * w["area_mm2"] for w in ok) / area if area else None,
            "gap_area_mm2": sum(w["gap_area_mm2"] for w in ok), "overfill_area_mm2": sum(w["overfill_area_mm2"]
                                                                                       for w in ok),
            "n_waypoints": sum(w["n_waypoints"] for w in ok),
            "mismatch_mm": max((w["mismatch_mm"] for w in ok if w["mismatch_mm"] is not None), default=None),
            "plan_time_s": sum(w["time_s"] for w in ok)}


def run(cases: list[Params]) -> list[dict]:
    from ...fill.plan import plan_wounds
    from ...fill.projection import plan_projection

    out: list = [None] * len(cases)
    loaded = {}
    for i, p in enumerate(cases):
        try:
            loaded[i] = _wounds(p)
        except Exception as exc:  # noqa: BLE001 - this case fails, the others go on
            out[i] = {"error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}
    ids = [i for i in loaded if loaded[i][1]]
    for i in loaded:
        if not loaded[i][1]:
            out[i] = {"error": "no wound found in the cloud" + ("" if cases[i].wound is None
                                                                 else f" with index {cases[i].wound}")}
    if ids:
        p0 = cases[ids[0]]
        allw = [w for i in ids for w in loaded[i][1]]
        plans = plan_wounds(allw, point_space=p0.point_space, line_space=p0.line_space,
                            indentation=p0.indentation, width=p0.width, perimeter=p0.perimeter, progress=False)
        k = 0
        for i in ids:
            n = len(loaded[i][1])
            mine = plans[k:k + n]
            k += n
            m = _summary(mine, loaded[i][0])
            if cases[i].compare_projection:
                base = [plan_projection(pl.wound, point_space=pl.params.point_space, line_space=pl.params.line_space,
                                        indentation=pl.params.indentation, width=pl.params.width)
                        for pl in mine if not pl.skipped]
                m["projection"] = _summary(base, loaded[i][0])
            out[i] = m
    return out


def _label(p: dict) -> str:
    return p["scan"].rsplit("/", 1)[-1].removesuffix(".pcd") if p.get("scan") else p["surface"]


def report(config, rows):
    kind = rows[0]["params"]["report"]
    return (_coverage if kind == "coverage" else _params)(config.paper, rows)


def _coverage(paper: Paper, rows):
    tab, conf, proj = [], [], []
    for r in rows:
        m = r["metrics"]
        pw = {w["wound"]: w for w in m.get("projection", {}).get("wounds", []) if "skipped" not in w}
        for w in m["wounds"]:
            if "skipped" in w:
                tab.append([f"{_label(r['params'])} #{w['wound']}", "skipped: " + w["skipped"]] + ["-"] * 8)
                continue
            b = pw.get(w["wound"])
            conf.append(100 * w["coverage"])
            if b:
                proj.append(100 * b["coverage"])
            tab.append([f"{_label(r['params'])} #{w['wound']}", f"{w['area_mm2']:.1f}", f"{100 * w['coverage']:.2f}%",
                        f"{w['gap_area_mm2']:.2f}", fmt(w["spacing_cv"], ".2f"), fmt(w["mismatch_mm"], ".3f"),
                        "-" if not b else f"{100 * b['coverage']:.2f}%", "-" if not b else f"{b['gap_area_mm2']:.2f}",
                        "-" if not b else fmt(b["spacing_cv"], ".2f"), f"{w['time_s']:.2f}"])
    p0 = rows[0]["params"]
    out = ["## Wound fill coverage: conformal direct fill against the projected zigzag", "",
           f"Filament width {p0['width']} mm, line_space {p0['line_space'] or 'width'}, indentation "
           f"{p0['indentation'] if p0['indentation'] is not None else 'width/2'}, point_space {p0['point_space']}; "
           "coverage = S_e/S_d of the simulated filament (`jaxplan.coverage`), gap = S_h, spacing CV = std/mean of "
           "the on-surface pass spacing, mismatch = the largest distance of a chord midpoint from the surface.", "",
           md_table(["wound", "S_d (mm²)", "fill coverage", "gap (mm²)", "spacing CV", "mismatch (mm)",
                     "projected coverage", "gap (mm²)", "spacing CV", "plan time (s, its share of the batch)"], tab)]
    fm = lambda v: f"{np.mean(v):.1f} ± {np.std(v):.1f}%" if v else "-"  # noqa: E731
    ref = lambda t: "-" if t is None else f"{t[0]} ± {t[1]}%"  # noqa: E731
    out += ["| figure | ours (mean ± std over wounds) | paper |", "|---|---|---|",
            f"| conformal coverage | {fm(conf)} | {ref(paper.coverage_conformal_pct)} |",
            f"| projected coverage | {fm(proj)} | {ref(paper.coverage_projected_pct)} |", ""]
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1)
        labs, a, b = [], [], []
        for r in rows:
            pw = {w["wound"]: w for w in r["metrics"].get("projection", {}).get("wounds", []) if "skipped" not in w}
            for w in r["metrics"]["wounds"]:
                if "skipped" in w:
                    continue
                labs.append(f"{_label(r['params'])} #{w['wound']}")
                a.append(100 * w["coverage"])
                b.append(100 * pw[w["wound"]]["coverage"] if w["wound"] in pw else np.nan)
        x = np.arange(len(labs))
        ax.bar(x - 0.2, a, 0.4, label="conformal fill", color="tab:green")
        ax.bar(x + 0.2, b, 0.4, label="projected zigzag", color="tab:red")
        ax.set_xticks(x, labs, rotation=60, ha="right", fontsize=7)
        ax.set_ylim(min([v for v in a + b if v == v] + [90]) - 2, 100.5)
        ax.set_ylabel("simulated coverage S_e/S_d (%)")
        ax.legend(fontsize=8)

    return "\n".join(out), {"coverage.png": saver(draw, (10, 4.2))}


def _params(paper: Paper, rows):
    tab = []
    for r in rows:
        p, m = r["params"], r["metrics"]
        w0 = next(w for w in m["wounds"] if "skipped" not in w)
        tab.append([_label(p), str(p["point_space"]), fmt(w0["line_space"], ".2f"), fmt(w0["indentation"], ".2f"),
                    str(m["n_wounds"]), str(m["n_waypoints"]), f"{100 * m['coverage']:.2f}%",
                    f"{m['gap_area_mm2']:.2f}", f"{m['overfill_area_mm2']:.2f}", fmt(m["mismatch_mm"], ".3f"),
                    f"{m['plan_time_s']:.2f}"])
    out = ["## Fig. 11: a wound planned with different parameters", "",
           "Coverage of all wounds together (area-weighted), mismatch = the largest distance of a printed chord's "
           "midpoint from the surface (the paper's Fig. 11c: long point_space chords leave the surface).", "",
           md_table(["cloud", "point_space", "line_space", "indentation", "wounds", "waypoints", "coverage",
                     "gap (mm²)", "overfill (mm²)", "mismatch (mm)", "plan time (s)"], tab)]
    if paper.notes:
        out += ["| parameter | the paper shows | ours |", "|---|---|---|"]
        for key, note in paper.notes.items():
            name, _, val = key.partition("=")
            sel = [r for r in rows if str(r["params"].get(name.strip())) == val.strip()]
            ours = "; ".join(f"coverage {100 * r['metrics']['coverage']:.1f}%, mismatch "
                             f"{fmt(r['metrics']['mismatch_mm'], '.3f')} mm, {r['metrics']['n_waypoints']} waypoints"
                             for r in sel[:2]) or "-"
            out.append(f"| {key} | {note} | {ours} |")
        out.append("")
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]

    def draw(fig):
        labs = [f"ps {r['params']['point_space']}\nls {r['params']['line_space']}\nind {r['params']['indentation']}"
                for r in rows]
        x = np.arange(len(rows))
        ax = fig.add_subplot(1, 2, 1)
        ax.bar(x, [100 * r["metrics"]["coverage"] for r in rows], color="tab:green")
        ax.set_ylim(min(100 * r["metrics"]["coverage"] for r in rows) - 2, 100.5)
        ax.set_xticks(x, labs, fontsize=6)
        ax.set_ylabel("coverage (%)")
        ax = fig.add_subplot(1, 2, 2)
        ax.bar(x, [r["metrics"]["mismatch_mm"] or 0 for r in rows], color="tab:purple")
        ax.set_xticks(x, labs, fontsize=6)
        ax.set_ylabel("chord mismatch (mm)")

    return "\n".join(out), {"fig11_params.png": saver(draw, (11, 4))}
