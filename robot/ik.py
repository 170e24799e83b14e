"""Batched damped-least-squares inverse kinematics for the nozzle, warm-started along the path.

Why not ``pytorch_kinematics.PseudoInverseIK`` as is: it solves for a full 6-D
pose, but an axisymmetric needle leaves the roll about its axis free and the
paper's tolerance cone leaves the axis free inside the cone. So the iteration
here is our own damped least squares (Levenberg-Marquardt damping) built on
pytorch-kinematics' batched forward kinematics and geometric Jacobian
(``SerialChain.forward_kinematics_tensor`` / ``jacobian_tensor``):

* task (5 rows): TCP position (3) and the nozzle axis (2: the rotation that
  brings the TCP z axis into the allowed cone, expressed in the TCP x/y axes);
  the roll about the nozzle is not constrained;
* ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with
  ``lambda^2 = damping^2 + lm * |e|^2`` and at most ``max_step`` rad per joint;
* the redundancy (7 joints, 5 task rows) is spent in the null space
  ``(I - J^+ J)`` on staying near a reference posture (continuity: every
  waypoint is pulled towards the same posture, so neighbours get neighbouring
  solutions) and away from joint limits;
* joints are clamped to their limits after every step (projected DLS).

Lengths: the public functions take and return **millimetres**; internally the
chain works in metres. Angles are radians unless a name ends in ``_deg``.
Everything is deterministic (the random restarts of :func:`seed_posture` use
a fixed ``torch.Generator`` seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .arm import DTYPE, Arm
from .config import DEFAULT
from .dls import dls_direction, limit_push
from .threads import one_thread
from .trajectory import joint_jumps

#: Length that converts a nozzle-axis error (rad) into the position scale (m) of the task.
ROT_SCALE_M = 0.2


@dataclass
class IKResult:
    """Per-target IK outcome.

    Attributes:
      q: ``(N, dof)`` joint angles, rad (the best iterate for each target).
      tcp: ``(N, 4, 4)`` TCP poses reached, base frame, mm.
      position_error_mm: ``(N,)`` distance of the TCP from its target, mm.
      axis_excess_deg: ``(N,)`` how far the nozzle axis lies outside the allowed
        cone around the target direction, degrees (0 when inside).
      converged: ``(N,)`` both errors below tolerance.
      iterations: iterations run.
    """

    q: np.ndarray
    tcp: np.ndarray
    position_error_mm: np.ndarray
    axis_excess_deg: np.ndarray
    converged: np.ndarray
    iterations: int


def as_tensor(x) -> torch.Tensor:
    """``x`` as a torch tensor of the arm's dtype (float64)."""
    return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=DTYPE)


@one_thread()
def tcp_pose_and_jacobian(arm: Arm, tcp_m: torch.Tensor, q: torch.Tensor, need_jacobian: bool = True):
    """TCP poses ``(B, 4, 4)`` (metres) and the TCP geometric Jacobian ``(B, 6, dof)``.

    The flange Jacobian from pytorch-kinematics is shifted to the tool tip:
    ``J_v,tcp = J_v + J_w x delta`` with ``delta`` the flange -> TCP offset in
    the base frame. Revolute serial chains take the fast path of :mod:`jaxplan.robot.kin` (the same
    kinematics, read from the same chain).
    """
    from .kin import for_arm

    kin = for_arm(arm)
    if kin is not None:
        return kin.pose_and_jacobian(q, tcp_m, need_jacobian)
    all_T = arm.fk_all(q)
    T_ee = all_T[arm.chain._serial_eef_frame_idx]
    T = T_ee @ tcp_m
    if not need_jacobian:
        return T, None
    J = arm.chain.jacobian_tensor(q, all_transforms=all_T)
    delta = (T[:, :3, 3] - T_ee[:, :3, 3]).unsqueeze(-1).expand(-1, -1, J.shape[-1])
    Jv = J[:, :3] + torch.cross(J[:, 3:], delta, dim=1)
    return T, torch.cat([Jv, J[:, 3:]], dim=1)


def axis_error(z: torch.Tensor, d: torch.Tensor, allow: torch.Tensor):
    """Rotation vector (B, 3) that brings axis ``z`` to within ``allow`` rad of ``d``, and its angle."""
    c = torch.cross(z, d, dim=1)
    s = c.norm(dim=1)
    phi = torch.atan2(s, (z * d).sum(dim=1))
    excess = torch.clamp(phi - allow, min=0.0)
    k = c / torch.clamp(s, min=1e-12).unsqueeze(1)
    # antiparallel: any perpendicular axis will do
    anti = (s < 1e-9) & (phi > 1.0)
    if anti.any():
        alt = torch.cross(z, torch.tensor([1.0, 0, 0], dtype=z.dtype).expand_as(z), dim=1)
        alt2 = torch.cross(z, torch.tensor([0, 1.0, 0], dtype=z.dtype).expand_as(z), dim=1)
        alt = torch.where(alt.norm(dim=1, keepdim=True) > 0.1, alt, alt2)
        k = torch.where(anti.unsqueeze(1), alt / alt.norm(dim=1, keepdim=True), k)
    return k * excess.unsqueeze(1), excess


