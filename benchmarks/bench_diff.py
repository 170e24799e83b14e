"""Cost of the differentiable planner: one value-and-gradient of jaxplan.diff.mapping_objective against
one value, warm (compiled), in one run; and the tuned stp against Eq. 5 on the paper's surfaces.

    .venv/bin/python benchmarks/bench_diff.py            # the three paper surfaces (a few minutes)
    .venv/bin/python benchmarks/bench_diff.py --quick    # the semi-ellipsoid only

Prints a markdown table (times: median of --repeat warm calls, seconds). Units: mm.
"""

from __future__ import annotations

import argparse
import platform
import statistics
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


def _time(fn, repeat):
    jax.block_until_ready(fn())  # warm
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--tune", action="store_true", help="also tune stp (30 evaluations per surface)")
    args = ap.parse_args()
    names = ["semi-ellipsoid"] if args.quick else list(CASES)
    print(f"machine: {platform.processor() or platform.machine()}, jax {jax.__version__}, "
          f"{jax.devices()[0].platform}, {time.strftime('%Y-%m-%d')}\n")
    print("| surface | stp (mm) | steps | value (s) | value+grad (s) | ratio | tuned stp (mm) | Eq. 5 (mm) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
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
        tv = _time(lambda: value(a), args.repeat)
        tg = _time(lambda: vg(a), args.repeat)
        steps = diff.planar_length(uv) / a
        tuned = "-"
        if args.tune:
            tuned = f"{tune.tune_stp(cloud, uv).stp:.3g}"
        print(f"| {name} | {a:.3g} | {steps:.0f} | {tv:.3f} | {tg:.3f} | {tg / tv:.2f} | {tuned} | {a:.3g} |")


if __name__ == "__main__":
    main()
