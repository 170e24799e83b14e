"""Issue 30 (branch i30t): the grid's point-row floor (``surface_index.GRID_MIN_POINTS``) at 4,096 (before) and
16,384 (after) on four clouds below 16,384 points: the same waypoints, normals and J bit for bit (a single pass and
a batch of two), and the warm ``map_path`` time of each, interleaved in one process (median of 5).

    JAXPLAN_CACHE_DIR=$(mktemp -d) .venv/bin/python benchmarks/check_grid_floor.py
    JAXPLAN_CACHE_DIR=$(mktemp -d) .venv/bin/python benchmarks/check_grid_floor.py fill   # tests/test_layers.py's
        # cylinder hole (10,277 points; its fill walks a cut-out of under 4,096), three layers: the tool path bit for bit
"""
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np

import jaxplan
from jaxplan import patterns, planner, surfaces
from jaxplan import surface_index as si

if sys.argv[1:] == ["fill"]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from layers_shapes import cylinder_hole

    out = {}
    for floor in (4096, 16384):
        with mock.patch.object(si, "GRID_MIN_POINTS", floor):
            plan = jaxplan.plan_layers(cylinder_hole(radius=6.0, depth=3.0), layer_height=1.0, width=1.0,
                                       progress=False)
        out[floor] = plan.wounds[0].toolpath
        print(floor, "waypoints", len(out[floor].points), flush=True)
    a, b = out[4096], out[16384]
    same = a.points.shape == b.points.shape and np.array_equal(a.points, b.points)
    print("cylinder hole, three layers:", "ALL BIT FOR BIT" if same else "DIFFERENT")
    sys.exit(0)


def floor_of(rows):
    """The point-row floor set to ``rows`` for the ``with`` block (a scoped patch: restored after it)."""
    return mock.patch.object(si, "GRID_MIN_POINTS", rows)


def clouds():
    s20 = surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, seed=2)
    hole = np.linalg.norm(s20.points[:, :2] - np.array([1.0, 0.5]), axis=1) < 1.2
    return {
        "semi-ellipsoid d5 (3137)": (surfaces.semi_ellipsoid(density=5.0), patterns.zigzag(1.5, 6.0, 6.0), 1.0),
        "sphere60 cap d20 (6283)": (surfaces.sphere_cap(radius=10.0, max_polar_deg=60.0, density=20.0, seed=1),
                                    patterns.zigzag(1.5, 8.0, 8.0), 0.5),
        "plane d20 (8000)": (surfaces.plane(size=20.0, tilt_deg=25.0, density=20.0), patterns.zigzag(1.5, 10.0, 10.0), 0.5),
        "sphere20 less a hole": (jaxplan.PointCloud(s20.points[~hole], normals=s20.normals[~hole]),
                                 patterns.zigzag(1.0, 8.0, 8.0), 0.3),
    }

res = {}
for floor in (4096, 16384):
    for name, (cloud, uv, stp) in clouds().items():
        with floor_of(floor):  # the index is built (and kept on the cloud) at this floor
            p = jaxplan.map_path(cloud, uv, stp=stp)
            g = planner.as_index(cloud, stp).grid
            b = jaxplan.map_path(cloud, [uv, uv + np.array([0.3, 0.2])], stp=stp)
        res[(floor, name)] = ((p, b), g.points.shape[0], g.keys.shape[0], cloud, uv, stp)
        print(floor, name, "rows", g.points.shape[0], "cells", g.keys.shape[0], "waypoints", len(p.points), "gaps", len(p.gaps), flush=True)
ok = True
for name in clouds():
    (a, ab), (b, bb) = res[(4096, name)][0], res[(16384, name)][0]
    same = all(np.array_equal(x.points, y.points) and np.array_equal(x.normals, y.normals) and x.metrics["J"] == y.metrics["J"]
               for x, y in [(a, b)] + list(zip(ab, bb)))
    ok &= same
    print(f"{name}: bit for bit {same} (max |d| {np.abs(a.points - b.points).max() if a.points.shape == b.points.shape else 'shape'})")
# warm time side by side, interleaved
for name in clouds():
    t = {4096: [], 16384: []}
    for _rep in range(5):
        for floor in (4096, 16384):
            _, _, _, cloud, uv, stp = res[(floor, name)]
            t0 = time.perf_counter()
            jaxplan.map_path(cloud, uv, stp=stp)  # the cloud's kept index of this floor
            t[floor].append(time.perf_counter() - t0)
    m4, m16 = np.median(t[4096]), np.median(t[16384])
    print(f"{name}: warm map_path median {m4*1e3:.1f} ms (4096) vs {m16*1e3:.1f} ms (16384), ratio {m16/m4:.3f}")
print("ALL BIT FOR BIT" if ok else "DIFFERENT")
