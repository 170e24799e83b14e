"""A travel move that hits the scan on its move across at every lift, routed through a via pose above it (mm, deg).

Over a fold whose two walls face away from each other the two lift axes (:func:`~jaxplan.robot.travel.lift_axes`)
point apart, and the straight move across between the lifted poses cuts through the fold at any lift the arm
reaches. :func:`via_travel` takes the travel moves that the clearance check still finds colliding on their lifted
samples after the export's higher lifts (:func:`jaxplan.robot.api.export_toolpath`) and routes each through a via
pose: lift along the first waypoint's nozzle axis (the move's lift), straight to the via point ``h`` mm above
the two waypoints' midpoint along the lift axes' mean direction (the orientation half way, slerp), straight to
the lift above the next waypoint, descend. Each height of :data:`VIA_HEIGHTS_MM` is tried, lowest first; at each,
every sample is IK-checked as the travel moves' are (:func:`~jaxplan.robot.travel.solve_chains`: forwards from
the stroke's end, backwards from the next stroke's start, the two chains meeting above the next waypoint, at the
via pose or above the stroke's end; plainly, then with the self-motion off the joint limits), and the first
whose samples are all reached, with no joint jump, and clear the scan and the beads (the tool and the links,
with a lifted posture change where the chains meet with postures apart; where no height's posture change clears,
the lowest whose route does, its posture change then tried joint by joint, :mod:`jaxplan.robot.posture`) is
taken: its samples replace the
move's, its ``G0`` poses (lift, via, above the next waypoint, onto it) the travel block, and the move records
``via_mm``. A move no height clears keeps its straight move across (and its collision is reported).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

#: The heights (mm) of the via pose above the two waypoints' midpoint, along the lift axes' mean, tried in order.
VIA_HEIGHTS_MM = (20.0, 40.0, 60.0)
#: The travel move's fields that a route through a via pose replaces (a posture change or meeting of the old route).
_OLD_FIELDS = ("posture_change_samples", "posture_lines", "posture_u", "posture_dq", "posture_q",
               "posture_joint_time_s", "posture_pieces", "posture_joints", "meet_sample", "across_turn")


def via_pose(P, U, R, a: int, b: int, h: float):
    """The via pose of the travel move from waypoint ``a`` to ``b``: ``h`` mm above their midpoint along the mean of
    their lift axes ``U`` (the first one's where they are opposite), the orientation half way (slerp)."""
    from scipy.spatial.transform import Rotation, Slerp

    c = U[a] + U[b]
    c = c / np.linalg.norm(c) if np.linalg.norm(c) > 1e-6 else U[a]
    Rm = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([R[a], R[b]])))([0.5]).as_matrix()[0]
    return (P[a] + P[b]) / 2.0 + h * c, Rm


def _chains(P, U, R, a, b, lift, h, meet):
    """The two chains of the route through the via pose at ``h`` meeting at its ``meet``-th pose (0: above ``a``,
    1: the via pose, 2: above ``b``): ``(forward (positions, orientations), number of its lift samples,
    backward, the route's G0 poses (positions, orientations): above a, via, above b)``."""
    from .travel import line_samples

    V, Rm = via_pose(P, U, R, a, b, h)
    L1, L2 = P[a] + lift * U[a], P[b] + lift * U[b]
    up = line_samples(P[a], L1, R[a], R[a], False)
    legs = [line_samples(L1, V, R[a], Rm, False), line_samples(V, L2, Rm, R[b], False)]
    down = line_samples(P[b], L2, R[b], R[b], False)
    poses = (np.stack([L1, V, L2]), np.stack([R[a], Rm, R[b]]))
    fw = [up] + legs[:meet]
    fwd = (np.concatenate([s[0] for s in fw]), np.concatenate([s[1] for s in fw]))
    rest = legs[meet:]
    if rest:  # backwards over the legs after the meeting, ending on the meeting pose
        X = np.concatenate([s[0] for s in rest])[:-1][::-1]
        RX = np.concatenate([s[1] for s in rest])[:-1][::-1]
        bwd = (np.r_[down[0], X, poses[0][meet][None]], np.r_[down[1], RX, poses[1][meet][None]])
    else:
        bwd = down
    return fwd, len(up[0]), bwd, poses


