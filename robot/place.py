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

from jaxplan.toolpath import ToolPath

from .arm import DTYPE, Arm
from .check import CheckResult, check_path
from .config import DEFAULT
from .ik import ROT_SCALE_M, axis_error, solve_ik, solve_path, tcp_pose_and_jacobian
from .ik import as_tensor as _t
from .orientation import nozzle_directions
from .placement import BASE_BOTTOM_MM, BASE_RADIUS_MM, BASE_TOP_MM, Placement
from .threads import one_thread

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


@one_thread()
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


@one_thread()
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
    pik = solve_path(arm, tcp_mm, path0.points, dirs0, cone, stroke=path0.stroke, normals=path0.normals, samples=1)
    q = pik.result.q
    seed = pik.seed
    history = []
    best = None

    def evaluate(pvec):
        M = params_to_matrix(pvec, T0, centre)
        pl = Placement(M, f"optimised from {placement0.source}")
        pb = path_scan.transformed(M)
        chk = check_path(arm, tcp_mm, pb, cone_deg=cone_deg, pos_tol_mm=pos_tol_mm, q_seed=seed,
                         smooth_mm=smooth_mm, jump_bound_deg=jump_bound_deg, normal_smooth_mm=normal_smooth_mm,
                         samples=1)  # reachability and margin: one seed family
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


def concat_paths(paths: list) -> ToolPath:
    """Several tool paths (one frame, mm) as one, printed in order: stroke ids renumbered so every
    path's strokes stay apart (a travel move between paths); ``meta`` of the first path."""
    from jaxplan.toolpath import make_toolpath

    P, N, A, S, Y, M, B = [], [], [], [], [], [], []
    off = 0
    mats = all(p.material is not None for p in paths)
    beads = all(p.bead_height is not None for p in paths)
    for p in paths:
        _, st = np.unique(p.stroke, return_inverse=True)
        # keep the order of the strokes as they come (ids may not be sorted)
        change = np.r_[0, np.cumsum(np.diff(p.stroke) != 0)]
        P.append(p.points), N.append(p.normals), A.append(p.pass_id), Y.append(p.layer)
        S.append(change + off)
        off += int(change[-1]) + 1
        if mats:
            M.append(p.material)
        if beads:
            B.append(p.bead_height)
    return make_toolpath(np.vstack(P), np.vstack(N), np.concatenate(A), np.concatenate(S), np.concatenate(Y),
                         meta=paths[0].meta, material=np.concatenate(M) if mats else None,
                         bead_height=np.concatenate(B) if beads else None)


def subsample(path: ToolPath, max_points: int) -> np.ndarray:
    """Indices of at most ``max_points`` waypoints spread evenly along ``path`` plus its extreme ones
    (smallest and largest along each axis): the placement is optimised on these."""
    n = len(path)
    if n <= max_points:
        return np.arange(n)
    ext = np.r_[np.argmin(path.points, axis=0), np.argmax(path.points, axis=0)]
    even = np.round(np.linspace(0, n - 1, max(2, max_points - len(ext)))).astype(int)
    return np.unique(np.r_[even, ext])


def _take_points(path: ToolPath, idx: np.ndarray) -> ToolPath:
    """The waypoints ``idx`` of ``path``, each its own stroke (no continuity between the samples)."""
    from jaxplan.toolpath import make_toolpath

    return make_toolpath(path.points[idx], path.normals[idx], path.pass_id[idx], np.arange(len(idx)),
                         path.layer[idx], meta=path.meta)


@dataclass
class MultiPlaceResult:
    """Outcome of :func:`place_paths`: one ``placement`` for all the paths, the ``check`` of every
    waypoint of all of them (``path`` in the base frame), whether it ``succeeded``, the Adam
    ``steps`` run, ``n_optimised`` waypoints the optimiser saw, and ``binding``: one line naming the
    constraint that binds when it failed (else "")."""

    placement: Placement
    check: CheckResult
    succeeded: bool
    steps: int
    n_optimised: int
    binding: str
    history: list
    optimiser: str = "torch.optim.Adam"


