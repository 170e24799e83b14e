"""``jaxplan map`` and ``jaxplan demo``: the mapping core on the command line."""

from __future__ import annotations

import os
import time
from pathlib import Path as FsPath

from ..config import MapConfig
from ..errors import warn
from .args import (
    add_config_args,
    add_pattern_args,
    build_pattern,
    check_millimetres,
    input_path,
    load_cloud_arg,
    output_dir,
    output_file,
)


def _check_out(path: str, suffix: str, flag: str) -> FsPath:
    from .._atomic import check_destination

    return check_destination(path, "file", (suffix,), flag)


# -------------------------------------------------------------------------------- map
def cmd_map(args) -> int:
    from .. import figures, planner
    from .._atomic import check_distinct, output_set, write_json
    from ..toolpath import from_mapping, mapping_summary, write_toolpath

    out = _check_out(args.out, ".ply" if args.out.lower().endswith(".ply") else ".csv", "--out")  # PLY or CSV
    metrics = _check_out(str(out.with_suffix(".json")), ".json", "--out (its metrics .json)")
    plot = _check_out(args.plot, ".png", "--plot") if args.plot else None
    check_distinct({"--out": out, "--out's .json": metrics, "--plot": plot},
                   {"CLOUD": args.cloud if os.path.isfile(args.cloud) else None,
                    "--pattern": args.pattern if os.path.isfile(args.pattern) else None,
                    "--keep-out": getattr(args, "keep_out", None)})
    limits = dict(keep_out_radius=getattr(args, "keep_out_radius", None), max_slope=getattr(args, "max_slope", None))
    if getattr(args, "keep_out", None) or limits["max_slope"] is not None or limits["keep_out_radius"] is not None:
        from .. import constraints

        keep = constraints.read_keep_out(args.keep_out) if getattr(args, "keep_out", None) else None
        constraints.check(keep, limits["keep_out_radius"], limits["max_slope"], args.solver, args.method)
        limits["keep_out"] = keep
    t0 = time.perf_counter()
    cloud = load_cloud_arg(args.cloud, args.density)
    check_millimetres(cloud.points, f"cloud {args.cloud}")
    uv = build_pattern(args, cloud)
    stp = planner.resolve_stp(cloud, args.stp)
    if args.method != "projection":
        for warning in planner.check_density(cloud, stp):  # before planning
            warn(warning)
    path = planner.map_path(cloud, uv, stp=stp, method=args.method, on_gap=args.on_gap,
                            solver=getattr(args, "solver", "exact"), precision=getattr(args, "precision", "float32"),
                            **limits)
    path = path.with_metrics(time_s=time.perf_counter() - t0)
    summary = mapping_summary(path)
    with output_set([out, metrics, plot]) as tmp:
        write_toolpath(tmp[out], from_mapping(path), json_sidecar=False)
        write_json(tmp[metrics], summary)
        if plot:
            figures.plot_paths(tmp[plot], cloud, path, title=f"{args.pattern} — {args.method}")
    m = path.metrics
    msg = (f"{m['n_waypoints']} waypoints, stp {m['stp']:.4g} mm, J_d {m['J_d']:.3g}, J_a {m['J_a']:.3g}, "
           f"J {m['J']:.3g}, max angle dev {m['max_angle_dev_rad']:.3g} rad, {m['time_s']:.2f} s -> {out}")
    if path.gaps:
        causes = ", ".join(f"{g['cause']} at planar {g['planar_from']}" for g in path.gaps[:4])
        more = f", {len(path.gaps) - 4} more" if len(path.gaps) > 4 else ""
        msg += f" ({len(path.gaps)} gap(s) where the path left the cloud: {causes}{more}; see the JSON)"
    print(msg)
    return 0


# ------------------------------------------------------------------------------- demo
def run_mapping_demo(out_dir: FsPath, density: float | None = None, log=print) -> list[dict]:
    """Map the paper's patterns onto the semi-ellipsoid conformally and by projection.

    Writes ``mapping_<pattern>_<method>.csv/.json`` and ``mapping.png`` into
    ``out_dir``; returns one row of metrics per (pattern, method).
    """
    from .. import figures, patterns, planner, surfaces
    from .._atomic import write_json
    from ..toolpath import from_mapping, mapping_summary, write_toolpath

    cloud = surfaces.semi_ellipsoid(**({} if density is None else {"density": density}))
    stp = planner.auto_stp(cloud.density())
    index = planner.SurfaceIndex.build(cloud, stp)
    pats = {
        "zigzag": patterns.zigzag(1.5, 11.0, 11.0),
        "spiral": patterns.square_spiral(1.5, 3),
        "knot": patterns.knot(10.0),
    }
    rows, fig_rows = [], []
    for name, uv in pats.items():
        pair = []
        for method in ("conformal", "projection"):
            t0 = time.perf_counter()
            path = planner.map_path(index, uv, stp=stp, method=method)
            path = path.with_metrics(time_s=time.perf_counter() - t0)
            base = out_dir / f"mapping_{name}_{method}"
            write_toolpath(base.with_suffix(".csv"), from_mapping(path), json_sidecar=False)
            write_json(base.with_suffix(".json"), mapping_summary(path))
            m = path.metrics
            rows.append({"pattern": name, "method": method, **{k: m.get(k) for k in (
                "n_waypoints", "J_d", "J_a", "J", "max_angle_dev_rad", "min_corner_angle_deg",
                "max_corner_angle_dev_rad", "pass_spacing_min", "pass_spacing_max", "time_s")}})
            pair.append(path)
            log(f"  mapped {name:6s} {method:10s} {m['n_waypoints']:4d} waypoints in {m['time_s']:.2f} s")
        fig_rows.append((name, *pair))
    figures.plot_comparison(out_dir / "mapping.png", cloud, fig_rows,
                            title=f"semi-ellipsoid 11:10:9, {cloud.n} points, stp {stp:.2f} mm (Eq. 5)")
    return rows


