"""``jaxplan robot check | export | place``: the 7-axis arm on a toolpath.

Registered by :func:`add_parser`; each ``func(args)`` returns the exit code:
0 when every waypoint is reachable, 3 when some are not (or, for export, when
it refuses), 2 (via :class:`JaxplanError`) for bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError


class UnreachableError(JaxplanError):
    """Some waypoints are not reachable (or would jump) and the caller did not allow it."""

    exit_code = 3


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="toolpath CSV: header x,y,z,nx,ny,nz[,pass], mm, normals away from the tissue")
    p.add_argument("--urdf", help="arm URDF (default: the shipped KUKA LBR iiwa 14 R820)")
    p.add_argument("--ee-link", help="flange / end-effector link of the URDF (default: its unique deepest leaf)")
    p.add_argument("--tcp", help="TCP calibration file: 4x4 matrix, JSON {xyz, rpy} or 'x y z roll pitch yaw' "
                   "(mm, deg); default: needle tip 120 mm along the flange z axis")
    p.add_argument("--placement", help="4x4 matrix file (rows or JSON {\"matrix\"}) mapping path coordinates "
                   "into the robot base frame, mm; default: centroid at the working point, mean normal up")
    p.add_argument("--working-point", metavar="X,Y,Z", help="base-frame point (mm) the default placement puts "
                   "the path centroid at (default 600,0,200)")
    p.add_argument("--cone-deg", type=float, default=10.0, help="nozzle tolerance cone half-angle theta_t, "
                   "degrees around the negative normal (default 10)")
    p.add_argument("--tol-mm", type=float, default=0.1, help="TCP position tolerance, mm (default 0.1)")
    p.add_argument("--jump-deg", type=float, default=10.0, help="largest joint change between consecutive "
                   "waypoints of a pass before it counts as a configuration flip, deg (default 10)")
    p.add_argument("--smooth-mm", type=float, default=3.0, help="nozzle-orientation smoothing length along "
                   "the path, mm (default 3)")
    p.add_argument("--cloud", help="optional point cloud (PLY/PCD/XYZ, or CSV with x,y,z first) in path "
                   "coordinates, drawn under the arm in the figure")
    p.add_argument("--figure", help="write the arm figure (joint angles over time, arm in 3-D) to this PNG/PDF/SVG")


def add_parser(subparsers) -> None:
    """Add ``robot`` with sub-commands ``check``, ``export``, ``place``."""
    robot = subparsers.add_parser("robot", help="7-axis arm: reachability, nozzle angle, trajectories, export",
                                  description="Kinematics of the bioprinting arm along a toolpath (mm, degrees).")
    sub = robot.add_subparsers(dest="robot_command", metavar="SUBCOMMAND")
    sub.required = True

    c = sub.add_parser("check", help="reachability and nozzle angle at every waypoint",
                       description="Inverse kinematics for every waypoint; exit 0 if all are reachable, 3 if not.")
    _common(c)
    c.add_argument("--json", help="write the report (reachable_fraction, unreachable, ...) to this JSON file")
    c.add_argument("--worst", type=int, default=5, help="how many worst waypoints to list (default 5)")
    c.set_defaults(func=cmd_check)

    e = sub.add_parser("export", help="uniform-speed trajectory: poses CSV/JSON, joints CSV, G-code",
                       description="Resample to uniform spacing, solve the joints, write robot-ready files. "
                       "Refuses (exit 3) when a waypoint is unreachable unless --allow-unreachable.")
    _common(e)
    e.add_argument("--out-dir", help="write poses.csv, poses.json, joints.csv, path.gcode, report.json, arm.png here")
    e.add_argument("--poses-csv", help="Cartesian poses CSV t,x,y,z,qw,qx,qy,qz,pass,reachable")
    e.add_argument("--poses-json", help="Cartesian poses JSON")
    e.add_argument("--joints-csv", help="joint trajectory CSV t,q1..q7,reachable (radians)")
    e.add_argument("--gcode", help="6-axis G-code (G1 X Y Z A B C F E)")
    e.add_argument("--json", help="export report JSON (check summary, print time, continuity)")
    e.add_argument("--speed", type=float, default=5.0, help="TCP printing speed, mm/s (default 5)")
    e.add_argument("--travel-speed", type=float, default=None, help="speed between passes, mm/s (default: --speed)")
    e.add_argument("--spacing", type=float, default=1.0, help="uniform waypoint spacing, mm (default 1)")
    e.add_argument("--filament-diameter", type=float, default=0.41,
                   help="extruded filament diameter, mm (default 0.41: inner diameter of a 22G Ruhr needle)")
    e.add_argument("--flow", type=float, default=1.0, help="flow multiplier on the extrusion (default 1)")
    e.add_argument("--syringe-diameter", type=float, default=None,
                   help="syringe inner diameter, mm: E becomes plunger travel (mm) instead of volume (mm^3)")
    e.add_argument("--allow-unreachable", action="store_true",
                   help="export anyway: unreachable waypoints are marked (reachable=0) and skipped in the G-code")
    e.add_argument("--allow-jumps", action="store_true", help="export even if the joints jump (configuration flip)")
    e.set_defaults(func=cmd_export)

    pl = sub.add_parser("place", help="optimise the scan placement until every waypoint is reachable",
                        description="Gradient-based placement (torch.optim.Adam on the differentiable "
                        "reachability / joint-limit margin). Exit 0 when every waypoint ends reachable, 3 if not.")
    _common(pl)
    pl.add_argument("--out", required=True, help="write the optimised placement here (JSON {\"matrix\": ...}, mm)")
    pl.add_argument("--json", help="write the final check report (plus optimiser history) here")
    pl.add_argument("--steps", type=int, default=200, help="Adam steps at most (default 200)")
    pl.add_argument("--margin-deg", type=float, default=5.0,
                    help="joint-limit margin to aim for, deg; success needs half of it (default 5)")
    pl.set_defaults(func=cmd_place)


# --------------------------------------------------------------------------- helpers

def _positive(name, v, allow_zero=False):
    if v is None or not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise JaxplanError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} number, got {v}")


#: Figure formats matplotlib writes for ``--figure`` (by suffix).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _check_outputs(args, outs: dict, out_dir=None) -> list:
    """Validate every destination (and that none overwrites an input) before any work; the list of paths.

    A missing folder of an output is created (when all outputs are complete), as before.
    """
    from jaxplan._atomic import check_destination, check_distinct

    if out_dir is not None:
        check_destination(out_dir, "dir", flag="--out-dir")
    for flag, path in outs.items():
        if path is not None:
            check_destination(path, "file", FIGURE_SUFFIXES if flag == "--figure" else None, flag,
                              create_parents=True)
    check_distinct(outs, {"PATH": args.path, "--urdf": args.urdf, "--tcp": args.tcp,
                          "--placement": args.placement, "--cloud": args.cloud})
    return [p for p in outs.values() if p is not None]


def _setup(args):
    from .arm import load_arm
    from .path_io import read_path_csv
    from .placement import default_placement, load_placement, place_path
    from .tcp import load_tcp

    _positive("--cone-deg", args.cone_deg, allow_zero=True)
    if args.cone_deg >= 90:
        raise JaxplanError(f"--cone-deg must be below 90 degrees, got {args.cone_deg}")
    _positive("--tol-mm", args.tol_mm)
    _positive("--jump-deg", args.jump_deg)
    _positive("--smooth-mm", args.smooth_mm, allow_zero=True)
    path = read_path_csv(args.path)
    from jaxplan.commands import check_millimetres

    check_millimetres(path.points, f"path {args.path}")
    arm = load_arm(args.urdf, args.ee_link)
    tcp = load_tcp(args.tcp)
    if args.placement:
        placement = load_placement(args.placement)
    else:
        kw = {}
        if args.working_point:
            try:
                wp = [float(v) for v in args.working_point.split(",")]
            except ValueError:
                wp = []
            if len(wp) != 3 or not all(math.isfinite(v) for v in wp):
                raise JaxplanError(f"--working-point must be X,Y,Z in mm, got {args.working_point!r}")
            kw["working_point_mm"] = wp
        placement = default_placement(path, **kw)
    args._cloud_points = _read_cloud(args.cloud)  # every input is read before any computation
    return arm, tcp, path, placement, place_path


def _read_cloud(spec):
    """The ``--cloud`` points (path coordinates, mm), or None; refused with one line when unreadable."""
    if not spec:
        return None
    p = Path(spec)
    if not p.is_file():
        raise JaxplanError(f"cloud file {p} does not exist" if not p.exists() else f"--cloud {p} is not a file")
    if p.suffix.lower() == ".csv":
        try:
            pts = np.loadtxt(p, delimiter=",", skiprows=1, usecols=(0, 1, 2), ndmin=2)
        except (ValueError, UnicodeDecodeError, IndexError):
            raise JaxplanError(f"cloud CSV {p} must have x,y,z as its first three columns") from None
        except OSError as exc:
            raise JaxplanError(f"cannot read cloud file {p}: {exc.strerror or exc}") from None
        if len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise JaxplanError(f"cloud CSV {p} holds no points or non-finite coordinates")
        return pts
    from jaxplan.io import load_cloud

    return load_cloud(p).points  # the strict readers: a truncated PLY/PCD is refused


def _cloud(args, placement):
    pts = getattr(args, "_cloud_points", None)
    if pts is None:
        return None
    R, t = placement.matrix[:3, :3], placement.matrix[:3, 3]
    return pts @ R.T + t


def _print_summary(s: dict, placement, arm, out=None):
    out = out or sys.stdout
    print(f"arm: {arm.name} ({arm.n_dof} joints, flange {arm.ee_link}, {arm.source})", file=out)
    print(f"placement: {placement.source}", file=out)
    print(f"reachable: {s['n_reachable']}/{s['n_waypoints']} waypoints ({100 * s['reachable_fraction']:.1f} %), "
          f"cone {s['cone_deg']:g} deg", file=out)
    print(f"max position error {s['max_position_error_mm']:.3f} mm, max nozzle angle "
          f"{s['max_nozzle_angle_deg']:.2f} deg, min joint margin {s['min_joint_margin_deg']:.1f} deg, "
          f"max joint step {s['max_joint_step_deg']:.2f} deg", file=out)
    for reason, n in s["unreachable_by_reason"].items():
        print(f"  unreachable ({reason}): {n}", file=out)
    if s["worst"]:
        print("worst waypoints:", file=out)
        for w in s["worst"]:
            print(f"  #{w['index']}: {w['why']}", file=out)


def _placement_meta(placement):
    from .placement import placement_json

    return placement_json(placement)


# --------------------------------------------------------------------------- commands

def cmd_check(args) -> int:
    from jaxplan._atomic import output_set, write_json

    from .check import check_path
    from .figures import arm_figure

    if args.worst < 0:
        raise JaxplanError(f"--worst must be >= 0, got {args.worst}")
    files = _check_outputs(args, {"--json": args.json, "--figure": args.figure})
    arm, tcp, path, placement, place_path = _setup(args)
    pb = place_path(path, placement)
    chk = check_path(arm, tcp, pb, cone_deg=args.cone_deg, pos_tol_mm=args.tol_mm,
                     jump_bound_deg=args.jump_deg, smooth_mm=args.smooth_mm)
    s = chk.summary(worst=args.worst)
    s.update({"arm": arm.name, "urdf": arm.source, "ee_link": arm.ee_link,
              "tcp_mm": tcp.tolist(), "placement": _placement_meta(placement)})
    with output_set(files) as tmp:
        if args.json:
            write_json(tmp[args.json], s)
        if args.figure:
            arm_figure(tmp[args.figure], arm, chk.q, np.arange(len(pb)), pb.points, chk.reachable,
                       cloud_points=_cloud(args, placement), xlabel="waypoint", title=f"{arm.name}: check")
    _print_summary(s, placement, arm)
    return 0 if chk.all_reachable else 3


def cmd_export(args) -> int:
    from jaxplan._atomic import output_set, write_json

    from . import export as ex
    from .check import check_path
    from .figures import arm_figure
    from .trajectory import continuity, resample_uniform, timestamps

    _positive("--speed", args.speed)
    if args.travel_speed is not None:
        _positive("--travel-speed", args.travel_speed)
    _positive("--spacing", args.spacing)
    _positive("--filament-diameter", args.filament_diameter)
    _positive("--flow", args.flow)
    if args.syringe_diameter is not None:
        _positive("--syringe-diameter", args.syringe_diameter)
    outs = {"poses_csv": args.poses_csv, "poses_json": args.poses_json, "joints_csv": args.joints_csv,
            "gcode": args.gcode, "json": args.json, "figure": args.figure}
    if args.out_dir:
        d = Path(args.out_dir)
        defaults = {"poses_csv": "poses.csv", "poses_json": "poses.json", "joints_csv": "joints.csv",
                    "gcode": "path.gcode", "json": "report.json", "figure": "arm.png"}
        outs = {k: v or str(d / defaults[k]) for k, v in outs.items()}
    if not any(outs.values()):
        raise JaxplanError("nothing to write: give --out-dir or at least one of --poses-csv, --poses-json, "
                           "--joints-csv, --gcode")
    flags = {"poses_csv": "--poses-csv", "poses_json": "--poses-json", "joints_csv": "--joints-csv",
             "gcode": "--gcode", "json": "--json", "figure": "--figure"}
    files = _check_outputs(args, {flags[k]: v for k, v in outs.items()}, out_dir=args.out_dir)
    arm, tcp, path, placement, place_path = _setup(args)
    pb = place_path(resample_uniform(path, args.spacing), placement)
    chk = check_path(arm, tcp, pb, cone_deg=args.cone_deg, pos_tol_mm=args.tol_mm,
                     jump_bound_deg=args.jump_deg, smooth_mm=args.smooth_mm)
    travel = args.travel_speed or args.speed
    t = timestamps(pb, args.speed, travel)
    cont = continuity(chk.q, t, pb.passes, arm.velocity, args.jump_deg)
    s = chk.summary(per_waypoint=False)
    bad = np.flatnonzero(~chk.reachable)
    if len(bad) and not args.allow_unreachable:
        _print_summary(s, placement, arm, out=sys.stderr)
        raise UnreachableError(f"{len(bad)} of {len(pb)} resampled waypoints are unreachable (first: #{bad[0]} "
                               f"{chk.reasons[bad[0]]}); nothing written; use --allow-unreachable to export "
                               "them marked, or `jaxplan robot place`")
    if len(cont.jumps) and not args.allow_jumps:
        raise UnreachableError(f"joint trajectory jumps by {cont.steps_deg[cont.jumps[0]]:.1f} deg at waypoint "
                               f"#{cont.jumps[0]} (bound {args.jump_deg:g} deg: a configuration flip); nothing "
                               "written; use --allow-jumps to export anyway")
    R = chk.ik.result.tcp[:, :3, :3]
    meta = {"speed_mm_s": args.speed, "travel_speed_mm_s": travel, "spacing_mm": args.spacing,
            "print_time_s": round(float(t[-1]), 4), "arm": arm.name, "joint_names": arm.joint_names,
            "tcp_mm": tcp.tolist(), "placement": _placement_meta(placement)}
    reasons = chk.reasons
    spacing = np.linalg.norm(np.diff(pb.points, axis=0), axis=1)[np.diff(pb.passes) == 0]
    with output_set(files) as tmp:
        if outs["poses_csv"]:
            ex.write_poses_csv(tmp[outs["poses_csv"]], t, pb.points, R, pb.passes, chk.reachable)
        if outs["poses_json"]:
            ex.write_poses_json(tmp[outs["poses_json"]], t, pb.points, R, pb.passes, chk.reachable, reasons, meta)
        if outs["joints_csv"]:
            ex.write_joints_csv(tmp[outs["joints_csv"]], t, chk.q, arm.joint_names, chk.reachable)
        if outs["gcode"]:
            hdr = [f"arm {arm.name}; placement: {placement.source}", f"speed {args.speed:g} mm/s, spacing "
                   f"{args.spacing:g} mm, print time {t[-1]:.1f} s, {len(pb)} waypoints, {len(bad)} unreachable"]
            ex.write_gcode(tmp[outs["gcode"]], pb.points, R, pb.passes, chk.reachable, args.speed, travel,
                           args.filament_diameter, args.flow, args.syringe_diameter, header=hdr, reasons=reasons)
        report = {**s, **meta, "continuity": cont.summary(),
                  "spacing_actual_mm": {"min": round(float(spacing.min()), 6) if len(spacing) else 0.0,
                                        "max": round(float(spacing.max()), 6) if len(spacing) else 0.0},
                  "files": {k: v for k, v in outs.items() if v}}
        if outs["json"]:
            write_json(tmp[outs["json"]], report)
        if outs["figure"]:
            arm_figure(tmp[outs["figure"]], arm, chk.q, t, pb.points, chk.reachable, cloud_points=_cloud(args, placement),
                       title=f"{arm.name}: {len(pb)} waypoints at {args.speed:g} mm/s, {t[-1]:.1f} s")
    _print_summary(s, placement, arm)
    print(f"print time {t[-1]:.1f} s at {args.speed:g} mm/s ({len(pb)} waypoints, spacing {args.spacing:g} mm); "
          f"max joint speed {100 * cont.velocity_ratio.max():.0f} % of its limit")
    if len(cont.too_fast):
        print(f"warning: {len(cont.too_fast)} segment(s) need a joint faster than its limit; lower --speed",
              file=sys.stderr)
    for k, v in outs.items():
        if v:
            print(f"wrote {v}")
    return 0 if chk.all_reachable else 3


def cmd_place(args) -> int:
    from jaxplan._atomic import output_set, write_json

    from .figures import arm_figure
    from .place import optimise_placement
    from .placement import placement_json

    if args.steps < 0:
        raise JaxplanError(f"--steps must be >= 0, got {args.steps}")
    _positive("--margin-deg", args.margin_deg, allow_zero=True)
    files = _check_outputs(args, {"--out": args.out, "--json": args.json, "--figure": args.figure})
    arm, tcp, path, placement, _ = _setup(args)
    res = optimise_placement(arm, tcp, path, placement, cone_deg=args.cone_deg, pos_tol_mm=args.tol_mm,
                             margin_deg=args.margin_deg, steps=args.steps, smooth_mm=args.smooth_mm,
                             jump_bound_deg=args.jump_deg)
    s = res.check.summary(per_waypoint=False)
    print(f"optimiser: {res.optimiser} on the placement (translation + rotation about the path centroid), "
          f"{res.steps} step(s), start: {placement.source}")
    _print_summary(s, res.placement, arm)
    with output_set(files) as tmp:
        write_json(tmp[args.out], placement_json(res.placement))
        if args.json:
            s.update({"placement": placement_json(res.placement), "initial_placement": placement_json(placement),
                      "optimiser": res.optimiser, "steps": res.steps, "succeeded": res.succeeded,
                      "history": res.history})
            write_json(tmp[args.json], s)
        if args.figure:
            pb = path.transformed(res.placement.matrix)
            arm_figure(tmp[args.figure], arm, res.check.q, np.arange(len(pb)), pb.points, res.check.reachable,
                       cloud_points=_cloud(args, res.placement), xlabel="waypoint", title=f"{arm.name}: placed")
    print(f"wrote {args.out}")
    return 0 if res.succeeded else 3
