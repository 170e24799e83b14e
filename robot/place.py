"""Differentiable placement: gradient of a reachability / joint-limit margin, and the optimiser.

The placement is varied by six parameters ``p = (dt, r)`` on top of an initial
placement ``T0``: a translation ``dt`` (mm, base frame) and a rotation vector
``r`` (rad) about the path centroid ``c`` (base frame), so a path point moves
as ``x -> Exp(r) (x - c) + c + dt`` and its normal as ``n -> Exp(r) n``.

**Margin loss** ``L(p)`` (mean over waypoints; mm, degrees):

* ``max(0, |TCP - target| - tol)^2``: position residual left after following
  the target with the joints;
* ``max(0, nozzle angle excess over the cone)^2``;
* ``w_lim * sum_j max(0, m0 - margin_j)^2``: joint-limit margin below ``m0`` degrees;
* ``w_base * max(0, R_base + 20 - r_xy)^2`` for waypoints in the base's height band.

How ``q`` follows ``p``: at the current IK solution ``q*`` the joints respond
to first order, ``q(p) = q* + J^+ e(p)`` (``J^+``: the damped pseudo-inverse
of the 5-row nozzle task, held fixed; ``e``: task error towards the moved
targets). The TCP pose is then ``FK(q(p))`` through pytorch-kinematics'
differentiable forward kinematics, so ``dL/dp`` is exact autograd through the
kinematics: a waypoint beyond reach leaves a residual that pulls the scan
towards the arm; a joint near its limit pulls the scan where that joint
relaxes. (By the envelope argument, this is the gradient of the margin of the
IK optimum.)

**Optimiser** (:func:`optimise_placement`): ``torch.optim.Adam`` on ``p``
(scaled: one unit = 10 mm, 0.05 rad), alternating with a warm-started IK
(a few DLS iterations per step) until every waypoint is reachable with the
required joint margin, or the step budget is spent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .arm import DTYPE, Arm
from jaxplan.toolpath import ToolPath

from .check import CheckResult, check_path
from .config import DEFAULT
from .ik import ROT_SCALE_M, _t, axis_error, solve_ik, solve_path, tcp_pose_and_jacobian
from .orientation import nozzle_directions
from .placement import BASE_BOTTOM_MM, BASE_RADIUS_MM, BASE_TOP_MM, Placement

#: Adam parameter scaling: one unit of the translation / rotation parameters.
T_UNIT_MM = 10.0
R_UNIT_RAD = 0.05


def _rotvec_matrix(r: torch.Tensor) -> torch.Tensor:
    th2 = (r * r).sum()
    th = torch.sqrt(th2 + 1e-24)
    K = torch.zeros(3, 3, dtype=r.dtype)
    K = torch.stack([torch.stack([K[0, 0], -r[2], r[1]]), torch.stack([r[2], K[1, 1], -r[0]]),
                     torch.stack([-r[1], r[0], K[2, 2]])])
    a = torch.where(th2 > 1e-12, torch.sin(th) / th, 1 - th2 / 6)
    b = torch.where(th2 > 1e-12, (1 - torch.cos(th)) / (th * th), 0.5 - th2 / 24)
    return torch.eye(3, dtype=r.dtype) + a * K + b * (K @ K)


def params_to_matrix(p: np.ndarray, T0: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The placement 4x4 (mm) for parameters ``p`` (dt in mm, r in rad) on top of ``T0``."""
    R = _rotvec_matrix(_t(p[3:])).numpy()
    D = np.eye(4)
    D[:3, :3] = R
    D[:3, 3] = centre - R @ centre + p[:3]
    return D @ T0


@dataclass
class MarginProblem:
    """Fixed data of the margin loss: the path under ``T0`` (base frame, mm), its
    planned nozzle directions, the centroid, and the arm / TCP / cone settings."""

    arm: Arm
    tcp_mm: np.ndarray
    path0: ToolPath
    dirs0: np.ndarray
    centre: np.ndarray
    cone_rad: float
    pos_tol_mm: float = 0.05
    margin_deg: float = DEFAULT.margin_deg
    w_limit: float = 1.0
    w_base: float = 1.0


