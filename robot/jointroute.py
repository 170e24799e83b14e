"""A lifted travel move that no Cartesian route clears, planned in the joints between its two lifted poses (rad, deg).

Where the nozzle lifts off a waypoint almost along the scan's surface (its axis grazing the skin, the lifted tool
still beside it) every Cartesian move across the fold that :mod:`jaxplan.robot.via` tries (straight, or through a
via pose above the waypoints' midpoint) sweeps the tool into the surface, and the arm may reach no higher lift.
:func:`joint_path` plans the lifted move as MoveIt does, with OMPL's RRT-Connect (``ompl``, the Open Motion Planning
Library): two trees of joint states grown from the joints at the two lifted poses towards random states (a fixed
seed, one thread: the same path every run) inside the joint limits (:data:`LIMIT_MARGIN_DEG` inside them) and a box
:data:`BOX_DEG` around the two ends, by edges of at most :data:`EDGE_DEG`; each edge (OMPL's motion validator is
ours) a move linear in the joints sampled every :data:`~jaxplan.robot.travel.STEP_DEG` of its largest joint and
valid where every sample's tool and links clear the scan and the beads (``check``). Where the trees connect, OMPL's
path simplifier shortcuts the path (vertex reduction and partial shortcuts, no B-spline smoothing), every edge is
checked again (uncached), and the path is returned as its nodes, the pieces of a joint-space move written and timed as the
joint-by-joint posture changes are (:mod:`jaxplan.robot.posture`, :func:`jaxplan.robot.timing.posture_feeds`).
"""

from __future__ import annotations

import math

import numpy as np

#: The seed of OMPL's random numbers, set before each plan (OMPL takes seeds > 0).
SEED = 1
#: The most any joint turns (deg) on one edge a tree grows by (RRT-Connect's range, on the Euclidean joint distance).
EDGE_DEG = 15.0
#: The random states stay this far (deg) inside the joint limits.
LIMIT_MARGIN_DEG = 2.0
#: The random states lie within this (deg) of the two ends' range in every joint.
BOX_DEG = 90.0
#: The most random states RRT-Connect draws (its iterations) before it gives up.
MAX_STATES = 300
#: The most seconds RRT-Connect plans before it gives up (a guard; the state budget ends a plan first).
MAX_TIME_S = 60.0
#: The samples of an edge checked in one call of ``check`` (an edge stops being checked at its first chunk that
#: does not clear).
CHUNK = 32
#: The rounds of vertex reduction and of partial shortcuts the path simplifier runs (as OMPL's ``simplify`` does).
SIMPLIFY_ROUNDS = 5


def edge_samples(qa: np.ndarray, qb: np.ndarray, step_deg: float) -> np.ndarray:
    """The samples ``(n, dof)`` of the move linear in the joints from ``qa`` to ``qb`` (rad), every ``step_deg`` of
    its largest joint, the end included and the start not (:func:`jaxplan.robot.posture.sampled`'s pieces too)."""
    d = float(np.degrees(np.abs(qb - qa).max()))
    n = max(1, int(math.ceil(d / step_deg)))
    return qa[None] + (np.arange(1, n + 1) / n)[:, None] * (qb - qa)[None]


def edge_clear(check, qa: np.ndarray, qb: np.ndarray, step_deg: float) -> bool:
    """Whether ``check`` finds every sample of the edge ``qa -> qb`` (:func:`edge_samples`) clear (``>= 0``),
    checked :data:`CHUNK` samples at a time from ``qa`` on, up to the first chunk with one that is not."""
    Q = edge_samples(qa, qb, step_deg)
    return all(bool((np.asarray(check(Q[i:i + CHUNK])) >= 0).all()) for i in range(0, len(Q), CHUNK))


def _space(lo: np.ndarray, hi: np.ndarray, step_deg: float):
    """OMPL's joint space bounded by ``lo``, ``hi`` (rad), its own motion resolution no coarser than ``step_deg``."""
    from ompl import base as ob

    space = ob.RealVectorStateSpace(len(lo))
    bounds = ob.RealVectorBounds(len(lo))
    for i, (a, b) in enumerate(zip(lo, hi)):
        bounds.setLow(i, float(a))
        bounds.setHigh(i, float(b))
    space.setBounds(bounds)
    space.setLongestValidSegmentFraction(min(1.0, math.radians(step_deg) / space.getMaximumExtent()))
    return space


