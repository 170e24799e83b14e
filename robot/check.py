"""Per-waypoint reachability and nozzle-angle report for a path in the robot base frame.

For every waypoint: reachable or not and why, TCP position error (mm), the
nozzle angle actually achieved (degrees between the nozzle axis and the
negative surface normal), joint-limit margin (degrees to the nearest limit),
manipulability (Yoshikawa, ``sqrt(det(J J^T))`` of the 6 x dof TCP Jacobian
in metres/radians) and the printing angle between nozzle and path tangent.

A waypoint is **reachable** when the IK puts the TCP within
``pos_tol_mm`` of it with the nozzle inside the cone ``cone_deg`` around the
negative normal, joints within their limits. Otherwise its reason is

* ``out_of_reach``: farther from the shoulder than the arm's total link length,
  or the IK ends with a position error and no joint at a limit;
* ``joint_limit``: the pose needs a joint past its limit: the IK fails with
  the limits but succeeds when they are lifted (the detail names the joints
  that would have to pass theirs);
* ``orientation_outside_cone``: the position can be reached, but only with the
  nozzle outside the tolerance cone.

The reasons are tested in this order: beyond the reach sphere; IK without
joint limits succeeds (``joint_limit``); position-only IK succeeds
(``orientation_outside_cone``); otherwise ``out_of_reach``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from jaxplan.toolpath import ToolPath

from .arm import Arm
from .config import DEFAULT
from .ik import PathIK, joint_margin, solve_ik, solve_path, tcp_pose_and_jacobian
from .ik import as_tensor as _t
from .orientation import angle_deg, nozzle_directions, smoothed_normals, tangents
from .threads import one_thread
from .trajectory import joint_jumps

#: A joint this close to a limit (degrees) counts as "at the limit".
AT_LIMIT_DEG = 0.5


def reach_sphere(arm: Arm, tcp_mm: np.ndarray) -> tuple[np.ndarray, float]:
    """``(centre_mm, radius_mm)`` of a sphere the TCP can never leave.

    The centre is the origin of the second movable joint when the first joint
    does not move it (shoulder), else the first joint's origin; the radius is
    the sum of the fixed distances between consecutive joint origins beyond the
    centre, plus the flange -> TCP distance.
    """
    n = arm.n_dof
    q0 = np.zeros(n)
    q1 = q0.copy()
    q1[0] = 1.0
    O0 = arm.joint_origins(q0)[0]
    O1 = arm.joint_origins(q1)[0]
    frames = arm.chain._serial_frames
    movable = [i for i, f in enumerate(frames) if f.joint.joint_type != "fixed"]
    start = movable[1] if n > 1 and np.linalg.norm(O0[movable[1]] - O1[movable[1]]) < 1e-6 else movable[0]
    pts = O0[start:]
    radius = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) + float(np.linalg.norm(tcp_mm[:3, 3]))
    if any(f.joint.joint_type == "prismatic" for f in frames[start:]):
        radius += float(np.sum(np.clip(np.abs(np.r_[arm.lower, arm.upper]), 0, 10))) * 1000.0
    return pts[0], radius


@one_thread()
def manipulability(arm: Arm, tcp_mm: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Yoshikawa manipulability ``sqrt(det(J J^T))`` of the TCP Jacobian (m, rad) at each ``q``."""
    tcp = _t(tcp_mm).clone()
    tcp[:3, 3] /= 1000.0
    with torch.no_grad():
        _, J = tcp_pose_and_jacobian(arm, tcp, _t(np.atleast_2d(q)))
        det = torch.linalg.det(J @ J.transpose(1, 2))
    return np.sqrt(np.clip(det.numpy(), 0.0, None))