def solve_ik(arm: Arm, tcp_mm: np.ndarray, targets_mm, directions, q_init, q_ref=None,
             allow_rad=0.0, max_iter: int = 100, pos_tol_mm: float = 0.05, rot_tol_deg: float = 0.05,
             damping: float = 1e-3, lm: float = 0.1, max_step: float = 0.3,
             null_gain: float = 0.3, limit_zone_deg: float = 15.0, limit_gain: float = 0.5,
             clamp_margin_rad: float = 0.0, min_iter: int = 20, patience: int = 10,
             stop_fraction: float = 1.0) -> IKResult:
    """Batched DLS IK: put the TCP on ``targets_mm`` with its z axis within ``allow_rad`` of ``directions``.

    Each iteration: the 5-row task (:func:`_task`), the best iterate so far
    (:class:`_Best`), then one projected DLS step (:func:`_dls_step`).

    Args:
      arm, tcp_mm: the arm and its flange -> TCP transform (mm).
      targets_mm: ``(N, 3)`` TCP positions in the base frame, mm.
      directions: ``(N, 3)`` unit nozzle directions (TCP z axis).
      q_init: ``(N, dof)`` or ``(dof,)`` starting joint angles (rad): the warm start.
      q_ref: posture the null-space term pulls towards (default ``q_init``).
      allow_rad: scalar or ``(N,)`` cone half-angle within which the axis is free.
      max_iter: iteration cap; the loop stops early once every target converged.
      pos_tol_mm, rot_tol_deg: convergence tolerances.
      damping, lm: DLS damping ``lambda^2 = damping^2 + lm |e|^2`` (task in metres).
      max_step: largest joint change per iteration, rad.
      null_gain, limit_zone_deg, limit_gain: null-space posture pull and the
        joint-limit repulsion that starts ``limit_zone_deg`` from a limit.
      clamp_margin_rad: joints are kept this far inside their limits.
      min_iter: iterations run even when every target has converged, so the
        null-space term settles the posture (smooth postures along a path).
      patience: a target whose error has not dropped by 1 micrometre over this
        many iterations counts as stalled (unreachable); the loop ends when every
        target has converged or stalled.
      stop_fraction: also end once this fraction of the targets has converged
        (used by :func:`seed_posture`, which needs only some of its restarts).
    """
    targets = as_tensor(targets_mm) / 1000.0
    d = as_tensor(directions)
    B = targets.shape[0]
    n = arm.n_dof
    q = as_tensor(q_init)
    q = (q.expand(B, n) if q.dim() == 1 else q).clone()
    qr = q.clone() if q_ref is None else as_tensor(q_ref).expand(B, n).clone()
    allow = as_tensor(allow_rad).expand(B) if np.ndim(allow_rad) == 0 else as_tensor(allow_rad)
    tcp = as_tensor(tcp_mm).clone()
    tcp[:3, 3] /= 1000.0
    lo = as_tensor(arm.lower) + clamp_margin_rad
    hi = as_tensor(arm.upper) - clamp_margin_rad
    half = 0.5 * (hi - lo)
    zone = min(math.radians(limit_zone_deg), float(half.min()) * 0.5)
    q = torch.minimum(torch.maximum(q, lo), hi)
    best = _Best(q, pos_tol_mm / 1000.0, math.radians(rot_tol_deg))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small dense products: one thread is several times faster (and the same result)
    try:
        return _iterate(arm, tcp, targets, d, allow, q, qr, lo, hi, zone, best, max_iter, min_iter, patience,
                        stop_fraction, damping, lm, null_gain, limit_gain, max_step, pos_tol_mm, rot_tol_deg)
    finally:
        torch.set_num_threads(threads)


