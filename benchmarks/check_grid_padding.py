"""Issue 30 (branch i30suite): the same waypoints with the grid as before (points/cells padded on the sqrt 2
ladder from 1024 / 256, the walk's cap the smallest of CAPS holding the fullest cell) and after (powers of two from 4096 / 1024, cap MAX_CAP): the golden
mapping cases, a geodesic walk, a batched walk, diff's J and the murine fill, compared bit for bit.

    python benchmarks/check_grid_padding.py [map] [walk] [diff] [fill]   # (all four without arguments)
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "golden"))
from jaxplan import diff, patterns, planner, surfaces  # noqa: E402
from jaxplan import surface_index as si

import record  # noqa: E402

NEW_ROWS, NEW_BUILD = si.grid_rows, si.build_grid
OLD_ROWS = lambda n, minimum: si.bucket(n, {4096: 1024, 1024: 256}[minimum])


def old_build(pts, origin, cell, seed=0, capped=True, dtype=np.float32):
    grid, cap, perm = NEW_BUILD(pts, origin, cell, seed, capped, dtype)
    if capped:
        counts = np.asarray(grid.counts)
        cap = next(c for c in si.CAPS if c >= min(si.MAX_CAP, counts.max()))
    return grid, cap, perm


what = sys.argv[1:] or ["map", "walk", "diff", "fill"]


def run():
    out = {}
    if "map" in what:
        for key, pts, *_ in record._mapping_cases():
            out[key] = np.asarray(pts)
    if "walk" in what:
        c = surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, seed=2)
        uv = patterns.zigzag(1.5, 8.0, 8.0)
        out["sphere20/geodesic"] = planner.map_path(c, uv, stp=0.6, method="geodesic").points
        out["sphere20/batch"] = np.concatenate([p.points for p in planner.map_path(c, [uv, uv[::-1] * 0.9], stp=0.6)])
    if "diff" in what:
        c = surfaces.semi_ellipsoid()
        j, d = diff.mapping_objective(c, patterns.zigzag(1.5, 6.0, 6.0), 0.8, aux=True)
        out["diff/J"] = np.asarray(j)
    if "fill" in what:
        for key, pts, _pas, _st, _m in record._wound_cases(scans_too=False):
            out[key] = np.asarray(pts)
    return out


res = {}
for tag, rows, build in (("old", OLD_ROWS, old_build), ("new", NEW_ROWS, NEW_BUILD)):
    si.grid_rows, si.build_grid = rows, build
    t = time.time()
    res[tag] = run()
    print(tag, f"{time.time() - t:.0f} s", flush=True)
for k in res["old"]:
    a, b = res["old"][k], res["new"][k]
    same = a.shape == b.shape and np.array_equal(a, b)
    print(f"{k}: {'same bit for bit' if same else 'DIFFERENT'} {a.shape}", "" if same else np.abs(a - b).max())