def binding_constraint(arm: Arm, chk: CheckResult, margin_deg: float) -> str:
    """One line: which constraint keeps ``chk`` from success (unreachable waypoints by reason and the
    joints at their limits, or the joint margin below ``margin_deg / 2``); "" when none does."""
    bad = np.flatnonzero(~chk.reachable)
    if len(bad):
        counts = {}
        for i in bad:
            counts[chk.reasons[i]] = counts.get(chk.reasons[i], 0) + 1
        worst = bad[np.argmax(chk.position_error_mm[bad] + chk.nozzle_angle_deg[bad])]
        return (f"{len(bad)} of {len(chk.reachable)} waypoints unreachable ("
                + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())) + f"); worst #{worst}: "
                f"{chk.details[worst]}")
    if chk.joint_margin_deg.min() < margin_deg / 2:
        i = int(np.argmin(chk.joint_margin_deg))
        q = chk.q[i]
        j = int(np.argmin(np.minimum(q - arm.lower, arm.upper - q)))
        return (f"joint margin {chk.joint_margin_deg[i]:.1f} deg < {margin_deg / 2:g} deg: "
                f"{arm.joint_names[j]} at {np.degrees(q[j]):.0f} deg (limits {np.degrees(arm.lower[j]):.0f}.."
                f"{np.degrees(arm.upper[j]):.0f}) at waypoint #{i}")
    return ""


@one_thread()
def place_paths(arm: Arm, tcp_mm: np.ndarray, paths: list, placement0: Placement,
                cone_deg: float = DEFAULT.cone_deg, pos_tol_mm: float = DEFAULT.pos_tol_mm,
                margin_deg: float = DEFAULT.margin_deg, steps: int = DEFAULT.place_steps,
                smooth_mm: float = DEFAULT.smooth_mm, jump_bound_deg: float = DEFAULT.jump_bound_deg,
                normal_smooth_mm: float = DEFAULT.normal_smooth_mm, max_points: int = 240,
                rounds: int = 3, spacing_mm: float | None = None,
                corner_deg: float = DEFAULT.corner_deg) -> MultiPlaceResult:
    """One placement for several paths (the wounds of one scan: the patient does not move between
    them), fast: :func:`optimise_placement` on at most ``max_points`` waypoints of all paths
    (:func:`subsample`), then the check of every waypoint (one IK seed family: reachability and
    joint margin); waypoints that fail join the optimised set for up to ``rounds`` rounds.

    Args as :func:`optimise_placement`; ``paths``: :class:`ToolPath` s in scanner coordinates (mm).
    ``spacing_mm``, ``corner_deg``: the paths are first resampled as the export resamples them
    (:func:`~jaxplan.robot.trajectory.resample_uniform`), so the waypoints checked are the ones the
    export solves (None: as given); the result's ``check`` is on the resampled path.
    """
    import dataclasses

    from .orientation import smoothed_normals
    from .trajectory import resample_uniform

    full = concat_paths(list(paths))
    if spacing_mm is not None:
        full = resample_uniform(full, spacing_mm, corner_deg)
    smooth = dataclasses.replace(full, normals=smoothed_normals(full, normal_smooth_mm, cone_deg))  # the cones' axes
    idx = subsample(full, max_points)
    start, history, total = placement0, [], 0
    chk = None
    for _ in range(max(1, rounds)):
        res = optimise_placement(arm, tcp_mm, _take_points(smooth, idx), start, cone_deg=cone_deg,
                                 pos_tol_mm=pos_tol_mm, margin_deg=margin_deg, steps=steps, smooth_mm=smooth_mm,
                                 jump_bound_deg=jump_bound_deg, normal_smooth_mm=0.0)
        total += res.steps
        history += res.history
        pl = Placement(res.placement.matrix, f"optimised from {placement0.source}")
        from .placement import place_path

        chk = check_path(arm, tcp_mm, place_path(full, pl), cone_deg=cone_deg, pos_tol_mm=pos_tol_mm,
                         jump_bound_deg=jump_bound_deg, smooth_mm=smooth_mm, normal_smooth_mm=normal_smooth_mm,
                         samples=1)
        why = binding_constraint(arm, chk, margin_deg)
        if not why:
            return MultiPlaceResult(pl, chk, True, total, len(idx), "", history)
        bad = np.flatnonzero(~chk.reachable | (chk.joint_margin_deg < margin_deg / 2))
        worst = bad[np.argsort(-(chk.position_error_mm[bad] + chk.nozzle_angle_deg[bad])
                               + chk.joint_margin_deg[bad], kind="stable")][:max_points // 2]
        idx = np.unique(np.r_[idx, worst])
        start = pl
    return MultiPlaceResult(pl, chk, False, total, len(idx), why, history)