def _candidates(arm, tcp_mm, q, P, U, R, moves, ms, heights, pos_tol_mm, jump_deg):
    """Per move of ``ms`` and height: the routes through the via pose (every meeting, plain then off the limits)
    whose every sample is reached with no joint step above ``jump_deg``, ordered by their meeting's posture
    difference: ``{(m, h): [(fwd, n_up, bwd, poses, meet, q fwd, q bwd)]}``."""
    from .travel import LIMIT_GAIN, ROT_TOL_DEG, solve_chains

    out: dict = {}
    for gain in (0.0, LIMIT_GAIN):
        todo = [(m, h, k) for m in ms for h in heights for k in (2, 1, 0) if not out.get((m, h))]
        if not todo:
            break
        built, targets, starts = [], [], []
        for m, h, k in todo:
            a, b, lift = int(moves[m]["from"]), int(moves[m]["to"]), float(moves[m]["lift_mm"])
            fwd, n_up, bwd, poses = _chains(P, U, R, a, b, lift, h, k)
            built.append((m, h, k, fwd, n_up, bwd, poses))
            targets += [fwd, bwd]
            starts += [q[a], q[b]]
        cq, cp, cr = solve_chains(arm, tcp_mm, np.stack(starts), targets, limit_gain=gain)
        for j, (m, h, k, fwd, n_up, bwd, poses) in enumerate(built):
            ok = all(((cp[c] <= pos_tol_mm) & (cr[c] <= ROT_TOL_DEG)).all() for c in (2 * j, 2 * j + 1))
            a, b = int(moves[m]["from"]), int(moves[m]["to"])
            st = [np.degrees(np.abs(np.diff(np.r_[q0[None], cq[c]], axis=0)).max(axis=1))
                  for q0, c in ((q[a], 2 * j), (q[b], 2 * j + 1))]
            if ok and max(float(s.max(initial=0.0)) for s in st) <= jump_deg:
                out.setdefault((m, h), []).append((fwd, n_up, bwd, poses, k, cq[2 * j], cq[2 * j + 1]))
    for v in out.values():
        v.sort(key=lambda c: float(np.abs(c[5][-1] - c[6][-1]).max()))
    return out


def _part(X, RX, Q, m: int, dep, q0=None, steps=None):
    """One piece of a route's samples: ``(points, rotations, q, reached, move, step_deg, deposit_mm)`` of the
    samples ``X``, ``RX``, ``Q`` of move ``m``, all reached, at deposit height ``dep`` (mm: one, or one per sample);
    each sample's joint step (deg) from the one before it (``q0`` before the first), or ``steps`` as given."""
    if steps is None:
        steps = np.degrees(np.abs(np.diff(np.r_[q0[None], Q], axis=0)).max(axis=1))
    dep = np.full(len(Q), dep) if np.ndim(dep) == 0 else dep
    return (X, RX, Q, np.ones(len(Q), bool), np.full(len(Q), m), steps, dep)


def _route(arm, tcp_mm, q, P, R, G, own_mm, mo, m, cand, jump_deg, vlim):
    """The samples (``points, rotations, q, reached, move, step_deg, deposit_mm``), the travel block and the move's
    record of the route ``cand`` (:func:`_candidates`'), with its lifted posture change where its chains meet with
    postures apart by more than ``jump_deg`` (:func:`~jaxplan.robot.travel.posture_change`)."""
    from .travel import joint_time, posture_change, posture_record

    fwd, n_up, bwd, poses, k, qf, qb = cand
    a, b = int(mo["from"]), int(mo["to"])
    g = G[a] + own_mm
    parts = [_part(*fwd, qf, m, np.r_[np.full(n_up, G[a]), np.full(len(qf) - n_up, g)], q[a]),
             _part(*bwd, qb, m, g, q[b])]
    rec = {f: v for f, v in mo.items() if f not in _OLD_FIELDS}
    rec.update(n_samples=len(qf) + len(qb), reached=True,
               max_step_deg=round(max(float(p[5].max(initial=0.0)) for p in parts), 3),
               joint_time_s=round(joint_time(np.r_[q[a][None], qf], vlim) + joint_time(np.r_[q[b][None], qb], vlim), 6),
               reconfigure_deg=round(float(np.degrees(np.abs(qf[-1] - qb[-1]).max())), 3),
               meet_dq=[float(v) for v in qf[-1] - qb[-1]], solved="via pose")
    Xs, Rs = list(poses[0][:k + 1]), list(poses[1][:k + 1])
    pc = posture_change(arm, tcp_mm, qf[-1], qb[-1], jump_deg)
    if pc is not None:
        parts.append(_part(pc[1], pc[2], pc[0], m, g, steps=pc[3]))
        posture_record(rec, qf[-1], (bwd[0][-1], bwd[1][-1], qb[-1]), pc, vlim, Xs, Rs)
    Xs += list(poses[0][k + 1:]) + [P[b]]
    Rs += list(poses[1][k + 1:]) + [R[b]]
    return parts, (np.array(Xs), np.array(Rs)), rec


