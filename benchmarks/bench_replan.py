"""The closed loop (issue 33) on the murine back or the forearm, h = W = 1 mm: fill, print layers 1-K with a clog and a
patient motion, scan, re-plan, print the rest on the moved patient; the closed loop beside the open loop (the
original layers printed at the original coordinates on the moved patient), measured in the same run.

    .venv/bin/python benchmarks/bench_replan.py [--model murine|forearm] [--density 3] [--after-layer 2] [--clog=-38,8,2,0.3]
                                                [--move 0.6,-0.8,0,0,0,2] [--noise 0.02] [--bead levelled|parabolic|rigid]
                                                [--plan DIR] [--wound N] [--out FILE]

``--model``: the murine back (:func:`jaxplan.murine.murine_back`, clog default at wound 1's centre -38,8) or the
curved forearm (:func:`jaxplan.murine.forearm`, clog default at its wound 1's centre -12,5; move default
0.6,-0.8,0,2,0,0: 1 mm and a 2-degree roll about the arm's axis direction).

Steps: ``jaxplan fill MODEL --no-figures --bead B`` as a whole process (timed; skipped with ``--plan``, a folder that
command wrote before), :func:`jaxplan.load_plan`, :func:`jaxplan.simulate_print` of layers 1-K
(in the ``--bead`` model, default levelled; the clog's flow over its disc, the rigid motion through the scan's centroid, scanner
noise), :func:`jaxplan.replan` twice on the same plan object (cold, then warm; the warm one timed as a
whole and per wound), then the re-planned layers mapped back by the *true* motion and laid on the true
state (the patient lies where the simulation put it), against the original layers laid there the same
way. Figures per wound against the rebuilt skin: filled fraction, mean and max |top - skin|.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _report import machine, publish, table  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", choices=("murine", "forearm"), default="murine")
    ap.add_argument("--density", type=float, default=3.0)
    ap.add_argument("--after-layer", type=int, default=2)
    ap.add_argument("--clog", default=None, help="X,Y,R,F (default wound 1's centre, a 4 mm disc, flow 0.3)")
    ap.add_argument("--move", default=None, help="TX,TY,TZ,RX,RY,RZ (default 1 mm and 2 degrees)")
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bead", choices=("levelled", "parabolic", "rigid"), default="levelled",
                    help="the ink's bead model: the fill plans for it, layers 1-K and the rest are printed in it")
    ap.add_argument("--plan", default=None, help="an existing jaxplan fill output of the same model (and --bead)")
    ap.add_argument("--wound", type=int, default=None, help="re-plan (and measure) only this wound")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.clog is None:
        a.clog = "-38,8,2,0.3" if a.model == "murine" else "-12,5,2,0.3"
    if a.move is None:
        a.move = "0.6,-0.8,0,0,0,2" if a.model == "murine" else "0.6,-0.8,0,2,0,0"
    clog = [float(v) for v in a.clog.split(",")]
    move = [float(v) for v in a.move.split(",")]

    import numpy as np

    import jaxplan
    from jaxplan.layers.loop import layers_upto, print_layers, repair_figures
    from jaxplan.murine import forearm, murine_back

    name = "the murine back" if a.model == "murine" else "the forearm"
    lines = [f"# closed loop on {name} ({datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC)", machine(),
             f"density {a.density:g} points/mm², noise 0.02 mm, h = W = 1 mm, {a.bead} beads (planned for them, "
             f"printed in them); layers 1-{a.after_layer} printed with "
             f"clog {a.clog} (X,Y,R,F), move {a.move} (mm, degrees), scanner noise {a.noise:g} mm, seed {a.seed}", ""]
    tmp = tempfile.mkdtemp(prefix="bench_replan.")
    t_fill = None
    if a.plan is None:
        cloud, _ = (murine_back if a.model == "murine" else forearm)(density=a.density, noise=0.02)
        scan = os.path.join(tmp, f"{a.model}.ply")
        jaxplan.save_cloud(scan, cloud)
        plan_dir = os.path.join(tmp, "plan")
        exe = os.path.join(os.path.dirname(sys.executable), "jaxplan")
        t0 = time.perf_counter()
        subprocess.run([exe, "fill", scan, "--no-figures", "--bead", a.bead, "--out", plan_dir], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t_fill = time.perf_counter() - t0
    else:
        plan_dir = a.plan
    t0 = time.perf_counter()
    plan = jaxplan.load_plan(plan_dir)
    t_load = time.perf_counter() - t0
    if plan.bead != a.bead:
        ap.error(f"--plan {plan_dir} was planned for {plan.bead} beads, not --bead {a.bead}")
    sim = jaxplan.simulate_print(plan, a.after_layer, bead=a.bead, clog=clog, move=move, noise=a.noise,
                                 seed=a.seed)
    t0 = time.perf_counter()
    jaxplan.replan(sim.scan, plan, a.after_layer, wound=a.wound)
    t_cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    rp = jaxplan.replan(sim.scan, plan, a.after_layer, wound=a.wound)
    t_warm = time.perf_counter() - t0
    E = np.linalg.inv(rp.T) @ sim.T
    H = plan.cloud.points[plan.healthy]
    disp = float(np.linalg.norm(H @ E[:3, :3].T + E[:3, 3] - H, axis=1).max())
    r = rp.registration
    lines += [f"registration: translation {r['translation_mm']:.3f} mm, rotation {r['rotation_deg']:.3f} deg "
              f"(true: {np.linalg.norm(sim.T[:3, 3]):.3f} mm, "
              f"{np.degrees(np.arccos((np.trace(sim.T[:3, :3]) - 1) / 2)):.3f} deg), ICP fitness {r['fitness']:.3f}, "
              f"RMSE {r['rmse_mm']:.3f} mm; residual motion: at most {disp:.4f} mm over the healthy skin", ""]
    rows = []
    closed_all, open_all = {}, {}
    for wr in rp.wounds:
        k = wr.index
        pw = plan.wounds[k]
        if wr.toolpath is None:
            closed_all[k] = open_all[k] = sim.tops[k]
        else:
            closed_all[k] = print_layers(plan, sim.tops, {k: wr.toolpath}, sim.T, a.bead)[k]
            open_all[k] = print_layers(plan, sim.tops, {k: layers_upto(pw.toolpath, a.after_layer, after=True)},
                                       sim.T, a.bead)[k]
        c, o, p = (repair_figures(pw, closed_all[k]), repair_figures(pw, open_all[k]), repair_figures(pw, pw.final))
        d = wr.metrics["deposited"]
        left = wr.metrics["remaining_layers"]
        rows.append([str(k), str(pw.n_layers), f"{left[0]}-{left[-1]}" if left else "none",
                     f"{d['mean']:.3f} / {d['max']:.2f}",
                     f"{d['missing_volume_mm3']:.1f} / {d['excess_volume_mm3']:.1f}",
                     f"{100 * p['filled_fraction']:.1f} % / {p['max']:.2f}",
                     f"{100 * o['filled_fraction']:.1f} % / {o['mean']:.3f} / {o['max']:.2f}",
                     f"{100 * c['filled_fraction']:.1f} % / {c['mean']:.3f} / {c['max']:.2f}",
                     f"{wr.metrics['time_s']:.2f}"])
    lines += table(["wound", "layers", "re-planned", "after K: dev mean / max (mm)", "missing / excess (mm³)",
                    "plan, no errors: filled / max", "open loop: filled / mean / max",
                    "closed loop: filled / mean / max", "warm re-plan (s)"], "rrrrrrrrr", rows)
    lines += ["", "times: `jaxplan fill SCAN --no-figures` (a whole process) "
              + (f"{t_fill:.1f} s" if t_fill is not None else "not run (--plan)")
              + f"; load_plan {t_load:.1f} s; replan cold {t_cold:.2f} s, warm {t_warm:.2f} s (registration and "
              f"all wounds)"]
    publish("\n".join(lines), a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