def _setup(space, check, qa, qb, step_deg):
    """OMPL's space information, its state validity checker and motion validator ``check`` on the states and on
    the edges' samples (:func:`edge_samples`; each edge checked once), and the problem ``qa -> qb``, RRT-Connect
    its planner."""
    from ompl import base as ob
    from ompl import geometric as og

    n = len(qa)

    def arr(s) -> np.ndarray:
        return np.array([s[i] for i in range(n)], np.float64)

    seen: dict = {}  # edge (its two states' bytes) -> clear: the simplifier tries some edges more than once

    class EdgeValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2):
            a, b = arr(s1), arr(s2)
            key = a.tobytes() + b.tobytes()
            if key not in seen:
                seen[key] = edge_clear(check, a, b, step_deg)
            return seen[key]

    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: bool(np.asarray(check(arr(s)[None]))[0] >= 0))
    si.setMotionValidator(EdgeValidator(si))
    si.setup()
    ss = og.SimpleSetup(si)
    ends = []
    for q in (qa, qb):
        s = space.allocState()
        for i in range(n):
            s[i] = float(q[i])
        ends.append(s)
    ss.setStartAndGoalStates(ends[0], ends[1])
    planner = og.RRTConnect(si)
    planner.setRange(math.radians(EDGE_DEG))
    ss.setPlanner(planner)
    return si, ss, arr


def _simplified(si, path) -> None:
    """``path`` (OMPL's) shortcut in place as OMPL's ``PathSimplifier.simplify`` does, less its B-spline smoothing
    and its clock (a fixed number of rounds: the same result every run)."""
    from ompl import geometric as og

    ps = og.PathSimplifier(si)
    more = ps.reduceVertices(path, 0, 0, 0.33)
    ps.collapseCloseVertices(path)
    for _ in range(SIMPLIFY_ROUNDS):
        if not more:
            break
        more = ps.reduceVertices(path, 0, 0, 0.1)
    for _ in range(SIMPLIFY_ROUNDS):
        if not ps.partialShortcutPath(path, 0, 0, 0.33, 0.005):
            break
    ps.reduceVertices(path, 0, 0, 0.1)


def joint_path(lower, upper, qa: np.ndarray, qb: np.ndarray, check, step_deg: float, seed: int = SEED,
               max_states: int = MAX_STATES):
    """The nodes ``[qa, ..., qb]`` (rad) of a path in the joints whose every edge, sampled every ``step_deg`` of its
    largest joint (:func:`edge_samples`), ``check`` (joints ``(n, dof)`` -> clearance ``(n,)`` mm) finds clear:
    the straight edge where it is, else OMPL's RRT-Connect (module doc), simplified and checked again; None where
    the trees do not connect within ``max_states`` random states (or :data:`MAX_TIME_S`)."""
    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    if edge_clear(check, qa, qb, step_deg):
        return [qa, qb]
    from ompl import base as ob
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    m, box = math.radians(LIMIT_MARGIN_DEG), math.radians(BOX_DEG)
    lo = np.maximum(np.asarray(lower, np.float64) + m, np.minimum(qa, qb) - box)
    hi = np.minimum(np.asarray(upper, np.float64) - m, np.maximum(qa, qb) + box)
    lo, hi = np.minimum(lo, np.minimum(qa, qb)), np.maximum(hi, np.maximum(qa, qb))  # the ends inside the bounds
    ou.RNG.setSeed(int(seed))  # before the planner's, the sampler's and the simplifier's generators are made
    si, ss, arr = _setup(_space(lo, hi, step_deg), check, qa, qb, step_deg)
    drawn = [0]

    def spent() -> bool:
        drawn[0] += 1
        return drawn[0] > max_states

    ptc = ob.plannerOrTerminationCondition(ob.timedPlannerTerminationCondition(MAX_TIME_S),
                                           ob.PlannerTerminationCondition(spent))
    ss.solve(ptc)
    if not ss.haveExactSolutionPath():
        return None
    path = ss.getSolutionPath()
    _simplified(si, path)
    nodes = [arr(s) for s in path.getStates()]
    if not (np.allclose(nodes[0], qa, atol=1e-12) and np.allclose(nodes[-1], qb, atol=1e-12)):
        return None
    nodes[0], nodes[-1] = qa, qb
    if not all(edge_clear(check, a, b, step_deg) for a, b in zip(nodes[:-1], nodes[1:])):
        return None
    return nodes
