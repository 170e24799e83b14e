"""How rough the tuning objective F(stp) = J + W L / stp is on the paper's origami (issue 14), lengths in mm.

For the origami test case of ``tests/test_tune.py`` (``surfaces.origami()`` at its default density, the
zigzag 1.5 x 6 x 6 mm centred at (6, 6)), and the same with seeds 1 and 2 and with the pattern 0.05 mm
aside: F at N log-spaced stp in the tuner's bounds (half to twice Eq. 5's), one vmapped sweep, and

* the largest jump of F between neighbouring stp (among walks that do not part; parted walks count the
  steps they drop at the worst per-step values and are reported apart),
* the number of local minima of F along the sweep, and its best value;

then, on the base case, paths at M stp and stp + 0.00025 mm: the largest heading change between
corresponding steps and the largest waypoint gap (a point entering or leaving an ROI used to turn a
step by ~15 degrees). Run it on two versions side by side (``PYTHONPATH=OLD python
benchmarks/bench_origami_roughness.py --tag before``); it uses only ``jaxplan.diff`` and ``jaxplan.tune``.

    python benchmarks/bench_origami_roughness.py [--n 200] [--pairs 48] [--cases base,seed1,seed2,aside]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import diff, patterns, planner, surfaces, tune

DELTA = 0.00025  # mm


def case(name: str):
    seed = {"seed1": 1, "seed2": 2}.get(name, 0)
    cloud = surfaces.origami(seed=seed)
    centre = (6.05, 6.0) if name == "aside" else (6.0, 6.0)
    return cloud, patterns.zigzag(1.5, 6.0, 6.0, center=centre)


def roughness(name: str, n: int) -> dict:
    cloud, uv = case(name)
    eq5 = planner.auto_stp(planner.SurfaceQuery.of(cloud).density)
    lo, hi = 0.5 * eq5, 2.0 * eq5
    surf, slots = diff.prepare(cloud, hi), diff.slots_for(uv, lo)
    t = time.perf_counter()
    sweep = tune.sweep_objective(surf, uv, np.geomspace(lo, hi, n), tune.DEFAULT_WEIGHT, max_steps=slots)
    s = np.array([r["stp"] for r in sweep])
    f = np.array([r["objective"] for r in sweep])
    parted = np.array([r["n_failed"] > 0 for r in sweep])
    both = ~parted[1:] & ~parted[:-1]
    jump = np.abs(np.diff(f))[both]
    rel = (np.abs(np.diff(f)) / np.minimum(f[1:], f[:-1]))[both]
    minima = int(np.sum((f[1:-1] < f[:-2]) & (f[1:-1] < f[2:])))
    i = int(np.argmin(np.where(parted, np.inf, f)))
    return dict(case=name, n=n, bounds=[lo, hi], best_F=float(f[i]), best_stp=float(s[i]),
                max_jump=float(jump.max()), max_rel_jump=float(rel.max()), local_minima=minima,
                parted=int(parted.sum()), median_F=float(np.median(f)), seconds=time.perf_counter() - t)


def pairs(m: int) -> dict:
    cloud, uv = case("base")
    eq5 = planner.auto_stp(planner.SurfaceQuery.of(cloud).density)
    lo, hi = 0.5 * eq5, 2.0 * eq5
    surf, slots = diff.prepare(cloud, hi), diff.slots_for(uv, lo)
    held = diff.no_choices(surf, uv, slots)
    u = jnp.asarray(uv, surf.grid.points.dtype)

    @jax.jit
    def points(stps):
        walk = lambda x: diff.mapping_objective(surf, u, x, max_steps=slots, frozen=held, aux=True)[1]["points"]
        return jax.vmap(walk)(stps)

    base = np.geomspace(lo, hi - 2 * DELTA, m)
    turns, gaps = [], []
    for i in range(0, m, 12):
        s = base[i:i + 12]
        a = np.asarray(points(jnp.asarray(s, u.dtype)))
        b = np.asarray(points(jnp.asarray(s + DELTA, u.dtype)))
        for k in range(len(s)):
            steps = int(np.floor(diff.planar_length(uv) / s[k])) - 2  # whole steps both walks make
            da, db = np.diff(a[k, :steps], axis=0), np.diff(b[k, :steps], axis=0)
            c = np.sum(da * db, 1) / (np.linalg.norm(da, axis=1) * np.linalg.norm(db, axis=1))
            turns.append(float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))).max()))
            gaps.append(float(np.linalg.norm(a[k, :steps] - b[k, :steps], axis=1).max()))
    t = np.array(turns)
    return dict(pairs=m, delta_mm=DELTA, max_turn_deg=float(t.max()), median_turn_deg=float(np.median(t)),
                over_5_deg=int((t > 5).sum()), max_gap_mm=float(max(gaps)), median_gap_mm=float(np.median(gaps)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="stp values per sweep")
    ap.add_argument("--pairs", type=int, default=48, help="stp pairs DELTA apart (0: skip)")
    ap.add_argument("--cases", default="base,seed1,seed2,aside")
    ap.add_argument("--tag", default="")
    ap.add_argument("--json", default="")
    args = ap.parse_args()
    out = dict(tag=args.tag, roughness=[], pairs=None)
    for name in args.cases.split(","):
        r = roughness(name, args.n)
        out["roughness"].append(r)
        print(f"{args.tag} {name}: best F {r['best_F']:.5f} at {r['best_stp']:.4f} mm, largest jump "
              f"{r['max_jump']:.5f} ({100 * r['max_rel_jump']:.1f} %), {r['local_minima']} local minima, "
              f"{r['parted']} parted, median F {r['median_F']:.5f} [{r['seconds']:.0f} s]", flush=True)
    if args.pairs:
        p = pairs(args.pairs)
        out["pairs"] = p
        print(f"{args.tag} {p['pairs']} stp pairs {DELTA} mm apart: heading change max {p['max_turn_deg']:.2f} deg "
              f"(median {p['median_turn_deg']:.3f}), {p['over_5_deg']} pairs over 5 deg; waypoint gap max "
              f"{p['max_gap_mm']:.3f} mm (median {p['median_gap_mm']:.4f})", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
