"""A lifted travel move that no Cartesian route clears, planned in the joints between its two lifted poses (rad, deg).

Where the nozzle lifts off a waypoint almost along the scan's surface (its axis grazing the skin, the lifted tool
still beside it) every Cartesian move across the fold that :mod:`jaxplan.robot.via` tries (straight, or through a
via pose above the waypoints' midpoint) sweeps the tool into the surface, and the arm may reach no higher lift.
:func:`joint_path` plans the lifted move as MoveIt does with OMPL's RRT-Connect: two trees of joint states grown
from the joints at the two lifted poses towards random states (a fixed seed: the same path every run) inside the
joint limits (:data:`LIMIT_MARGIN_DEG` inside them) and a box :data:`BOX_DEG` around the two ends, each edge a
move linear in the joints sampled every :data:`~jaxplan.robot.travel.STEP_DEG` of its largest joint and valid where
every sample's tool and links clear the scan and the beads (``check``); where the trees connect, the path is
shortened (each node joined to the farthest later one its straight edge to which is valid) and returned as its
nodes, the pieces of a joint-space move written and timed as the joint-by-joint posture changes are
(:mod:`jaxplan.robot.posture`, :func:`jaxplan.robot.timing.posture_feeds`).
"""

from __future__ import annotations

import math

import numpy as np

#: The seed of the random states (the route is the same on every run).
SEED = 0
#: The most any joint turns (deg) on one edge a tree grows by.
EDGE_DEG = 15.0
#: The random states stay this far (deg) inside the joint limits.
LIMIT_MARGIN_DEG = 2.0
#: The random states lie within this (deg) of the two ends' range in every joint.
BOX_DEG = 90.0
#: The most random states drawn before the planner gives up.
MAX_STATES = 300


def edge_samples(qa: np.ndarray, qb: np.ndarray, step_deg: float) -> np.ndarray:
    """The samples ``(n, dof)`` of the move linear in the joints from ``qa`` to ``qb`` (rad), every ``step_deg`` of
    its largest joint, the end included and the start not (as :func:`jaxplan.robot.posture.sampled` samples it)."""
    d = float(np.degrees(np.abs(qb - qa).max()))
    n = max(1, int(math.ceil(d / step_deg)))
    return qa[None] + (np.arange(1, n + 1) / n)[:, None] * (qb - qa)[None]


def _valid_prefix(check, qa, qb, step_deg) -> np.ndarray:
    """The samples of the edge ``qa -> qb`` up to (not including) its first one ``check`` finds colliding."""
    Q = edge_samples(qa, qb, step_deg)
    bad = np.flatnonzero(check(Q) < 0)
    return Q if not len(bad) else Q[:bad[0]]


def _grow(nodes: list, parent: list, target, check, step_deg, edge_deg, connect: bool):
    """Grow the tree (``nodes``, ``parent``) from its node nearest ``target`` towards it: by one edge of at most
    ``edge_deg`` (``connect`` False), or (True) as far as the straight way is valid, in edges of ``edge_deg``.
    Returns the index of the last node added (None: none) and whether it is ``target``."""
    X = np.asarray(nodes)
    k = int(np.argmin(np.linalg.norm(X - target[None], axis=1)))
    d = target - X[k]
    far = float(np.degrees(np.abs(d).max()))
    end = target if connect or far <= edge_deg else X[k] + d * (edge_deg / far)
    Q = _valid_prefix(check, X[k], end, step_deg)
    if not len(Q):
        return None, False
    per = max(1, int(round(edge_deg / step_deg)))
    idx = sorted(set(range(per - 1, len(Q), per)) | {len(Q) - 1})
    last = None
    for i in idx:
        nodes.append(Q[i])
        parent.append(k if last is None else last)
        last = len(nodes) - 1
    return last, len(Q) == len(edge_samples(X[k], end, step_deg)) and end is target


def _branch(nodes, parent, i) -> list:
    out = []
    while i >= 0:
        out.append(nodes[i])
        i = parent[i]
    return out[::-1]


def shortened(path: list, check, step_deg: float) -> list:
    """``path`` (joint nodes) with each node joined to the farthest later node whose straight edge is valid."""
    out, i = [path[0]], 0
    while i < len(path) - 1:
        j = next(j for j in range(len(path) - 1, i, -1)
                 if j == i + 1 or len(_valid_prefix(check, path[i], path[j], step_deg)) == len(
                     edge_samples(path[i], path[j], step_deg)))
        out.append(path[j])
        i = j
    return out


def joint_path(lower, upper, qa: np.ndarray, qb: np.ndarray, check, step_deg: float, seed: int = SEED,
               max_states: int = MAX_STATES):
    """The nodes ``[qa, ..., qb]`` (rad) of a path in the joints whose every edge, sampled every ``step_deg`` of its
    largest joint (:func:`edge_samples`), ``check`` (joints ``(n, dof)`` -> clearance ``(n,)`` mm) finds clear:
    the straight edge where it is, else RRT-Connect (module doc), shortened; None where the trees do not connect
    within ``max_states`` random states."""
    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    if len(_valid_prefix(check, qa, qb, step_deg)) == len(edge_samples(qa, qb, step_deg)):
        return [qa, qb]
    m, box = math.radians(LIMIT_MARGIN_DEG), math.radians(BOX_DEG)
    lo = np.maximum(np.asarray(lower, np.float64) + m, np.minimum(qa, qb) - box)
    hi = np.minimum(np.asarray(upper, np.float64) - m, np.maximum(qa, qb) + box)
    rng = np.random.default_rng(seed)
    trees = [([qa], [-1]), ([qb], [-1])]
    for it in range(max_states):
        A, B = trees[it % 2], trees[1 - it % 2]
        k, _ = _grow(A[0], A[1], lo + rng.random(len(qa)) * (hi - lo), check, step_deg, EDGE_DEG, False)
        if k is None:
            continue
        j, done = _grow(B[0], B[1], A[0][k], check, step_deg, EDGE_DEG, True)
        if done:
            pa, pb = _branch(A[0], A[1], k), _branch(B[0], B[1], j)
            path = pa + pb[::-1][1:] if it % 2 == 0 else pb + pa[::-1][1:]
            return shortened(path, check, step_deg)
    return None