def format_mapping_table(rows: list[dict]) -> str:
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    lines = [
        "pattern  method      waypoints   J_d       J_a       J         max dev   min corner  pass spacing",
        "                                                               (rad)     (deg)       min-max (mm)",
    ]
    for r in rows:
        sp = "-" if r["pass_spacing_min"] is None else f"{r['pass_spacing_min']:.2f}-{r['pass_spacing_max']:.2f}"
        lines.append(
            f"{r['pattern']:8s} {r['method']:10s} {r['n_waypoints']:9d}   {f(r['J_d'], '.2e')}  {f(r['J_a'], '.2e')}  "
            f"{f(r['J'], '.2e')}  {f(r['max_angle_dev_rad'], '.3f')}     "
            f"{f(r['min_corner_angle_deg'], '6.1f')}      {sp}"
        )
    return "\n".join(lines)


def cmd_demo(args) -> int:
    from .._atomic import check_destination, output_set

    out_dir = check_destination(args.out, "dir", flag="--out")
    t0 = time.perf_counter()
    with output_set(out_dir) as tmp:
        print("jaxplan demo: conformal mapping vs direct projection on the paper's semi-ellipsoid")
        rows = run_mapping_demo(tmp.folder)
        print(format_mapping_table(rows))
        if not args.skip_wounds:
            from ..fill.output import demo_wounds

            print("\njaxplan demo: direct zigzag fill of the murine-back wound model")
            print(demo_wounds(tmp / "wounds"))
        if not args.skip_wounds and not args.skip_layers:  # issue 13: all layers of the volumetric wounds
            from ..layers.output import demo_layers

            print("\njaxplan demo: multi-layer fill of the murine-back wounds up to the rebuilt skin")
            print(demo_layers(tmp / "layers"))
    print(f"figure: {out_dir / 'mapping.png'}")
    print(f"\ndone in {time.perf_counter() - t0:.1f} s; outputs in {out_dir}/")
    return 0


# ---------------------------------------------------------------------------- parsers
def add_parser(sub) -> None:
    p = sub.add_parser(
        "map",
        help="map a planar pattern onto a point cloud (conformal or direct projection)",
        description="Map a planar path onto a point-cloud surface. CLOUD is a file (PLY, PCD, XYZ, PTS, CSV; "
                    "STL/OBJ meshes are sampled) or a built-in surface name. Lengths in mm.",
    )
    input_path(p.add_argument("cloud", metavar="CLOUD", help="point cloud / mesh file, or a built-in surface name"))
    input_path(p.add_argument("--pattern", required=True, help="zigzag, spiral, knot, or a CSV file of u,v rows (mm)"))
    add_pattern_args(p)
    add_config_args(p, MapConfig)  # --stp, --method, --on-gap
    p.add_argument("--density", type=float, default=None, help="points/mm^2 for a built-in surface")
    output_file(p.add_argument("--out", required=True,
                               help="output CSV (x,y,z,nx,ny,nz[,pass]); metrics go to OUT.json"),
                also=lambda f: [f.with_suffix(".json")])
    output_file(p.add_argument("--plot", default=None, help="optional PNG figure of the path on the cloud"))
    p.set_defaults(func=cmd_map)

    d = sub.add_parser(
        "demo",
        help="the main job: map the paper's patterns on the semi-ellipsoid and plan the murine-back wounds",
        description="Runs on embedded models only: maps zigzag, square spiral and knot onto the semi-ellipsoid "
                    "conformally and by direct projection, prints the metrics, writes paths and figures.",
    )
    output_dir(d.add_argument("--out", default="demo-out", help="output folder (default demo-out)"), ("*",))
    d.add_argument("--skip-wounds", action="store_true", help="only the mapping part")
    d.add_argument("--skip-layers", action="store_true", help="no multi-layer fill of the volumetric wounds")
    d.set_defaults(func=cmd_demo)