def _iterate(arm, tcp, targets, d, allow, q, qr, lo, hi, zone, best, max_iter, min_iter, patience, stop_fraction,
             damping, lm, null_gain, limit_gain, max_step, pos_tol_mm, rot_tol_deg) -> IKResult:
    """The DLS loop of :func:`solve_ik`."""
    it = 0
    with torch.no_grad():
        for it in range(1, max_iter + 1):
            T, J = tcp_pose_and_jacobian(arm, tcp, q)
            Jt, e, pos_err, excess = _task(T, J, targets, d, allow)
            done, stalled = best.update(q, pos_err, excess, patience)
            if it >= min_iter and (bool((done | stalled).all())
                                   or float(done.to(DTYPE).mean()) >= stop_fraction):
                break
            q = _dls_step(q, Jt, e, qr, lo, hi, zone, damping, lm, null_gain, limit_gain, max_step)
        T, _ = tcp_pose_and_jacobian(arm, tcp, best.q, need_jacobian=False)
        ep = (targets - T[:, :3, 3]).norm(dim=1)
        _, excess = axis_error(T[:, :3, 2], d, allow)
    Tmm = T.numpy().copy()
    Tmm[:, :3, 3] *= 1000.0
    pos_mm = ep.numpy() * 1000.0
    exc_deg = np.degrees(excess.numpy())
    return IKResult(q=best.q.numpy().copy(), tcp=Tmm, position_error_mm=pos_mm, axis_excess_deg=exc_deg,
                    converged=(pos_mm < pos_tol_mm) & (exc_deg < rot_tol_deg), iterations=it)


def _task(T: torch.Tensor, J: torch.Tensor, targets: torch.Tensor, d: torch.Tensor, allow: torch.Tensor):
    """The 5-row task at TCP poses ``T`` (m) with Jacobian ``J``: ``(Jt (B, 5, n), e (B, 5), pos_err, excess)``.

    Rows: the position error (3, m) and the nozzle-axis error outside the cone
    in the TCP x/y axes (2, rad scaled by :data:`ROT_SCALE_M`).
    """
    ep = targets - T[:, :3, 3]
    w, excess = axis_error(T[:, :3, 2], d, allow)
    x_ax, y_ax = T[:, :3, 0], T[:, :3, 1]
    er = torch.stack([(x_ax * w).sum(1), (y_ax * w).sum(1)], dim=1)
    Jw = J[:, 3:]
    Jr = torch.stack([(x_ax.unsqueeze(-1) * Jw).sum(1), (y_ax.unsqueeze(-1) * Jw).sum(1)], dim=1)
    Jt = torch.cat([J[:, :3], ROT_SCALE_M * Jr], dim=1)  # (B, 5, n)
    e = torch.cat([ep, ROT_SCALE_M * er], dim=1)  # (B, 5)
    return Jt, e, ep.norm(dim=1), excess


class _Best:
    """The best iterate per target so far (a converged one wins) and how long its error has stalled."""

    def __init__(self, q: torch.Tensor, pos_tol: float, rot_tol: float):
        B = q.shape[0]
        self.pos_tol, self.rot_tol = pos_tol, rot_tol
        self.q = q.clone()
        self.err = torch.full((B,), math.inf, dtype=DTYPE)
        self.pos = torch.full((B,), math.inf, dtype=DTYPE)
        self.rot = torch.full((B,), math.inf, dtype=DTYPE)
        self.mark = torch.full((B,), math.inf, dtype=DTYPE)
        self.stall = torch.zeros(B, dtype=torch.long)

    def update(self, q: torch.Tensor, pos_err: torch.Tensor, excess: torch.Tensor, patience: int):
        """Take the iterate ``q`` where it is better; returns ``(done, stalled)`` per target."""
        pos_tol, rot_tol = self.pos_tol, self.rot_tol
        err = pos_err + ROT_SCALE_M * excess
        now_ok = (pos_err < pos_tol) & (excess < rot_tol)
        better = (err < self.err) & ~((self.pos < pos_tol) & (self.rot < rot_tol)) | now_ok
        self.q = torch.where(better.unsqueeze(1), q, self.q)
        self.err = torch.where(better, err, self.err)
        self.pos = torch.where(better, pos_err, self.pos)
        self.rot = torch.where(better, excess, self.rot)
        done = (self.pos < pos_tol) & (self.rot < rot_tol)
        progressed = self.err < self.mark - 1e-6
        self.mark = torch.where(progressed, self.err, self.mark)
        self.stall = torch.where(progressed, torch.zeros_like(self.stall), self.stall + 1)
        return done, self.stall >= patience