@dataclass
class CheckResult:
    """Everything :func:`check_path` found, per waypoint (arrays of length N)."""

    path: ToolPath
    directions: np.ndarray
    ik: PathIK
    reachable: np.ndarray
    reasons: list
    details: list
    position_error_mm: np.ndarray
    nozzle_angle_deg: np.ndarray
    joint_margin_deg: np.ndarray
    manipulability: np.ndarray
    tangent_angle_deg: np.ndarray
    joint_step_deg: np.ndarray
    jumps: np.ndarray
    settings: dict = field(default_factory=dict)
    raw_nozzle_angle_deg: np.ndarray = None

    @property
    def q(self) -> np.ndarray:
        return self.ik.result.q

    @property
    def all_reachable(self) -> bool:
        return bool(self.reachable.all())

    def summary(self, worst: int = 5, per_waypoint: bool = True) -> dict:
        """JSON-ready report (see the module doc and README.md, "The robot arm")."""
        n = len(self.reachable)
        bad = np.flatnonzero(~self.reachable)
        counts = {}
        for i in bad:
            counts[self.reasons[i]] = counts.get(self.reasons[i], 0) + 1
        order = list(bad[np.argsort(-self.position_error_mm[bad] - self.nozzle_angle_deg[bad], kind="stable")])
        ok = np.flatnonzero(self.reachable)
        order += list(ok[np.argsort(self.joint_margin_deg[ok], kind="stable")])
        worst_list = []
        for i in order[:worst]:
            worst_list.append({"index": int(i), "reachable": bool(self.reachable[i]),
                               "why": self.details[i] if not self.reachable[i]
                               else f"reachable; joint margin {self.joint_margin_deg[i]:.1f} deg",
                               "position_error_mm": _r(self.position_error_mm[i]),
                               "nozzle_angle_deg": _r(self.nozzle_angle_deg[i]),
                               "joint_margin_deg": _r(self.joint_margin_deg[i])})
        out = {
            "n_waypoints": n,
            "n_reachable": int(self.reachable.sum()),
            "reachable_fraction": _r(self.reachable.mean(), 6),
            "unreachable": [{"index": int(i), "reason": self.reasons[i], "detail": self.details[i]} for i in bad],
            "unreachable_by_reason": counts,
            "max_position_error_mm": _r(self.position_error_mm.max(), 4),
            "max_nozzle_angle_deg": _r(self.nozzle_angle_deg.max(), 3),
            "max_nozzle_angle_to_raw_normal_deg": _r((self.nozzle_angle_deg if self.raw_nozzle_angle_deg is None
                                                      else self.raw_nozzle_angle_deg).max(), 3),
            "min_joint_margin_deg": _r(self.joint_margin_deg.min(), 3),
            "min_manipulability": _r(self.manipulability.min(), 6),
            "min_printing_angle_to_tangent_deg": _r(self.tangent_angle_deg.min(), 3),
            "max_joint_step_deg": _r(self.joint_step_deg.max() if n > 1 else 0.0, 3),
            "joint_jumps": [int(i) for i in np.flatnonzero(self.jumps)],
            "worst": worst_list,
            "seed_posture_deg": [_r(v, 3) for v in np.degrees(self.ik.seed)],
            **self.settings,
        }
        if per_waypoint:
            out["waypoints"] = {
                "reachable": [bool(v) for v in self.reachable],
                "position_error_mm": [_r(v, 4) for v in self.position_error_mm],
                "nozzle_angle_deg": [_r(v, 3) for v in self.nozzle_angle_deg],
                "joint_margin_deg": [_r(v, 3) for v in self.joint_margin_deg],
                "manipulability": [_r(v, 6) for v in self.manipulability],
                "q_deg": [[_r(v, 4) for v in row] for row in np.degrees(self.q)],
            }
        return out


def _r(v, nd=3) -> float:
    v = float(v)
    return round(v, nd) if math.isfinite(v) else (1e308 if v > 0 else -1e308)


