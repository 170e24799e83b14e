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

from ..errors import JaxplanError, warn
from ..robot.api import RefusedError as UnreachableError  # exit 3: refused
from ..robot.config import RobotConfig
from ..toolpath import read_toolpath
from .args import add_config_args, check_millimetres, config_from_args, input_path, not_a_file, output_dir, output_file

#: The :class:`RobotConfig` fields each subcommand takes as options (flags, defaults and help from the fields).
COMMON_FIELDS = ("cone_deg", "pos_tol_mm", "jump_bound_deg", "smooth_mm", "normal_smooth_mm")
EXPORT_FIELDS = ("clear_cone_deg", "speed_mm_s", "travel_speed_mm_s", "spacing_mm", "standoff_mm", "corner_deg",
                 "travel_clearance_mm", "filament_diameter_mm", "flow", "syringe_diameter_mm", "purge_mm3",
                 "joint_accel_rad_s2", "lower_feed", "one_feed_per_stroke", "posture_speed_mm_s")
PLACE_FIELDS = ("place_steps", "margin_deg")


def robot_config(args) -> RobotConfig:
    """The :class:`RobotConfig` of the parsed options (fields without an option keep their default)."""
    return config_from_args(RobotConfig, args)


def _common(p: argparse.ArgumentParser) -> None:
    input_path(p.add_argument("path", nargs="+", metavar="PATH", help="tool path(s): a wound or mapping CSV as "
                              "written (x,y,z,nx,ny,nz[,layer][,pass][,stroke], mm, normals away from the tissue) "
                              "or its PLY; several paths (the wounds of one scan) share one placement and are "
                              "printed in the order given, with a travel move between them"))
    input_path(p.add_argument("--urdf", help="arm URDF (default: the shipped KUKA LBR iiwa 14 R820)"))
    not_a_file(p.add_argument("--ee-link", help="flange / end-effector link of the URDF (default: its unique deepest "
                              "leaf)"))
    input_path(p.add_argument("--tcp", help="TCP calibration file: 4x4 matrix, JSON {xyz, rpy} or 'x y z roll pitch "
                              "yaw' (mm, deg); default: needle tip 120 mm along the flange z axis"))
    input_path(p.add_argument("--placement", help="4x4 matrix file (rows or JSON {\"matrix\"}) mapping path "
                              "coordinates into the robot base frame, mm, or 'auto' (optimised first, as `jaxplan "
                              "robot place`, from the default); default: centroid at the working point, mean "
                              "normal up"))
    not_a_file(p.add_argument("--working-point", metavar="X,Y,Z", help="base-frame point (mm) the default placement "
                              "puts the path centroid at (default 600,0,200)"))
    add_config_args(p, RobotConfig, names=COMMON_FIELDS)
    input_path(p.add_argument("--cloud", help="optional point cloud (PLY/PCD/XYZ, or CSV with x,y,z first) in "
                              "path coordinates: the patient, checked against the tool and the arm's links at every "
                              "waypoint and travel move (export), drawn under the arm in the figure"))
    output_file(p.add_argument("--figure", help="write the arm figure (joint angles over time, arm in 3-D) to this "
                               "PNG/PDF/SVG"))


#: ``export --out-dir DIR``: the file each output gets there unless its own option names one.
OUT_DIR_FILES = {"poses_csv": "poses.csv", "poses_json": "poses.json", "joints_csv": "joints.csv",
                 "gcode": "path.gcode", "json": "report.json", "figure": "arm.png"}


def _out_dir_contents(args) -> tuple:
    """What ``export --out-dir`` writes into the folder (for the file checks of :mod:`jaxplan.cli.args`)."""
    return tuple(name for key, name in OUT_DIR_FILES.items() if not getattr(args, key, None))