def _dls_step(q, Jt, e, qr, lo, hi, zone: float, damping: float, lm: float, null_gain: float,
              limit_gain: float, max_step: float) -> torch.Tensor:
    """One damped-least-squares step (:func:`~jaxplan.robot.dls.dls_direction`) with the null-space posture pull
    and joint-limit repulsion, at most ``max_step`` rad per joint, clamped to ``[lo, hi]``."""
    lam2 = damping ** 2 + lm * (e * e).sum(1)
    # null space: posture pull + joint-limit repulsion
    g = -null_gain * (q - qr) + limit_push(q, lo, hi, zone, limit_gain)
    dq = dls_direction(Jt, e, g, lam2)
    scale = torch.clamp(dq.abs().amax(dim=1, keepdim=True) / max_step, min=1.0)
    q = q + dq / scale
    return torch.minimum(torch.maximum(q, lo), hi)


def joint_margin(arm: Arm, q: np.ndarray) -> np.ndarray:
    """``(N,)`` smallest distance of any joint to its limit, rad (negative = outside)."""
    q = np.atleast_2d(q)
    return np.min(np.minimum(q - arm.lower, arm.upper - q), axis=1)


def seed_posture(arm: Arm, tcp_mm, target_mm, direction, n_starts: int = 48, seed: int = 0,
                 allow_rad: float = 0.0, extra=None) -> tuple[np.ndarray, bool]:
    """A good starting posture for one target: random restarts, best joint margin wins.

    Deterministic (``torch.Generator`` seeded with ``seed``). The starts are
    the middle of the joint ranges, ``extra`` postures if given, and
    ``n_starts`` uniform samples inside the central 80 % of each joint range.
    Among the converged solutions the one with the largest (smallest + mean)
    relative joint margin wins (relative margin: 1 at mid-range, 0 at a limit).
    Returns ``(q, converged)``; when none converged, the one closest to the target.
    """
    gen = torch.Generator().manual_seed(seed)
    lo, hi = arm.lower, arm.upper
    u = torch.rand((n_starts, arm.n_dof), generator=gen, dtype=DTYPE).numpy()
    starts = [arm.mid()[None]]
    if extra is not None:
        starts.append(np.atleast_2d(extra))
    starts.append(lo + (hi - lo) * (0.1 + 0.8 * u))
    Q0 = np.concatenate(starts)
    k = len(Q0)
    res = solve_ik(arm, tcp_mm, np.repeat(np.atleast_2d(target_mm), k, 0), np.repeat(np.atleast_2d(direction), k, 0),
                   Q0, q_ref=np.repeat(arm.mid()[None], k, 0), allow_rad=allow_rad, max_iter=150,
                   stop_fraction=0.25)
    if res.converged.any():
        half = 0.5 * (hi - lo)
        rel = np.minimum(res.q - lo, hi - res.q) / half  # 1 at mid-range, 0 at a limit
        score = np.where(res.converged, rel.min(axis=1) + rel.mean(axis=1), -np.inf)
        i = int(np.argmax(score))
        return res.q[i], True
    i = int(np.argmin(res.position_error_mm + res.axis_excess_deg))
    return res.q[i], False


@dataclass
class PathIK:
    """IK along a whole path. ``result`` holds the per-waypoint solution;
    ``seed`` the posture every waypoint started from; ``allow_rad`` the cone
    each waypoint was finally solved with (0: tracked the planned direction),
    ``directions`` the axis of that cone (planned direction or negative normal)."""

    result: IKResult
    seed: np.ndarray
    allow_rad: np.ndarray
    directions: np.ndarray = None  # cone axis each waypoint was solved about
    held: np.ndarray = None  # (N,) bool: the waypoints whose planned direction was held (``solve_path``'s ``held``)


#: Half-angle (rad) a held waypoint's nozzle may leave its planned direction when the exact direction fails
#: (:func:`solve_path`'s ``held``: the clearing tilt's directions, whose clearance the whole cone would lose).
HOLD_RAD = math.radians(1.0)


