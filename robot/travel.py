"""The moves between strokes, as the G-code runs them, IK-checked: lift, across, descend (mm, degrees).

A travel move from the last waypoint ``e`` of a stroke to the first ``s`` of the next (the G-code's
``; travel`` block, :mod:`jaxplan.robot.export`) lifts ``lift`` mm back along ``e``'s nozzle axis keeping ``e``'s
orientation (:func:`lift_axes`: where the nozzle is tilted off the normal, a lift along the normal would move
the needle sideways into what the tilt cleared), goes straight across to ``lift`` above ``s`` (the orientation turning from ``e``'s to
``s``'s, slerp) and descends onto ``s`` along its nozzle axis with ``s``'s orientation; ``lift`` is the travel clearance plus,
between layers, the layer height. The program's ``; approach`` (from above the first waypoint) and
``; retract`` (lift off the last) are checked the same way. Each move is sampled at most
:data:`STEP_MM` apart and :data:`STEP_DEG` of turning, and every sample solved for the full 6-D TCP
pose the G-code gives (position and orientation, damped least squares on the arm's Jacobian), warm
started from the sample before: forwards from ``e``'s joints over the lift and across, backwards from
``s``'s joints over the descent, meeting at the pose above ``s``; where that chain does not reach every
lifted sample, the move is solved the other way round (the lift forwards, the descent and the move across
backwards from ``s``'s joints, meeting above ``e``: the same poses, another joint path), then both ways at
the other lifts of :data:`OTHER_LIFTS` (the move's ``lift_mm``; the G-code lifts it so, :meth:`Travel.lifts`),
then meeting inside the move across (:func:`_meet_inside`); a move none of these reaches is tried all those ways
again with the arm's self-motion pushing its joints off their limits (:data:`LIMIT_GAIN`: a stroke that ends with a
joint at its limit, where the plain chain stops; the move's ``off_limits``); a move that starts or ends with a
joint within :data:`LIMIT_ZONE_DEG` of its limit is tried with the self-motion first, then plainly.
A sample is *reached* when the TCP is
within ``pos_tol_mm`` and :data:`ROT_TOL_DEG` of it inside the joint limits; a *jump* is a joint step
above ``jump_bound_deg`` between neighbouring samples (or from the waypoint); ``reconfigure_deg`` is
the largest joint difference of the two chains where they meet (the arm changes posture there, lifted:
the path-wide redundancy resolution allows a new posture after a travel move).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .threads import one_thread

#: Largest distance (mm) and orientation change (deg) between the samples of a travel move.
STEP_MM = 1.0
STEP_DEG = 1.0
#: Orientation tolerance of a reached sample, deg.
ROT_TOL_DEG = 0.05


@dataclass(frozen=True)
class Travel:
    """The sampled travel moves of a path (module doc).

    Attributes:
      points, rotations: ``(K, 3)`` TCP positions (mm) and ``(K, 3, 3)`` orientations of every sample.
      q: ``(K, dof)`` joint angles (rad) solved there.  reached: ``(K,)``.
      move: ``(K,)`` which move a sample belongs to; ``moves``: per move ``{kind, from, to, n_samples,
        reached, max_step_deg, reconfigure_deg}`` (``kind``: travel, approach, retract; ``from``/``to``:
        waypoint indices).
      step_deg: ``(K,)`` joint step (deg) into each sample from its predecessor on its chain.
      deposit_mm: ``(K,)`` the deposit coordinate of each sample (:class:`~jaxplan.robot.collision.Beads`):
        what is printed before it.
      blocks: ``{i: (positions (n, 3) mm, orientations (n, 3, 3))}``: the poses of the ``G0`` lines of the
        G-code's travel block onto waypoint ``i`` (the lift, across, descent, and where the arm changes
        posture lifted, the poses of that joint-space move, :func:`posture_change`).
    """

    points: np.ndarray
    rotations: np.ndarray
    q: np.ndarray
    reached: np.ndarray
    move: np.ndarray
    moves: list
    step_deg: np.ndarray
    deposit_mm: np.ndarray
    blocks: dict | None = None

    def lifts(self) -> dict:
        """``{i: lift mm}``: the travel moves onto waypoint ``i`` lifted otherwise than the default (solved at
        another lift, :func:`_other_way_round`), for the G-code's travel block."""
        return {int(m["to"]): float(m["lift_mm"]) for m in self.moves if m.get("lift_changed")}

    def vias(self) -> dict:
        """``{i: mm}``: the travel moves onto waypoint ``i`` routed through a via pose that high
        (:mod:`jaxplan.robot.via`), for the G-code's travel block."""
        return {int(m["to"]): float(m["via_mm"]) for m in self.moves if m.get("via_mm") is not None}

    def block_lengths(self, path) -> dict:
        """``{i: mm}``: the length of the travel block onto waypoint ``i`` as written (from the last waypoint
        reached through its ``G0`` poses)."""
        out = {}
        for m in self.moves:
            b = (self.blocks or {}).get(m["to"]) if m["kind"] == "travel" else None
            if b is not None:
                X = np.r_[path.points[int(m["from"])][None], b[0]]
                out[int(m["to"])] = float(np.linalg.norm(np.diff(X, axis=0), axis=1).sum())
        return out

    def summary(self, jump_bound_deg: float) -> dict:
        bad = [m for m in self.moves if not m["reached"]]
        jumps = [m for m in self.moves if m["max_step_deg"] > jump_bound_deg]
        return {"n_moves": len(self.moves), "n_samples": int(len(self.points)), "n_unreached": len(bad),
                "n_jumps": len(jumps),
                "max_step_deg": round(float(self.step_deg.max(initial=0.0)), 3),
                "max_reconfigure_deg": round(max((m["reconfigure_deg"] for m in self.moves), default=0.0), 3),
                "n_posture_changes": sum(m.get("posture_change_samples", 0) > 0 for m in self.moves),
                "n_met_inside": sum(m.get("solved") == "meeting inside the move across" for m in self.moves),
                "n_off_limits": sum(bool(m.get("off_limits")) for m in self.moves),
                "n_via": sum(m.get("via_mm") is not None for m in self.moves),
                "n_joint_route": sum(m.get("solved") == "joint route" for m in self.moves),
                "unreached": bad[:10], "jumps": jumps[:10]}


