"""The robot's Python API on one :class:`~jaxplan.toolpath.ToolPath`: check and export without files.

    from jaxplan.robot import check_toolpath, export_toolpath
    plan = jaxplan.plan_wound(cloud, width=0.5)[0]
    ex = export_toolpath(plan)              # a ToolPath, a WoundPlan, a planner.Path or a CSV/PLY name
    ex.gcode()                              # the program text; ex.write(gcode="p.gcode", ...)

``jaxplan robot check | export`` are these functions plus file output. Settings come from a
:class:`~jaxplan.robot.config.RobotConfig` (mm, mm/s, degrees).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jaxplan.errors import JaxplanError
from jaxplan.toolpath import ToolPath, as_toolpath

from .config import DEFAULT, RobotConfig
from .threads import one_thread


class RefusedError(JaxplanError):
    """The trajectory has unreachable waypoints, joint jumps inside a stroke or joints faster than their
    limits, and the caller did not allow it (``jaxplan robot export`` exits 3)."""

    exit_code = 3


@dataclass(frozen=True)
class Setup:
    """The arm, its TCP (4x4, mm), the placement and the tool path in scanner coordinates."""

    arm: object
    tcp_mm: np.ndarray
    placement: object
    path: ToolPath


def setup(path, arm=None, tcp=None, placement=None, working_point_mm=None) -> Setup:
    """Resolve the inputs: ``path`` (see :func:`~jaxplan.toolpath.as_toolpath`), ``arm`` (an
    :class:`~jaxplan.robot.arm.Arm`, a URDF file name or None: the shipped iiwa 14), ``tcp`` (4x4 mm,
    a TCP file name or None: the default needle), ``placement`` (a Placement, a 4x4 matrix (mm), a
    file name or None: the default placement at ``working_point_mm``)."""
    from .arm import Arm, load_arm
    from .frames import check_rigid
    from .placement import Placement, default_placement, load_placement
    from .tcp import default_tcp, load_tcp

    tp = as_toolpath(path)
    arm = arm if isinstance(arm, Arm) else load_arm(arm)
    tcp_mm = load_tcp(tcp) if isinstance(tcp, (str, bytes)) or hasattr(tcp, "__fspath__") else (
        default_tcp() if tcp is None else np.asarray(tcp, dtype=np.float64))
    if placement is None:
        kw = {} if working_point_mm is None else {"working_point_mm": working_point_mm}
        placement = default_placement(tp, **kw)
    elif isinstance(placement, (str, bytes)) or hasattr(placement, "__fspath__"):
        placement = load_placement(placement)
    elif not isinstance(placement, Placement):
        placement = Placement(check_rigid(np.asarray(placement, np.float64), "placement matrix"), "given matrix")
    return Setup(arm, tcp_mm, placement, tp)


def check_toolpath(path, config: RobotConfig = DEFAULT, arm=None, tcp=None, placement=None):
    """Reachability and nozzle angle at every waypoint of ``path`` placed in the robot base frame.

    Returns the :class:`~jaxplan.robot.check.CheckResult` (its ``path`` is in the base frame).
    """
    from .check import check_path
    from .placement import place_path

    s = setup(path, arm, tcp, placement)
    return check_path(s.arm, s.tcp_mm, place_path(s.path, s.placement), cone_deg=config.cone_deg,
                      pos_tol_mm=config.pos_tol_mm, jump_bound_deg=config.jump_bound_deg,
                      smooth_mm=config.smooth_mm,
                     normal_smooth_mm=config.normal_smooth_mm)


@dataclass(frozen=True, eq=False)
class Export:
    """A uniform-speed trajectory ready for the robot.

    Attributes:
      setup: arm, TCP, placement, the input path (scanner frame).
      path: the resampled tool path in the robot base frame (mm).
      check: the per-waypoint :class:`~jaxplan.robot.check.CheckResult` on ``path``.
      t: ``(M,)`` time stamps, s (the TCP at the requested constant speed, as the G-code's feed rate).
      continuity: joint jumps inside strokes and joint speeds at those time stamps.
      config: the settings used.
      timing: the time-optimal parametrisation of the joint path (:class:`~jaxplan.robot.timing.Timing`:
        joint speed and acceleration limits met, the TCP at most at the requested speed; its print time,
        the feasible constant speed and the binding limit).
      travel: the travel moves, approach and retract sampled and IK-checked
        (:class:`~jaxplan.robot.travel.Travel`).
      clearance: the collision check (:func:`~jaxplan.robot.collision.export_clearance`) when there is an
        obstacle (a scan, or the beads of a path with a ``bead_height`` column), else None.
      surface: the print surface under ``path`` (base frame, mm; ``path`` is the tip, ``standoff_mm`` off it).
      feed_mm_s: ``(M,)`` the G-code's printing speed into each waypoint (mm/s,
        :func:`~jaxplan.robot.timing.gcode_feeds`).
      travel_feed_mm_s: ``(M,)`` the speed (mm/s) of the travel block into each stroke start
        (:func:`~jaxplan.robot.timing.travel_feeds`: the travel speed, lowered where the joints need longer).
      posture_feeds: ``{i: (feeds per G0 line mm/s, length mm, time s)}`` of the travel blocks with a lifted
        posture change (:func:`~jaxplan.robot.timing.posture_feeds`: timed at the joints' limits).
    """

    setup: Setup
    path: ToolPath
    check: object
    t: np.ndarray
    continuity: object
    config: RobotConfig
    meta: dict = field(default_factory=dict)
    timing: object = None
    travel: object = None
    clearance: dict | None = None
    surface: ToolPath | None = None
    feed_mm_s: np.ndarray | None = None
    travel_feed_mm_s: np.ndarray | None = None
    posture_feeds: dict | None = None

    @property
    def rotations(self) -> np.ndarray:
        """``(M, 3, 3)`` TCP orientations the IK reached (base frame)."""
        return self.check.ik.result.tcp[:, :3, :3]

    def gcode(self, header: list | None = None) -> str:
        """The 6-axis G-code program (:mod:`jaxplan.robot.export`)."""
        from .export import gcode_text

        c = self.config
        return gcode_text(self.path, self.rotations, self.check.reachable, c.speed_mm_s, c.travel_speed,
                          c.filament_diameter_mm, c.flow, c.syringe_diameter_mm, c.travel_clearance_mm,
                          header=header, reasons=self.check.reasons, purge_mm3=c.purge_mm3, feed_mm_s=self.feed_mm_s,
                          deposit_lengths=None if self.surface is None else self.surface.segment_lengths(),
                          travel_lift_mm=None if self.travel is None else self.travel.lifts(),
                          travel_feed_mm_s=self.travel_feed_mm_s,
                          travel_blocks=None if self.travel is None else self.travel.blocks,
                          travel_line_feeds=None if self.posture_feeds is None
                          else {i: v[0] for i, v in self.posture_feeds.items()},
                          travel_via_mm=None if self.travel is None else self.travel.vias())

    def write(self, poses_csv=None, poses_json=None, joints_csv=None, gcode=None, header=None) -> None:
        """Write the named files (atomically; see :mod:`jaxplan.robot.export`)."""
        from . import export as ex

        R, ok, reasons = self.rotations, self.check.reachable, self.check.reasons
        if poses_csv:
            ex.write_poses_csv(poses_csv, self.t, self.path, R, ok)
        if poses_json:
            ex.write_poses_json(poses_json, self.t, self.path, R, ok, reasons, self.meta)
        if joints_csv:
            ex.write_joints_csv(joints_csv, self.t, self.check.q, self.setup.arm.joint_names, ok)
        if gcode:
            from jaxplan._atomic import write_text

            write_text(gcode, self.gcode(header))


#: How :func:`refusal` names the overrides: the Python keywords (API) or the command's flags (CLI).
API_OVERRIDES = {"unreachable": "allow_unreachable=True", "jumps": "allow_jumps=True",
                 "collisions": "allow_collisions=True"}
CLI_OVERRIDES = {"unreachable": "--allow-unreachable", "jumps": "--allow-jumps", "collisions": "--allow-collisions"}


def refusal(ex: Export, allow_unreachable: bool = False, allow_jumps: bool = False,
            overrides: dict = API_OVERRIDES, allow_collisions: bool = False) -> str | None:
    """Why ``ex`` must not be written (one line), or None: the same rule for the API and the command.

    Refused: an unreachable waypoint (unless ``allow_unreachable``), a joint jump above
    ``config.jump_bound_deg`` inside a stroke or a move that needs a joint faster than its URDF speed
    limit (unless ``allow_jumps``; the message gives the TCP speed at which every joint keeps its limit);
    a travel move (lift, across, descend, approach, retract) with a pose the IK does not reach (unless
    ``allow_unreachable``) or a joint jump (unless ``allow_jumps``); a pose where the tool or a link comes
    closer than 0 mm to the scan or the deposited beads (unless ``allow_collisions``).
    """
    chk, cont, cfg = ex.check, ex.continuity, ex.config
    bad = np.flatnonzero(~chk.reachable)
    if len(bad) and not allow_unreachable:
        hint = ("or `jaxplan robot place` / `--placement auto`" if overrides is CLI_OVERRIDES
                else "or optimise the placement (jaxplan.robot.place)")
        return (f"{len(bad)} of {len(ex.path)} resampled waypoints are unreachable (first: #{bad[0]} "
                f"{chk.reasons[bad[0]]}); nothing written; use {overrides['unreachable']} to export them "
                f"marked, {hint}")
    if len(cont.jumps) and not allow_jumps:
        return (f"joint trajectory jumps by {cont.steps_deg[cont.jumps[0]]:.1f} deg at waypoint "
                f"#{cont.jumps[0]} ({len(cont.jumps)} jump(s) above the bound of {cfg.jump_bound_deg:g} deg "
                f"inside strokes: a configuration flip); nothing written; use {overrides['jumps']} to "
                "export anyway")
    if len(cont.too_fast) and not allow_jumps:
        return _too_fast(ex, overrides)
    tr = ex.travel
    if tr is not None and len(tr.moves):
        bad_m = [m for m in tr.moves if not m["reached"]]
        if bad_m and not allow_unreachable:
            m = bad_m[0]
            return (f"{len(bad_m)} travel move(s) have a lifted pose the arm cannot reach (first: {m['kind']} from "
                    f"waypoint {m['from']} to {m['to']}); nothing written; use {overrides['unreachable']} to export "
                    "anyway")
        jb = [m for m in tr.moves if m["max_step_deg"] > cfg.jump_bound_deg]
        if jb and not allow_jumps:
            m = jb[0]
            return (f"the joints jump by {m['max_step_deg']:.1f} deg on {len(jb)} travel move(s) (first: {m['kind']} "
                    f"from waypoint {m['from']} to {m['to']}); nothing written; use {overrides['jumps']} to export "
                    "anyway")
    cl = ex.clearance
    if cl is not None and cl["collisions"] and not allow_collisions:
        cols = cl["collisions"]
        c0 = cols[0]
        tool_names = {t[0] for t in (ex.meta.get("tool") or [])}
        who = "tool" if c0["link"] in tool_names else "arm"
        n_tool = sum(c["link"] in tool_names and not c["lifted"] for c in cols)
        n_arm = sum(c["link"] not in tool_names and not c["lifted"] for c in cols)
        n_tr = sum(bool(c["lifted"]) for c in cols)
        obs = "scan" if c0["obstacle"] == "scan" else "deposited beads"
        where = f"{c0['move']} from waypoint #{c0['index']}" if c0["lifted"] else f"waypoint #{c0['index']}"
        return (f"the {who} hits the {obs} at {len(cols)} pose(s) (first: {where}, {c0['link']}, clearance "
                f"{c0['clearance_mm']:.2f} mm; {n_tool} of the tool, {n_arm} of the arm's links at waypoints, {n_tr} "
                f"travel move(s)); nothing written; use {overrides['collisions']} to export anyway")
    return None


@one_thread()
def export_toolpath(path, config: RobotConfig = DEFAULT, arm=None, tcp=None, placement=None,
                    working_point_mm=None, allow_unreachable: bool = False,
                    allow_jumps: bool = False, cloud_points=None, tool=None, clear_tilt: bool = True,
                    clearance_margin_mm: float = 0.0, allow_collisions: bool = False) -> Export:
    """Resample ``path`` to ``config.spacing_mm`` (corners kept), place it, solve the joints, time it.

    Refuses, as ``jaxplan robot export`` does, with a one-line :class:`RefusedError` (a
    :class:`~jaxplan.errors.JaxplanError`) when a waypoint is unreachable (unless
    ``allow_unreachable``), or the joints jump inside a stroke or exceed a speed limit (unless
    ``allow_jumps``): :func:`refusal`. With both allowed the caller looks at ``check.reachable``,
    ``continuity.jumps`` and ``continuity.too_fast``.

    The nozzle tip stands ``config.standoff_mm`` off the print surface along the normal
    (:func:`~jaxplan.robot.collision.standoff_mm`: a multi-layer path's layer height by default, the tip at
    the top of the bead it lays); ``Export.path`` is the tip's path, ``Export.surface`` the print surface.

    With ``cloud_points`` (the scan, ``(P, 3)`` mm in the path's coordinates) and ``clear_tilt``, the
    nozzle is first tilted inside the cone where the tool (``tool`` parts, default
    :data:`~jaxplan.robot.collision.DEFAULT_TOOL`) would come closer than ``clearance_margin_mm`` to
    the scan (:func:`~jaxplan.robot.tilt.clearing_tilt`); ``meta["clear_tilt"]`` says how many
    waypoints were tilted and which stayed uncleared. Paths that clear keep their planned directions.
    Where the joints jump inside a stroke, the segments there and
    :data:`~jaxplan.robot.rounds.REFINE_SPAN` on each side are halved
    (:func:`~jaxplan.robot.rounds.refine_segments`, up to :data:`~jaxplan.robot.rounds.REFINE_ROUNDS` times, the
    round with the fewest jumps kept; ``meta["refined_segments"]``) and the refined path solved from the earlier
    solution, along the nozzle axes it reached (the strokes that kept the bound keep their joints, not solved
    again): a fast but continuous motion (the wrist passing near its singularity) then keeps the bound, a flip
    does not. Where a carried axis collides on the refined path, that round re-tilts it, and where the IK did
    not hold a tilted waypoint's direction and the reached tool collides, its stroke is solved again re-tilted
    (:mod:`jaxplan.robot.rounds`; ``meta["clear_tilt"]["retilt"]``, ``["n_retilted"]``).

    A path with a ``bead_height`` column (``jaxplan fill``) deposits beads
    (:class:`~jaxplan.robot.collision.Beads`, on the print surface): they are obstacles for the tilt and
    the check too, with or without a scan.

    Then every travel move is sampled and IK-checked (:mod:`jaxplan.robot.travel`), and with an obstacle
    the tool and the arm's links are checked at every waypoint and travel sample
    (:func:`~jaxplan.robot.collision.export_clearance`: ``clearance``, ``meta["min_clearance_mm"]``); a
    collision left after the tilt is refused unless ``allow_collisions``. The program's feeds and times:
    :func:`~jaxplan.robot.timing.program_timing` (``meta["gcode_feed"]``, ``meta["posture_change_feed"]``).
    """
    from .collision import DEFAULT_TOOL
    from .placement import place_path
    from .rounds import refined_rounds
    from .stages import Laps, stage_times
    from .timing import posture_summary, program_timing
    from .trajectory import resample_uniform

    lap = Laps()
    s = setup(path, arm, tcp, placement, working_point_mm)
    tool = tool or DEFAULT_TOOL
    M = s.placement.matrix
    cloud = None if cloud_points is None else np.asarray(cloud_points, np.float64) @ M[:3, :3].T + M[:3, 3]
    base = place_path(resample_uniform(s.path, config.spacing_mm, config.corner_deg), s.placement)
    n0 = len(base)
    t_resample = lap()
    (surf, pb, pn, beads, off, chk, D, _, _), tilt, t_rounds, t_tilt = refined_rounds(
        s, config, tool, base, cloud, clearance_margin_mm, clear_tilt)
    lap()
    trav, clear, t_travel, t_coll = _travel_and_clearance(s.arm, s.tcp_mm, chk, config, cloud, tool, beads)
    lap()
    t, cont, tm, feed, tfeed, pfeed = program_timing(s.arm, pb, chk, config, trav)
    t_timing = lap()
    meta = {**_export_meta(s, config, pb, t, tm, feed, off, tfeed), "posture_change_feed": posture_summary(pfeed, config)}
    meta["refined_segments"] = len(surf) - n0
    if tilt is not None:
        meta["clear_tilt"] = tilt
    meta["travel"] = trav.summary(config.jump_bound_deg)
    if clear is not None:
        meta["tool"] = [list(p) for p in tool]
        meta["min_clearance_mm"] = clear["min_clearance_mm"]
    meta["check_time_s"] = stage_times(t_resample, t_tilt, t_rounds, t_travel, t_coll, t_timing, lap.total())
    ex = Export(s, chk.path, chk, t, cont, config, meta, tm, trav, clear, surf, feed, tfeed, pfeed)
    _check_finite(ex)
    why = refusal(ex, allow_unreachable, allow_jumps, allow_collisions=allow_collisions)
    if why:
        raise RefusedError(why)
    return ex


def _too_fast(ex: Export, overrides: dict) -> str:
    """The refusal of a written program whose joints exceed a speed limit at its own feeds (the G-code's
    printing feed per stroke, the travel speed): which moves, and the speed at which they keep it."""
    cont, cfg, pr = ex.continuity, ex.config, ex.path.printed
    i = int(cont.too_fast[np.argmax(cont.velocity_ratio[cont.too_fast])])
    r_print = float(cont.velocity_ratio[pr].max(initial=0.0))
    r_travel = float(cont.velocity_ratio[~pr][1:].max(initial=0.0))  # waypoint 0 has no move into it
    feed = ex.feed_mm_s if ex.feed_mm_s is not None else np.full(len(ex.path), cfg.speed_mm_s)
    fix = []
    if r_print > 1.0:
        fix.append(f"a printing speed of {float(np.min(feed[pr] / cont.velocity_ratio[pr].clip(1e-300))):.3g} mm/s "
                   "or less")
    if r_travel > 1.0:
        fix.append(f"a travel speed of {cfg.travel_speed / r_travel:.3g} mm/s or less")
    tm = ex.timing
    both = ("" if tm is None or not np.isfinite(tm.feasible_speed_mm_s) else
            f"; toppra's feasible constant printing speed (speed and acceleration limits) "
            f"{tm.feasible_speed_mm_s:.3g} mm/s (binding: {tm.binding})")
    where = "printing" if pr[i] else "travel"
    return (f"{len(cont.too_fast)} move(s) of the program as written (each stroke at its G-code feed) need a joint "
            f"faster than its speed limit (up to {cont.velocity_ratio[i]:.2f}x at waypoint #{i}, a {where} move); "
            f"nothing written; the joints keep their limits at {' and '.join(fix)}{both}; use {overrides['jumps']} "
            "to export anyway")


def _check_finite(ex: Export) -> None:
    """No NaN or infinity reaches an output: the time stamps, the feeds, the joints, the poses and the
    time-optimal times are finite (else a one-line :class:`~jaxplan.errors.JaxplanError`, nothing written)."""
    arrays = {"time stamps": ex.t, "G-code feed": ex.feed_mm_s, "travel feed": ex.travel_feed_mm_s,
              "joint angles": ex.check.q,
              "waypoints": ex.path.points, "TCP orientations": ex.rotations,
              "time-optimal times": None if ex.timing is None else ex.timing.t}
    for name, a in arrays.items():
        if a is not None and not np.all(np.isfinite(a)):
            raise JaxplanError(f"the export's {name} are not all finite (a numerical failure); nothing written")


def _export_meta(s: Setup, config, pb, t, tm, feed, standoff, tfeed=None) -> dict:
    """The export's settings and timing for ``report.json`` / ``poses.json``."""
    from .placement import placement_json

    meta = {"speed_mm_s": config.speed_mm_s, "travel_speed_mm_s": config.travel_speed,
            "spacing_mm": config.spacing_mm, "travel_clearance_mm": config.travel_clearance_mm,
            "standoff_mm": _standoff_summary(standoff),
            "n_strokes": pb.n_strokes, "print_time_s": round(float(t[-1]), 4),
            "arm": s.arm.name, "joint_names": s.arm.joint_names, "tcp_mm": s.tcp_mm.tolist(),
            "placement": placement_json(s.placement), "timing": tm.summary()}
    pr = pb.printed
    slow = pr & (feed < config.speed_mm_s)
    strokes = sorted({int(v) for v in pb.stroke[slow]})
    meta["gcode_feed"] = {
        "requested_mm_s": config.speed_mm_s,
        "min_mm_s": round(float(feed[pr].min()), 4) if pr.any() else config.speed_mm_s,
        "n_slowed_segments": int(slow.sum()), "slowed_strokes": strokes[:50],
        "printing_time_s": round(float(np.sum(pb.segment_lengths()[pr] / feed[pr])), 4),
        "n_feed_changes": int(np.sum(pr[1:] & pr[:-1] & (np.diff(feed) != 0))),
        "rule": ("F is the requested speed, or on a stroke whose joints cannot keep it the stroke's feasible "
                 "constant speed (toppra's joint speed and acceleration bound and the chords' joint speeds, x0.98)"
                 if config.one_feed_per_stroke else
                 "F is the requested speed, lowered over the pieces of a stroke whose joints cannot keep it, each "
                 "piece at one constant feed: the least feasible constant speed of its segments (toppra's joint "
                 "speed and acceleration bound and the chords' joint speeds, x0.98), the piece reaching 2 segments "
                 "beyond them; E per mm unchanged")}
    if tfeed is not None:
        starts = np.flatnonzero(~pr)[1:] if len(pr) else np.zeros(0, int)
        low = [int(i) for i in starts if tfeed[i] < config.travel_speed]
        meta["travel_feed"] = {
            "requested_mm_s": config.travel_speed,
            "min_mm_s": round(float(tfeed[starts].min()), 4) if len(starts) else config.travel_speed,
            "n_slowed_moves": len(low),
            "slowed": [{"to": i, "stroke": int(pb.stroke[i]), "feed_mm_s": round(float(tfeed[i]), 4)} for i in low][:50],
            "rule": "F is the travel speed, or on a travel move whose joints need longer 0.98 x the speed at which "
                    "the block as written takes the longest of the rest-to-rest joint move's time, the posture "
                    "change's where its chains meet, and its joints' time at their speed limits along its "
                    "IK-checked samples; a lifted posture change's G0 lines at their own feeds "
                    "(posture_change_feed)"}
    return meta


def _standoff_summary(standoff) -> dict:
    """``{base, max, n_raised}``: the tip's stand-off off the print surface (mm) and how many waypoints ride
    higher, over an earlier bead."""
    base = float(np.min(standoff)) if len(standoff) else 0.0
    return {"base": round(base, 4), "max": round(float(np.max(standoff, initial=base)), 4),
            "n_raised": int(np.sum(standoff > base + 1e-9))}


def _travel_and_clearance(arm, tcp_mm, chk, config, cloud, tool, beads):
    """The IK-checked travel moves and, with an obstacle, the clearance check; ``(travel, clearance or None,
    travel IK s, collision check s)``. A travel move whose lifted samples hit the scan or the beads is lifted
    higher (2, then 3 times its lift) and checked again; kept where it collides less (each posture change that
    collides tried joint by joint, :func:`jaxplan.robot.posture.clearance_check`); a move that collides at every lift
    tried is routed through a via pose above it (:func:`jaxplan.robot.via.via_travel`)."""
    import time

    from .posture import clearance_check
    from .travel import travel_moves
    from .via import via_travel

    R = chk.ik.result.tcp[:, :3, :3]

    def solve(lifts):
        return travel_moves(arm, tcp_mm, chk.path, chk.q, R, chk.reachable, config.travel_clearance_mm,
                            config.pos_tol_mm, deposit=None if beads is None else beads.G,
                            own_mm=0.0 if beads is None else beads.own_mm, lift_mm=lifts,
                            posture_change_deg=config.jump_bound_deg)

    t0 = time.perf_counter()
    trav = solve(None)
    t_travel = time.perf_counter() - t0
    if cloud is None and beads is None:
        return trav, None, t_travel, 0.0
    t0 = time.perf_counter()
    check = clearance_check(arm, tcp_mm, chk.path, chk.q, R, chk.reachable, cloud, tool, beads)
    trav, clear = check(trav)
    lifts: dict = {}
    for factor in (2.0, 3.0):
        hit = {int(c["move"].split()[-1]) for c in clear["collisions"] if c["lifted"] and c["move"].startswith("travel")}
        if not hit:
            break
        base = {int(trav.moves[m]["to"]): float(trav.moves[m]["lift_mm"]) for m in hit}
        lifts = {**lifts, **{i: factor * v / (factor - 1.0 if i in lifts else 1.0) for i, v in base.items()}}
        t1 = time.perf_counter()
        trav2 = solve(lifts)
        t_travel += time.perf_counter() - t1
        trav2, clear2 = check(trav2)
        if len(clear2["collisions"]) > len(clear["collisions"]):
            break
        trav, clear = trav2, clear2
    trav2, routed = via_travel(arm, tcp_mm, chk.path, chk.q, R, trav, clear, cloud, tool, beads, config.pos_tol_mm,
                               config.jump_bound_deg)
    if routed:  # a move still hit at every lift: through a via pose above it (its posture change checked again)
        trav2, clear2 = check(trav2)
        if len(clear2["collisions"]) < len(clear["collisions"]):
            trav, clear = trav2, clear2
    return trav, clear, t_travel, time.perf_counter() - t0