def add_parser(subparsers) -> None:
    """Add ``robot`` with sub-commands ``check``, ``export``, ``place``."""
    robot = subparsers.add_parser("robot", help="7-axis arm: reachability, nozzle angle, trajectories, export",
                                  description="Kinematics of the bioprinting arm along a toolpath (mm, degrees).")
    sub = robot.add_subparsers(dest="robot_command", metavar="SUBCOMMAND")
    sub.required = True

    c = sub.add_parser("check", help="reachability and nozzle angle at every waypoint",
                       description="Inverse kinematics for every waypoint; exit 0 if all are reachable, 3 if not.")
    _common(c)
    output_file(c.add_argument("--json", help="write the report (reachable_fraction, unreachable, ...) to this JSON "
                               "file"))
    c.add_argument("--worst", type=int, default=5, help="how many worst waypoints to list (default 5)")
    c.set_defaults(func=cmd_check)

    e = sub.add_parser("export", help="uniform-speed trajectory: poses CSV/JSON, joints CSV, G-code",
                       description="Resample to uniform spacing, solve the joints, write robot-ready files. "
                       "Refuses (exit 3) when a waypoint is unreachable unless --allow-unreachable.")
    _common(e)
    output_dir(e.add_argument("--out-dir", help="write poses.csv, poses.json, joints.csv, path.gcode, report.json, "
                              "arm.png here"), _out_dir_contents)
    output_file(e.add_argument("--poses-csv", help="Cartesian poses CSV t,x,y,z,qw,qx,qy,qz,pass,reachable"))
    output_file(e.add_argument("--poses-json", help="Cartesian poses JSON"))
    output_file(e.add_argument("--joints-csv", help="joint trajectory CSV t,q1..q7,reachable (radians)"))
    output_file(e.add_argument("--gcode", help="6-axis G-code (G1 X Y Z A B C F E)"))
    output_file(e.add_argument("--json", help="export report JSON (check summary, print time, continuity)"))
    add_config_args(e, RobotConfig, names=EXPORT_FIELDS)
    e.add_argument("--allow-unreachable", action="store_true",
                   help="export anyway: unreachable waypoints are marked (reachable=0) and skipped in the G-code")
    e.add_argument("--allow-jumps", action="store_true", help="export even if the joints jump (configuration flip)")
    input_path(e.add_argument("--tool", help="tool model for the clearance check against --cloud: JSON {\"parts\": "
                              "[[name, from_mm, to_mm, r_from_mm, r_to_mm], ...]} (cones on the nozzle axis, mm "
                              "behind the tip); default: 22G needle, Luer hub, 10 mL syringe barrel, holder"))
    e.add_argument("--allow-collisions", action="store_true",
                   help="export even if the tool or an arm link comes closer than 0 mm to the --cloud scan or the "
                   "deposited beads (a path with a bead_height column)")
    e.add_argument("--no-clear-tilt", action="store_true",
                   help="do not tilt the nozzle inside the cone where the tool would hit the --cloud scan "
                   "(default: tilt it there, ramped in and out along the stroke; a waypoint it cannot clear is "
                   "still refused)")
    e.set_defaults(func=cmd_export)

    pl = sub.add_parser("place", help="optimise the scan placement until every waypoint is reachable",
                        description="Gradient-based placement (torch.optim.Adam on the differentiable "
                        "reachability / joint-limit margin). Exit 0 when every waypoint ends reachable, 3 if not.")
    _common(pl)
    output_file(pl.add_argument("--out", required=True, help="write the optimised placement here (JSON {\"matrix\": "
                                "...}, mm)"))
    output_file(pl.add_argument("--json", help="write the final check report (plus optimiser history) here"))
    add_config_args(pl, RobotConfig, names=PLACE_FIELDS)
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
    from .._atomic import check_destination, check_distinct

    if out_dir is not None:
        check_destination(out_dir, "dir", flag="--out-dir")
    for flag, path in outs.items():
        if path is not None:
            check_destination(path, "file", FIGURE_SUFFIXES if flag == "--figure" else None, flag,
                              create_parents=True)
    paths = {("PATH" if k == 0 else f"PATH {k + 1}"): p for k, p in enumerate(args.path)}
    check_distinct(outs, {**paths, "--urdf": args.urdf, "--tcp": args.tcp,
                          "--placement": None if args.placement == "auto" else args.placement,
                          "--cloud": args.cloud, "--tool": getattr(args, "tool", None)})
    return [p for p in outs.values() if p is not None]


