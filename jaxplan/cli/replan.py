"""``jaxplan simulate`` (print a fill plan's first layers in a bead model, and the scan taken then) and
``jaxplan replan`` (re-plan the remaining layers from that scan): the closed print loop, lengths in mm.

    jaxplan simulate PLAN_DIR --layers 1-K --out SCAN.ply [--bead levelled|rigid|parabolic] [--flow F]
                 [--clog X,Y,R,F] [--move TX,TY,TZ,RX,RY,RZ] [--noise S] [--density D] [--seed N] [--preop FILE]
    jaxplan replan SCAN PLAN_DIR --after-layer K --out DIR [--wound N] [--preop FILE] [--no-figures]
"""

from __future__ import annotations

import argparse

import numpy as np

from .args import input_path, output_dir, output_file

#: What ``replan --out DIR`` writes there (:func:`_run_replan`), for the file checks of :mod:`jaxplan.cli.args`.
REPLAN_CONTENTS = ("wound_*.csv", "wound_*.json", "wound_*.png", "skin.ply")


def _numbers(n: int, what: str):
    def parse(text: str):
        try:
            v = [float(x) for x in text.split(",")]
        except ValueError:
            v = []
        if len(v) != n or not all(np.isfinite(v)):
            raise argparse.ArgumentTypeError(f"expected {what} ({n} comma-separated numbers), got {text!r}")
        return v
    return parse


def _layer_range(text: str) -> int:
    a, sep, b = text.partition("-")
    try:
        lo, hi = (int(a), int(b)) if sep else (1, int(a))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 1-K (the first K layers), got {text!r}") from None
    if lo != 1 or hi < 1:
        raise argparse.ArgumentTypeError(f"a print starts at layer 1: give 1-K, got {text!r}")
    return hi


def _run_simulate(args) -> int:
    from .._atomic import check_destination, check_distinct, output_set, write_json
    from ..fill.result import finite
    from ..io import save_cloud
    from ..layers.loop import load_plan, simulate

    out = check_destination(args.out, "file", suffixes=(".ply", ".pcd"), flag="--out")
    side = out.with_suffix(".json")
    plan = load_plan(args.plan_dir, args.preop)
    for k in plan.wounds:
        for name in (f"wound_{k}.csv", "summary.json", "skin.ply"):
            check_distinct({"--out": out, "--out's .json": side}, {"PLAN_DIR": plan.folder / name})
    sim = simulate(plan, args.layers, bead=args.bead, flow=args.flow, clog=args.clog, move=args.move,
                   noise=args.noise, density=args.density, seed=args.seed)
    with output_set([out, side]) as tmp:
        save_cloud(tmp[out], sim.scan)
        write_json(tmp[side], finite(dict(units="mm", plan=str(args.plan_dir), scan=str(out),
                                          n_points=len(sim.scan.points), **sim.info)))
    print(f"printed layers 1-{args.layers} ({args.bead} beads, flow {args.flow:g}"
          + (f", clog {','.join(f'{v:g}' for v in args.clog)}" if args.clog else "") + "); wrote "
          f"{len(sim.scan.points)} points to {out} and {side.name}")
    return 0


def _run_replan(args) -> int:
    from .._atomic import check_destination, output_set, write_json
    from ..fill.result import finite
    from ..io import load_cloud, save_cloud
    from ..layers.loop import load_plan, replan
    from ..toolpath import write_toolpath
    from .args import check_millimetres

    out = check_destination(args.out, "dir", flag="--out")
    scan = load_cloud(args.scan)
    check_millimetres(scan.points, f"scan {args.scan}")
    plan = load_plan(args.plan_dir, args.preop)
    res = replan(scan, plan, args.after_layer, wound=args.wound)
    reg = {k: res.registration[k] for k in ("matrix", "rmse_mm", "fitness", "translation_mm", "rotation_deg",
                                            "stages")}
    with output_set(out) as tmp:
        for wr in res.wounds:
            k = wr.index
            m = dict(units="mm", scan=str(args.scan), plan=str(args.plan_dir), registration=reg, **wr.metrics)
            m.update(wound_time_s=wr.metrics["time_s"], time_s=res.time_s)
            if wr.toolpath is not None:
                write_toolpath(tmp / f"wound_{k}.csv", wr.toolpath, json_sidecar=False)
                m.update(csv=f"wound_{k}.csv", toolpath=wr.toolpath.header())
            if not args.no_figures:
                from ..layers.figures import plot_replan

                plot_replan(plan.wounds[k], wr, tmp / f"wound_{k}.png")
                m["figure"] = f"wound_{k}.png"
            write_json(tmp / f"wound_{k}.json", finite(m))
        save_cloud(tmp / "skin.ply", res.skin)
    r = res.registration
    print(f"registered: translation {r['translation_mm']:.3f} mm, rotation {r['rotation_deg']:.3f} deg, "
          f"ICP fitness {r['fitness']:.3f}, RMSE {r['rmse_mm']:.3f} mm")
    print(f"{'wound':>5} {'dev mean':>8} {'dev max':>7} {'missing':>8} {'excess':>7} {'layers':>7} "
          f"{'final max':>9} {'as planned':>10}")
    for wr in res.wounds:
        m = wr.metrics
        d = m["deposited"]
        f = m.get("predicted_final_deviation_mm")
        left = m["remaining_layers"]
        lay = f"{left[0]}-{left[-1]}" if left else "none"
        fin = f"{f['replanned']['max']:9.3f} {f['as_planned']['max']:10.3f}" if f else f"{'-':>9} {'-':>10}"
        print(f"{wr.index:>5} {d['mean']:8.3f} {d['max']:7.3f} {d['missing_volume_mm3']:8.1f} "
              f"{d['excess_volume_mm3']:7.1f} {lay:>7} {fin}")
    print(f"re-planned in {res.time_s:.1f} s; wrote {args.out} (in the scan's frame)")
    return 0