def lift_axes(R) -> np.ndarray:
    """``(N, 3)`` unit: the direction each waypoint's nozzle lifts off along, back along its own axis (``-R[:, :, 2]``,
    the TCP z pointing into the tissue). Retracting along its own axis the tool stays inside the volume its pose
    on the waypoint fills (each part behind the needle is wider than it), so a lift clears what the waypoint
    clears."""
    U = -np.asarray(R, np.float64)[:, :, 2]
    return U / np.linalg.norm(U, axis=1, keepdims=True)


def _slerp(R0, R1, n):
    from scipy.spatial.transform import Rotation, Slerp

    return Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([R0, R1])))(np.linspace(0, 1, n)).as_matrix()


def _angle_deg(R0, R1) -> float:
    c = (np.trace(R0.T @ R1) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def line_samples(p0, p1, R0, R1, include_start: bool, long_way: bool = False):
    """Samples from ``p0, R0`` to ``p1, R1`` (the end included), at most STEP_MM / STEP_DEG apart; the
    orientation turns the short way (slerp), or with ``long_way`` about the same axis the other way round
    (``360 - angle`` degrees)."""
    ang = _angle_deg(R0, R1)
    turn = 360.0 - ang if long_way and ang > 1e-9 else ang
    n = max(1, int(math.ceil(max(np.linalg.norm(p1 - p0) / STEP_MM, turn / STEP_DEG))))
    u = np.linspace(0.0, 1.0, n + 1)
    if long_way and ang > 1e-9:
        from scipy.spatial.transform import Rotation

        rv = Rotation.from_matrix(R0.T @ R1).as_rotvec()
        rv *= (math.radians(ang) - 2.0 * math.pi) / math.radians(ang)
        R = np.stack([R0 @ Rotation.from_rotvec(x * rv).as_matrix() for x in u])
    else:
        R = _slerp(R0, R1, n + 1) if ang > 1e-9 else np.repeat(R0[None], n + 1, axis=0)
    P = p0[None] + u[:, None] * (p1 - p0)[None]
    k = 0 if include_start else 1
    return P[k:], R[k:]


def chain_targets(targets: list, j: int) -> tuple[np.ndarray, np.ndarray]:
    """The chains' ``j``-th targets of :func:`solve_chains`: ``P`` (B, 3) in metres and ``R`` (B, 3, 3); a chain
    shorter than ``j + 1`` repeats its last (an empty one the origin, unrotated)."""
    P = np.stack([t[0][min(j, len(t[0]) - 1)] if len(t[0]) else np.zeros(3) for t in targets]) / 1000.0
    R = np.stack([t[1][min(j, len(t[1]) - 1)] if len(t[1]) else np.eye(3) for t in targets])
    return P, R


def keep_sample(out, targets: list, j: int, q: np.ndarray, pe: np.ndarray, E: np.ndarray) -> None:
    """Write sample ``j``'s joints ``q``, position errors ``pe`` (mm) and rotation errors (deg, from ``E = Rt R^T``)
    into :func:`solve_chains`' per-chain ``out`` lists ``(q, position error, rotation error)``."""
    re = np.degrees(np.arccos(np.clip((np.trace(E, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    for b, t in enumerate(targets):
        if j < len(t[0]):
            out[0][b][j], out[1][b][j], out[2][b][j] = q[b], pe[b], re[b]


@one_thread()
def solve_chains(arm, tcp_mm, q0: np.ndarray, targets: list, iters: int = 40, limit_gain: float = 0.0):
    """Warm-started 6-D DLS along each chain: ``q0`` (B, dof) and per chain a list of (P (n, 3) mm,
    R (n, 3, 3)); returns per chain ``q`` (n, dof), position error (mm) and rotation error (deg). With
    ``limit_gain`` the redundant arm's self-motion (the task's null space) pushes the joints away from their
    limits where they come within :data:`LIMIT_ZONE_DEG` of one (a joint pinned at its limit stops the
    clamped step short of the pose). Up to :data:`jaxplan.robot.smallkin.SMALL_MAX_BATCH` chains of a plain serial
    arm take :func:`jaxplan.robot.smallkin.solve_chains_small` (the same bits, fewer torch dispatches)."""
    import torch

    from . import smallkin
    from .arm import DTYPE
    from .dls import dls_direction, limit_push
    from .ik import ROT_SCALE_M, tcp_pose_and_jacobian
    from .kin import for_arm

    tcp = torch.as_tensor(np.asarray(tcp_mm, np.float64), dtype=DTYPE).clone()
    tcp[:3, 3] /= 1000.0
    out = ([np.zeros((len(t[0]), arm.n_dof)) for t in targets], [np.zeros(len(t[0])) for t in targets],
           [np.zeros(len(t[0])) for t in targets])
    kin = for_arm(arm)
    if kin is not None and kin.plain and len(targets) <= smallkin.SMALL_MAX_BATCH:  # the same bits, fewer dispatches
        smallkin.solve_chains_small(smallkin.SmallKinematics(kin, tcp), arm.lower, arm.upper, q0, targets, iters,
                                    limit_gain, LIMIT_ZONE_DEG, ROT_SCALE_M, out)
        return out
    lo = torch.as_tensor(arm.lower, dtype=DTYPE)
    hi = torch.as_tensor(arm.upper, dtype=DTYPE)
    q = torch.as_tensor(np.asarray(q0, np.float64), dtype=DTYPE).clone()
    for j in range(max((len(t[0]) for t in targets), default=0)):
        P, R = chain_targets(targets, j)
        Pt, Rt = torch.as_tensor(P, dtype=DTYPE), torch.as_tensor(R, dtype=DTYPE)
        for _ in range(iters):
            T, J = tcp_pose_and_jacobian(arm, tcp, q)
            dp = Pt - T[:, :3, 3]
            E = Rt @ T[:, :3, :3].transpose(1, 2)
            w = 0.5 * torch.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], dim=1)
            e = torch.cat([dp, ROT_SCALE_M * w], dim=1)
            if float(dp.norm(dim=1).max()) < 1e-6 and float(w.norm(dim=1).max()) < 1e-6:
                break
            Js = torch.cat([J[:, :3], ROT_SCALE_M * J[:, 3:]], dim=1)
            lam2 = 1e-8 + 0.1 * (e * e).sum(1)
            if limit_gain:  # the self-motion off the limits: the DLS step with a null-space term
                dq = dls_direction(Js, e, limit_push(q, lo, hi, math.radians(LIMIT_ZONE_DEG), limit_gain), lam2)
            else:
                A = Js @ Js.transpose(1, 2) + lam2.view(-1, 1, 1) * torch.eye(6, dtype=DTYPE)
                dq = (Js.transpose(1, 2) @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)
            scale = torch.clamp(dq.abs().amax(dim=1, keepdim=True) / 0.2, min=1.0)
            q = torch.minimum(torch.maximum(q + dq / scale, lo), hi)
        T, _ = tcp_pose_and_jacobian(arm, tcp, q, need_jacobian=False)
        pe = (T[:, :3, 3] - Pt).norm(dim=1).numpy() * 1000.0
        keep_sample(out, targets, j, q.numpy(), pe, (Rt @ T[:, :3, :3].transpose(1, 2)).numpy())
    return out


#: Null-space gain (rad per iteration at the limit) of the tries of a travel move left unreached by the plain
#: chains (:func:`solve_chains`'s ``limit_gain``).
LIMIT_GAIN = 0.02
#: Distance from a joint limit (deg) inside which :func:`solve_chains`'s ``limit_gain`` pushes the joint back.
LIMIT_ZONE_DEG = 10.0


def _near_limit(arm, q) -> bool:
    """Whether a joint of ``q`` (rad) is within :data:`LIMIT_ZONE_DEG` of its limit."""
    zone = math.radians(LIMIT_ZONE_DEG)
    return bool(((np.asarray(q) - arm.lower < zone) | (arm.upper - np.asarray(q) < zone)).any())


def joint_time(qq, vlim) -> float:
    """The least time (s) the joints ``qq`` (rad, a chain's samples in order, its start first) take along the
    chain at their speed limits ``vlim``: the slowest joint's time over each step, summed."""
    return float((np.abs(np.diff(qq, axis=0)) / vlim[None, :]).max(axis=1, initial=0.0).sum())


#: Joint motion (deg, the largest joint) between the G-code's ``G0`` poses of a posture change.
G0_STEP_DEG = 5.0
#: Samples (each at most STEP_DEG of turning) between the G-code's ``G0`` poses of a move across that meets
#: inside (:func:`_meet_inside`): a move across turning the long way round is written in pieces that each turn
#: less than 180 degrees, so that every ``G0`` turns the way the joints do.
TURN_G0_SAMPLES = 45


def _every(n: int) -> np.ndarray:
    """Indices of every :data:`TURN_G0_SAMPLES`-th of ``n`` samples and the last."""
    return np.unique(np.r_[np.arange(TURN_G0_SAMPLES - 1, n, TURN_G0_SAMPLES), n - 1]) if n else np.zeros(0, int)


def posture_change(arm, tcp_mm, qa, qb, above_deg: float = 10.0):
    """The lifted posture change where a travel move's two chains meet (joints ``qa`` -> ``qb``, rad, unequal
    by more than :data:`STEP_DEG`): a joint-space move, linear in the joints (inside the limits, as both ends
    are), sampled every :data:`STEP_DEG` of its largest joint; ``(q (n, dof), TCP positions (n, 3) mm,
    orientations (n, 3, 3), joint step into each (n,) deg)`` of the samples between the ends (the end
    ``qb`` is the other chain's last sample), or None when the postures differ by ``above_deg`` or less (one
    step, as between neighbouring samples)."""
    d = float(np.degrees(np.abs(qb - qa).max()))
    n = int(math.ceil(d / STEP_DEG))
    if n <= 1 or d <= above_deg:
        return None
    u = np.arange(1, n)[:, None] / n
    Q = qa[None] + u * (qb - qa)[None]
    T = tcp_poses(arm, tcp_mm, Q)
    return Q, T[:, :3, 3], T[:, :3, :3], np.full(len(Q), d / n)


@one_thread()
def tcp_poses(arm, tcp_mm, Q) -> np.ndarray:
    """TCP poses ``(n, 4, 4)`` (positions in mm) at joints ``Q`` ``(n, dof)`` rad."""
    import torch

    from .arm import DTYPE
    from .ik import tcp_pose_and_jacobian

    tcp = torch.as_tensor(np.asarray(tcp_mm, np.float64), dtype=DTYPE).clone()
    tcp[:3, 3] /= 1000.0
    T = tcp_pose_and_jacobian(arm, tcp, torch.as_tensor(np.asarray(Q), dtype=DTYPE), need_jacobian=False)[0].numpy()
    T[:, :3, 3] *= 1000.0
    return T


def _meet_inside(arm, tcp_mm, q, alt, chains, info, cq, cp, cr, pos_tol_mm, G, own_mm, moves,
                 limit_gain: float = 0.0) -> dict:
    """A travel move that neither way round reaches at any lift (:func:`_other_way_round`): every sample of
    it (lift, across, descent) solved forwards from the stroke's end and backwards from the next stroke's
    start, and the two chains meet at the neighbouring samples of the move across (or its ends above the two
    waypoints) where the forward chain has reached every sample before and the backward chain every one
    after, at the pair where their postures differ least; the posture change there is a lifted joint-space
    move (:func:`posture_change`). Tried at the lifts of :data:`OTHER_LIFTS` in order, at each the move
    across turning the short way, then the long way round (a wrist joint that cannot turn past its limit turns
    the other way); taken in place (``limit_gain``: :func:`solve_chains`'s). Returns ``{move: (across poses
    before the meeting (n, 3), (n, 3, 3), those after it)}`` for the G-code's travel block."""
    bad = sorted({m for c, (m, _p, _g) in enumerate(info) if m in alt and not _reached(cp[c], cr[c], pos_tol_mm).all()})
    inside: dict = {}
    for f, long_way in [(f, w) for f in OTHER_LIFTS for w in (False, True)]:
        if not bad:
            break
        new, starts, where = [], [], []
        for m in bad:
            prev, i, lift, P, N, R = alt[m]
            up, across, down = _move_samples(P, N, R, prev, i, f * lift, long_way)
            X = np.r_[up[0], across[0], down[0][::-1][1:]]
            RX = np.r_[up[1], across[1], down[1][::-1][1:]]
            new += [(X, RX), (X[::-1], RX[::-1])]
            starts += [q[prev], q[i]]
            where.append((m, prev, len(up[0]), len(across[0]), f * lift))
        aq, ap, ar = solve_chains(arm, tcp_mm, np.stack(starts), new, limit_gain=limit_gain)
        for k, (m, prev, n_up, n_ac, lift) in enumerate(where):
            X, RX = new[2 * k]
            n = len(X)
            rf = _reached(ap[2 * k], ar[2 * k], pos_tol_mm)
            rb = _reached(ap[2 * k + 1], ar[2 * k + 1], pos_tol_mm)[::-1]
            a = int(np.argmin(rf)) if not rf.all() else n  # leading samples the forward chain reaches
            b = int(np.argmin(rb[::-1])) if not rb.all() else n  # trailing samples the backward chain reaches
            qb = aq[2 * k + 1][::-1]
            ks = [j for j in range(max(n_up - 1, n - b - 1), min(a - 1, n_up + n_ac - 2) + 1)]
            if not ks:
                continue
            j = min(ks, key=lambda j: float(np.abs(aq[2 * k][j] - qb[j + 1]).max()))
            cf, cb = [c for c, inf in enumerate(info) if inf[0] == m]
            chains[cf], chains[cb] = (X[:j + 1], RX[:j + 1]), (X[j + 1:][::-1], RX[j + 1:][::-1])
            info[cf] = (m, "fwd", np.r_[np.full(n_up, G[prev]), np.full(j + 1 - n_up, G[prev] + own_mm)])
            info[cb] = (m, "bwd", np.full(n - j - 1, G[prev] + own_mm))
            cq[cf], cp[cf], cr[cf] = aq[2 * k][:j + 1], ap[2 * k][:j + 1], ar[2 * k][:j + 1]
            cq[cb], cp[cb], cr[cb] = aq[2 * k + 1][:n - j - 1], ap[2 * k + 1][:n - j - 1], ar[2 * k + 1][:n - j - 1]
            moves[m]["lift_changed"] = bool(f != 1.0 or moves[m]["lift_changed"])
            moves[m]["lift_mm"] = lift
            moves[m]["solved"] = "meeting inside the move across"
            moves[m]["off_limits"] = bool(limit_gain)
            moves[m]["meet_sample"] = int(j - n_up + 1)
            moves[m]["across_turn"] = "the long way round" if long_way else "the short way"
            inside[m] = (X[n_up:j + 1], RX[n_up:j + 1], X[j + 1:n_up + n_ac], RX[j + 1:n_up + n_ac])
            bad.remove(m)
    return inside


def _reached(cp, cr, pos_tol_mm) -> np.ndarray:
    return (cp <= pos_tol_mm) & (cr <= ROT_TOL_DEG)


def _move_samples(P, N, R, prev, i, lift, long_way: bool = False):
    """``(up, across, down)``: the samples (:func:`line_samples`) of the travel move from waypoint ``prev`` to ``i``
    lifted ``lift`` mm along ``N`` (their :func:`lift_axes`; module doc; ``long_way``: the move across turns the other way)."""
    L1, L2 = P[prev] + lift * N[prev], P[i] + lift * N[i]
    return (line_samples(P[prev], L1, R[prev], R[prev], False), line_samples(L1, L2, R[prev], R[i], False, long_way),
            line_samples(P[i], L2, R[i], R[i], False))


#: The lifts (times the move's own) a travel move the arm does not reach is tried at again, in order: higher
#: first (farther from the patient and the beads), then lower (a move at the edge of the reach).
OTHER_LIFTS = (1.0, 1.5, 2.0, 0.5, 0.25)


def _other_way_round(arm, tcp_mm, q, alt, chains, q0, info, cq, cp, cr, pos_tol_mm, G, own_mm, moves,
                     limit_gain: float = 0.0) -> None:
    """A travel move whose lifted samples the forward chain (lift and across, from the stroke's end) does not
    reach is solved the other way round (the lift alone forwards, the descent and the move across backwards
    from the next stroke's start, meeting above the stroke's end: the same TCP poses, another joint path), then
    both ways at the other lifts of :data:`OTHER_LIFTS` (the G-code lifts it as ``moves[m]["lift_mm"]`` says);
    the first that reaches every sample is taken in place (``chains``, ``info`` and the solutions). With
    ``limit_gain`` (:func:`solve_chains`'s) the forward chain at the move's own lift is tried too."""
    bad = {m for c, (m, _part, _g) in enumerate(info) if m in alt and not _reached(cp[c], cr[c], pos_tol_mm).all()}
    fwd = {m: c for c, (m, part, _g) in enumerate(info) if m in bad and part == "fwd"}
    bwd = {m: c for c, (m, part, _g) in enumerate(info) if m in bad and part == "bwd"}
    for f in OTHER_LIFTS:
        for back in ((True,) if f == 1.0 and not limit_gain else (False, True)):  # the first solve: forwards
            if not bad:
                return
            new, starts, where = [], [], []
            for m in sorted(bad):
                prev, i, lift, P, N, R = alt[m]
                up, across, down = _move_samples(P, N, R, prev, i, f * lift)
                if back:
                    new += [up, (np.r_[down[0], across[0][:-1][::-1], up[0][-1:]],
                                 np.r_[down[1], across[1][:-1][::-1], up[1][-1:]])]
                else:
                    new += [(np.r_[up[0], across[0]], np.r_[up[1], across[1]]), down]
                starts += [q[prev], q[i]]
                where.append((m, prev, len(new[-2][0]), len(new[-1][0]), back, f * lift))
            aq, ap, ar = solve_chains(arm, tcp_mm, np.stack(starts), new, limit_gain=limit_gain)
            for k, (m, prev, n_a, n_b, bk, lift) in enumerate(where):
                a, b = 2 * k, 2 * k + 1
                if not (_reached(ap[a], ar[a], pos_tol_mm).all() and _reached(ap[b], ar[b], pos_tol_mm).all()):
                    continue
                cf, cb = fwd[m], bwd[m]
                chains[cf], chains[cb] = new[a], new[b]
                n_up = n_a if bk else len(_move_samples(*alt[m][3:], prev, alt[m][1], lift)[0][0])
                g_f = np.r_[np.full(n_up, G[prev]), np.full(n_a - n_up, G[prev] + own_mm)]
                info[cf] = (m, "fwd", g_f)
                info[cb] = (m, "bwd", np.full(n_b, G[prev] + own_mm))
                cq[cf], cp[cf], cr[cf] = aq[a], ap[a], ar[a]
                cq[cb], cp[cb], cr[cb] = aq[b], ap[b], ar[b]
                moves[m]["lift_changed"] = bool(f != 1.0 or moves[m]["lift_changed"])
                moves[m]["lift_mm"] = lift
                moves[m]["solved"] = "other way round" if bk else "forward"
                moves[m]["off_limits"] = bool(limit_gain)
                bad.discard(m)


def _retried(arm, tcp_mm, q, alt, chains, q0, info, sol, pos_tol_mm, G, own_mm, moves) -> dict:
    """The moves of ``alt`` the first solve left unreached, tried again in place (``sol``: its ``(cq, cp, cr)``):
    the other way round and at the other lifts (:func:`_other_way_round`), then meeting inside
    (:func:`_meet_inside`), plainly, then the same with the joints pushed off their limits (:data:`LIMIT_GAIN`: a
    joint pinned at its limit stops the chain); a move off or onto a joint within :data:`LIMIT_ZONE_DEG` of its
    limit the other way round (the self-motion first). Returns :func:`_meet_inside`'s ``{move: ...}``."""
    cq, cp, cr = sol
    inside: dict = {}
    zone = {m: v for m, v in alt.items() if _near_limit(arm, q[v[0]]) or _near_limit(arm, q[v[1]])}
    for part, gains in (({m: v for m, v in alt.items() if m not in zone}, (0.0, LIMIT_GAIN)), (zone, (LIMIT_GAIN, 0.0))):
        for gain in gains if part else ():
            _other_way_round(arm, tcp_mm, q, part, chains, q0, info, cq, cp, cr, pos_tol_mm, G, own_mm, moves, gain)
            inside.update(_meet_inside(arm, tcp_mm, q, part, chains, info, cq, cp, cr, pos_tol_mm, G, own_mm, moves,
                                       gain))
    return inside


def posture_record(mo: dict, qa, b_end, pc, vlim, Xs: list, Rs: list) -> None:
    """Record on the travel move ``mo`` the lifted posture change ``pc`` (:func:`posture_change`'s, from joints
    ``qa`` to ``b_end = (position, orientation, joints)``, the other chain's end): its samples' count, joint step and
    time, and its ``G0`` poses appended to the block's ``Xs``, ``Rs`` (every :data:`G0_STEP_DEG` and onto ``b_end``)
    with ``posture_lines``, ``posture_u``, ``posture_dq``, ``posture_q`` for the timing
    (:func:`jaxplan.robot.timing.posture_feeds`)."""
    Qc, Pc_, Rc_, steps_c = pc
    mo["n_samples"] += len(Qc)
    mo["posture_change_samples"] = len(Qc)
    mo["max_step_deg"] = round(max(mo["max_step_deg"], float(steps_c.max(initial=0.0))), 3)
    t_pc = joint_time(np.r_[qa[None], Qc, b_end[2][None]], vlim)
    mo["joint_time_s"] += t_pc
    mo["posture_joint_time_s"] = round(t_pc, 6)
    every = max(1, int(round(G0_STEP_DEG / STEP_DEG)))
    k0 = len(Xs)  # the G0 lines into the posture change's poses and onto the other chain's end
    Xs += list(Pc_[every - 1::every])
    Rs += list(Rc_[every - 1::every])
    Xs.append(b_end[0]), Rs.append(b_end[1])
    n_pc = len(Qc) + 1  # the joint-space move's steps
    mo["posture_lines"] = [k0, len(Xs)]
    mo["posture_u"] = [float(u) for u in np.r_[np.arange(every, n_pc, every)[:len(Pc_[every - 1::every])], n_pc]
                       / n_pc]
    mo["posture_dq"] = [float(v) for v in b_end[2] - qa]
    mo["posture_q"] = [[float(v) for v in qa], [float(v) for v in b_end[2]]]  # its two ends, rad


def _blocks(arm, tcp_mm, moves, chains, info, cq, q0, PNR, G, own_mm, vlim, inside, posture_change_deg, out) -> dict:
    """The G-code's travel block of every travel move (:attr:`Travel.blocks`): lift, the across poses of a
    meeting inside (:func:`_meet_inside`), the posture change's poses (:func:`posture_change`, its samples
    appended to the sample lists ``out`` = ``(points, rotations, q, reached, move, step, deposit)``), above the
    next waypoint, onto it."""
    P, N, R = PNR
    pts, rots, qs, reached, mv, steps, dep = out
    blocks = {}
    for m, mo in enumerate(moves):
        if mo["kind"] != "travel":
            continue
        cf, cb = [c for c, inf in enumerate(info) if inf[0] == m]
        a_end = (chains[cf][0][-1], chains[cf][1][-1], cq[cf][-1]) if len(chains[cf][0]) else (P[mo["from"]], R[mo["from"]], q0[cf])
        b_end = (chains[cb][0][-1], chains[cb][1][-1], cq[cb][-1]) if len(chains[cb][0]) else (P[mo["to"]], R[mo["to"]], q0[cb])
        lift = float(mo["lift_mm"])
        L1, L2 = P[mo["from"]] + lift * N[mo["from"]], P[mo["to"]] + lift * N[mo["to"]]
        Xs, Rs = [L1], [R[mo["from"]]]
        seq = inside.get(m)
        if seq is not None:  # the across poses up to the meeting, every TURN_G0_SAMPLES samples and its last
            Xs += list(seq[0][_every(len(seq[0]))])
            Rs += list(seq[1][_every(len(seq[0]))])
        elif np.linalg.norm(a_end[0] - L1) > 1e-6:
            Xs.append(a_end[0]), Rs.append(a_end[1])
        pc = posture_change(arm, tcp_mm, a_end[2], b_end[2], posture_change_deg)
        if pc is not None:
            Qc, Pc_, Rc_, steps_c = pc
            pts.append(Pc_), rots.append(Rc_), qs.append(Qc), reached.append(np.ones(len(Qc), bool))
            steps.append(steps_c), mv.append(np.full(len(Qc), m))
            dep.append(np.full(len(Qc), G[mo["from"]] + own_mm))
            posture_record(mo, a_end[2], b_end, pc, vlim, Xs, Rs)
        if seq is not None:
            Xs += list(seq[2][_every(len(seq[2]))])
            Rs += list(seq[3][_every(len(seq[2]))])
        if np.linalg.norm(Xs[-1] - L2) > 1e-6:
            Xs.append(L2), Rs.append(R[mo["to"]])
        Xs.append(P[mo["to"]]), Rs.append(R[mo["to"]])
        blocks[int(mo["to"])] = (np.array(Xs), np.array(Rs))
    return blocks


def travel_moves(arm, tcp_mm, path, q: np.ndarray, R: np.ndarray, reachable: np.ndarray, clearance_mm: float,
                 pos_tol_mm: float, layer_lift_mm: float | None = None, deposit=None, own_mm: float = 0.0,
                 lift_mm: dict | None = None, posture_change_deg: float = 10.0) -> Travel:
    """Sample and solve every travel move of ``path`` (base frame, the export's resampled path) between
    reachable waypoints, and the approach and retract (module doc). ``q``, ``R``: the waypoints' joints and
    TCP orientations; ``deposit``: the waypoints' deposit coordinates (mm) or None; ``lift_mm``: ``{i: lift}``,
    the lift (mm) of the travel move onto waypoint ``i`` where it is not the default (a move lifted higher to
    clear the patient, :func:`jaxplan.robot.api.export_toolpath`); ``posture_change_deg``: where the two chains
    of a move meet with a joint difference above it (the jump bound), the arm's posture change there is a
    joint-space move, sampled, checked and written (:func:`posture_change`); below it, one step as any."""
    P, N = path.points, lift_axes(R)  # the lift directions: back along each nozzle's axis
    meta = path.meta or {}
    if layer_lift_mm is None:
        layer_lift_mm = meta.get("layer_height") or (meta.get("metrics") or {}).get("layer_height") or 0.0
    G = np.zeros(len(P)) if deposit is None else np.asarray(deposit, np.float64)
    ok = np.flatnonzero(reachable)
    chains, q0, info = [], [], []  # info: (move index, kind, part: "fwd"/"bwd", deposit)
    moves = []
    alt = {}  # travel move -> (from, to, lift, P, N, R): to sample it again (the other way round, other lifts)
    if len(ok):
        first, last = int(ok[0]), int(ok[-1])
        Ps, Rs = line_samples(P[first], P[first] + clearance_mm * N[first], R[first], R[first], False)
        moves.append({"kind": "approach", "from": None, "to": first})
        chains.append((Ps, Rs)), q0.append(q[first]), info.append((0, "bwd", G[first] - own_mm - 1.0))
        prev = first
        for i in ok[1:]:
            i = int(i)
            if i != prev + 1 or not path.printed[i]:
                lift = clearance_mm + (float(layer_lift_mm) if path.layer[i] != path.layer[prev] else 0.0)
                lift = float((lift_mm or {}).get(i, lift))
                up, across, down = _move_samples(P, N, R, prev, i, lift)
                m = len(moves)
                moves.append({"kind": "travel", "from": prev, "to": i, "lift_mm": lift,
                              "lift_changed": i in (lift_mm or {})})
                chains.append((np.r_[up[0], across[0]], np.r_[up[1], across[1]]))
                q0.append(q[prev])
                info.append((m, "fwd", np.r_[np.full(len(up[0]), G[prev]), np.full(len(across[0]), G[prev] + own_mm)]))
                chains.append(down), q0.append(q[i]), info.append((m, "bwd", G[prev] + own_mm))
                alt[m] = (prev, i, lift, P, N, R)
            prev = i
        Ps, Rs = line_samples(P[last], P[last] + clearance_mm * N[last], R[last], R[last], False)
        moves.append({"kind": "retract", "from": last, "to": None})
        chains.append((Ps, Rs)), q0.append(q[last]), info.append((len(moves) - 1, "fwd", G[last]))
    if not chains:
        z = np.zeros((0, 3))
        return Travel(z, np.zeros((0, 3, 3)), np.zeros((0, arm.n_dof)), np.zeros(0, bool), np.zeros(0, int), [],
                      np.zeros(0), np.zeros(0))
    cq, cp, cr = solve_chains(arm, tcp_mm, np.stack(q0), chains)
    inside = _retried(arm, tcp_mm, q, alt, chains, q0, info, (cq, cp, cr), pos_tol_mm, G, own_mm, moves)
    pts, rots, qs, reached, mv, steps, dep = [], [], [], [], [], [], []
    ends = {}
    vlim = np.where(np.isfinite(arm.velocity), np.asarray(arm.velocity, np.float64), 1e9)
    for c, ((Pc, Rc), (m, _part, g)) in enumerate(zip(chains, info)):
        qq = np.r_[q0[c][None], cq[c]]
        st = np.degrees(np.abs(np.diff(qq, axis=0)).max(axis=1))
        r_ok = _reached(cp[c], cr[c], pos_tol_mm)
        pts.append(Pc), rots.append(Rc), qs.append(cq[c]), reached.append(r_ok), steps.append(st)
        mv.append(np.full(len(Pc), m))
        dep.append(np.broadcast_to(np.asarray(g, np.float64), (len(Pc),)))
        mo = moves[m]
        mo["n_samples"] = mo.get("n_samples", 0) + len(Pc)
        mo["reached"] = bool(mo.get("reached", True) and r_ok.all())
        mo["max_step_deg"] = round(max(mo.get("max_step_deg", 0.0), float(st.max(initial=0.0))), 3)
        mo["joint_time_s"] = round(mo.get("joint_time_s", 0.0) + joint_time(qq, vlim), 6)
        ends.setdefault(m, []).append(cq[c][-1] if len(cq[c]) else q0[c])
    for m, mo in enumerate(moves):
        e = ends.get(m, [])
        mo["reconfigure_deg"] = round(float(np.degrees(np.abs(e[0] - e[1]).max())), 3) if len(e) == 2 else 0.0
        mo["meet_dq"] = [float(v) for v in ((e[0] - e[1]) if len(e) == 2 else np.zeros(arm.n_dof))]
    blocks = _blocks(arm, tcp_mm, moves, chains, info, cq, q0, (P, N, R), G, own_mm, vlim, inside, posture_change_deg,
                     (pts, rots, qs, reached, mv, steps, dep))
    return Travel(np.concatenate(pts), np.concatenate(rots), np.concatenate(qs), np.concatenate(reached),
                  np.concatenate(mv), moves, np.concatenate(steps), np.concatenate(dep), blocks)
