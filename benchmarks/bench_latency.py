"""Single-path latency (issue 17, target 1): one warm path on a fresh and on a reused PointCloud,
the walk alone per step, against the scipy reference (per waypoint) and potpourri3d's
GeodesicTracer on a Delaunay mesh of the same cloud, all in one run. Lengths in mm.

The case of issue 17: an 18-leg square spiral (pitch 1.07 mm, 203 waypoints at stp 0.5 mm) on a
100,000-point semi-ellipsoid (11 x 10 x 9 mm). Run it on two versions of the code side by side
(``PYTHONPATH=OLD python benchmarks/bench_latency.py --tag before``): it only uses the public API
(``PointCloud``, ``map_path``, ``SurfaceIndex.build``, ``planner.walk``).

    python benchmarks/bench_latency.py [--points 100000] [--ref-steps 6] [--tag after] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jaxplan  # noqa: E402
from jaxplan import patterns, planner, surfaces  # noqa: E402


def best(fn, repeat=5):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--ref-steps", type=int, default=6, help="scipy reference steps timed (62 ms each)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-potpourri", action="store_true")
    ap.add_argument("--tag", default="")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    pts = surfaces.semi_ellipsoid(density=a.points / surfaces.semi_ellipsoid_area()).points
    uv = patterns.square_spiral(1.07, 5)[:19]
    stp = 0.5
    n_wp = len(patterns.resample(uv, stp)[0])
    fresh = best(lambda: jaxplan.map_path(jaxplan.PointCloud(pts), uv, stp=stp), a.repeat)
    cloud = jaxplan.PointCloud(pts)
    reused = best(lambda: jaxplan.map_path(cloud, uv, stp=stp), a.repeat)
    roi = planner.roi_length(planner.SurfaceQuery.of(cloud).density)
    index = planner.SurfaceIndex.build(cloud, stp, roi_min=roi)
    with_index = best(lambda: jaxplan.map_path(cloud, uv, stp=stp, index=index), a.repeat)
    import bench_planner

    args = bench_planner.walk_inputs(index, uv, stp)
    walk = best(lambda: planner.walk(index, *args[:5], restart=args[5]), a.repeat)
    n_steps = args[3].shape[1]
    row = {"tag": a.tag, "points": len(pts), "waypoints": n_wp, "fresh_s": fresh, "reused_s": reused,
           "prebuilt_index_s": with_index, "walk_s": walk, "walk_us_per_step": 1e6 * walk / n_steps}
    if a.ref_steps:
        import reference

        ref_index = planner.SurfaceIndex.build(cloud, stp)
        reference.reference_map(ref_index, uv, stp, max_steps=2)
        t0 = time.perf_counter()
        reference.reference_map(ref_index, uv, stp, max_steps=a.ref_steps)
        row["scipy_s_per_waypoint"] = (time.perf_counter() - t0) / a.ref_steps
        row["fresh_vs_scipy_per_waypoint"] = row["scipy_s_per_waypoint"] / (fresh / n_wp)
    if not a.no_potpourri:
        from bench_geodesic import MeshTracer

        mesh = MeshTracer(cloud)
        planar, steps, turns = patterns.resample(uv, stp)
        p0 = jaxplan.project_vertical(cloud, planar[:1])[0][0]
        d0 = np.r_[planar[1] - planar[0], 0.0]
        row["potpourri3d_s"] = best(lambda: mesh.path(p0, d0, planar, steps, turns, stp), a.repeat)
        row["potpourri3d_us_per_step"] = 1e6 * row["potpourri3d_s"] / (n_wp - 1)
    print(json.dumps(row))
    if a.json:
        with open(a.json, "a") as f:
            f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
