"""Where a parabolic-bead plan (``jaxplan fill --bead parabolic``) falls short (issue 33): per wound, the
missing and excess volume by distance to the wound's edge and the worst cell; with ``--reflow`` the plan's
passes re-flowed by the fill's own ``touch_up`` with the current bead model (what ``fill`` runs once the passes
are planned), optionally at another touch-up tolerance.

    .venv/bin/python benchmarks/parabolic_shortfall.py PLAN_DIR [--wounds 1,2] [--reflow] [--tol 0.5]
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan")
    ap.add_argument("--wounds", default=None)
    ap.add_argument("--reflow", action="store_true")
    ap.add_argument("--tol", type=float, default=None, help="touch-up tolerance, layer heights (the plan's)")
    a = ap.parse_args(argv)

    import numpy as np
    from scipy import ndimage

    import jaxplan
    from jaxplan.layers.deposit import lay_path
    from jaxplan.layers.loop import repair_figures
    from jaxplan.layers.plan import unreachable_cells as _unreachable
    from jaxplan.layers.touchup import TOUCH_UP_PASS, touch_up
    from jaxplan.toolpath import ToolPath

    plan = jaxplan.load_plan(a.plan)
    cfg = plan.config
    h, W = float(cfg.layer_height), float(cfg.width)
    ks = [int(k) for k in a.wounds.split(",")] if a.wounds else sorted(plan.wounds)
    for k in ks:
        pw = plan.wounds[k]
        g = pw.grid
        top = pw.final
        if a.reflow:
            tp0 = pw.toolpath
            keep = tp0.pass_id != TOUCH_UP_PASS
            st = tp0.stroke[keep]
            tp = ToolPath(tp0.points[keep], tp0.normals[keep], tp0.layer[keep], tp0.pass_id[keep],
                          np.cumsum(np.r_[True, st[1:] != st[:-1]]) - 1, dict(tp0.meta), None, None)
            feet = [pw.feet[i] for i in np.flatnonzero(keep)]
            tol = float(cfg.touch_up_tol if a.tol is None else a.tol) * h
            tp, bead, tu, feet = touch_up(tp, g, pw.wound.skin, h, W, float(cfg.step_over or W), float(cfg.max_bead),
                                          tol=tol, rounds=int(cfg.touch_up_rounds),
                                          wall=_unreachable(plan.cloud, pw.wound, g, tp, W), feet=feet, model=plan.bead,
                                          edge=cfg.edge())
            top = lay_path(g, pw.wound.skin, tp, W, bead, levelled=plan.bead == "levelled", feet=feet,
                           parabolic=plan.bead == "parabolic").top
            print(f"wound {k}: re-flowed, {tu.n_strokes} touch-up strokes")
        f = repair_figures(pw, top)
        T = top.reshape(g.bed.shape)
        ins, area = g.inside, g.cell ** 2
        edge = ndimage.distance_transform_edt(ins) * g.cell
        miss = np.clip(g.skin - np.maximum(T, g.bed), 0, None) * ins * area
        over = np.clip(T - np.maximum(g.skin, g.bed), 0, None) * ins * area
        dev = np.where(ins, T - g.skin, 0.0)
        print(f"wound {k}: filled {100 * f['filled_fraction']:.1f} %, overfill {f['overfill_volume_mm3']:.1f} mm³, "
              f"mean {f['mean']:.3f} mm, max {f['max']:.2f} mm; missing {miss.sum():.1f} mm³")
        for lo, hi in ((0, 0.5), (0.5, 1), (1, 2), (2, 4), (4, np.inf)):
            m = ins & (edge > lo) & (edge <= hi)
            if m.any():
                print(f"  {lo:g}-{hi:g} mm from the edge: missing {miss[m].sum():.2f}, excess {over[m].sum():.2f} mm³, "
                      f"max |dev| {np.abs(dev[m]).max():.2f} mm")
        ij = np.unravel_index(int(np.argmax(np.abs(dev))), dev.shape)
        print(f"  worst cell {ij}: {dev[ij]:+.2f} mm, {edge[ij]:.2f} mm from the edge, depth {(g.skin - g.bed)[ij]:.2f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
