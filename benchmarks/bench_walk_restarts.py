"""Conformal walk with the adaptive ROI vs the paper's ROI only (adaptive=False): segments and max waypoint
difference (mm) on the built-in surfaces at their default densities (issue 15).

    .venv/bin/python benchmarks/bench_walk_restarts.py
"""
import numpy as np

import jaxplan
from jaxplan import patterns, surfaces

pats = {"zigzag": patterns.zigzag(1.5, 10, 10), "square_spiral": patterns.square_spiral(1.5, 3), "knot": patterns.knot(10.0)}
for sname in ("semi-ellipsoid", "cosine", "origami"):
    c = surfaces.make_surface(sname)
    for stp in ("auto", 0.5):
        for pn, uv in pats.items():
            a = jaxplan.map_path(c, uv, stp=stp); b = jaxplan.map_path(c, uv, stp=stp, adaptive=False)
            d = np.abs(a.points - b.points).max() if a.points.shape == b.points.shape else float("nan")
            print(f"| {sname} | {stp} | {pn} | {b.n_segments} | {a.n_segments} | {d:.1e} |", flush=True)
