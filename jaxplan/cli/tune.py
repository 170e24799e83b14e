"""``jaxplan tune``: the step size tuned by gradient (:func:`jaxplan.tune.tune_stp`)."""

from __future__ import annotations

import os
import time

from .args import (
    add_config_args,
    add_pattern_args,
    build_pattern,
    check_millimetres,
    config_from_args,
    input_path,
    load_cloud_arg,
    output_file,
)


def cmd_tune(args) -> int:
    from .. import tune
    from .._atomic import check_destination, check_distinct, output_set, write_json

    out = check_destination(args.out, "file", (".json",), "--out")
    plot = check_destination(args.plot, "file", (".png",), "--plot") if args.plot else None
    check_distinct({"--out": out, "--plot": plot},
                   {"CLOUD": args.cloud if os.path.isfile(args.cloud) else None,
                    "--pattern": args.pattern if os.path.isfile(args.pattern) else None})
    cfg = config_from_args(tune.TuneConfig, args)
    if plot is not None and not cfg.sweep:
        cfg = cfg.replace(sweep=24)  # the figure needs F along stp
    t0 = time.perf_counter()
    cloud = load_cloud_arg(args.cloud, args.density)
    check_millimetres(cloud.points, f"cloud {args.cloud}")
    uv = build_pattern(args, cloud)
    res = tune.tune_stp(cloud, uv, cfg)
    summary = res.as_dict()
    summary["time_s"] = time.perf_counter() - t0
    summary["solver"], summary["method"], summary["bracket"] = cfg.solver, cfg.method, cfg.bracket
    with output_set([out, plot]) as tmp:
        write_json(tmp[out], summary)
        if plot:
            tune.plot_tune(tmp[plot], res, title=f"{args.pattern} on {os.path.basename(args.cloud)}")
    print(f"stp {res.stp:.4g} mm (Eq. 5: {res.eq5_stp:.4g} mm), F {res.objective:.4g}, J {res.J:.4g}, "
          f"{res.n_steps:.1f} steps, {res.iterations} evaluations, W {res.weight:g}, "
          f"{summary['time_s']:.1f} s -> {out}")
    return 0


def add_parser(sub) -> None:
    from ..tune import TuneConfig

    p = sub.add_parser(
        "tune",
        help="tune the step size stp by gradient: minimise J(stp) + W * L / stp",
        description="Find the step length that minimises F(stp) = J(stp) + W * L / stp (J: Eq. 4's path "
                    "objective of the conformal mapping, differentiable in stp; L / stp: the number of steps) "
                    "with an optax optimizer on log stp within bounds. Lengths in mm.",
    )
    input_path(p.add_argument("cloud", metavar="CLOUD", help="point cloud / mesh file, or a built-in surface name"))
    input_path(p.add_argument("--pattern", required=True, help="zigzag, spiral, knot, or a CSV file of u,v rows (mm)"))
    add_pattern_args(p)
    add_config_args(p, TuneConfig)
    p.add_argument("--density", type=float, default=None, help="points/mm^2 for a built-in surface")
    output_file(p.add_argument("--out", required=True, help="output tune.json"))
    output_file(p.add_argument("--plot", default=None, help="optional PNG of F, J and the step term against stp"))
    p.set_defaults(func=cmd_tune)