@one_thread()
def solve_path(arm: Arm, tcp_mm, targets_mm, directions, cone_rad: float, q_seed=None,
               jump_bound_deg: float = DEFAULT.jump_bound_deg, stroke=None, max_iter: int = 100,
               pos_tol_mm: float = 0.05,
               n_starts: int = 48, seed: int = 0, normals=None, samples: int = 6, local: bool = True,
               q_init=None, q_fixed=None, held=None) -> PathIK:
    """Solve every waypoint of a path, the redundancy resolved over the whole path
    (:mod:`jaxplan.robot.redundancy`).

    1. Seeds: up to ``samples`` distant postures from random-restart IK at the waypoint nearest the
       path centroid (:func:`~jaxplan.robot.redundancy.seed_set`; ``q_seed``, when given, first).
    2. Samples: every waypoint solved from every seed, the null space pulled towards that seed (one
       batch); a sample that fails with the planned nozzle direction is solved again with the axis free
       inside 0.98 of the cone ``cone_rad`` around the negative surface normal (``normals``, unit,
       pointing away from the tissue; default: the cone is taken around ``directions``).
    3. The sequence of least joint motion by dynamic programming, no jump above ``jump_bound_deg``
       inside a ``stroke`` where avoidable (:func:`~jaxplan.robot.redundancy.viterbi`). Where it still
       jumps (every family leaves its branch there: a wrist joint at its limit), the graph is sampled
       denser: :data:`DENSIFY_SEEDS` more seed postures from random-restart IK at the waypoints on each
       side of (up to :data:`DENSIFY_AT` of) the jumps and at their strokes' first, middle and last
       waypoints become families of their own, and the search runs again (up to :data:`DENSIFY_ROUNDS`
       rounds).
       ``held`` (``(N,)`` bool: the clearing tilt's waypoints) holds the planned direction: there a failed
       sample is solved again inside :data:`HOLD_RAD` of it, and only if that fails too inside the cone.
    4. Repair: a waypoint of the chosen sequence that still jumps more than ``jump_bound_deg`` from its
       predecessor in the same stroke (:func:`~jaxplan.robot.trajectory.joint_jumps`) or failed is solved
       again from its predecessor's solution (up to 10 sweeps, each batched); the chosen joints are not
       smoothed.
    With ``q_init`` (``(N, dof)`` rad: a solution of this path before some of its segments were halved, the
    new waypoints' joints interpolated) steps 1-3 are skipped: every waypoint is solved from its ``q_init``
    (the null space pulled towards it), then repaired (step 4): the branch of the earlier solution is kept,
    so a fast but continuous motion shrinks with the spacing, while a flip stays a jump. ``q_fixed``
    (``(N,)`` bool, whole strokes, with ``q_init``): rows kept at their ``q_init`` (evaluated, not solved
    again: the DLS's null-space and limit terms would move them, and a stroke that kept the bound could
    jump); only the other strokes are solved and repaired (:func:`_continue`).

    5. A stroke that still jumps (with ``local`` and more than one stroke) is solved again alone, its seed
       postures from its own middle waypoint (:func:`_restroke`: the path-wide seeds sit at the path's
       centroid, far from a stroke at its edge); that solution replaces the stroke's where it jumps less
       and reaches at least as many waypoints.
    """
    from .redundancy import seed_set

    T = np.asarray(targets_mm, dtype=np.float64)
    D = np.asarray(directions, dtype=np.float64)
    N = len(T)
    stroke = np.zeros(N, dtype=int) if stroke is None else np.asarray(stroke)
    cone_axis = D.copy() if normals is None else -np.asarray(normals, dtype=np.float64)
    relax = 0.98 * cone_rad
    held = np.zeros(N, bool) if held is None else np.asarray(held, bool)
    if q_init is not None:
        Q0 = np.asarray(q_init, dtype=np.float64)
        res, allow = _continue(arm, tcp_mm, T, D, cone_axis, Q0, stroke, q_fixed, relax, jump_bound_deg, max_iter,
                               pos_tol_mm, held)
        return PathIK(result=res, seed=Q0[0], allow_rad=allow, directions=_solved_about(allow, held, cone_axis, D),
                      held=held)
    c = np.argmin(np.linalg.norm(T - T.mean(0), axis=1))
    seeds = seed_set(arm, tcp_mm, T[c], D[c], max(1, samples), n_starts=n_starts, seed=seed, extra=q_seed)
    if q_seed is None:
        q_seed = seeds[0]
    q_seed = np.asarray(q_seed, dtype=np.float64)
    Q, ok, res, allow = _families(arm, tcp_mm, T, D, cone_axis, seeds, stroke, relax, jump_bound_deg, max_iter,
                                  pos_tol_mm, held)
    if len(seeds) > 1:  # the planning graph: least joint motion over the families' samples
        res, allow = _graph(arm, tcp_mm, T, D, cone_axis, seeds, stroke, relax, jump_bound_deg, max_iter, pos_tol_mm,
                            n_starts, seed, Q, ok, res, allow, held)
    if local and len(seeds) > 1 and len(np.unique(stroke)) > 1:
        _restroke(arm, tcp_mm, res, allow, T, D, None if normals is None else np.asarray(normals, np.float64),
                  stroke, cone_rad, jump_bound_deg, max_iter, pos_tol_mm, n_starts, seed, samples, held)
    return PathIK(result=res, seed=q_seed, allow_rad=allow, directions=_solved_about(allow, held, cone_axis, D),
                  held=held)


def _solved_about(allow, held, cone_axis, D):
    """The axis of the cone each waypoint was solved in: its planned direction where it tracked it (``allow``
    0) or was held (inside :data:`HOLD_RAD`), else the cone's axis."""
    about = (allow > 0) & ~(held & (allow <= HOLD_RAD + 1e-12))
    return np.where(about[:, None], cone_axis, D)


