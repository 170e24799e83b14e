"""Time of a warm re-plan of one wound (issue 33): ``jaxplan.load_plan(PLAN_DIR)``, layers 1-2 printed by
``simulate_print`` with a clog and a motion, one cold ``replan(..., wound=N)``, then ``--repeat`` warm ones
(registration included; the wound's own part is its ``metrics["time_s"]``; the process CPU time beside the
wall time: on a shared machine the wall time follows the load). One JSON line.

    .venv/bin/python benchmarks/bench_replan_time.py PLAN_DIR [--wound 1] [--clog=-38,8,2,0.3]
                                                     [--move 0.6,-0.8,0,0,0,2] [--repeat 5]

To compare two versions of the code side by side, run it with ``PYTHONPATH`` set to each checkout in turn
(``git archive COMMIT jaxplan kernels robot | tar -x -C DIR``), alternating, in one session.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan")
    ap.add_argument("--wound", type=int, default=1)
    ap.add_argument("--after-layer", type=int, default=2)
    ap.add_argument("--clog", default="-38,8,2,0.3")
    ap.add_argument("--move", default="0.6,-0.8,0,0,0,2")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)

    import numpy as np

    import jaxplan

    plan = jaxplan.load_plan(a.plan)
    sim = jaxplan.simulate_print(plan, a.after_layer, clog=[float(v) for v in a.clog.split(",")],
                                 move=[float(v) for v in a.move.split(",")], noise=0.02, seed=0)
    jaxplan.replan(sim.scan, plan, a.after_layer, wound=a.wound)
    tot, own, cpu = [], [], []
    for _ in range(a.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        rp = jaxplan.replan(sim.scan, plan, a.after_layer, wound=a.wound)
        tot.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        own.append(rp.wounds[0].metrics["time_s"])
    fin = rp.wounds[0].metrics["predicted_final_deviation_mm"]["replanned"]
    print(json.dumps(dict(code=jaxplan.__file__, total_s=tot, wound_s=own, median_total_s=float(np.median(tot)),
                          median_wound_s=float(np.median(own)), median_cpu_s=float(np.median(cpu)),
                          filled=fin["filled_fraction"], max_mm=fin["max"])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
