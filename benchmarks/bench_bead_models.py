"""Every murine wound planned for each bead model (issue 33): ``plan_layers`` on the murine back (density 3, noise
0.02 mm, h = W = 1 mm) with ``bead=levelled``, ``parabolic`` and ``rigid``, each plan's predicted repair in its own
model (filled fraction, overfill, mean and max |top - skin| against the rebuilt skin). The levelled plan's
``rigid_beads`` and, for a code without a rigid planner, a note stand in for rigid. One JSON line per
(model, wound), then a markdown table.

    .venv/bin/python benchmarks/bench_bead_models.py [--models levelled,parabolic,rigid] [--scan murine.ply]

To compare two versions of the code, run it with ``PYTHONPATH`` set to each checkout
(``git archive COMMIT jaxplan kernels robot | tar -x -C DIR``) one after the other in one session.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="levelled,parabolic,rigid")
    ap.add_argument("--scan", default=None, help="a saved murine back (default: made here, density 3, noise 0.02)")
    a = ap.parse_args(argv)

    import jaxplan
    from jaxplan.errors import JaxplanError
    from jaxplan.murine import murine_back

    cloud = jaxplan.load_cloud(a.scan) if a.scan else murine_back(density=3.0, noise=0.02)[0]
    rows = []
    for model in a.models.split(","):
        t0 = time.perf_counter()
        try:
            res = jaxplan.plan_layers(cloud, bead=model, progress=False)
        except (JaxplanError, TypeError) as e:
            print(json.dumps(dict(model=model, error=str(e))), flush=True)
            continue
        dt = time.perf_counter() - t0
        for wl in res.wounds:
            m = wl.metrics
            if wl.skipped:
                continue
            dep = m["deposition"]
            for name, d in ((model, dep),) + ((("levelled plan, rigid beads", dep["rigid_beads"]),)
                                               if model == "levelled" else ()):
                r = dict(model=name, wound=m["wound"], n_layers=m["n_layers"], filled=d["filled_fraction"],
                         overfill=d["overfill_fraction"], mean_mm=d["top_deviation_mm"]["mean"],
                         max_mm=d["top_deviation_mm"]["max"], n_waypoints=m["n_waypoints"],
                         n_touch_ups=m["touch_ups"]["n_strokes"], plan_s=dt, code=jaxplan.__file__)
                rows.append(r)
                print(json.dumps(r), flush=True)
    print("\n| model | wound | layers | filled | overfill | mean (mm) | max (mm) | waypoints | touch-ups |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['model']} | {r['wound']} | {r['n_layers']} | {100 * r['filled']:.1f} % | "
              f"{100 * r['overfill']:.1f} % | {r['mean_mm']:.3f} | {r['max_mm']:.2f} | {r['n_waypoints']} | "
              f"{r['n_touch_ups']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
