"""Step-by-step check of the JAX per-step solver against the scipy trust-constr reference.

    .venv/bin/python benchmarks/bench_steps.py            # all 9 cases (several minutes)
    .venv/bin/python benchmarks/bench_steps.py --quick    # one case, first 20 steps

Whole-path J (benchmarks/bench_planner.py) compares two greedy walks that can
drift apart, i.e. two different paths. Here both solvers get the SAME problem:
for every interior waypoint k of the JAX path (k >= 1, waypoints k-1, k, k+1 in
one segment with consecutive planar indices), the state the JAX walk had at k is
rebuilt (point = points[k], incoming direction = points[k] - points[k-1],
normal = normals[k], previous = points[k-1], turn = turns[source[k]], step =
steps[source[k]]); the ROI and quadric come from the same
:func:`kernels.step.roi_fit` call (jitted, float32, as in the walk and the
reference), and the reference solves that step with
:func:`reference.solve_step` (trust-constr, epigraph form, paper's initial
guess). Eq. (4)'s step objective of the JAX next waypoint points[k+1] and of the
reference solution is then evaluated in float64 with
:func:`reference.step_objective` (local frame, step units) and cross-checked with
a float64 world-frame mirror of :func:`kernels.objective.step_objective`.

Also reported: the constraint residual ``|z - f(x, y)|`` of both points on the
rebuilt quadric (step units) and the replay error, i.e. how far a fresh
:func:`kernels.step.step` from the rebuilt state lands from points[k+1] (mm),
which says how faithfully the state was rebuilt.

Writes a markdown section to benchmarks/steps.md and raw numbers to
benchmarks/results/steps.json. Units: mm, rad; J is dimensionless.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_planner import PATTERNS, SURFACES  # noqa: E402  (the same 9 cases)

import jaxplan  # noqa: E402
from jaxplan import planner, surfaces  # noqa: E402
from jaxplan.kernels import step as step_kernel  # noqa: E402

import reference  # noqa: E402

TOL = 1e-6
#: A reference solution counts as feasible when it lies on the quadric to this (step units).
CON_TOL = 1e-6


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


_step = jax.jit(lambda *a, cap: step_kernel.step(a[0], cap, *a[1:])[:4], static_argnames=("cap",))


def world_objective(x, current, previous, stp, cos_target):
    """float64 numpy mirror of :func:`kernels.objective.step_objective` (has_previous=True)."""
    jd = abs(np.linalg.norm(x - current) - stp) / stp
    a, b = previous - current, x - current
    c = float(a @ b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-30)
    return jd + abs(c - cos_target) / 2.0


def interior_steps(path):
    """Indices k with k-1, k, k+1 in one segment and consecutive planar indices."""
    s, g = path.source, path.segment
    k = np.arange(1, len(s) - 1)
    good = (g[k - 1] == g[k]) & (g[k + 1] == g[k]) & (s[k] - s[k - 1] == 1) & (s[k + 1] - s[k] == 1)
    return k[good]


def run_case(name, index, stp, pname, uv, max_steps=None):
    path = jaxplan.map_path(index, uv, method="conformal")
    o = np.asarray(index.origin, np.float64)
    ks = interior_steps(path)
    if max_steps is not None:
        ks = ks[:max_steps]
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    rows = []
    t_case = time.perf_counter()
    for i, k in enumerate(ks):
        src = int(path.source[k])
        p = path.points[k] - o
        prev = path.points[k - 1] - o
        nxt_jax = path.points[k + 1] - o
        d = p - prev
        n = path.normals[k]
        turn = float(path.turns[src])
        s = float(path.steps[src])
        roi = reference._roi_fit(index.grid, index.cap, f32(p), f32(d), f32(n), f32(turn), f32(s))
        row = {"k": int(k), "source": src, "turn": turn, "stp": s, "roi_ok": bool(roi.ok)}
        if not bool(roi.ok):
            rows.append(row)
            continue
        rot = np.asarray(roi.rot, np.float64)
        quad = reference.Quad(roi.quad)
        local = np.asarray(roi.local, np.float64)
        mask = np.asarray(roi.mask, bool)
        prev_loc = ((prev - p) @ rot.T) / s
        cos_target = -np.cos(turn)
        t0 = time.perf_counter()
        x_ref, res, x0 = reference.solve_step(quad, local, mask, prev_loc, cos_target, True)
        t_ref = time.perf_counter() - t0
        x_jax = ((nxt_jax - p) @ rot.T) / s
        j_jax = float(reference.step_objective(x_jax, prev_loc, cos_target, True)[0])
        j_ref = float(reference.step_objective(x_ref, prev_loc, cos_target, True)[0])
        j_x0 = float(reference.step_objective(x0, prev_loc, cos_target, True)[0])
        nxt_ref = p + s * (x_ref @ rot)
        jw_jax = world_objective(nxt_jax, p, prev, s, cos_target)
        jw_ref = world_objective(nxt_ref, p, prev, s, cos_target)
        # replay of the JAX step from the rebuilt state
        xr, _, ok_r, _ = _step(index.grid, index.cap, f32(p), f32(d), f32(n), f32(prev), jnp.array(True),
                               f32(turn), f32(s))
        row.update(
            J_jax=j_jax, J_ref=j_ref, J_x0=j_x0, excess=j_jax - j_ref,
            J_jax_world=jw_jax, J_ref_world=jw_ref,
            con_jax=float(abs(x_jax[2] - quad.height(x_jax[0], x_jax[1]))),
            con_ref=float(abs(x_ref[2] - quad.height(x_ref[0], x_ref[1]))),
            diff_mm=float(np.linalg.norm(nxt_ref - nxt_jax)),
            replay_mm=float(np.linalg.norm(np.asarray(xr, np.float64) - nxt_jax)), replay_ok=bool(ok_r),
            ref_iter=int(res.niter), ref_status=int(res.status), ref_s=t_ref,
            point=(p + o).tolist(),
        )
        rows.append(row)
        if (i + 1) % 25 == 0 or i + 1 == len(ks):
            done = [r for r in rows if "J_jax" in r]
            frac = np.mean([r["excess"] <= TOL for r in done])
            log(f"  {name}/{pname}: {i + 1}/{len(ks)} steps, {time.perf_counter() - t_case:.0f} s, "
                f"J_jax<=J_ref+tol {frac:.3f}, worst excess {max(r['excess'] for r in done):.3g}")
    good = [r for r in rows if "J_jax" in r]
    ex = np.array([r["excess"] for r in good])
    w = good[int(np.argmax(ex))] if good else None
    feas = [r for r in good if r["con_ref"] <= CON_TOL]
    exf = np.array([r["excess"] for r in feas])
    wf = feas[int(np.argmax(exf))] if feas else None
    at = lambda w: ({"k": w["k"], "source": w["source"], "turn_rad": w["turn"], "corner": abs(w["turn"]) > 1e-9,
                     "J_jax": w["J_jax"], "J_ref": w["J_ref"], "con_ref": w["con_ref"], "ref_status": w["ref_status"],
                     "ref_iter": w["ref_iter"], "diff_mm": w["diff_mm"], "point_mm": w["point"]} if w else None)
    out = {
        "surface": name, "pattern": pname, "stp": stp,
        "n_waypoints": int(len(path.points)), "n_segments": int(path.n_segments),
        "n_steps": len(good), "n_roi_not_ok": len(rows) - len(good),
        "frac_jax_le_ref": float(np.mean(ex <= TOL)) if good else None,
        "n_jax_worse": int(np.sum(ex > TOL)),
        "worst_excess": float(ex.max()) if good else None,
        "worst_at": at(w),
        "n_ref_infeasible": len(good) - len(feas),
        "n_ref_maxiter": int(sum(r["ref_iter"] >= reference.OPTIONS["maxiter"] for r in good)),
        "n_feasible": len(feas),
        "frac_jax_le_ref_feasible": float(np.mean(exf <= TOL)) if feas else None,
        "n_jax_worse_feasible": int(np.sum(exf > TOL)),
        "worst_excess_feasible": float(exf.max()) if feas else None,
        "worst_at_feasible": at(wf),
        "best_gain": float(-ex.min()) if good else None,
        "mean_J_jax": float(np.mean([r["J_jax"] for r in good])),
        "mean_J_ref": float(np.mean([r["J_ref"] for r in good])),
        "mean_J_x0": float(np.mean([r["J_x0"] for r in good])),
        "max_J_jax": float(max(r["J_jax"] for r in good)),
        "max_J_ref": float(max(r["J_ref"] for r in good)),
        "max_local_vs_world_J": float(max(max(abs(r["J_jax"] - r["J_jax_world"]), abs(r["J_ref"] - r["J_ref_world"]))
                                          for r in good)),
        "max_con_jax": float(max(r["con_jax"] for r in good)),
        "max_con_ref": float(max(r["con_ref"] for r in good)),
        "max_diff_mm": float(max(r["diff_mm"] for r in good)),
        "median_diff_mm": float(np.median([r["diff_mm"] for r in good])),
        "max_replay_mm": float(max(r["replay_mm"] for r in good)),
        "n_replay_not_ok": int(sum(not r["replay_ok"] for r in good)),
        "ref_s_total": float(sum(r["ref_s"] for r in good)),
        "ref_iter_mean": float(np.mean([r["ref_iter"] for r in good])),
        "steps": rows,
    }
    log(f"{name}/{pname}: {out['n_steps']} steps, frac {out['frac_jax_le_ref']:.3f}, worst excess "
        f"{out['worst_excess']:.3g} at k={w['k']} (turn {w['turn']:.3f}), mean J jax {out['mean_J_jax']:.3g} "
        f"ref {out['mean_J_ref']:.3g}; ref infeasible {out['n_ref_infeasible']}, feasible-only frac "
        f"{g(out['frac_jax_le_ref_feasible'])} worst {g(out['worst_excess_feasible'])}; replay {out['max_replay_mm']:.2g} mm, ref {out['ref_s_total']:.0f} s")
    return out


def g(x, spec=".3g"):
    return "–" if x is None else format(x, spec)


def where_of(w):
    return (f"k={w['k']}, planar {w['source']}, {'corner' if w['corner'] else 'straight'} "
            f"turn {w['turn_rad']:.3f}") if w else "–"


def markdown(res):
    L = ["## Per-step check: JAX step vs scipy trust-constr from the same state\n",
         f"- command: `{res['command']}`",
         f"- machine: {res['machine']} ({platform.processor() or platform.machine()})",
         f"- date: {res['date']}",
         f"- jax {res['jax_version']}, scipy {res['scipy_version']}, numpy {np.__version__}, backend {res['backend']}",
         "- for every interior waypoint k of the JAX path (k-1, k, k+1 in one segment, consecutive planar indices) the "
         "JAX state at k is rebuilt (point, incoming direction points[k]-points[k-1], normals[k], previous points[k-1], "
         "turns[source[k]], steps[source[k]]); ROI + quadric from one `kernels.step.roi_fit` call; reference = "
         f"`reference.solve_step` (trust-constr, epigraph, options {reference.OPTIONS}); J = Eq. 4 step objective "
         "(`reference.step_objective`, float64, step units) of the JAX next waypoint points[k+1] and of the reference "
         f"solution; \"≤\" means J_jax ≤ J_ref + {TOL:g}",
         "- replay = |fresh `kernels.step.step` from the rebuilt state − points[k+1]| (fidelity of the rebuilt state); "
         "con = max |z − f(x,y)| of the JAX point on the rebuilt quadric (step units); ref off-quadric = steps where the "
         f"reference ended more than {CON_TOL:g} (step units) off the quadric (in brackets: how many stopped at maxiter), i.e. not a feasible point, "
         "so its J there is not a valid bound; the last two columns leave those steps out\n",
         "| surface | pattern | stp mm | steps | J_jax ≤ J_ref | worst excess J_jax − J_ref (where) | mean J jax | mean J ref "
         "| max J jax / ref | median / max |Δx| mm | max replay mm | con jax | ref off-quadric (maxiter) "
         "| J_jax ≤ J_ref, feasible ref | worst excess, feasible ref (where) |",
         "|" + "---|" * 15]
    for c in res["cases"]:
        w = c["worst_at"]
        where = where_of(w)
        L.append(f"| {c['surface']} | {c['pattern']} | {c['stp']:.3f} | {c['n_steps']} "
                 f"| {c['frac_jax_le_ref']:.3f} ({c['n_steps'] - c['n_jax_worse']}/{c['n_steps']}) "
                 f"| {g(c['worst_excess'])} ({where}) | {g(c['mean_J_jax'])} | {g(c['mean_J_ref'])} "
                 f"| {g(c['max_J_jax'])} / {g(c['max_J_ref'])} | {g(c['median_diff_mm'])} / {g(c['max_diff_mm'])} "
                 f"| {g(c['max_replay_mm'], '.2g')} | {g(c['max_con_jax'], '.2g')} "
                 f"| {c['n_ref_infeasible']} ({c['n_ref_maxiter']}) "
                 f"| {g(c['frac_jax_le_ref_feasible'])} ({c['n_feasible'] - c['n_jax_worse_feasible']}/{c['n_feasible']}) "
                 f"| {g(c['worst_excess_feasible'])} ({where_of(c['worst_at_feasible'])}) |")
    t = res["total"]
    L.append(f"\nAll cases: {t['n_steps']} steps, J_jax ≤ J_ref + {TOL:g} in {t['frac_jax_le_ref']:.4f} of them "
             f"({t['n_jax_worse']} worse), worst excess {t['worst_excess']:.3g}; mean J jax {t['mean_J_jax']:.3g} vs "
             f"ref {t['mean_J_ref']:.3g}; local- vs world-frame J agree to {t['max_local_vs_world_J']:.2g}; "
             f"reference solver time {t['ref_s_total']:.0f} s. Leaving out the {t['n_ref_infeasible']} steps where the "
             f"reference ended off the quadric: J_jax ≤ J_ref + {TOL:g} in {t['frac_jax_le_ref_feasible']:.4f} of "
             f"{t['n_feasible']} ({t['n_jax_worse_feasible']} worse), worst excess {t['worst_excess_feasible']:.3g}.")
    return "\n".join(L) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="semi-ellipsoid/zigzag, first 20 steps")
    ap.add_argument("--md", default=str(HERE / "steps.md"))
    ap.add_argument("--json", default=str(HERE / "results" / "steps.json"))
    a = ap.parse_args()
    import scipy

    cmd = "python benchmarks/bench_steps.py" + (" --quick" if a.quick else "")
    date = subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip()
    res = {"date": date, "command": cmd, "machine": "2-core CPU", "jax_version": jax.__version__,
           "scipy_version": scipy.__version__, "backend": jax.default_backend(), "tol": TOL,
           "con_tol": CON_TOL, "reference_options": reference.OPTIONS, "cases": []}
    t_all = time.perf_counter()
    for name in SURFACES[:1] if a.quick else SURFACES:
        cloud = surfaces.make_surface(name)
        stp = planner.auto_stp(cloud.density())
        index = jaxplan.SurfaceIndex.build(cloud, stp)
        log(f"{name}: {cloud.n} points, stp {stp:.4f} mm")
        for pname in ["zigzag"] if a.quick else list(PATTERNS):
            res["cases"].append(run_case(name, index, stp, pname, PATTERNS[pname](), 20 if a.quick else None))
    cs = res["cases"]
    allr = [r for c in cs for r in c["steps"] if "J_jax" in r]
    ex = np.array([r["excess"] for r in allr])
    feas = [r for r in allr if r["con_ref"] <= CON_TOL]
    exf = np.array([r["excess"] for r in feas])
    res["total"] = {"n_steps": len(allr), "frac_jax_le_ref": float(np.mean(ex <= TOL)),
                    "n_ref_infeasible": len(allr) - len(feas), "n_feasible": len(feas),
                    "frac_jax_le_ref_feasible": float(np.mean(exf <= TOL)), "n_jax_worse_feasible": int(np.sum(exf > TOL)),
                    "worst_excess_feasible": float(exf.max()),
                    "n_jax_worse": int(np.sum(ex > TOL)), "worst_excess": float(ex.max()),
                    "mean_J_jax": float(np.mean([r["J_jax"] for r in allr])),
                    "mean_J_ref": float(np.mean([r["J_ref"] for r in allr])),
                    "max_local_vs_world_J": max(c["max_local_vs_world_J"] for c in cs),
                    "ref_s_total": sum(c["ref_s_total"] for c in cs), "wall_s": time.perf_counter() - t_all}
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1))
    md = markdown(res)
    Path(a.md).write_text(md)
    print(md, flush=True)
    log(f"wrote {a.md} and {a.json} ({res['total']['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