def _preop_option(p) -> None:
    """``--preop FILE`` of ``simulate`` and ``replan``."""
    input_path(p.add_argument("--preop", default=None, metavar="FILE",
                              help="the pre-op scan the plan was made from (default the scan named in summary.json)"))


def add_parser(subparsers) -> None:
    """Register ``simulate`` and ``replan``."""
    s = subparsers.add_parser(
        "simulate", help="simulate printing a fill plan's first layers and the scan taken then",
        description="Print layers 1..K of the plan jaxplan fill wrote in PLAN_DIR in a bead model, with a flow "
        "error, a clogged disc, a rigid motion of the patient and scanner noise, and write the scan a "
        "structured-light scanner would see then (healthy skin and deposit; its truth in SCAN.json). All "
        "lengths are millimetres, angles degrees.")
    input_path(s.add_argument("plan_dir", help="the --out folder of jaxplan fill"))
    s.add_argument("--layers", type=_layer_range, required=True, metavar="1-K", help="print layers 1 to K")
    output_file(s.add_argument("--out", required=True,
                               help="the scan to write (.ply or .pcd; its truth beside it as .json)"),
                also=lambda f: [f.with_suffix(".json")])
    s.add_argument("--bead", choices=("levelled", "rigid", "parabolic"), default="levelled",
                   help="bead model: levelled (settles level under the nozzle), rigid (constant thickness, "
                   "conforming), parabolic (cross-section h(1 - 4x²/W²) of the extruded area); default levelled")
    s.add_argument("--flow", type=float, default=1.0, help="fraction of the planned material extruded (default 1)")
    s.add_argument("--clog", type=_numbers(4, "X,Y,R,F"), default=None, metavar="X,Y,R,F",
                   help="inside the disc of radius R around (X, Y) (the plan's x, y, mm) the flow is F times less")
    s.add_argument("--move", type=_numbers(6, "TX,TY,TZ,RX,RY,RZ"), default=None, metavar="TX,TY,TZ,RX,RY,RZ",
                   help="the patient's rigid motion after printing: rotations (degrees) about x, y, z through the "
                   "scan's centroid, then the translation (mm)")
    s.add_argument("--noise", type=float, default=0.0, help="scanner noise along the normals (mm, default 0)")
    s.add_argument("--density", type=float, default=None,
                   help="points per mm² of the scan (default the pre-op scan's; at most that)")
    s.add_argument("--seed", type=int, default=0, help="random seed of the noise and thinning (default 0)")
    _preop_option(s)
    s.set_defaults(func=_run_simulate)

    r = subparsers.add_parser(
        "replan", help="re-plan a fill's remaining layers from a scan taken after layer K",
        description="Register SCAN (taken after layer K was printed; the patient may have moved) to the plan's "
        "pre-op scan on the healthy skin, measure the deposit against the plan's prediction after layer K and "
        "re-plan layers K+1.. on the measured surface up to the rebuilt skin; outputs in the scan's frame. All "
        "lengths are millimetres.")
    input_path(r.add_argument("scan", help="the whole scan after layer K (healthy skin around the partly filled "
                              "wounds)"))
    input_path(r.add_argument("plan_dir", help="the --out folder of jaxplan fill"))
    r.add_argument("--after-layer", type=int, required=True, metavar="K", help="the last layer printed")
    r.add_argument("--wound", type=int, default=None, metavar="N", help="re-plan only wound N")
    _preop_option(r)
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    output_dir(r.add_argument("--out", required=True, help="output directory"), REPLAN_CONTENTS)
    r.set_defaults(func=_run_replan)
