"""jaxplan.tune.tune_stp on the three paper surfaces (the setup of tests/test_tune.py: default densities,
6 x 6 mm zigzag at 1.5 mm, 30 evaluations) against a 40-value sweep of F. Lengths in mm.

    python benchmarks/bench_tune_sweep.py
"""
import numpy as np
from jaxplan import diff, patterns, planner, surfaces, tune
PATTERN = patterns.zigzag(1.5, 6.0, 6.0)
CASES = {"semi-ellipsoid": (surfaces.semi_ellipsoid, PATTERN), "cosine": (surfaces.cosine_surface, PATTERN),
         "origami": (surfaces.origami, patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0)))}
clouds = {n: m() for n, (m, _) in CASES.items()}
eq5 = {n: planner.auto_stp(planner.SurfaceQuery.of(c).density) for n, c in clouds.items()}
surfs = dict(zip(CASES, diff.same_shapes([diff.prepare(clouds[n], 2.0 * eq5[n]) for n in CASES])))
slots = max(diff.slots_for(CASES[n][1], 0.5 * eq5[n]) for n in CASES)
for n in CASES:
    r = tune.tune_stp(clouds[n], CASES[n][1], surface=surfs[n], max_steps=slots)
    lo, hi = r.bounds
    sw = tune.sweep_objective(surfs[n], CASES[n][1], np.geomspace(lo, hi, 40), r.weight, max_steps=slots)
    b = min(sw, key=lambda x: x["objective"])
    print(f"{n}: tuned stp {r.stp:.4f} F {r.objective:.6g} evals {r.iterations}; sweep best {b['objective']:.6g} at {b['stp']:.4f}; ratio {r.objective/b['objective']:.4f}; eq5 {r.eq5_stp:.3f}", flush=True)