def _clears(arm, cloud, tree, tool, beads, parts) -> float:
    """The least clearance (mm) of the tool and the links over the samples ``parts`` (:func:`_route`'s)."""
    from .collision import samples_clearance

    X, RX, Q = (np.concatenate([p[f] for p in parts]) for f in (0, 1, 2))
    G = None if beads is None else np.concatenate([p[6] for p in parts])
    return samples_clearance(arm, cloud, tree, tool, beads, Q, X, RX, G)


def _joint_route(arm, tcp_mm, q, P, U, R, G, own_mm, mo, m, scene, pos_tol_mm, vlim):
    """The route of move ``m`` (``mo``) lifted as it is, across in the joints (:func:`~jaxplan.robot.jointroute.joint_path`
    between the joints at the two lifted poses), descended: ``(samples, travel block, record)`` as :func:`_route`'s, or
    None where a lift is not reached or clear or no joint path is found."""
    from .jointroute import joint_path
    from .posture import SAME_DEG, merged, sampled
    from .travel import G0_STEP_DEG, LIMIT_GAIN, ROT_TOL_DEG, STEP_DEG, joint_time, line_samples, solve_chains

    a, b, lift = int(mo["from"]), int(mo["to"]), float(mo["lift_mm"])
    L1, L2 = P[a] + lift * U[a], P[b] + lift * U[b]
    chains = [line_samples(P[a], L1, R[a], R[a], False), line_samples(P[b], L2, R[b], R[b], False)]
    g = G[a] + own_mm
    for gain in (0.0, LIMIT_GAIN):
        cq, cp, cr = solve_chains(arm, tcp_mm, np.stack([q[a], q[b]]), chains, limit_gain=gain)
        if all(((cp[c] <= pos_tol_mm) & (cr[c] <= ROT_TOL_DEG)).all() for c in (0, 1)):
            break
    else:
        return None
    parts = [_part(*chains[0], cq[0], m, G[a], q[a]), _part(*chains[1], cq[1], m, g, q[b])]
    if _clears(arm, *scene, parts) < 0:
        return None
    check = _joint_check(arm, tcp_mm, scene, g)
    nodes = joint_path(arm.lower, arm.upper, cq[0][-1], cq[1][-1], check, STEP_DEG)
    if nodes is None:
        return None
    pieces = merged(arm, tcp_mm, list(zip(nodes[:-1], nodes[1:])))
    Qc, Pc, Rc, stc, rows, info = sampled(arm, tcp_mm, pieces, STEP_DEG, max(1, int(round(G0_STEP_DEG / STEP_DEG))))
    if len(Qc) and float(check(Qc).min()) < 0:
        return None
    parts.append(_part(Pc, Rc, Qc, m, g, steps=stc))
    qa, qb = cq[0][-1], cq[1][-1]
    t_pc = joint_time(np.r_[qa[None], Qc, qb[None]], vlim)
    rec = {f: v for f, v in mo.items() if f not in _OLD_FIELDS}
    rec.update(n_samples=sum(len(p[2]) for p in parts), reached=True, solved="joint route",
               max_step_deg=round(max(float(p[5].max(initial=0.0)) for p in parts), 3),
               joint_time_s=round(joint_time(np.r_[q[a][None], cq[0]], vlim) + joint_time(np.r_[q[b][None], cq[1]], vlim)
                                  + t_pc, 6),
               reconfigure_deg=round(float(np.degrees(np.abs(qa - qb).max())), 3), meet_dq=[float(v) for v in qa - qb],
               posture_change_samples=len(Qc), posture_joint_time_s=round(t_pc, 6),
               posture_lines=[1, 2 + len(rows)], posture_pieces=info, posture_q=[list(map(float, qa)), list(map(float, qb))],
               posture_dq=[float(v) for v in qb - qa], route_nodes=len(nodes),
               posture_joints=[[int(j) + 1 for j in np.flatnonzero(np.degrees(np.abs(e - s)) >= SAME_DEG)] for s, e in pieces])
    block = (np.r_[L1[None], Pc[rows], L2[None], P[b][None]], np.r_[R[a][None], Rc[rows], R[b][None], R[b][None]])
    return parts, block, rec


