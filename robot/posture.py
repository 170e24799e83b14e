"""A lifted posture change that hits the scan or the beads, done as joint moves one after another (degrees, mm).

Where a travel move's two chains meet with postures far apart (:func:`jaxplan.robot.travel.posture_change`), the
arm changes posture lifted by a move linear in the joints. A wrist flip (three joints each turning about 180
degrees) done so can swing a link through the scan at any lift. :func:`sequential_posture_changes` takes the
travel moves whose linear posture change collides (:func:`~jaxplan.robot.collision.tool_clearance`,
:func:`~jaxplan.robot.collision.link_clearance`) and tries the same change as joint moves one after another: the
joints that change by :data:`SEQUENTIAL_MIN_DEG` or less first (one linear move), then each joint that changes
more on its own, in the orders of :func:`orders`; the first order whose every sample clears the scan and the
beads replaces the linear one (its samples, its ``G0`` poses and their timing: each piece is a rest-to-rest
joint move, :func:`jaxplan.robot.timing.posture_feeds`); a move none clears keeps its linear change. Each piece
is inside the joint limits, as both its ends are.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np

#: A joint whose posture change exceeds this (deg) moves on its own; the others move together first.
SEQUENTIAL_MIN_DEG = 20.0
#: The joints that change by less than this (deg, one sample's step) move with the first joint, not on their own.
SAME_DEG = 1.0
#: A joint move whose TCP stays within this (mm) of its start moves with its neighbour (:func:`merged`).
MIN_TCP_MM = 1.0
#: Most joints moved on their own whose every order is tried (more: the ascending and descending orders only).
MAX_PERMUTED = 4


def orders(big: list) -> list:
    """The orders in which the joints ``big`` (indices, ascending) move one after another: ascending, descending,
    then (at most :data:`MAX_PERMUTED` joints) every other order, in lexicographic order."""
    out = [tuple(big), tuple(big[::-1])]
    if len(big) <= MAX_PERMUTED:
        out += list(itertools.permutations(big))
    return list(dict.fromkeys(out))


def pieces(qa: np.ndarray, qb: np.ndarray, order) -> list:
    """``[(q start, q end)]``: the posture change ``qa -> qb`` (rad) as joint moves one after another: the joints
    not in ``order`` together first (with the first of ``order`` where they change by less than :data:`SAME_DEG`),
    then each joint of ``order`` on its own."""
    out, cur = [], np.array(qa, np.float64)
    rest = [j for j in range(len(qa)) if j not in order]
    groups = ([rest] if rest and np.degrees(np.abs(qb[rest] - cur[rest]).max()) >= SAME_DEG else []) + [[j] for j in order]
    if groups and len(groups) == len(order):
        groups[0] = groups[0] + rest  # joints that hardly change move with the first
    for js in groups:
        nxt = cur.copy()
        nxt[js] = qb[js]
        out.append((cur, nxt))
        cur = nxt
    return out


def merged(arm, tcp_mm, parts) -> list:
    """``parts`` (:func:`pieces`) with each piece whose TCP stays within :data:`MIN_TCP_MM` of its start (a turn
    about the tool's own axis: the G-code times a ``G0`` line by its TCP length) moved together with the piece
    before it (the first: after it)."""
    from .travel import tcp_poses

    out = list(parts)
    while len(out) > 1:
        u = np.linspace(0.0, 1.0, 9)
        X = [tcp_poses(arm, tcp_mm, a[None] + u[:, None] * (b - a)[None])[:, :3, 3] for a, b in out]
        still = [k for k, x in enumerate(X) if np.linalg.norm(x - x[0], axis=1).max() < MIN_TCP_MM]
        if not still:
            break
        k = still[0]
        j = k - 1 if k else 1
        lo, hi = min(j, k), max(j, k)
        out[lo:hi + 1] = [(out[lo][0], out[hi][1])]
    return out


def sampled(arm, tcp_mm, parts, step_deg: float, g0_every: int):
    """The samples of the joint moves ``parts`` (:func:`pieces`), each every ``step_deg`` of its joint, its end
    included except the last's (the other chain's sample): ``(q (n, dof), TCP positions (n, 3) mm, orientations
    (n, 3, 3), joint step into each (n,) deg, G0 pose rows, per piece {dq, u})``; a piece's ``G0`` poses are every
    ``g0_every``-th of its samples and its end (``u``: their fractions of the piece)."""
    Qs, steps, rows, info = [], [], [], []
    k = 0
    from .jointroute import edge_samples

    for p, (a, b) in enumerate(parts):
        E = edge_samples(a, b, step_deg)  # every step_deg of the largest joint, the end included
        n, last = len(E), p == len(parts) - 1
        Q = E[:-1] if last else E
        Qs.append(Q), steps.append(np.full(len(Q), float(np.degrees(np.abs(b - a).max())) / n))
        at = np.r_[np.arange(g0_every, n, g0_every), n]  # the G0 poses: sample numbers (1-based) in the piece
        rows += [k + j - 1 for j in at if j < n or not last]
        info.append({"dq": [float(v) for v in b - a], "u": [float(v) for v in at / n]})
        k += len(Q)
    from .travel import tcp_poses

    Q = np.concatenate(Qs)
    T = tcp_poses(arm, tcp_mm, Q)
    return Q, T[:, :3, 3], T[:, :3, :3], np.concatenate(steps), np.asarray(rows, int), info


def _first_clear(arm, tcp_mm, qa, qb, check):
    """The first order (:func:`orders`) of the joints that change more than :data:`SEQUENTIAL_MIN_DEG` whose joint
    moves (:func:`pieces`, :func:`merged`) ``check`` (samples -> clearance mm) finds clear: ``(its samples
    (:func:`sampled`), the joints (1-based) of each piece)``, or None."""
    from .travel import G0_STEP_DEG, STEP_DEG

    big = [j for j in range(len(qa)) if math.degrees(abs(qb[j] - qa[j])) > SEQUENTIAL_MIN_DEG]
    seen = set()
    for order in orders(big) if big else ():
        parts = merged(arm, tcp_mm, pieces(qa, qb, order))
        joints = tuple(tuple(int(j) + 1 for j in np.flatnonzero(np.degrees(np.abs(b - a)) >= SAME_DEG)) for a, b in parts)
        if joints in seen:
            continue
        seen.add(joints)
        smp = sampled(arm, tcp_mm, parts, STEP_DEG, max(1, int(round(G0_STEP_DEG / STEP_DEG))))
        if check(*smp[:3]) >= 0:
            return smp, [list(js) for js in joints]
    return None


def sequential_posture_changes(arm, tcp_mm, trav, clear: dict, cloud, tool, beads):
    """``(travel, changed moves)``: ``trav`` (:class:`~jaxplan.robot.travel.Travel`) with the lifted posture change of
    every travel move that ``clear`` (:func:`~jaxplan.robot.collision.export_clearance`'s) finds colliding and whose
    linear change collides done as joint moves one after another where an order clears (module doc): its samples,
    its ``G0`` poses, its joint time and ``posture_pieces`` (per piece ``dq``, ``u``: for the timing) and
    ``posture_joints`` (the joints each piece turns by :data:`SAME_DEG` or more, 1-based); ``trav`` itself where none
    changes."""
    from scipy.spatial import cKDTree

    from .collision import samples_clearance
    from .travel import joint_time

    hit = {int(c["move"].split()[-1]) for c in clear["collisions"] if c["lifted"] and c["move"].startswith("travel")}
    hit = sorted(m for m in hit if trav.moves[m].get("posture_change_samples", 0) > 0)
    cloud = None if cloud is None else np.asarray(cloud, np.float64)
    tree = cKDTree(cloud) if cloud is not None and len(cloud) else None
    moves = [dict(m) for m in trav.moves]
    arrays = {f: getattr(trav, f) for f in ("points", "rotations", "q", "reached", "move", "step_deg", "deposit_mm")}
    blocks = dict(trav.blocks or {})
    vlim = np.where(np.isfinite(arm.velocity), np.asarray(arm.velocity, np.float64), 1e9)
    changed = []
    for m in hit:
        mo = moves[m]
        n_old = int(mo["posture_change_samples"])
        s0 = int(np.flatnonzero(arrays["move"] == m)[-n_old])  # its posture change's samples, after every chain's
        qa, qb = (np.asarray(v, np.float64) for v in mo["posture_q"])
        g = float(arrays["deposit_mm"][s0])
        sl = slice(s0, s0 + n_old)

        def check(Q, P, R):
            G = None if beads is None else np.full(len(Q), g)  # noqa: B023  (called in this iteration)
            return samples_clearance(arm, cloud, tree, tool, beads, Q, P, R, G)

        if check(arrays["q"][sl], arrays["points"][sl], arrays["rotations"][sl]) >= 0:
            continue
        found = _first_clear(arm, tcp_mm, qa, qb, check)
        if found is None:
            continue
        (Q, P, R, st, g0_rows, info), joints = found
        new = {"points": P, "rotations": R, "q": Q, "reached": np.ones(len(Q), bool), "move": np.full(len(Q), m),
               "step_deg": st, "deposit_mm": np.full(len(Q), g)}
        arrays = {f: np.concatenate([v[:s0], new[f].astype(v.dtype), v[s0 + n_old:]]) for f, v in arrays.items()}
        Xs, Rs = blocks[int(mo["to"])]
        k0, k1 = mo["posture_lines"]  # the G0 lines into its poses and onto the other chain's end (Xs[k1 - 1])
        blocks[int(mo["to"])] = (np.r_[Xs[:k0], P[g0_rows], Xs[k1 - 1:]], np.r_[Rs[:k0], R[g0_rows], Rs[k1 - 1:]])
        t_pc = joint_time(np.r_[qa[None], Q, qb[None]], vlim)
        mo.update(n_samples=mo["n_samples"] - n_old + len(Q), posture_change_samples=len(Q),
                  joint_time_s=round(mo["joint_time_s"] - mo["posture_joint_time_s"] + t_pc, 6),
                  posture_joint_time_s=round(t_pc, 6), posture_lines=[k0, k0 + len(g0_rows) + 1],
                  posture_pieces=info, posture_joints=joints,
                  max_step_deg=round(float(arrays["step_deg"][arrays["move"] == m].max()), 3))
        changed.append(m)
    if not changed:
        return trav, []
    return replace(trav, moves=moves, blocks=blocks, **arrays), changed


def clearance_check(arm, tcp_mm, path, q, R, reachable, cloud, tool, beads):
    """A function ``travel -> (travel, clearance)``: :func:`~jaxplan.robot.collision.export_clearance` of the travel
    and, where a lifted posture change collides, of the travel with it done joint by joint
    (:func:`sequential_posture_changes`); the waypoints' part (:func:`~jaxplan.robot.collision.waypoint_clearance`)
    computed once, for every travel checked."""
    from .collision import export_clearance, waypoint_clearance

    wp = waypoint_clearance(arm, path, q, R, reachable, cloud, tool, beads)

    def check(trav):
        clear = export_clearance(arm, path, q, R, reachable, cloud, tool, beads, trav, waypoints=wp)
        trav2, changed = sequential_posture_changes(arm, tcp_mm, trav, clear, cloud, tool, beads)
        if not changed:
            return trav, clear
        return trav2, export_clearance(arm, path, q, R, reachable, cloud, tool, beads, trav2, waypoints=wp)

    return check
