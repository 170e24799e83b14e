"""Cost of the differentiable planner: one value-and-gradient of jaxplan.diff.mapping_objective against
one value, warm (compiled), in one run; the augmented-Lagrangian step solver (kernels/al.py)
against the exact multisection per step, warm, in the same run; optionally the tuned stp against
Eq. 5 on the paper's surfaces.

    .venv/bin/python benchmarks/bench_diff.py          # the semi-ellipsoid (~1.5 min on 2 loaded cores)
    .venv/bin/python benchmarks/bench_diff.py --all    # the three paper surfaces (~4 min, mostly compiles)

Prints markdown tables (times: the minimum of --repeat warm calls, the two compared alternating,
seconds). Units: mm.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import diff, patterns, planner, surfaces, tune

CASES = {
    "semi-ellipsoid": (surfaces.semi_ellipsoid, patterns.zigzag(1.5, 11.0, 11.0)),
    "cosine": (surfaces.cosine_surface, patterns.zigzag(1.5, 6.0, 6.0)),
    "origami": (surfaces.origami, patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0))),
}


def _pair(fa, fb, repeat):
    """Warm times (s) of ``fa`` and ``fb``: both run once to compile, then alternately ``repeat`` times;
    the minimum of each (the shared machine's other jobs only ever add time, and alternating exposes
    both to the same load)."""
    jax.block_until_ready(fa())
    jax.block_until_ready(fb())
    ta, tb = [], []
    for _ in range(repeat):
        for fn, ts in ((fa, ta), (fb, tb)):
            t = time.perf_counter()
            jax.block_until_ready(fn())
            ts.append(time.perf_counter() - t)
    return min(ta), min(tb)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--all", action="store_true", help="all three paper surfaces (default: the semi-ellipsoid)")
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--tune", action="store_true", help="only: tune stp on the three paper surfaces (the setup "
                    "of tests/test_tune.py) against a 40-value sweep, and compare with Eq. 5 and Table 1 (~3 min)")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__}, "
          f"{jax.devices()[0].platform}, {time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}\n")
    if args.tune:
        return tune_table(min(args.repeat, 5))
    names = list(CASES) if args.all else ["semi-ellipsoid"]
    print("| surface | stp (mm) | steps | value (s) | value+grad (s) | ratio |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in names:
        make, uv = CASES[name]
        cloud = make()
        a = planner.auto_stp(planner.SurfaceQuery.of(cloud).density)
        surf = diff.prepare(cloud, a)
        slots = diff.slots_for(uv, a)
        uvj = jnp.asarray(uv, surf.grid.points.dtype)
        f = lambda s: diff.mapping_objective(surf, uvj, s, max_steps=slots)
        value = jax.jit(f)
        vg = jax.jit(jax.value_and_grad(f))
        tv, tg = _pair(lambda: value(a), lambda: vg(a), args.repeat)
        steps = diff.planar_length(uv) / a
        print(f"| {name} | {a:.3g} | {steps:.0f} | {tv:.3f} | {tg:.3f} | {tg / tv:.2f} |")
    al_against_exact(args.repeat)


#: The paper's Table 1 optimal stp (mm), at the paper's own densities (not those of jaxplan.surfaces).
TABLE1 = {"semi-ellipsoid": 1.30, "cosine": 0.210, "origami": 0.110}
#: The patterns of tests/test_tune.py.
TUNE_CASES = {"semi-ellipsoid": patterns.zigzag(1.5, 6.0, 6.0), "cosine": patterns.zigzag(1.5, 6.0, 6.0),
              "origami": patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0))}


def tune_table(repeat: int = 5) -> None:
    """jaxplan.tune_stp (defaults: 30 evaluations, a 12-value bracket) on each paper surface against a
    40-value log-spaced sweep of F over the same bounds (half to twice Eq. 5's stp), its warm time; before it,
    :func:`derivative_table`."""
    makers = {n: CASES[n][0] for n in CASES}
    clouds = {n: makers[n]() for n in CASES}
    eq5 = {n: planner.auto_stp(planner.SurfaceQuery.of(c).density) for n, c in clouds.items()}
    surfs = dict(zip(CASES, diff.same_shapes([diff.prepare(clouds[n], 2.0 * eq5[n]) for n in CASES])))
    slots = max(diff.slots_for(TUNE_CASES[n], 0.5 * eq5[n]) for n in CASES)
    derivative_table(surfs, eq5, slots, repeat)
    print("\n| surface | tuned stp (mm) | tuned F | evaluations | tune_stp warm (s) | 40-sweep best stp (mm) | "
          "best F | F / best | Eq. 5 (mm) | Table 1 (mm) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in CASES:
        uv = TUNE_CASES[n]
        res = tune.tune_stp(clouds[n], uv, surface=surfs[n], max_steps=slots)  # (compiled by derivative_table)
        t = time.perf_counter()
        res = tune.tune_stp(clouds[n], uv, surface=surfs[n], max_steps=slots)
        t = time.perf_counter() - t
        sweep = tune.sweep_objective(surfs[n], uv, np.geomspace(*res.bounds, 40), res.weight, max_steps=slots)
        b = min(sweep, key=lambda r: r["objective"])
        print(f"| {n} | {res.stp:.4g} | {res.objective:.5f} | {res.iterations} | {t:.2f} | {b['stp']:.4g} | "
              f"{b['objective']:.5f} | {res.objective / b['objective']:.4f} | {eq5[n]:.4g} | {TABLE1[n]:.3g} |")


def derivative_table(surfs, eq5, slots, repeat) -> None:
    """dF/dlog stp at Eq. 5's stp as the tuner takes it (``tune._value_and_grad``: forward mode, ``jax.jvp``)
    against reverse mode (``jax.value_and_grad`` of the same objective, what the tuner used before), warm, the
    two alternating in one run: time per evaluation and the derivatives' relative difference."""
    from functools import partial

    @partial(jax.jit, static_argnames=("slots",))
    def reverse(surf, uv, log_s, weight, length, slots):
        def objective(x):
            s = jnp.exp(x)
            j, d = diff.mapping_objective(surf, uv, s, max_steps=slots, aux=True)
            return j + weight * length / s, (j, d["n_failed"], d["n_steps"])

        return jax.value_and_grad(objective, has_aux=True)(log_s)

    print("| surface | reverse mode (s / evaluation) | forward mode (s / evaluation) | reverse / forward | "
          "dF/dlog stp reverse | forward | relative difference |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n, surf in surfs.items():
        uv = jnp.asarray(TUNE_CASES[n], surf.grid.points.dtype)
        length = diff.planar_length(TUNE_CASES[n])
        x = jnp.asarray(np.log(eq5[n]), uv.dtype)
        w = tune.DEFAULT_WEIGHT
        rev = lambda: reverse(surf, uv, x, w, length, slots=slots)
        fwd = lambda: tune._value_and_grad(surf, uv, x, w, length, slots=slots, method="conformal", solver="exact")
        tr, tf = _pair(rev, fwd, repeat)
        gr, gf = float(rev()[1]), float(fwd()[1])
        print(f"| {n} | {tr:.3f} | {tf:.3f} | {tr / tf:.1f} | {gr:.7g} | {gf:.7g} | {abs(gf - gr) / abs(gr):.1e} |")


def al_against_exact(repeat: int) -> None:
    """The AL solver against the exact one per step, warm, two ways: the step solve alone (vmapped over
    the ROI quadrics of a 48-step walk on the semi-ellipsoid) and a whole ``map_path`` call divided by
    its steps (the walk's ROI + fit + solve, and the host work around it: resampling, metrics)."""
    from jaxplan.kernels import al, solver
    from jaxplan.kernels import step as kstep
    from jaxplan.kernels import walk as wk

    cloud = surfaces.semi_ellipsoid()
    uv = patterns.zigzag(1.5, 6.0, 6.0)
    stp = 0.75
    surf = diff.prepare(cloud, stp)
    _, d = diff.mapping_objective(surf, uv, stp, aux=True)
    n = int(round(float(d["n_steps"])))
    pts = jnp.asarray(np.asarray(d["points"])[: n + 1] - np.asarray(surf.origin), jnp.float32)
    path = planner.map_path(cloud, uv, stp=stp)
    normals = jnp.asarray(path.normals[: n + 1], jnp.float32)
    turns = jnp.asarray(patterns.resample(uv, stp)[2][: n + 1], jnp.float32)

    def problem(i):
        point, back = pts[i], pts[i - 1]
        direction = wk.tangent_dir(point - back, normals[i])
        roi = kstep.roi_fit(surf.grid, surf.cap, point, direction, normals[i], turns[i], stp, surf.params[1])
        q, _ = kstep.fit_safe(roi.local, roi.weight, roi.ok)
        return q, wk.to_local(back, point, roi.rot, stp), turns[i]

    qs, prevs, ts = jax.jit(jax.vmap(problem))(jnp.arange(1, n))
    exact = jax.jit(jax.vmap(lambda q, p, t: solver.point_at(q, solver.solve_heading(q, p, t, True),)))
    alv = jax.jit(jax.vmap(lambda q, p, t: al.solve(q, p, t, 1.0, 1.0)[0]))
    te, ta = _pair(lambda: exact(qs, prevs, ts), lambda: alv(qs, prevs, ts), repeat)
    m = n - 1
    print(f"\nAL against exact, semi-ellipsoid zigzag 6 x 6 mm at stp {stp} mm ({m} step problems):\n")
    print("| what | exact (ms/step) | al (ms/step) | al / exact |")
    print("| --- | --- | --- | --- |")
    print(f"| step solve alone (vmapped over {m} ROI quadrics) | {1e3 * te / m:.4f} | {1e3 * ta / m:.4f} | "
          f"{ta / te:.1f} |")
    index = planner.as_index(cloud, stp, planner.roi_length(planner.SurfaceQuery.of(cloud).density))
    run = lambda s: planner.map_path(cloud, uv, stp=stp, index=index, solver=s)
    tme, tma = _pair(lambda: run("exact").points, lambda: run("al").points, repeat)
    print(f"| one `map_path` call / steps (walk + host work, {m + 1} steps) | {1e3 * tme / (m + 1):.4f} | "
          f"{1e3 * tma / (m + 1):.4f} | {tma / tme:.1f} |")


if __name__ == "__main__":
    main()
