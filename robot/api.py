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

from jaxplan.toolpath import ToolPath, as_toolpath

from .config import DEFAULT, RobotConfig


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
                      smooth_mm=config.smooth_mm)


@dataclass(frozen=True, eq=False)
class Export:
    """A uniform-speed trajectory ready for the robot.

    Attributes:
      setup: arm, TCP, placement, the input path (scanner frame).
      path: the resampled tool path in the robot base frame (mm).
      check: the per-waypoint :class:`~jaxplan.robot.check.CheckResult` on ``path``.
      t: ``(M,)`` time stamps, s.  continuity: joint jumps inside strokes and joint speeds.
      config: the settings used.
    """

    setup: Setup
    path: ToolPath
    check: object
    t: np.ndarray
    continuity: object
    config: RobotConfig
    meta: dict = field(default_factory=dict)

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
                          header=header, reasons=self.check.reasons, purge_mm3=c.purge_mm3)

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


def export_toolpath(path, config: RobotConfig = DEFAULT, arm=None, tcp=None, placement=None,
                    working_point_mm=None) -> Export:
    """Resample ``path`` to ``config.spacing_mm`` (corners kept), place it, solve the joints, time it.

    Nothing is refused here: the caller looks at ``check.reachable`` and ``continuity.jumps``.
    """
    from .check import check_path
    from .placement import place_path, placement_json
    from .trajectory import continuity, resample_uniform, timestamps

    s = setup(path, arm, tcp, placement, working_point_mm)
    pb = place_path(resample_uniform(s.path, config.spacing_mm, config.corner_deg), s.placement)
    chk = check_path(s.arm, s.tcp_mm, pb, cone_deg=config.cone_deg, pos_tol_mm=config.pos_tol_mm,
                     jump_bound_deg=config.jump_bound_deg, smooth_mm=config.smooth_mm)
    t = timestamps(pb, config.speed_mm_s, config.travel_speed, config.travel_clearance_mm)
    cont = continuity(chk.q, t, pb.stroke, s.arm.velocity, config.jump_bound_deg)
    meta = {"speed_mm_s": config.speed_mm_s, "travel_speed_mm_s": config.travel_speed,
            "spacing_mm": config.spacing_mm, "travel_clearance_mm": config.travel_clearance_mm,
            "n_strokes": pb.n_strokes, "print_time_s": round(float(t[-1]), 4), "arm": s.arm.name,
            "joint_names": s.arm.joint_names, "tcp_mm": s.tcp_mm.tolist(),
            "placement": placement_json(s.placement)}
    return Export(s, pb, chk, t, cont, config, meta)