def margin_loss(prob: MarginProblem, p: torch.Tensor, q_star: np.ndarray) -> torch.Tensor:
    """``L(p)`` of the module doc as a differentiable torch scalar (``p``: (6,) dt mm, r rad)."""
    arm = prob.arm
    R = _rotvec_matrix(p[3:])
    c = _t(prob.centre)
    X = (_t(prob.path0.points) - c) @ R.T + c + p[:3]  # (N, 3) mm
    Nrm = _t(prob.path0.normals) @ R.T
    tcp = _t(prob.tcp_mm).clone()
    tcp[:3, 3] /= 1000.0
    qs = _t(q_star)
    with torch.no_grad():
        Ts, J = tcp_pose_and_jacobian(arm, tcp, qs)
        x_ax, y_ax = Ts[:, :3, 0], Ts[:, :3, 1]
        Jw = J[:, 3:]
        Jr = torch.stack([(x_ax.unsqueeze(-1) * Jw).sum(1), (y_ax.unsqueeze(-1) * Jw).sum(1)], dim=1)
        Jt = torch.cat([J[:, :3], ROT_SCALE_M * Jr], dim=1)
        A = Jt @ Jt.transpose(1, 2) + 1e-4 * torch.eye(5, dtype=DTYPE)
        Jpinv = Jt.transpose(1, 2) @ torch.linalg.inv(A)
    allow = torch.full((len(X),), 0.9 * prob.cone_rad, dtype=DTYPE)
    w, _ = axis_error(Ts[:, :3, 2], -Nrm, allow)
    e = torch.cat([X / 1000.0 - Ts[:, :3, 3], ROT_SCALE_M * torch.stack([(x_ax * w).sum(1), (y_ax * w).sum(1)], 1)], 1)
    q = qs + (Jpinv @ e.unsqueeze(-1)).squeeze(-1)
    T, _ = tcp_pose_and_jacobian(arm, tcp, q, need_jacobian=False)
    pos_mm = (X - 1000.0 * T[:, :3, 3]).norm(dim=1)
    cosang = (T[:, :3, 2] * -Nrm).sum(1).clamp(-1 + 1e-12, 1 - 1e-12)
    ang_deg = torch.rad2deg(torch.acos(cosang))
    lo, hi = _t(arm.lower), _t(arm.upper)
    mj = torch.rad2deg(torch.minimum(q - lo, hi - q))
    loss = torch.relu(pos_mm - prob.pos_tol_mm) ** 2 + torch.relu(ang_deg - math.degrees(prob.cone_rad)) ** 2
    loss = loss + prob.w_limit * (torch.relu(prob.margin_deg - mj) ** 2).sum(1)
    rxy = X[:, :2].norm(dim=1)
    band = ((X[:, 2] > BASE_BOTTOM_MM) & (X[:, 2] < BASE_TOP_MM)).to(DTYPE)
    loss = loss + prob.w_base * band * torch.relu(BASE_RADIUS_MM + 20.0 - rxy) ** 2
    return loss.mean()


def margin_gradient(prob: MarginProblem, p, q_star) -> tuple[float, np.ndarray]:
    """``(L, dL/dp)`` at placement parameters ``p`` (dt mm, r rad) and IK solution ``q_star``.

    ``dL/dp[:3]`` is per mm of translation, ``dL/dp[3:]`` per radian of rotation.
    """
    pt = _t(p).clone().requires_grad_(True)
    L = margin_loss(prob, pt, q_star)
    (g,) = torch.autograd.grad(L, pt)
    return float(L.detach()), g.numpy().copy()


@dataclass
class PlaceResult:
    """Outcome of :func:`optimise_placement`: the new ``placement``, its final
    ``check``, the ``history`` (per step: loss, reachable fraction or None) and
    whether it ``succeeded`` (every waypoint reachable with the margin)."""

    placement: Placement
    check: CheckResult
    history: list
    steps: int
    succeeded: bool
    optimiser: str = "torch.optim.Adam"