@one_thread()
def check_path(arm: Arm, tcp_mm: np.ndarray, path: ToolPath, cone_deg: float = DEFAULT.cone_deg,
               pos_tol_mm: float = DEFAULT.pos_tol_mm, jump_bound_deg: float = DEFAULT.jump_bound_deg,
               smooth_mm: float = DEFAULT.smooth_mm, q_seed=None, max_iter: int = 100,
               directions=None, normal_smooth_mm: float = DEFAULT.normal_smooth_mm,
               samples: int = 6, q_init=None, q_fixed=None, cone_axes=None, held=None) -> CheckResult:
    """Plan nozzle directions, solve the IK for every waypoint, and judge each one.

    Args:
      arm, tcp_mm: the arm and its flange -> TCP transform (mm).
      path: waypoints **in the robot base frame** (mm) with unit normals.
      cone_deg: tolerance half-angle theta_t around the negative normal, degrees.
      pos_tol_mm: largest TCP position error that still counts as reached, mm.
      jump_bound_deg: largest joint change between consecutive waypoints of a
        stroke before it counts as a jump (configuration flip), degrees
        (:func:`~jaxplan.robot.trajectory.joint_jumps`).
      smooth_mm: orientation smoothing length (:func:`nozzle_directions`).
      q_seed: starting posture (rad); default: found by random restarts.
      directions: planned nozzle directions, default from :func:`nozzle_directions`.
      normal_smooth_mm: the cone's axis is the normal smoothed along each stroke over this length, or
        over a longer one (up to 4 times) on a stroke whose normals turn faster than the cones absorb
        (:func:`~jaxplan.robot.orientation.smoothed_normals`); the result's ``path`` carries these
        normals, ``raw_nozzle_angle_deg`` the angle to the file's normals.
      samples: seed families of the path-wide redundancy resolution (:func:`~jaxplan.robot.ik.solve_path`;
        1: one seed, for reachability alone).
      q_init: ``(N, dof)`` rad, every waypoint solved from these joints instead (:func:`solve_path`'s
        ``q_init``: an earlier solution continued onto a refined path).
      q_fixed: ``(N,)`` bool, with ``q_init``: the strokes kept at ``q_init`` (not solved again).
      cone_axes: ``(N, 3)`` unit, the cones' axes instead of the smoothed normals (the clearing tilt's
        :attr:`~jaxplan.robot.tilt.ClearTilt.axes`, moved where it tilted beyond the cone).
      held: ``(N,)`` bool, the waypoints whose ``directions`` the IK holds (:func:`solve_path`'s ``held``: the
        clearing tilt's, whose clearance a nozzle anywhere in the cone would lose).
    """
    raw_normals = path.normals
    scales = [0.0]
    if normal_smooth_mm > 0:
        scales = []
        path = dataclasses.replace(path, normals=smoothed_normals(path, normal_smooth_mm, cone_deg, scales=scales))
    if cone_axes is not None:
        path = dataclasses.replace(path, normals=np.asarray(cone_axes, np.float64))
    D = nozzle_directions(path, cone_deg, smooth_mm) if directions is None else directions
    cone = math.radians(cone_deg)
    ik_tol = min(0.05, pos_tol_mm / 2)
    pik = solve_path(arm, tcp_mm, path.points, D, cone, q_seed=q_seed, jump_bound_deg=jump_bound_deg,
                     stroke=path.stroke, max_iter=max_iter, pos_tol_mm=ik_tol, normals=path.normals,
                     samples=samples, q_init=q_init, q_fixed=q_fixed, held=held)
    res = pik.result
    z = res.tcp[:, :3, 2]
    nozzle = angle_deg(z, -path.normals)
    raw_nozzle = angle_deg(z, -raw_normals)
    pos = res.position_error_mm
    margin = np.degrees(joint_margin(arm, res.q))
    centre, radius = reach_sphere(arm, tcp_mm)
    dist = np.linalg.norm(path.points - centre, axis=1)
    cone_ok = nozzle <= cone_deg + 1e-6
    pos_ok = pos <= pos_tol_mm
    reachable = pos_ok & cone_ok & (dist <= radius)
    probes = _probe_failures(arm, tcp_mm, path, res.q, pik.seed, ~pos_ok & (dist <= radius), centre, cone,
                             max_iter, ik_tol)
    reasons, details = _reasons(arm, res.q, reachable, pos_ok, dist, radius, probes, pos, nozzle, cone_deg)
    tang = _tangent_angles(path, z)
    step, jumps = joint_jumps(res.q, path.stroke, jump_bound_deg)
    settings = {"cone_deg": cone_deg, "position_tolerance_mm": pos_tol_mm, "jump_bound_deg": jump_bound_deg,
                "orientation_smoothing_mm": smooth_mm, "normal_smoothing_mm": normal_smooth_mm,
                "normal_smoothing_used_mm": {"max": max(scales, default=0.0),
                                             "strokes_smoothed_longer": int(sum(v > normal_smooth_mm for v in scales))},
                "reach_radius_mm": round(radius, 2),
                "shoulder_mm": [round(float(v), 3) for v in centre]}
    return CheckResult(path=path, directions=D, ik=pik, reachable=reachable, reasons=reasons, details=details,
                       position_error_mm=pos, nozzle_angle_deg=nozzle, joint_margin_deg=margin,
                       manipulability=manipulability(arm, tcp_mm, res.q), tangent_angle_deg=tang,
                       joint_step_deg=step, jumps=jumps, settings=settings, raw_nozzle_angle_deg=raw_nozzle)