def _setup(args):
    """Validate the common options; returns ``(config, Setup)`` (arm, TCP, placement, path)."""
    from ..robot.api import setup
    from ..robot.arm import load_arm

    cfg = robot_config(args)
    _positive("--cone-deg", cfg.cone_deg, allow_zero=True)
    if cfg.cone_deg >= 90:
        raise JaxplanError(f"--cone-deg must be below 90 degrees, got {cfg.cone_deg}")
    _positive("--tol-mm", cfg.pos_tol_mm)
    _positive("--jump-deg", cfg.jump_bound_deg)
    _positive("--smooth-mm", cfg.smooth_mm, allow_zero=True)
    _positive("--normal-smooth-mm", cfg.normal_smooth_mm, allow_zero=True)
    wp = None
    if args.working_point and not args.placement:
        try:
            wp = [float(v) for v in args.working_point.split(",")]
        except ValueError:
            wp = []
        if len(wp) != 3 or not all(math.isfinite(v) for v in wp):
            raise JaxplanError(f"--working-point must be X,Y,Z in mm, got {args.working_point!r}")
    from ..robot.place import concat_paths

    paths = []
    for f in args.path:
        paths.append(read_toolpath(f))
        check_millimetres(paths[-1].points, f"path {f}")
    path = paths[0] if len(paths) == 1 else concat_paths(paths)
    arm = load_arm(args.urdf, args.ee_link)
    auto = args.placement == "auto"
    su = setup(path, arm, args.tcp, None if auto else args.placement, wp)
    args._cloud_points = _read_cloud(args.cloud)  # every input is read before any computation
    if auto:
        import time

        t0 = time.perf_counter()
        su = _auto_placement(cfg, su)
        args._place_time_s = round(time.perf_counter() - t0, 3)
    return cfg, su


def _auto_placement(cfg, su):
    """``--placement auto``: :func:`~jaxplan.robot.place.place_paths` from the default placement; refused
    (exit 3) when it finds none, naming the constraint that binds."""
    from ..robot.api import Setup
    from ..robot.place import place_paths

    res = place_paths(su.arm, su.tcp_mm, [su.path], su.placement, cone_deg=cfg.cone_deg, pos_tol_mm=cfg.pos_tol_mm,
                      margin_deg=cfg.margin_deg, steps=cfg.place_steps, smooth_mm=cfg.smooth_mm,
                      jump_bound_deg=cfg.jump_bound_deg, normal_smooth_mm=cfg.normal_smooth_mm,
                      spacing_mm=cfg.spacing_mm, corner_deg=cfg.corner_deg)
    print(f"placement auto: {'found' if res.succeeded else 'none found'} after {res.steps} Adam step(s) on "
          f"{res.n_optimised} of {len(su.path)} waypoints", file=sys.stderr)
    if not res.succeeded and not res.check.all_reachable:
        raise UnreachableError(f"--placement auto found no placement that reaches every waypoint: {res.binding}; "
                               "nothing written")
    return Setup(su.arm, su.tcp_mm, res.placement, su.path)


def _read_cloud(spec):
    """The ``--cloud`` points (path coordinates, mm), or None; refused with one line when unreadable."""
    if not spec:
        return None
    p = Path(spec)
    if not p.is_file():
        raise JaxplanError(f"cloud file {p} does not exist" if not p.exists() else f"--cloud {p} is not a file")
    if p.suffix.lower() == ".csv":
        from ..errors import read_user_text

        rows = []
        lines = read_user_text(p, "cloud file", "is not a text CSV file").splitlines()
        for k, ln in enumerate(lines[1:], start=2):  # the first line is the header
            if not ln.strip() or ln.lstrip().startswith("#"):
                continue
            fields = ln.split(",")
            try:
                xyz = [float(v) for v in fields[:3]]
            except ValueError:
                xyz = []
            if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
                raise JaxplanError(f"cloud CSV {p}:{k}: x,y,z (the first three columns) must be finite numbers, "
                                   f"got {ln.strip()[:60]!r}")
            rows.append(xyz)
        if not rows:
            raise JaxplanError(f"cloud CSV {p} holds no points")
        return np.asarray(rows, np.float64)
    from ..io import load_cloud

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
    from ..robot.placement import placement_json

    return placement_json(placement)


# --------------------------------------------------------------------------- commands

def cmd_check(args) -> int:
    from .._atomic import output_set, write_json
    from ..robot.check import check_path
    from ..robot.figures import arm_figure
    from ..robot.placement import place_path

    if args.worst < 0:
        raise JaxplanError(f"--worst must be >= 0, got {args.worst}")
    files = _check_outputs(args, {"--json": args.json, "--figure": args.figure})
    cfg, su = _setup(args)
    arm, tcp, placement = su.arm, su.tcp_mm, su.placement
    pb = place_path(su.path, placement)
    chk = check_path(arm, tcp, pb, cone_deg=cfg.cone_deg, pos_tol_mm=cfg.pos_tol_mm,
                     jump_bound_deg=cfg.jump_bound_deg, smooth_mm=cfg.smooth_mm,
                     normal_smooth_mm=cfg.normal_smooth_mm)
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


