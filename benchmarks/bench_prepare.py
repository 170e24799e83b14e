"""Cloud preparation (issue 17, target 1): a big scan prepared once, later paths in milliseconds.

A noisy tilted plane (20 points/mm², 20° tilt, 0.02 mm noise; 5,000,000 points = 500 mm square
with ``--points 5000000``), given as bare points: ``PointCloud(points)`` (validation, dedupe),
the preparation that the first ``map_path(cloud, zigzag, stp="auto")`` does (``prepare_s``:
the density (its neighbour search), the vertical projection of the pattern's waypoints (an xy tree
before speed3, the local search of ``jaxplan.cloud.LocalNeighbors`` after), the surface index, each timed), then that first
call (the walk compiles for the big index's array shapes unless a compile cache holds them: a warm-up
on a small cloud compiles other shapes), the same call again on the same ``PointCloud``, and the peak
RSS of the process. Lengths in mm. Only the planner's API is used (``SurfaceQuery``, ``as_index``),
so ``PYTHONPATH=OLD python benchmarks/bench_prepare.py --tag before`` times an older version.

    python benchmarks/bench_prepare.py [--points 1000000] [--tag after] [--json out.json] [--save path.npz]
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import time

import numpy as np

import jaxplan
from jaxplan import patterns


def plane_points(n: int, seed: int = 0) -> np.ndarray:
    size = math.sqrt(n / 20.0)
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-size / 2, size / 2, size=(n, 2))
    t = math.radians(20.0)
    pts = np.column_stack([uv[:, 0], uv[:, 1] * math.cos(t), uv[:, 1] * math.sin(t)])
    return pts + rng.normal(0.0, 0.02, size=pts.shape)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--tag", default="")
    ap.add_argument("--json", default=None)
    ap.add_argument("--save", default=None, help="save the path's waypoints and normals (.npz), to compare versions")
    a = ap.parse_args(argv)
    uv = patterns.zigzag(1.5, 11.0, 11.0)
    # warm-up: compile the walk for this density's step on a small cloud (same cell statistics)
    jaxplan.map_path(jaxplan.PointCloud(plane_points(40_000, seed=1)), uv, stp="auto")
    pts = plane_points(a.points)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    from jaxplan import planner

    t0 = time.perf_counter()
    cloud = jaxplan.PointCloud(pts)
    t1 = time.perf_counter()
    query = planner.SurfaceQuery.of(cloud)  # density (and the 3-D tree it queries)
    ta = time.perf_counter()
    stp = planner.auto_stp(query.density)
    # vertical projection of the pattern's waypoints, as map_path does (older versions build an xy tree)
    planner.project_vertical(cloud, patterns.resample(uv, stp)[0])
    tb = time.perf_counter()
    planner.as_index(cloud, stp, planner.roi_length(query.density))
    tc = time.perf_counter()
    p1 = jaxplan.map_path(cloud, uv, stp="auto")
    t2 = time.perf_counter()
    p2 = jaxplan.map_path(cloud, uv, stp="auto")
    t3 = time.perf_counter()
    same = bool(np.array_equal(p1.points, p2.points))
    row = {"tag": a.tag, "points": len(pts), "pointcloud_s": t1 - t0, "density_and_tree_s": ta - t1,
           "projection_s": tb - ta, "surface_index_s": tc - tb, "prepare_s": tc - t0,
           "first_map_path_s": t2 - tc, "second_map_path_s": t3 - t2, "waypoints": len(p2.points), "same": same,
           "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, "rss_before_gb": rss0,
           "load": open("/proc/loadavg").read().split()[:3]}
    if a.save:
        np.savez(a.save, points=p2.points, normals=p2.normals)
    print(json.dumps(row))
    if a.json:
        with open(a.json, "a") as f:
            f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
