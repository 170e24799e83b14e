"""The wound distance field: batched fast sweeping vs the heat method, side by side (mm, ms).

    .venv/bin/python benchmarks/bench_field.py [--sizes 1,16,256] [--out benchmarks/results/field.md]

The field behind the passes (``jaxplan.wound._signed_geodesic_fields``) is the
signed geodesic distance on a wound's height map from a raster line. Two
solvers, timed on the same height maps after a warm-up that compiles every
shape:

* ``sweep``: ``jaxplan.kernels.eikonal.surface_distance``, all wounds in one
  padded JAX call (Gauss-Seidel sweeps of Hopf-Lax updates);
* ``heat``: potpourri3d's heat method (robust intrinsic-Delaunay mode), one
  factorization per wound.

Cases: each wound of the real scans in ../shared/data/wounds (when present),
and batches of the synthetic bowls of ``bench_wounds.py``. Reports ms per
wound for each, their ratio, and how far the two fields differ (median, p95
and max over the raster, µm).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from jaxplan.fill.field import field_height, signed_geodesic_fields  # noqa: E402

import _report  # noqa: E402


def _inputs(wounds):
    """The planner's own field height maps (``wound._field_height``), sources on the middle column."""

    hs, ps = zip(*(field_height(w.region) for w in wounds))
    return list(hs), list(ps), [h.shape[1] // 2 for h in hs]


def _time(fn, repeat=3):
    fn()  # warm-up (compiles the shape)
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run(sizes):
    import bench_wounds

    from jaxplan import fill as W
    from jaxplan.io import load_cloud

    cases = []
    from jaxplan.experiments.kinds.wound import data_dir

    for f in sorted(data_dir().glob("*.pcd")):
        ws, _ = W.select_wounds(load_cloud(f))
        cases.append((f"{f.stem} ({len(ws)} wounds, one call)", ws))
    pool = bench_wounds.make_wounds(max(sizes))
    for n in sizes:
        cases.append((f"{n} synthetic bowl{'s' if n > 1 else ''}", pool[:n]))
    rows = []
    for name, ws in cases:
        hs, ps, rr = _inputs(ws)
        ts, a = _time(lambda: signed_geodesic_fields(hs, ps, rr, method="sweep"))
        th, b = _time(lambda: signed_geodesic_fields(hs, ps, rr, method="heat"), repeat=1 if len(ws) > 16 else 3)
        d = np.concatenate([np.abs(x - y).ravel() for x, y in zip(a, b)])
        shape = f"{max(h.shape[0] for h in hs)} x {max(h.shape[1] for h in hs)}"
        rows.append(dict(name=name, n=len(ws), shape=shape, sweep=ts / len(ws) * 1e3, heat=th / len(ws) * 1e3,
                         med=np.median(d) * 1e3, p95=np.percentile(d, 95) * 1e3, max=d.max() * 1e3))
        print(rows[-1], flush=True)
    head = f"{_report.machine()}; best of 3 warm calls (heat on >16 wounds: 1)"
    lines = [head, ""] + _report.table(
        ["case", "largest raster", "sweep ms/wound", "heat ms/wound", "heat / sweep",
         "difference median / p95 / max µm"], "llrrrl",
        [[r["name"], r["shape"], f"{r['sweep']:.1f}", f"{r['heat']:.1f}", f"{r['heat'] / r['sweep']:.1f}x",
          f"{r['med']:.1f} / {r['p95']:.1f} / {r['max']:.0f}"] for r in rows])
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,16,256")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    _report.publish(run([int(s) for s in a.sizes.split(",")]), a.out)


if __name__ == "__main__":
    main()