def _check_export_numbers(cfg) -> None:
    """One clear error for a non-positive (or negative, where 0 is allowed) number of ``robot export``."""
    _positive("--speed", cfg.speed_mm_s)
    if cfg.travel_speed_mm_s is not None:
        _positive("--travel-speed", cfg.travel_speed_mm_s)
    _positive("--spacing", cfg.spacing_mm)
    _positive("--corner-deg", cfg.corner_deg)
    _positive("--clearance", cfg.travel_clearance_mm, allow_zero=True)
    _positive("--purge", cfg.purge_mm3, allow_zero=True)
    _positive("--filament-diameter", cfg.filament_diameter_mm)
    _positive("--flow", cfg.flow)
    _positive("--joint-accel", cfg.joint_accel_rad_s2)
    if cfg.standoff_mm is not None:
        _positive("--standoff", cfg.standoff_mm, allow_zero=True)
    if cfg.syringe_diameter_mm is not None:
        _positive("--syringe-diameter", cfg.syringe_diameter_mm)


def cmd_export(args) -> int:
    import time

    from .._atomic import output_set, write_json
    from ..robot.api import CLI_OVERRIDES, export_toolpath, refusal
    from ..robot.figures import arm_figure

    _check_export_numbers(robot_config(args))
    outs = {"poses_csv": args.poses_csv, "poses_json": args.poses_json, "joints_csv": args.joints_csv,
            "gcode": args.gcode, "json": args.json, "figure": args.figure}
    if args.out_dir:
        d = Path(args.out_dir)
        outs = {k: v or str(d / OUT_DIR_FILES[k]) for k, v in outs.items()}
    if not any(outs.values()):
        raise JaxplanError("nothing to write: give --out-dir or at least one of --poses-csv, --poses-json, "
                           "--joints-csv, --gcode")
    flags = {"poses_csv": "--poses-csv", "poses_json": "--poses-json", "joints_csv": "--joints-csv",
             "gcode": "--gcode", "json": "--json", "figure": "--figure"}
    files = _check_outputs(args, {flags[k]: v for k, v in outs.items()}, out_dir=args.out_dir)
    cfg, su = _setup(args)
    if args.tool:
        from ..robot.collision import load_tool

        args._tool = load_tool(args.tool)
    ex = export_toolpath(su.path, cfg, su.arm, su.tcp_mm, su.placement, allow_unreachable=True, allow_jumps=True,
                         cloud_points=getattr(args, "_cloud_points", None), tool=getattr(args, "_tool", None),
                         clear_tilt=not args.no_clear_tilt, allow_collisions=True)
    arm, pb, chk, t, cont, placement = su.arm, ex.path, ex.check, ex.t, ex.continuity, su.placement
    s = chk.summary(per_waypoint=False)
    bad = np.flatnonzero(~chk.reachable)
    why = refusal(ex, args.allow_unreachable, args.allow_jumps, CLI_OVERRIDES, args.allow_collisions)
    if why:
        if len(bad) and not args.allow_unreachable:
            _print_summary(s, placement, arm, out=sys.stderr)
        raise UnreachableError(why)
    hdr = [f"arm {arm.name}; placement: {placement.source}", f"speed {cfg.speed_mm_s:g} mm/s, spacing "
           f"{cfg.spacing_mm:g} mm, print time {t[-1]:.1f} s, {len(pb)} waypoints, {pb.n_strokes} stroke(s), "
           f"{len(bad)} unreachable"]
    spacing = pb.segment_lengths()[pb.printed]
    clear = ex.clearance
    report = {**s, **ex.meta, "continuity": cont.summary(), **(clear or {}),
              "spacing_actual_mm": {"min": round(float(spacing.min()), 6) if len(spacing) else 0.0,
                                    "max": round(float(spacing.max()), 6) if len(spacing) else 0.0},
              "files": {k: v for k, v in outs.items() if v}}
    if getattr(args, "_place_time_s", None) is not None:
        report["place_time_s"] = args._place_time_s  # --placement auto
        report["check_time_s"] = {"place": args._place_time_s, **report["check_time_s"]}
    t_write = time.perf_counter()
    with output_set(files) as tmp:
        def dest(key):
            return tmp[outs[key]] if outs[key] else None

        ex.write(dest("poses_csv"), dest("poses_json"), dest("joints_csv"), dest("gcode"), header=hdr)
        if outs["figure"]:
            arm_figure(dest("figure"), arm, chk.q, t, pb.points, chk.reachable, cloud_points=_cloud(args, placement),
                       title=f"{arm.name}: {len(pb)} waypoints at {cfg.speed_mm_s:g} mm/s, {t[-1]:.1f} s")
        if outs["json"]:  # the last: its check_time_s holds the writing of the others
            report["check_time_s"]["write"] = round(time.perf_counter() - t_write, 3)
            write_json(dest("json"), report)
    _print_summary(s, placement, arm)
    print(f"print time {t[-1]:.1f} s at {cfg.speed_mm_s:g} mm/s ({len(pb)} waypoints in {pb.n_strokes} stroke(s), "
          f"spacing {cfg.spacing_mm:g} mm); max joint speed {100 * cont.velocity_ratio.max():.0f} % of its limit")
    tm = ex.timing
    slow = (f"slows below {cfg.speed_mm_s:g} mm/s at {len(tm.too_fast)} waypoint(s)" if len(tm.too_fast)
            else f"{cfg.speed_mm_s:g} mm/s everywhere but the ramps")
    feas = f"{tm.feasible_speed_mm_s:.3g} mm/s" if np.isfinite(tm.feasible_speed_mm_s) else "unbounded"
    print(f"time-optimal (toppra, joint speed and acceleration limits): print time {tm.print_time_s:.1f} s, {slow}; "
          f"feasible constant speed {feas}" + (f" (binding: {tm.binding})" if tm.binding else ""))
    if len(cont.too_fast):
        warn(f"{len(cont.too_fast)} segment(s) need a joint faster than its limit; lower --speed")
    for _k, v in outs.items():
        if v:
            print(f"wrote {v}")
    return 0 if chk.all_reachable else 3