def _restroke(arm, tcp_mm, res, allow, T, D, normals, stroke, cone_rad, jump_bound_deg, max_iter, pos_tol_mm,
              n_starts, seed, samples, held) -> None:
    """Every stroke of ``res`` that still jumps solved again alone (:func:`solve_path` on its waypoints, seeds at
    its own middle), taken in place where it has fewer jumps and no more unreached waypoints."""
    jump = joint_jumps(res.q, stroke, jump_bound_deg)[1]
    for s_id in np.unique(stroke[jump]):
        w = np.flatnonzero(stroke == s_id)
        sub = solve_path(arm, tcp_mm, T[w], D[w], cone_rad, jump_bound_deg=jump_bound_deg, stroke=stroke[w],
                         max_iter=max_iter, pos_tol_mm=pos_tol_mm, n_starts=n_starts, seed=seed,
                         normals=None if normals is None else normals[w], samples=samples, local=False,
                         held=held[w])
        r = sub.result
        n_new = int(joint_jumps(r.q, stroke[w], jump_bound_deg)[1].sum())
        if n_new < int(jump[w].sum()) and r.converged.sum() >= res.converged[w].sum():
            res.q[w], res.tcp[w], res.converged[w] = r.q, r.tcp, r.converged
            res.position_error_mm[w], res.axis_excess_deg[w] = r.position_error_mm, r.axis_excess_deg
            allow[w] = sub.allow_rad


def _graph(arm, tcp_mm, T, D, cone_axis, seeds, stroke, relax, jump_bound_deg, max_iter, pos_tol_mm, n_starts, seed,
           Q, ok, res, allow, held):
    """Steps 3-4 of :func:`solve_path` on the families' samples ``Q``, ``ok`` (``res``, ``allow`` over them,
    family-major): the least-motion sequence, the denser sampling where it jumps, the repair; ``(IKResult,
    allow)`` per waypoint."""
    from .redundancy import seed_set, viterbi

    N = len(T)
    bound = math.radians(jump_bound_deg)
    for _ in range(DENSIFY_ROUNDS + 1):
        pick = viterbi(Q, ok, stroke, bound)
        jump = joint_jumps(Q[np.arange(N), pick], stroke, jump_bound_deg)[1]
        at = np.flatnonzero(jump)
        if not len(at) or _ == DENSIFY_ROUNDS:
            break
        # denser sampling where the graph still jumps: seeds on both sides of each jump (Descartes samples
        # every waypoint; here the families that start there)
        at = at[np.linspace(0, len(at) - 1, min(len(at), DENSIFY_AT)).astype(int)]
        new = np.concatenate([seed_set(arm, tcp_mm, T[j], D[j], DENSIFY_SEEDS, n_starts=n_starts, seed=seed)
                              for j in _densify_at(stroke, at)])
        fresh = new[np.min(np.abs(new[:, None] - seeds[None]).max(axis=2), axis=1) > math.radians(5.0)]
        if not len(fresh):
            break
        seeds = np.r_[seeds, fresh]
        Q2, ok2, res2, allow2 = _families(arm, tcp_mm, T, D, cone_axis, fresh, stroke, relax, jump_bound_deg,
                                          max_iter, pos_tol_mm, held)
        Q, ok = np.concatenate([Q, Q2], axis=1), np.concatenate([ok, ok2], axis=1)
        res, allow = _concat(res, res2), np.r_[allow, allow2]
    sel = pick * N + np.arange(N)
    res = IKResult(q=res.q[sel], tcp=res.tcp[sel], position_error_mm=res.position_error_mm[sel],
                   axis_excess_deg=res.axis_excess_deg[sel], converged=res.converged[sel],
                   iterations=res.iterations)
    allow = allow[sel]
    _repair(arm, tcp_mm, res, allow, T, D, cone_axis, stroke, np.zeros(N, bool), jump_bound_deg, max_iter,
            pos_tol_mm, relax, held)
    return res, allow


#: Rounds of denser graph sampling where the least-motion sequence still jumps inside a stroke, the jumps
#: sampled per round (spread over them) and the seed postures taken on each side of each.
DENSIFY_ROUNDS = 3
DENSIFY_AT = 4
DENSIFY_SEEDS = 3