def optimise_placement(arm: Arm, tcp_mm: np.ndarray, path_scan: ToolPath, placement0: Placement,
                       cone_deg: float = DEFAULT.cone_deg, pos_tol_mm: float = DEFAULT.pos_tol_mm,
                       margin_deg: float = DEFAULT.margin_deg, steps: int = DEFAULT.place_steps, lr: float = 0.5,
                       check_every: int = 10, smooth_mm: float = DEFAULT.smooth_mm,
                       jump_bound_deg: float = DEFAULT.jump_bound_deg,
                       normal_smooth_mm: float = DEFAULT.normal_smooth_mm) -> PlaceResult:
    """Move the scan placement until every waypoint is reachable (module doc).

    Args:
      path_scan: the path in scanner coordinates (mm).
      placement0: starting placement (file or default).
      margin_deg: joint-limit margin (degrees) to aim for; success needs every
        waypoint reachable and every joint at least ``margin_deg / 2`` from its limits.
      steps, lr: Adam steps and learning rate (parameter units: 10 mm, 0.05 rad).
      check_every: run the full per-waypoint check every this many steps.
    """
    T0 = placement0.matrix
    path0 = path_scan.transformed(T0)
    centre = path0.points.mean(axis=0)
    dirs0 = nozzle_directions(path0, cone_deg, smooth_mm)
    cone = math.radians(cone_deg)
    prob = MarginProblem(arm, tcp_mm, path0, dirs0, centre, cone, pos_tol_mm=min(0.05, pos_tol_mm / 2),
                         margin_deg=margin_deg)
    u = torch.zeros(6, dtype=DTYPE, requires_grad=True)
    scale = _t([T_UNIT_MM] * 3 + [R_UNIT_RAD] * 3)
    opt = torch.optim.Adam([u], lr=lr)
    pik = solve_path(arm, tcp_mm, path0.points, dirs0, cone, stroke=path0.stroke, normals=path0.normals)
    q = pik.result.q
    seed = pik.seed
    history = []
    best = None

    def evaluate(pvec):
        M = params_to_matrix(pvec, T0, centre)
        pl = Placement(M, f"optimised from {placement0.source}")
        pb = path_scan.transformed(M)
        chk = check_path(arm, tcp_mm, pb, cone_deg=cone_deg, pos_tol_mm=pos_tol_mm, q_seed=seed,
                         smooth_mm=smooth_mm, jump_bound_deg=jump_bound_deg, normal_smooth_mm=normal_smooth_mm)
        return pl, chk

    step = 0
    for step in range(steps + 1):
        pvec = (u.detach() * scale).numpy()
        if step % check_every == 0 or step == steps:
            pl, chk = evaluate(pvec)
            ok = chk.all_reachable and chk.joint_margin_deg.min() >= margin_deg / 2
            frac = float(chk.reachable.mean())
            if best is None or (frac, chk.joint_margin_deg.min()) > (best[1].reachable.mean(), best[1].joint_margin_deg.min()):
                best = (pl, chk)
            if ok:
                history.append({"step": step, "loss": None, "reachable_fraction": frac})
                return PlaceResult(pl, chk, history, step, True)
            q = chk.q
            if step == steps:
                break
        # targets under the current parameters, IK warm-started from the last solution
        R = _rotvec_matrix(_t(pvec[3:])).numpy()
        X = (path0.points - centre) @ R.T + centre + pvec[:3]
        Nn = path0.normals @ R.T
        ik = solve_ik(arm, tcp_mm, X, -Nn, q, q_ref=seed, allow_rad=0.9 * cone, max_iter=15, min_iter=3,
                      clamp_margin_rad=0.0)
        q = ik.q
        opt.zero_grad()
        L = margin_loss(prob, u * scale, q)
        L.backward()
        opt.step()
        history.append({"step": step, "loss": float(L.detach()), "reachable_fraction": None})
    pl, chk = best
    return PlaceResult(pl, chk, history, step, False)
