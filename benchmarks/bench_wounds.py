"""Batch planning throughput: waypoints per second for 1, 16 and 256 wounds (mm).

    .venv/bin/python benchmarks/bench_wounds.py [--sizes 1,16,256] [--loop-sample 32] [--width 0.5]

Each wound is a wound-only cloud of a shallow elliptical bowl (3.0 x 2.2 mm
semi-axes, 0.6 mm deep, random orientation), sampled on a jittered grid at
12 points/mm² like the real scans. Two ways are timed, each after a warm-up
run of the same calls that compiles every shape (JAX caches compiled kernels
per process):

* batch: ``plan_wounds(wounds)``, all passes of all wounds in one vmapped
  march per column;
* loop: ``plan_wounds([w])`` for each wound in turn. For the largest sizes
  the loop is timed on the first ``--loop-sample`` wounds and its throughput
  (a rate) reported for that sample.

Coverage metrics are not computed (``metrics=False``): the timing is the path
planning. Prints a markdown table and writes it to ``--out`` if given.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import _report


def make_wounds(n, seed=0, density=12.0):
    from jaxplan.cloud import PointCloud
    from jaxplan.fill.select import select_wounds

    rng = np.random.default_rng(seed)
    wounds = []
    pitch = 1.0 / np.sqrt(density)
    g = np.arange(-3.4, 3.4, pitch) + pitch / 2
    X, Y = np.meshgrid(g, g)
    for k in range(n):
        a, b, th = 3.0 * rng.uniform(0.9, 1.1), 2.2 * rng.uniform(0.9, 1.1), rng.uniform(0, np.pi)
        xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.5, 0.5, (X.size, 2)) * pitch
        c, s = np.cos(th), np.sin(th)
        u, v = c * xy[:, 0] + s * xy[:, 1], -s * xy[:, 0] + c * xy[:, 1]
        r = np.hypot(u / a, v / b)
        m = r < 1.0
        z = -0.6 * (1 - r[m] ** 2) + 0.05 * xy[m, 0]
        cloud = PointCloud(np.c_[xy[m], z] + [20.0 * k, 0, 0])
        w, _ = select_wounds(cloud, labels="all")
        wounds.append(w[0])
    return wounds


def run(sizes, loop_sample, width):
    from jaxplan.fill.plan import plan_wounds

    rows = []
    pool = make_wounds(max(sizes))
    # warm-up: compile the shapes the runs below use
    plan_wounds(pool[:1], width=width, metrics=False, progress=False)
    for n in sizes:
        ws = pool[:n]
        plan_wounds(ws, width=width, metrics=False, progress=False)
        t = time.perf_counter()
        plans = plan_wounds(ws, width=width, metrics=False, progress=False)
        tb = time.perf_counter() - t
        wp = sum(len(p.points) for p in plans)
        sample = ws[: min(n, loop_sample)]
        for w in sample:  # warm-up: a wound alone may need shapes the batch did not compile
            plan_wounds([w], width=width, metrics=False, progress=False)
        t = time.perf_counter()
        wl = 0
        for w in sample:
            wl += len(plan_wounds([w], width=width, metrics=False, progress=False)[0].points)
        tl = time.perf_counter() - t
        rows.append(dict(n=n, waypoints=wp, batch_s=tb, batch_wps=wp / tb, loop_n=len(sample), loop_s=tl,
                         loop_wps=wl / tl, speedup=(wp / tb) / (wl / tl)))
        print(rows[-1], flush=True)
    head = f"{_report.machine()}; width {width} mm"
    lines = [head, ""] + _report.table(
        ["wounds", "waypoints", "batch s", "batch waypoints/s", "loop (wounds timed)", "loop s", "loop waypoints/s",
         "batch / loop"], "rrrrrrrr",
        [[f"{r['n']}", f"{r['waypoints']}", f"{r['batch_s']:.2f}", f"{r['batch_wps']:.0f}", f"{r['loop_n']}",
          f"{r['loop_s']:.2f}", f"{r['loop_wps']:.0f}", f"{r['speedup']:.1f}x"] for r in rows])
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,16,256")
    ap.add_argument("--loop-sample", type=int, default=32)
    ap.add_argument("--width", type=float, default=0.5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    _report.publish(run([int(s) for s in a.sizes.split(",")], a.loop_sample, a.width), a.out)


if __name__ == "__main__":
    main()
