"""Kind ``mapping``: planar patterns mapped onto the built-in surfaces, conformally or by projection (mm).

One case maps one pattern onto one surface with one method and step; its row holds the path's
metrics (``J_d``, ``J_a``, ``J``, max angle deviation, the worst corner, pass spacing), its time per
path (warm, the median of ``reps`` timed repetitions; ``time_first_s`` includes compilation) and,
with ``coverage_width``, the simulated coverage of a disc of the surface (``S_e/S_d``, gaps ``S_h``,
:func:`jaxplan.coverage.coverage`). Cases on one cloud with one step and method are mapped in one
batched call (``jaxplan.map_path`` with a list of patterns: one vmapped walk).

``report`` picks the analysis the table draws: ``stp-study`` (Table 1 / Fig. 5: J and time against
stp, the optimal stp by the paper's crossing rule and by Eq. 5), ``corners`` (Fig. 6), ``patterns``
(Fig. 7), ``coverage`` (Fig. 9).
"""

from __future__ import annotations

import functools
import math
import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..report import fmt, md_table, ratio, saver
from ..schema import CaseParams, PaperRef, fixed, known_surface

DISTRIBUTE = True


class Params(CaseParams):
    surface: str = Field("semi-ellipsoid", description="built-in surface (jaxplan.surfaces.SURFACES)")
    density: float | None = Field(None, gt=0, description="points per mm² (None: the surface's default)")
    noise: float = Field(0.0, ge=0, description="Gaussian noise along the normals, mm")
    pattern: Literal["zigzag", "spiral", "knot"] = "zigzag"
    method: Literal["conformal", "geodesic", "projection"] = "conformal"
    stp: float | Literal["auto"] = Field("auto", description="step, mm, or 'auto' (Eq. 5)")
    stp_factor: float = Field(1.0, gt=0, description="the step is stp x stp_factor (sweeps around Eq. 5)")
    spacing: float = Field(1.5, gt=0, description="zigzag pass spacing, mm")
    length: float = Field(10.0, gt=0, description="zigzag pass length, mm")
    width: float = Field(10.0, gt=0, description="zigzag extent across the passes, mm")
    pitch: float = Field(1.5, gt=0, description="square spiral pitch, mm")
    turns: int = Field(3, ge=1, description="square spiral turns")
    size: float = Field(10.0, gt=0, description="knot size, mm")
    coverage_width: float | None = Field(None, gt=0, description="filament width, mm: measure the coverage "
                                         "of a disc of radius region_radius about the pattern's centre")
    region_radius: float = Field(4.0, gt=0, description="radius of the coverage disc (xy), mm")
    reps: int = fixed(1, "timed repetitions after the first (compiling) call", ge=0)
    report: Literal["stp-study", "corners", "patterns", "coverage"] = fixed("patterns", "the analysis drawn")

    @field_validator("surface")
    @classmethod
    def _known_surface(cls, v):
        return known_surface(v)

    @field_validator("stp")
    @classmethod
    def _positive_stp(cls, v):
        if not isinstance(v, str) and not (v > 0 and math.isfinite(v)):
            raise ValueError("stp must be a positive number of mm or 'auto'")
        return v