def cmd_place(args) -> int:
    from .._atomic import output_set, write_json
    from ..robot.figures import arm_figure
    from ..robot.place import place_paths
    from ..robot.placement import placement_json

    cfg = robot_config(args)
    if cfg.place_steps < 0:
        raise JaxplanError(f"--steps must be >= 0, got {cfg.place_steps}")
    _positive("--margin-deg", cfg.margin_deg, allow_zero=True)
    files = _check_outputs(args, {"--out": args.out, "--json": args.json, "--figure": args.figure})
    cfg, su = _setup(args)
    arm, tcp, path, placement = su.arm, su.tcp_mm, su.path, su.placement
    res = place_paths(arm, tcp, [path], placement, cone_deg=cfg.cone_deg, pos_tol_mm=cfg.pos_tol_mm,
                      margin_deg=cfg.margin_deg, steps=cfg.place_steps, smooth_mm=cfg.smooth_mm,
                      jump_bound_deg=cfg.jump_bound_deg, normal_smooth_mm=cfg.normal_smooth_mm)
    s = res.check.summary(per_waypoint=False)
    print(f"optimiser: {res.optimiser} on the placement (translation + rotation about the path centroid), "
          f"{res.steps} step(s) on {res.n_optimised} of {len(path)} waypoints, then every waypoint checked; "
          f"start: {placement.source}")
    _print_summary(s, res.placement, arm)
    if res.binding:
        print(f"binding constraint: {res.binding}", file=sys.stderr)
    with output_set(files) as tmp:
        write_json(tmp[args.out], placement_json(res.placement))
        if args.json:
            s.update({"placement": placement_json(res.placement), "initial_placement": placement_json(placement),
                      "optimiser": res.optimiser, "steps": res.steps, "succeeded": res.succeeded,
                      "n_optimised_waypoints": res.n_optimised, "binding_constraint": res.binding,
                      "history": res.history})
            write_json(tmp[args.json], s)
        if args.figure:
            pb = path.transformed(res.placement.matrix)
            arm_figure(tmp[args.figure], arm, res.check.q, np.arange(len(pb)), pb.points, res.check.reachable,
                       cloud_points=_cloud(args, res.placement), xlabel="waypoint", title=f"{arm.name}: placed")
    print(f"wrote {args.out}")
    return 0 if res.succeeded else 3