def _families(arm, tcp_mm, T, D, cone_axis, seeds, stroke, relax, jump_bound_deg, max_iter, pos_tol_mm, held):
    """The greedy path IK of every seed, batched (stroke ids apart, so no family joins another):
    ``(Q (N, K, dof), ok (N, K), IKResult over K * N rows (family-major), allow (K * N,))``."""
    N, K = len(T), len(seeds)
    span = int(stroke.max() - stroke.min()) + 1 if N else 1
    fam_stroke = np.concatenate([stroke - stroke.min() + k * (span + 1) for k in range(K)])
    first = np.zeros(K * N, bool)
    first[::N] = True
    res, allow = _greedy(arm, tcp_mm, np.tile(T, (K, 1)), np.tile(D, (K, 1)), np.tile(cone_axis, (K, 1)),
                         np.repeat(seeds, N, axis=0), fam_stroke, first, relax, jump_bound_deg, max_iter, pos_tol_mm,
                         np.tile(held, K))
    return res.q.reshape(K, N, -1).transpose(1, 0, 2), res.converged.reshape(K, N).T, res, allow


def _densify_at(stroke: np.ndarray, at: np.ndarray) -> list:
    """The waypoints the denser sampling seeds from for jumps at ``at``: each jump's, its predecessor's and
    its stroke's first, middle and last waypoint (a posture that holds over the whole stroke)."""
    out = []
    for i in at:
        w = np.flatnonzero(stroke == stroke[i])
        out += [int(i) - 1, int(i), int(w[0]), int(w[len(w) // 2]), int(w[-1])]
    return list(dict.fromkeys(out))


def _concat(a: IKResult, b: IKResult) -> IKResult:
    return IKResult(q=np.r_[a.q, b.q], tcp=np.r_[a.tcp, b.tcp], position_error_mm=np.r_[a.position_error_mm,
                    b.position_error_mm], axis_excess_deg=np.r_[a.axis_excess_deg, b.axis_excess_deg],
                    converged=np.r_[a.converged, b.converged], iterations=max(a.iterations, b.iterations))


def _continue(arm, tcp_mm, T, D, cone_axis, Q0, stroke, fixed, relax, jump_bound_deg, max_iter, pos_tol_mm, held):
    """:func:`_greedy` on the rows not ``fixed`` (whole strokes); the ``fixed`` rows kept at ``Q0`` (their pose
    and errors evaluated by one IK iteration's first, unmoved iterate). ``(IKResult, allow)``."""
    fixed = np.zeros(len(T), bool) if fixed is None else np.asarray(fixed, bool)
    free = np.flatnonzero(~fixed)
    keep = np.flatnonzero(fixed)
    if not len(keep):
        first = np.r_[True, np.diff(stroke) != 0]
        return _greedy(arm, tcp_mm, T, D, cone_axis, Q0, stroke, first, relax, jump_bound_deg, max_iter, pos_tol_mm,
                       held)
    res = _solve_chunked(arm, tcp_mm, T, D, Q0, Q0, 0.0, 1, pos_tol_mm)  # max_iter 1: the best iterate is Q0
    allow = np.zeros(len(T))
    if len(free):
        s = stroke[free]
        first = np.r_[True, (np.diff(s) != 0) | (np.diff(free) != 1)]
        sub, a = _greedy(arm, tcp_mm, T[free], D[free], cone_axis[free], Q0[free], s, first, relax, jump_bound_deg,
                         max_iter, pos_tol_mm, held[free])
        res.q[free], res.tcp[free], res.converged[free] = sub.q, sub.tcp, sub.converged
        res.position_error_mm[free], res.axis_excess_deg[free] = sub.position_error_mm, sub.axis_excess_deg
        allow[free] = a
    return res, allow


def _greedy(arm, tcp_mm, T, D, cone_axis, Q0, stroke, first, relax, jump_bound_deg, max_iter, pos_tol_mm, held):
    """Every row solved from its seed ``Q0`` (null space pulled towards it), failures again with the axis
    free in the cone (``held`` rows first inside :data:`HOLD_RAD` of their direction), then :func:`_repair`;
    ``(IKResult, allow)``. ``first``: rows that start a family (never warm-started from the row before)."""
    res = _solve_chunked(arm, tcp_mm, T, D, Q0, Q0, 0.0, max_iter, pos_tol_mm)
    allow = np.zeros(len(T))
    fail = np.flatnonzero(~res.converged & held)
    if len(fail) and relax > 0:  # held: near the planned direction first
        h = min(HOLD_RAD, relax)
        new = _solve_chunked(arm, tcp_mm, T[fail], D[fail], res.q[fail], Q0[fail], h, max_iter, pos_tol_mm)
        _take(res, allow, fail, new, _improves(res, fail, new), h)
    fail = np.flatnonzero(~res.converged)
    if len(fail) and relax > 0:
        new = _solve_chunked(arm, tcp_mm, T[fail], cone_axis[fail], res.q[fail], Q0[fail], relax, max_iter,
                             pos_tol_mm)
        _take(res, allow, fail, new, _improves(res, fail, new), relax)
    _repair(arm, tcp_mm, res, allow, T, D, cone_axis, stroke, first, jump_bound_deg, max_iter, pos_tol_mm, relax,
            held)
    return res, allow


def _repair(arm, tcp_mm, res, allow, T, D, cone_axis, stroke, first, jump_bound_deg, max_iter, pos_tol_mm,
            relax=0.0, held=None):
    """Warm start along the path (in place): a row whose joints jump more than ``jump_bound_deg`` from its
    predecessor in the same ``stroke``, or failed, is solved again from its predecessor's solution (up to
    10 sweeps, each batched); a jumping row with its nozzle free inside ``relax`` rad of the cone axis
    (the tilt inside the cone that keeps the joints nearest the predecessor's); a ``held`` row inside
    :data:`HOLD_RAD` of its planned direction instead."""
    bound = math.radians(jump_bound_deg)
    held = np.zeros(len(T), bool) if held is None else held
    for _ in range(10):
        jump = joint_jumps(res.q, stroke, jump_bound_deg)[1]
        prev_ok = np.r_[False, res.converged[:-1]] & ~first
        redo = np.flatnonzero((jump | ~res.converged) & prev_ok)
        if not len(redo):
            break
        q0 = res.q[redo - 1]
        a0 = np.maximum(allow[redo - 1], allow[redo])
        if relax > 0:  # a jump: the nozzle free inside the cone, the joints pulled to the predecessor's
            a0 = np.where(jump[redo], relax, a0)
        hr = held[redo]
        a0 = np.where(hr & (a0 > 0), np.minimum(a0, HOLD_RAD), a0)
        dirs = np.where((a0[:, None] > 0) & ~hr[:, None], cone_axis[redo], D[redo])
        new = _solve_chunked(arm, tcp_mm, T[redo], dirs, q0, q0, a0, max_iter, pos_tol_mm)
        smooth = np.abs(new.q - q0).max(axis=1) <= bound
        ok = (new.converged & smooth & (jump[redo] | ~res.converged[redo])) | (~jump[redo] & _improves(res, redo, new))
        if not len(_take(res, allow, redo, new, ok, a0)):
            break


#: Largest IK batch solved at once (larger batches run in chunks: the same result, better cache use).
CHUNK = 16384


def _solve_chunked(arm, tcp_mm, T, D, q0, qref, allow, max_iter, pos_tol_mm) -> IKResult:
    """:func:`solve_ik` over chunks of :data:`CHUNK` targets, concatenated."""
    allow = np.broadcast_to(np.asarray(allow, dtype=np.float64), (len(T),))
    parts = [solve_ik(arm, tcp_mm, T[a:a + CHUNK], D[a:a + CHUNK], q0[a:a + CHUNK], q_ref=qref[a:a + CHUNK],
                      allow_rad=np.array(allow[a:a + CHUNK]), max_iter=max_iter, pos_tol_mm=pos_tol_mm)
             for a in range(0, len(T), CHUNK)]
    if len(parts) == 1:
        return parts[0]
    return IKResult(q=np.concatenate([r.q for r in parts]), tcp=np.concatenate([r.tcp for r in parts]),
                    position_error_mm=np.concatenate([r.position_error_mm for r in parts]),
                    axis_excess_deg=np.concatenate([r.axis_excess_deg for r in parts]),
                    converged=np.concatenate([r.converged for r in parts]),
                    iterations=max(r.iterations for r in parts))


def _improves(res: IKResult, idx, new: IKResult) -> np.ndarray:
    """Where ``new`` (solved for ``res[idx]``) is better: converged where ``res`` is not, or a smaller
    error where neither converged."""
    old_err = res.position_error_mm[idx] + res.axis_excess_deg[idx]
    new_err = new.position_error_mm + new.axis_excess_deg
    return (new.converged & ~res.converged[idx]) | (~res.converged[idx] & (new_err < old_err - 1e-9))


def _take(res: IKResult, allow: np.ndarray, idx, new: IKResult, ok, allow_value) -> np.ndarray:
    """Copy ``new[ok]`` into ``res[idx[ok]]`` (and its cone into ``allow``); the indices taken."""
    sel = idx[ok]
    for name in ("q", "tcp", "position_error_mm", "axis_excess_deg", "converged"):
        getattr(res, name)[sel] = getattr(new, name)[ok]
    allow[sel] = np.broadcast_to(allow_value, idx.shape)[ok]
    return sel