class Table1Row(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    density_cm2: float
    stp_mm: float
    J: float
    time_s: float


class Paper(PaperRef):
    table1: dict[str, Table1Row] = Field(default_factory=dict, description="Table 1 per surface name")
    worst_projected_corner_deg: float | None = None
    conformal_max_corner_dev_rad: float | None = None
    max_error: float | None = Field(None, description="order of J_d and J_a (Fig. 7)")
    max_angle_dev_rad: float | None = None
    max_time_s: float | None = None
    coverage_conformal_pct: tuple[float, float] | None = Field(None, description="mean, std (Fig. 9)")
    coverage_projected_pct: tuple[float, float] | None = None
    gap_pct: tuple[float, float] | None = None


def group(p: Params):
    return (p.surface, p.density, p.noise, p.seed)


# ----------------------------------------------------------------------------------------- run
@functools.lru_cache(maxsize=2)
def _cloud(surface, density, noise, seed):
    from ... import surfaces

    kw = {"noise": noise, "seed": seed}
    if density is not None:
        kw["density"] = density
    return surfaces.make_surface(surface, **kw)


@functools.lru_cache(maxsize=4)
def _region(key, radius):
    from ...cloud import PointCloud
    from ...fill.select import select_wounds

    cloud = _cloud(*key)
    c = _centre(cloud)
    lab = (np.hypot(cloud.points[:, 0] - c[0], cloud.points[:, 1] - c[1]) < radius).astype(int)
    wounds, _ = select_wounds(PointCloud(cloud.points, normals=cloud.normals, fields={"label": lab}))
    return max(wounds, key=lambda w: len(w.points)).region


def _centre(cloud):
    lo, hi = cloud.points[:, :2].min(axis=0), cloud.points[:, :2].max(axis=0)
    return tuple(float(x) for x in 0.5 * (lo + hi))


def _pattern(p: Params, center):
    from ... import patterns

    if p.pattern == "zigzag":
        return patterns.zigzag(p.spacing, p.length, p.width, center=center)
    if p.pattern == "spiral":
        return patterns.square_spiral(p.pitch, p.turns, center=center)
    return patterns.knot(p.size, center=center)


def worst_corner(path) -> dict:
    """The corner whose 3-D angle is farthest from its planar angle: both angles in degrees."""
    from ...metrics import CORNER_TOL, cos_angles

    src, seg, pts = path.source, path.segment, path.points
    if len(pts) < 3:
        return {}
    inner = (np.diff(src[:-1]) == 1) & (np.diff(src[1:]) == 1) & (seg[:-2] == seg[1:-1]) & (seg[1:-1] == seg[2:])
    k = np.flatnonzero(inner) + 1
    k = k[np.abs(path.turns[src[k]]) > CORNER_TOL]
    if not len(k):
        return {}
    ang = np.degrees(np.arccos(np.clip(cos_angles(pts[k - 1], pts[k], pts[k + 1]), -1, 1)))
    plan = np.degrees(np.pi - np.abs(path.turns[src[k]]))
    i = int(np.argmax(np.abs(ang - plan)))
    return {"worst_corner_deg": float(ang[i]), "worst_corner_planar_deg": float(plan[i])}


KEEP = ("J_d", "J_a", "J", "max_angle_dev_rad", "max_corner_angle_dev_rad", "min_corner_angle_deg",
        "n_waypoints", "n_segments", "n_gaps", "n_corners", "pass_spacing_min", "pass_spacing_max",
        "pass_spacing_mean", "planar_pass_spacing", "stp")


def run(cases: list[Params]) -> list[dict]:
    from ... import planner

    out: list[dict | None] = [None] * len(cases)
    sub: dict = {}
    for i, p in enumerate(cases):
        sub.setdefault((group(p), p.stp, p.stp_factor, p.method, p.reps), []).append(i)
    for (key, stp, factor, method, reps), idx in sub.items():
        cloud = _cloud(*key)
        density = cloud.density()
        eq5 = planner.auto_stp(density)
        step = (eq5 if stp == "auto" else float(stp)) * factor
        center = _centre(cloud)
        uvs = [_pattern(cases[i], center) for i in idx]
        t0 = time.perf_counter()
        index = planner.SurfaceIndex.build(cloud, step)
        paths = planner.map_path(index, uvs, stp=step, method=method)
        first = time.perf_counter() - t0
        times = []
        for _ in range(reps):
            t1 = time.perf_counter()
            paths = planner.map_path(index, uvs, stp=step, method=method)
            times.append(time.perf_counter() - t1)
        per_path = (float(np.median(times)) if times else first) / len(uvs)
        for i, path in zip(idx, paths):
            m = {k: path.metrics.get(k) for k in KEEP}
            m.update(worst_corner(path), density=density, n_points=cloud.n, eq5_stp=eq5, time_s=per_path,
                     time_first_s=first / len(uvs))
            p = cases[i]
            if p.coverage_width is not None:
                m.update(_coverage(p, path))
            out[i] = m
    return out


def _coverage(p: Params, path) -> dict:
    from ...coverage import coverage

    region = _region(group(p), p.region_radius)
    strokes = [path.points[path.segment == s] for s in np.unique(path.segment)]
    normals = [path.normals[path.segment == s] for s in np.unique(path.segment)]
    c = coverage(region, strokes, p.coverage_width, normals=normals)
    return {"area_mm2": c["area_mm2"], "coverage": c["coverage"], "gap_area_mm2": c["gap_area_mm2"],
            "overfill_area_mm2": c["overfill_area_mm2"]}


# ------------------------------------------------------------------------------------- reports
def report(config, rows):
    kind = rows[0]["params"]["report"]
    return {"stp-study": _stp_study, "corners": _corners, "patterns": _patterns, "coverage": _coverage_report}[
        kind](config.paper, rows)


def crossing(stp, J, t):
    """The paper's rule: the stp where the curves of J and of time cross, each scaled to [0, 1] over the
    swept range (J rises with stp, time falls), linear in log stp; None when they do not cross."""
    s, J, t = (np.asarray(a, float) for a in (stp, J, t))
    o = np.argsort(s)
    s, J, t = s[o], J[o], t[o]
    if len(s) < 2 or np.ptp(J) <= 0 or np.ptp(t) <= 0:
        return None
    d = (J - J.min()) / np.ptp(J) - (t - t.min()) / np.ptp(t)
    for k in range(len(s) - 1):
        if d[k] == 0:
            return float(s[k])
        if d[k] * d[k + 1] < 0:
            f = d[k] / (d[k] - d[k + 1])
            return float(math.exp(math.log(s[k]) + f * (math.log(s[k + 1]) - math.log(s[k]))))
    return None


def _by_surface(rows):
    out: dict = {}
    for r in rows:
        out.setdefault(r["params"]["surface"], []).append(r)
    return out


def _stp_study(paper: Paper, rows):
    lines, summary = [], []
    groups = _by_surface(rows)
    for surf, rs in groups.items():
        rs = sorted(rs, key=lambda r: r["metrics"]["stp"])
        m = [r["metrics"] for r in rs]
        cross = crossing([x["stp"] for x in m], [x["J"] for x in m], [x["time_s"] for x in m])
        at = min(rs, key=lambda r: abs(r["params"]["stp_factor"] - 1.0))["metrics"]
        ref = paper.table1.get(surf)
        summary.append([surf, f"{at['density'] * 100:.2g}", fmt(ref.density_cm2 if ref else None, ".2g"),
                        f"{at['eq5_stp']:.3f}", fmt(cross, ".3f"), fmt(ref.stp_mm if ref else None, ".3f"),
                        f"{at['J']:.2e}", fmt(ref.J if ref else None, ".2e"), f"{at['time_s']:.3f}",
                        fmt(ref.time_s if ref else None, ".3g"), ratio(at["time_s"], ref.time_s if ref else None)])
        lines.append(f"\n### {surf}: {at['n_points']} points, {at['density']:.0f} points/mm²\n")
        lines.append(md_table(["stp (mm)", "x Eq. 5", "J_d", "J_a", "J", "waypoints", "time/path (s)",
                               "first call (s)"],
                              [[f"{x['stp']:.3f}", f"{r['params']['stp_factor']:.2f}", f"{x['J_d']:.2e}",
                                f"{x['J_a']:.2e}", f"{x['J']:.2e}", str(x["n_waypoints"]), f"{x['time_s']:.3f}",
                                f"{x['time_first_s']:.2f}"] for r, x in zip(rs, m)]))
    head = ["## Table 1: optimal stp, ours beside the paper's", "",
            "Optimal stp by Eq. 5 (`density * stp * stp/2 = 20`) and by the paper's crossing rule (the stp where "
            "the curves of J and of time per path, each scaled to [0, 1] over the swept steps, cross; log-linear "
            "between swept steps); J and time at the Eq. 5 step (time: warm, per path, this machine).", "",
            md_table(["surface", "density (cm⁻²)", "paper", "Eq. 5 stp (mm)", "crossing stp (mm)", "paper stp (mm)",
                      "J", "paper J", "time (s)", "paper time (s)", "time ratio"], summary)]
    if paper.why:
        head += [f"**Where we differ:** {paper.why}", ""]
    figs = {"fig5_stp.png": saver(lambda fig: _draw_stp(fig, groups, paper), figsize=(4.6 * len(groups), 3.8))}
    return "\n".join(head) + "\n## J and time against stp (Fig. 5d-f)\n" + "".join(lines), figs


def _draw_stp(fig, groups, paper):
    for k, (surf, rs) in enumerate(groups.items()):
        ax = fig.add_subplot(1, len(groups), k + 1)
        rs = sorted(rs, key=lambda r: r["metrics"]["stp"])
        s = [r["metrics"]["stp"] for r in rs]
        ax.plot(s, [r["metrics"]["J"] for r in rs], "o-", color="tab:red", label="J")
        ax.plot(s, [r["metrics"]["J_a"] for r in rs], "s--", color="tab:orange", label="J_a")
        ax.axvline(rs[0]["metrics"]["eq5_stp"], color="0.4", ls=":", label="Eq. 5")
        cross = crossing(s, [r["metrics"]["J"] for r in rs], [r["metrics"]["time_s"] for r in rs])
        if cross:
            ax.axvline(cross, color="tab:green", ls="--", label="crossing")
        ref = paper.table1.get(surf)
        if ref:
            ax.axvline(ref.stp_mm, color="k", ls="-.", lw=0.8, label="paper")
        ax.set_xscale("log")
        ax.set_xlabel("stp (mm)")
        ax.set_ylabel("J")
        ax2 = ax.twinx()
        ax2.plot(s, [r["metrics"]["time_s"] for r in rs], "^-", color="tab:blue")
        ax2.set_ylabel("time per path (s)", color="tab:blue")
        ax.set_title(surf)
        ax.legend(fontsize=7, loc="upper left")


def _corners(paper: Paper, rows):
    tab = []
    worst = {}
    for r in rows:
        p, m = r["params"], r["metrics"]
        sp = "-" if m.get("pass_spacing_min") is None else f"{m['pass_spacing_min']:.2f}-{m['pass_spacing_max']:.2f}"
        wc = ("-" if m.get("worst_corner_deg") is None
              else f"{m['worst_corner_planar_deg']:.0f}° → {m['worst_corner_deg']:.1f}°")
        tab.append([p["surface"], p["pattern"] + (f" ({p['turns']} turns)" if p["pattern"] == "spiral" else ""),
                    p["method"], sp, fmt(m.get("planar_pass_spacing"), ".2f"), wc,
                    fmt(m.get("max_corner_angle_dev_rad"), ".3f"), f"{m['J']:.2e}"])
        if p["pattern"] == "spiral" and (p["method"] not in worst or (m.get("max_corner_angle_dev_rad") or 0)
                                         > (worst[p["method"]].get("max_corner_angle_dev_rad") or 0)):
            worst[p["method"]] = m  # the spiral with the worst corner
    out = ["## Fig. 6: conformal against direct projection", "",
           md_table(["surface", "pattern", "method", "pass spacing min-max (mm)", "planar spacing (mm)",
                     "worst corner (planar → 3-D)", "max corner dev (rad)", "J"], tab)]
    ours_p = worst.get("projection", {}).get("worst_corner_deg")
    ours_c = worst.get("conformal", {}).get("max_corner_angle_dev_rad")
    out += ["| figure | ours | paper |", "|---|---|---|",
            f"| spiral, projected: worst corner (°, planar 90°) | {fmt(ours_p, '.1f')} | "
            f"{fmt(paper.worst_projected_corner_deg, '.1f')} |",
            f"| spiral, conformal: max corner deviation (rad) | {fmt(ours_c, '.3f')} | < "
            f"{fmt(paper.conformal_max_corner_dev_rad, '.2f')} |", ""]
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]

    def draw(fig):
        ax = fig.add_subplot(1, 2, 1)
        meths = sorted({r["params"]["method"] for r in rows})
        sp = [r for r in rows if r["params"]["pattern"] == "spiral"]
        for j, meth in enumerate(meths):
            dev = [d for r in sp if r["params"]["method"] == meth
                   for d in [r["metrics"].get("max_corner_angle_dev_rad")] if d is not None]
            ax.bar(j, np.degrees(max(dev)) if dev else 0, color=["tab:green", "tab:red", "tab:blue"][j % 3])
        ax.set_xticks(range(len(meths)), meths)
        ax.set_ylabel("spiral: worst corner deviation (°)")
        ax = fig.add_subplot(1, 2, 2)
        zz = [r for r in rows if r["params"]["pattern"] == "zigzag" and r["metrics"].get("pass_spacing_min")]
        for j, r in enumerate(zz):
            m = r["metrics"]
            ax.errorbar(j, m["pass_spacing_mean"], yerr=[[m["pass_spacing_mean"] - m["pass_spacing_min"]],
                                                          [m["pass_spacing_max"] - m["pass_spacing_mean"]]],
                        fmt="o", capsize=4)
        ax.set_xticks(range(len(zz)), [r["params"]["method"] for r in zz])
        ax.set_ylabel("zigzag pass spacing, mean and range (mm)")

    return "\n".join(out), {"fig6_corners.png": saver(draw, (8, 3.6))}