def _probe_failures(arm: Arm, tcp_mm: np.ndarray, path: ToolPath, q: np.ndarray, seed: np.ndarray,
                    failed: np.ndarray, centre: np.ndarray, cone: float, max_iter: int, ik_tol: float):
    """The IK probes behind the reasons of the waypoints whose position ``failed`` inside the reach sphere.

    Returns ``(unl_ok, unl_q, pos_only)`` over all waypoints: whether the pose
    works with the joint limits lifted (``unl_q``: the joints it then takes,
    else ``q``) and, for the failures that does not fix, whether the position
    alone is reachable with the limits (nozzle anywhere in the half-space
    pointing away from the shoulder ``centre``).
    """
    unl = np.flatnonzero(failed)
    unl_ok, unl_q = np.zeros(len(path), bool), np.array(q)
    if len(unl):
        free = dataclasses.replace(arm, lower=arm.lower - 2 * np.pi, upper=arm.upper + 2 * np.pi)
        fr = solve_ik(free, tcp_mm, path.points[unl], -path.normals[unl], q[unl], allow_rad=0.98 * cone,
                      max_iter=max_iter, pos_tol_mm=ik_tol)
        unl_ok[unl] = fr.converged
        unl_q[unl] = fr.q
    rest = unl[~unl_ok[unl]] if len(unl) else unl
    pos_only = np.zeros(len(path), bool)
    if len(rest):
        radial = path.points[rest] - centre
        radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
        k = len(rest)
        starts = np.r_[np.repeat(seed[None], k, 0), np.repeat(arm.mid()[None] + 0.1, k, 0)]
        po = solve_ik(arm, tcp_mm, np.r_[path.points[rest], path.points[rest]], np.r_[radial, radial], starts,
                      allow_rad=math.pi / 2, max_iter=max(max_iter, 150), pos_tol_mm=ik_tol)
        pos_only[rest] = po.converged[:k] | po.converged[k:]
    return unl_ok, unl_q, pos_only


def _reasons(arm: Arm, q: np.ndarray, reachable, pos_ok, dist, radius: float, probes, pos, nozzle,
             cone_deg: float) -> tuple[list, list]:
    """``(reasons, details)`` per waypoint, in the order of the module doc ("" where reachable).

    ``probes`` is :func:`_probe_failures`' ``(unl_ok, unl_q, pos_only)``.
    """
    unl_ok, unl_q, pos_only = probes
    lo_gap = np.degrees(q - arm.lower)
    hi_gap = np.degrees(arm.upper - q)
    reasons, details = [], []
    for i in range(len(reachable)):
        if reachable[i]:
            reasons.append("")
            details.append("")
            continue
        at_limit = np.flatnonzero(np.minimum(lo_gap[i], hi_gap[i]) < AT_LIMIT_DEG)
        if dist[i] > radius:
            reasons.append("out_of_reach")
            details.append(f"out_of_reach: {dist[i] - radius:.1f} mm beyond the arm's reach "
                           f"({radius:.0f} mm from the shoulder)")
        elif not pos_ok[i] and unl_ok[i]:
            past = np.flatnonzero((unl_q[i] < arm.lower) | (unl_q[i] > arm.upper))
            past = past if len(past) else at_limit
            names = ", ".join(f"{arm.joint_names[j]} ({np.degrees(unl_q[i, j]):.0f} deg, limits "
                              f"{np.degrees(arm.lower[j]):.0f}..{np.degrees(arm.upper[j]):.0f})" for j in past)
            reasons.append("joint_limit")
            details.append(f"joint_limit: needs {names}; with the limits the TCP stays {pos[i]:.2f} mm away")
        elif not pos_ok[i] and pos_only[i]:
            reasons.append("orientation_outside_cone")
            details.append(f"orientation_outside_cone: the position is reachable only with the nozzle outside "
                           f"the {cone_deg:g} deg cone")
        elif not pos_ok[i]:
            reasons.append("out_of_reach")
            details.append(f"out_of_reach: closest approach {pos[i]:.2f} mm away")
        else:
            reasons.append("orientation_outside_cone")
            details.append(f"orientation_outside_cone: nozzle at {nozzle[i]:.1f} deg from the normal "
                           f"(cone {cone_deg:g} deg)")
    return reasons, details


def _tangent_angles(path: ToolPath, z: np.ndarray) -> np.ndarray:
    """Printing angle (degrees, 0..90) between the nozzle axis ``z`` and the path tangent; 90 where a
    stroke has no tangent."""
    tang = np.zeros(len(path))
    for sl in path.stroke_slices():
        t = tangents(path.points[sl])
        has = np.linalg.norm(t, axis=1) > 0.5
        a = np.where(has, angle_deg(z[sl], t), 90.0)
        a = np.where(a > 90.0, 180.0 - a, a)
        tang[sl] = a
    return tang