def _joint_check(arm, tcp_mm, scene, g):
    """``joints (n, dof) -> clearance (n,) mm``: the least of the tool's and the links' over the scan and the beads
    (deposit height ``g``) at each sample."""
    from .collision import samples_clearances
    from .travel import tcp_poses

    cloud, tree, tool, beads = scene

    def check(Q):
        T = tcp_poses(arm, tcp_mm, Q)
        dep = None if beads is None else np.full(len(Q), g)
        return samples_clearances(arm, cloud, tree, tool, beads, Q, T[:, :3, 3], T[:, :3, :3], dep)

    return check


def via_travel(arm, tcp_mm, path, q, R, trav, clear: dict, cloud, tool, beads, pos_tol_mm: float, jump_deg: float,
               heights=VIA_HEIGHTS_MM):
    """``(travel, moves routed)``: ``trav`` (:class:`~jaxplan.robot.travel.Travel`) with every travel move that
    ``clear`` (:func:`~jaxplan.robot.collision.export_clearance`'s) finds colliding on its lifted samples routed
    through the lowest via pose of ``heights`` that is reached and clears (module doc; its posture change too, else
    the lowest whose route clears); ``trav`` itself where none is. ``q``, ``R``: the waypoints' joints and TCP orientations."""
    from scipy.spatial import cKDTree

    from .travel import lift_axes

    hit = {int(c["move"].split()[-1]) for c in clear["collisions"] if c["lifted"] and c["move"].startswith("travel")}
    ms = sorted(m for m in hit if trav.moves[m]["kind"] == "travel")
    if not ms:
        return trav, []
    P, U = path.points, lift_axes(R)
    own_mm = 0.0 if beads is None else float(beads.own_mm)
    G = np.zeros(len(P)) if beads is None else np.asarray(beads.G, np.float64)
    cloud = None if cloud is None else np.asarray(cloud, np.float64)
    tree = cKDTree(cloud) if cloud is not None and len(cloud) else None
    vlim = np.where(np.isfinite(arm.velocity), np.asarray(arm.velocity, np.float64), 1e9)
    cands = _candidates(arm, tcp_mm, q, P, U, R, trav.moves, ms, heights, pos_tol_mm, jump_deg)
    fields = ("points", "rotations", "q", "reached", "move", "step_deg", "deposit_mm")
    arrays = {f: getattr(trav, f) for f in fields}
    moves, blocks, done = [dict(m) for m in trav.moves], dict(trav.blocks or {}), []
    for m in ms:
        found, fallback = None, None
        for h in heights:
            for cand in cands.get((m, h), []):
                parts, block, rec = _route(arm, tcp_mm, q, P, R, G, own_mm, moves[m], m, cand, jump_deg, vlim)
                if _clears(arm, cloud, tree, tool, beads, parts[:2]) < 0:
                    continue
                if len(parts) == 2 or _clears(arm, cloud, tree, tool, beads, parts[2:]) >= 0:
                    found = parts, block, {**rec, "via_mm": float(h)}
                    break
                fallback = fallback or (parts, block, {**rec, "via_mm": float(h)})
            if found is not None:
                break
        found = found or fallback  # the route clears, its posture change left to be done joint by joint
        if found is None:  # no Cartesian route clears: the lifted move planned in the joints
            found = _joint_route(arm, tcp_mm, q, P, U, R, G, own_mm, moves[m], m, (cloud, tree, tool, beads), pos_tol_mm,
                                 vlim)
        if found is None:
            continue
        parts, block, rec = found
        keep = arrays["move"] != m
        arrays = {f: np.concatenate([arrays[f][keep]] + [p[j].astype(arrays[f].dtype) for p in parts])
                  for j, f in enumerate(fields)}
        moves[m] = rec
        blocks[int(rec["to"])] = block
        done.append(m)
    if not done:
        return trav, []
    return replace(trav, moves=moves, blocks=blocks, **arrays), done