def _patterns(paper: Paper, rows):
    tab = [[r["params"]["surface"], r["params"]["pattern"], r["params"]["method"], f"{r['metrics']['stp']:.3f}",
            f"{r['metrics']['J_d']:.2e}", f"{r['metrics']['J_a']:.2e}", f"{r['metrics']['max_angle_dev_rad']:.3f}",
            str(r["metrics"]["n_waypoints"]), str(r["metrics"]["n_gaps"]), f"{r['metrics']['time_s']:.3f}"]
           for r in rows]
    conf = [r["metrics"] for r in rows if r["params"]["method"] != "projection"]
    proj = [r["metrics"] for r in rows if r["params"]["method"] == "projection"]
    out = ["## Fig. 7: 3 surfaces x 3 patterns", "", md_table(
        ["surface", "pattern", "method", "stp (mm)", "J_d", "J_a", "max angle dev (rad)", "waypoints", "gaps",
         "time/path (s)"], tab)]
    if conf:
        mx = lambda key, ms: max(m[key] for m in ms)  # noqa: E731
        out += ["| figure (conformal paths) | ours (max over cases) | paper |", "|---|---|---|",
                f"| J_d | {mx('J_d', conf):.2e} | ~{fmt(paper.max_error, '.0e')} |",
                f"| J_a | {mx('J_a', conf):.2e} | ~{fmt(paper.max_error, '.0e')} |",
                f"| max angle deviation (rad) | {mx('max_angle_dev_rad', conf):.3f} | "
                f"< {fmt(paper.max_angle_dev_rad)} |",
                f"| time per path (s) | {mx('time_s', conf):.3f} | < {fmt(paper.max_time_s)} |"]
        if proj:
            out += [f"| projected paths, for contrast: J_a / max angle dev | {mx('J_a', proj):.2e} / "
                    f"{mx('max_angle_dev_rad', proj):.3f} | (red lines) |"]
        out.append("")
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1)
        labels = sorted({(r["params"]["surface"], r["params"]["pattern"]) for r in rows})
        meths = sorted({r["params"]["method"] for r in rows})
        w = 0.8 / len(meths)
        for j, meth in enumerate(meths):
            vals = []
            for lab in labels:
                v = [r["metrics"]["J"] for r in rows if (r["params"]["surface"], r["params"]["pattern"]) == lab
                     and r["params"]["method"] == meth]
                vals.append(v[0] if v else np.nan)
            ax.bar(np.arange(len(labels)) + j * w, vals, w, label=meth)
        ax.set_xticks(np.arange(len(labels)) + 0.4 - w / 2, [f"{s}\n{p}" for s, p in labels], fontsize=7)
        ax.set_yscale("log")
        ax.set_ylabel("J = J_d + J_a")
        ax.legend()

    return "\n".join(out), {"fig7_patterns.png": saver(draw, (10, 4))}


