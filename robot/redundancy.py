"""Redundancy resolved over the whole path: a planning graph of IK samples and dynamic programming.

Greedy IK (each waypoint pulled towards one seed posture) can change configuration inside a stroke:
the null-space pull towards a posture far from the solution manifold picks another branch (wrist or
elbow flip), and the joints jump. Here, as in ROS-Industrial's Descartes planner:

1. **Samples.** ``K`` seed postures (deterministic random restarts at the waypoint nearest the path
   centroid, the best joint margin first, the rest spread out by farthest-point sampling in joint
   space). Every waypoint is solved from each seed with the null space pulled towards that seed (one
   batched damped-least-squares run of ``N x K`` problems): ``K`` samples of the free degrees of
   freedom per waypoint (the roll about the nozzle and the arm's null-space posture; the nozzle axis
   tracks the planned direction, or is free inside the cone where that fails).
2. **Graph search.** Nodes are the reachable samples; an edge joins a sample of waypoint ``i - 1`` to one
   of waypoint ``i`` with cost ``|dq|^2`` (rad^2). Inside a stroke an edge whose largest joint change
   exceeds the jump bound costs :data:`JUMP_COST` times that change over the bound more (allowed only
   where nothing else exists, and then the smallest jump: a fast but continuous motion, which a finer
   sampling resolves, wins over a flip of the configuration); across a
   stroke change (a travel move) any reconfiguration is allowed at a tenth of the cost. An unreachable
   sample costs :data:`FAIL_COST`. Dynamic programming (Viterbi) gives the sequence of least total joint
   motion; each stroke is a segment of it.
3. **Denser sampling** where the chosen sequence still jumps inside a stroke (every family leaves its
   branch there): more seed postures at the waypoints on each side of the jumps and at their strokes'
   first, middle and last waypoints become families of their own, and the search runs again
   (:func:`jaxplan.robot.ik.solve_path`, ``DENSIFY_ROUNDS``).
4. **Repair.** A waypoint of the chosen sequence that still jumps from its predecessor in the same stroke,
   or failed, is solved again warm-started from its predecessor's solution, the nozzle free inside the
   cone (the warm-start repair of :func:`jaxplan.robot.ik.solve_path`). No smoothing of the chosen joints
   follows: the joints are the samples (and repairs) the search chose.

Lengths in mm at the interface, radians inside. Deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from .arm import Arm
from .ik import solve_ik

#: Cost of an edge that jumps above the bound inside a stroke, per bound of its largest joint change (rad^2
#: units of the graph).
JUMP_COST = 1e3
#: Cost of an unreachable sample.
FAIL_COST = 1e6
#: Weight of the joint motion across a travel move (relative to inside a stroke).
TRAVEL_WEIGHT = 0.1


def seed_set(arm: Arm, tcp_mm, target_mm, direction, k: int, n_starts: int = 48, seed: int = 0,
             allow_rad: float = 0.0, extra=None) -> np.ndarray:
    """``(<= k, dof)`` seed postures for one target (rad): the first is ``extra`` when given, else
    :func:`~jaxplan.robot.ik.seed_posture`'s (best joint margin); the others converged solutions of
    the same random restarts, each pulled towards its own start (so they spread over the self-motion
    manifold and the other branches), taken by farthest-point sampling (largest joint change to the
    postures already taken, at least 5 degrees). Deterministic."""
    import torch

    from .ik import seed_posture

    first = np.asarray(extra, dtype=np.float64) if extra is not None else seed_posture(
        arm, tcp_mm, target_mm, direction, n_starts=n_starts, seed=seed, allow_rad=allow_rad)[0]
    if k <= 1:
        return first[None]
    gen = torch.Generator().manual_seed(seed + 1)
    lo, hi = arm.lower, arm.upper
    u = torch.rand((n_starts, arm.n_dof), generator=gen, dtype=torch.float64).numpy()
    Q0 = lo + (hi - lo) * (0.1 + 0.8 * u)
    m = len(Q0)
    res = solve_ik(arm, tcp_mm, np.repeat(np.atleast_2d(target_mm), m, 0), np.repeat(np.atleast_2d(direction), m, 0),
                   Q0, q_ref=Q0, allow_rad=allow_rad, max_iter=150)
    Q = res.q[res.converged]
    taken = [first]
    if not len(Q):
        return first[None]
    dist = np.abs(Q - first).max(axis=1)
    while len(taken) < k:
        j = int(np.argmax(dist))
        if dist[j] < math.radians(5.0):
            break
        taken.append(Q[j])
        dist = np.minimum(dist, np.abs(Q - Q[j]).max(axis=1))
    return np.array(taken)


def viterbi(Q: np.ndarray, ok: np.ndarray, stroke: np.ndarray, bound_rad: float) -> np.ndarray:
    """The sample index per waypoint of least total joint motion (module doc, step 2).

    Args:
      Q: ``(N, K, dof)`` joint samples (rad).  ok: ``(N, K)`` reachable.
      stroke: ``(N,)`` stroke ids (a change is a travel move).  bound_rad: the jump bound.
    Returns ``(N,)`` indices into ``K``.
    """
    N, K, _ = Q.shape
    node = np.where(ok, 0.0, FAIL_COST)
    cost = node[0].copy()
    back = np.zeros((N, K), dtype=np.int64)
    for i in range(1, N):
        d = Q[i][None, :, :] - Q[i - 1][:, None, :]  # (K_prev, K, dof)
        sq = np.einsum("abj,abj->ab", d, d)
        if stroke[i] == stroke[i - 1]:
            step = np.abs(d).max(axis=2)
            edge = sq + np.where(step > bound_rad, JUMP_COST * step / bound_rad, 0.0)
        else:
            edge = TRAVEL_WEIGHT * sq
        tot = cost[:, None] + edge
        back[i] = np.argmin(tot, axis=0)
        cost = tot[back[i], np.arange(K)] + node[i]
    out = np.zeros(N, dtype=np.int64)
    out[-1] = int(np.argmin(cost))
    for i in range(N - 1, 0, -1):
        out[i - 1] = back[i, out[i]]
    return out