def _coverage_report(paper: Paper, rows):
    tab = []
    per: dict = {}
    for r in rows:
        p, m = r["params"], r["metrics"]
        tab.append([p["surface"], p["method"], f"{p['spacing']:.2f}", f"{p['coverage_width']:.2f}",
                    f"{m['area_mm2']:.1f}", f"{100 * m['coverage']:.2f}%", f"{m['gap_area_mm2']:.2f}",
                    f"{100 * m['gap_area_mm2'] / m['area_mm2']:.2f}%", f"{m['overfill_area_mm2']:.1f}"])
        per.setdefault(p["method"], []).append(m)
    out = ["## Fig. 9: dense zigzag coverage, conformal against projected", "",
           "Simulated coverage of a disc of the surface (xy radius `region_radius`) by the filament swept along "
           "the mapped zigzag (`jaxplan.coverage.coverage`): S_d the disc's surface area, S_e the covered part, "
           "S_h = S_d - S_e the gaps.", "",
           md_table(["surface", "method", "spacing (mm)", "filament (mm)", "S_d (mm²)", "S_e/S_d", "S_h (mm²)",
                     "S_h/S_d", "overfill (mm²)"], tab)]

    def ms(ms_):
        v = np.array([100 * m["coverage"] for m in ms_])
        return f"{v.mean():.1f} ± {v.std():.1f}%"

    def ref(t):
        return "-" if t is None else f"{t[0]} ± {t[1]}%"

    out += ["| figure | ours (mean ± std over surfaces) | paper |", "|---|---|---|"]
    refs = {"conformal": paper.coverage_conformal_pct, "projection": paper.coverage_projected_pct}
    for meth in sorted(per):
        out.append(f"| {meth} coverage | {ms(per[meth])} | {ref(refs.get(meth))} |")
    if "projection" in per:
        g = np.array([100 * m["gap_area_mm2"] / m["area_mm2"] for m in per["projection"]])
        out.append(f"| projected gaps S_h / area | {g.mean():.1f} ± {g.std():.1f}% | {ref(paper.gap_pct)} |")
    out.append("")
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1)
        surfs = sorted({r["params"]["surface"] for r in rows})
        meths = sorted(per)
        w = 0.8 / max(len(meths), 1)
        for j, meth in enumerate(meths):
            v = [next((100 * r["metrics"]["coverage"] for r in rows if r["params"]["surface"] == s
                       and r["params"]["method"] == meth), np.nan) for s in surfs]
            ax.bar(np.arange(len(surfs)) + j * w, v, w, label=meth)
        ax.set_xticks(np.arange(len(surfs)) + 0.4 - w / 2, surfs)
        ax.set_ylim(80, 100.5)
        ax.set_ylabel("simulated coverage S_e/S_d (%)")
        ax.legend()

    return "\n".join(out), {"fig9_coverage.png": saver(draw, (7, 3.8))}
