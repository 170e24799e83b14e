"""One conformal step (:func:`walk_step`, the body of every walk's loop), pure JAX.

A step (the paper's Section 2.1) from the current waypoint ``o`` with unit
normal ``n`` and incoming tangent direction ``e_in``:

1. the travel direction ``d`` is ``e_in`` turned by the signed planar turn about ``n``;
2. the region of interest is the ``l x w = stp x stp/2`` rectangle ahead of
   ``o`` along ``d`` in the tangent plane (within ``BAND * stp`` of it along the
   normal), grown by up to ``max(GROWTH)`` when it holds fewer than six points or
   none near its far end;
3. a quadric is fitted to it in the local frame ``(d, n x d, n)``, in step units, each point
   weighted by how deep inside the ROI it lies (:func:`roi_levels`: the weights fall to zero at the
   ROI's edges and the levels blend, so the fit and the step are continuous in the waypoint);
4. the next waypoint is the Eq. (4) minimizer on that quadric
   (:func:`kernels.solver.solve_heading`), and its normal the quadric's.

The ``K`` points gathered around the query (:func:`kernels.neighbors.gather`, the 27 grid cells)
are mostly outside the ROI: where the grid carries ``roi_slots`` (``M < K``), the ones inside the
box of the largest ROI level (:func:`roi_box`; a point outside it weighs 0 at every level) are
packed into ``M`` slots (:func:`pack`) before the levels and the fit are computed on them, the
same points in the same order (a step whose box holds more than ``M`` is flagged, and
:func:`jaxplan.planner.walk` walks again unpacked).

A step *fails* (the walk has left the cloud) when no ROI level qualifies or the
solution is farther than ``0.5 stp`` from every cloud point: the walk never
invents waypoints in empty space.

Units: millimetres relative to the grid origin; turns in radians.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import neighbors, quadric as qd, solver
from .vec3 import cross3, dot3, norm3

#: ROI length factors tried in turn (ROI width is always half the length).
GROWTH = (1.0, 1.25, 1.5, 2.0)
#: Half-thickness of the ROI slab along the normal, in step units.
BAND = 1.0
#: Fewest points a quadric is fitted to (a level's count: the sum of its points' weights).
MIN_ROI = 6
#: ROI size preferred when a grown ROI reaches it (the paper's Eq. 5 aims at 20).
PREFER_ROI = 12
#: The ROI must hold a point at least this far from the waypoint (step units).
REACH = 0.7
#: Fraction of each ROI extent (length, width, band) over which a point's fit weight falls from 1 to 0, centred on the edge.
TAPER = 0.5
#: Where the neighbourhood query is centred ahead of the waypoint (step units).
QUERY_AHEAD = 0.75
#: Grid cells must be at least this many step lengths wide to contain the ROI.
CELL_PER_STEP = 1.3
#: The geodesic method's tangent plane at a waypoint: the slope of a cubic fitted to the cloud
#: points within this radius (step units) of the step's midpoint, ...
TANGENT_RADIUS = 1.0
#: ... or within the radius (mm) where the cloud's density puts ``TANGENT_POINTS`` points, if larger
#: (:func:`jaxplan.planner.walk`), ...
TANGENT_POINTS = 24
#: ... where at least this many points lie (else the ROI quadric's own slope).
TANGENT_MIN = 12



def min_step(density: float) -> float:
    """The smallest step (mm) whose fully grown ROI (``max(GROWTH)``) expects :data:`MIN_ROI` points.

    The ROI is ``g stp`` long and ``g stp / 2`` wide, so it holds ``density g² stp² / 2`` points
    (``density`` in points/mm²).
    """
    g = max(GROWTH)
    return math.sqrt(MIN_ROI / (0.5 * g * g * density))

class State(NamedTuple):
    """Carry of the walk (all per pass)."""

    point: jax.Array  # (3,) current waypoint
    direction: jax.Array  # (3,) incoming tangent direction
    normal: jax.Array  # (3,) unit normal at point
    previous: jax.Array  # (3,) previous waypoint
    has_previous: jax.Array  # () bool
    alive: jax.Array  # () bool
    segment: jax.Array  # () int32


class StepInput(NamedTuple):
    """Per-step inputs of the walk."""

    turn: jax.Array  # () signed planar turn at the current waypoint, rad
    stp: jax.Array  # () chord length of this step, mm (0 = padding)
    restart_point: jax.Array  # (3,) where to restart if the walk is dead (projection of the next planar point)
    restart_normal: jax.Array  # (3,)
    restart_direction: jax.Array  # (3,) planar direction of the segment ending at the restart point
    restart_ok: jax.Array  # () bool


def to_local(points, origin, rot, scale):
    """``((points - origin) @ rot.T) / scale`` written elementwise (XLA CPU runs tiny matmuls slowly), scaled
    by the reciprocal: XLA rewrites a division by a broadcast scalar into that product in some fusions and
    not in others (a batched walk rounded differently from a single one)."""
    d = (points - origin) * (1.0 / scale)
    return d[..., 0:1] * rot[:, 0] + d[..., 1:2] * rot[:, 1] + d[..., 2:3] * rot[:, 2]


def tangent_dir(v, n):
    """``v`` made tangent to the unit normal ``n`` and normalised (the travel direction at a waypoint)."""
    t = v - dot3(v, n) * n
    return t * (1.0 / jnp.maximum(norm3(t), 1e-20))


def travel_frame(direction, normal, turn):
    """The step's local frame ``(3, 3)``, rows ``e1`` (travel), ``e2``, ``e3 = normal``: the incoming
    ``direction`` made tangent and turned by the signed planar ``turn`` (rad) about ``normal``."""
    e_in = tangent_dir(direction, normal)
    d = jnp.cos(turn) * e_in + jnp.sin(turn) * cross3(normal, e_in)
    return qd.frame(normal, d)


def fallback_query(stp, roi_min, cell):
    """``(unit, ahead)`` of the fallback ROI (:func:`roi_fit`): its length in step units (at least 1: the
    paper's) and how far ahead (mm) its gather is centred, only as far as its largest level needs (the 27
    cells reach at least one ``cell`` either side of the query)."""
    unit = jnp.maximum(1.0, roi_min / stp)
    return unit, jnp.maximum(QUERY_AHEAD * stp, max(GROWTH) * unit * stp - cell)


class Roi(NamedTuple):
    """The fitted region of interest of one step (step units, local frame).

    ``local``, ``valid`` and ``weight`` are the ROI's candidates: the gathered points inside the box of
    its largest level (:func:`roi_box`), packed into ``M`` slots (``grid.roi_slots``; all ``K`` gathered
    slots without it); ``cloud_local`` and ``cloud_valid`` are all ``K`` gathered points.
    """

    rot: jax.Array  # (3, 3) rows e1 (travel direction), e2, e3 (normal)
    quad: qd.Quadric  # the ROI's quadric patch
    local: jax.Array  # (M, 3) candidate points in the local frame
    valid: jax.Array  # (M,) candidate slots holding a cloud point
    weight: jax.Array  # (M,) the candidates' fit weights in [0, 1] (:func:`roi_levels`; 0: not in the ROI)
    ok: jax.Array  # () some ROI level has enough points reaching far enough
    near_local: jax.Array  # (K, 3) the first gather (centred QUERY_AHEAD stp ahead), local frame
    near_valid: jax.Array  # (K,)
    cloud_local: jax.Array  # (K, 3) the gather the ROI was taken from (the first or the fallback's), local frame
    cloud_valid: jax.Array  # (K,)
    overflow: jax.Array  # () more candidates than M slots (some were dropped: the walk is redone without packing)

    @property
    def mask(self) -> jax.Array:
        """``(M,)`` the candidates with a positive fit weight: the ROI's points."""
        return self.weight > 0


def _box(length):
    """``(x_lo, x_hi, y_half, z_half)`` of the box where the weights of a level of ``length`` (step units or mm)
    and band ``BAND length / max(GROWTH)`` are not 0 (:func:`level_weights`: each ramp reaches
    ``TAPER / 2`` of its extent beyond the edge)."""
    band = BAND * length / max(GROWTH)
    return -0.5 * TAPER * length, (1.0 + 0.5 * TAPER) * length, (0.25 + 0.25 * TAPER) * length, (1.0 + TAPER) * band


def roi_box(loc, valid, unit):
    """``(K,)`` the candidates ``loc`` (step units) that may get a positive fit weight at some ROI level
    scaled by ``unit`` (:func:`roi_levels`): those inside the box where the largest level's weights
    (:func:`level_weights`, length ``max(GROWTH) unit``) are not 0, grown by 0.1 % (the smaller levels'
    boxes lie inside it, and all share its band), so that a point outside it has weight 0 at every level."""
    x_lo, x_hi, y_half, z_half = (1.001 * e for e in _box(max(GROWTH) * unit))
    x, y, z = loc[:, 0], loc[:, 1], loc[:, 2]
    return valid & (x > x_lo) & (x < x_hi) & (jnp.abs(y) < y_half) & (jnp.abs(z) < z_half)


def box_area(length: float) -> float:
    """Tangent-plane area (mm²) of :func:`roi_box` for ROI levels of unit length ``length`` mm (host side:
    how many slots ``grid.roi_slots`` needs at a cloud's density)."""
    x_lo, x_hi, y_half, _ = _box(max(GROWTH) * length)
    return (x_hi - x_lo) * 2.0 * y_half


def pack(loc, keep, size: int):
    """The rows of ``loc`` where ``keep``, in order, in the first of ``size`` slots (those past ``size``
    are dropped): ``(packed (size, 3), valid (size,), overflow ())``. Slot ``j`` takes the first row
    whose running count of kept rows reaches ``j + 1`` (a binary search of the cumulative sum, then a
    gather: no scatter, which XLA:CPU would not compile into the walk's one loop kernel)."""
    count = jnp.cumsum(keep.astype(jnp.int32))
    slot = jnp.arange(1, size + 1, dtype=jnp.int32)
    row = jnp.minimum(jnp.searchsorted(count, slot, side="left", method="scan_unrolled"), loc.shape[0] - 1)
    valid = slot <= count[-1]
    return jnp.where(valid[:, None], loc[row], 0.0), valid, count[-1] > size


def _candidates(grid: neighbors.Grid, loc, valid, unit):
    """The ROI's candidates of one gather (:class:`Roi`): ``(local, valid, overflow)``."""
    if grid.roi_slots is None or grid.roi_slots.shape[0] >= loc.shape[0]:  # static: no packing
        return loc, valid, jnp.zeros((), bool)
    return pack(loc, roi_box(loc, valid, unit), grid.roi_slots.shape[0])


#: Why a step failed (``cause`` of :func:`step_status`): 0 = it did not.
OK, NO_ROI, FIT_FAILED, OFF_CLOUD = 0, 1, 2, 3
#: A step of the AL solver (``step_solver="al"``) that found no heading meeting its constraints.
CONSTRAINT = 4


def _ramp(a):
    """Smoothstep: 0 for ``a <= 0``, 1 for ``a >= 1``, ``3a^2 - 2a^3`` between (continuous slope)."""
    a = jnp.clip(a, 0.0, 1.0)
    return a * a * (3.0 - 2.0 * a)


def level_weights(loc, valid, length, band):
    """Fit weights in ``[0, 1]`` of the candidates ``loc`` (step units) for one ROI level of length
    ``length`` (width ``length / 2``) and half-thickness ``band``: a smoothstep across each edge of
    the box, over :data:`TAPER` of its extent centred on the edge (1/2 on the edge, 1 inside,
    0 outside), so a point's weight is continuous in its position; 0 in padding."""
    x, y, z = loc[:, 0], loc[:, 1], loc[:, 2]
    # reciprocals of the ramps' widths, multiplied in (no division by a broadcast scalar: :func:`to_local`)
    ix, iy, iz = 1.0 / (TAPER * length), 1.0 / (TAPER * 0.5 * length), 1.0 / (TAPER * 2.0 * band)
    w = _ramp(x * ix + 0.5) * _ramp((length - x) * ix + 0.5) * _ramp((0.25 * length - jnp.abs(y)) * iy + 0.5)
    return jnp.where(valid, w * _ramp((band - jnp.abs(z)) * iz + 0.5), 0.0)


def roi_levels(loc, dist, valid, unit):
    """The ROI's fit weights and its ``ok`` for the paper's levels scaled by ``unit`` (step units, >= 1).

    The rule: the smallest level holding :data:`PREFER_ROI` points, else the smallest holding
    :data:`MIN_ROI`, with a point at least :data:`REACH` from the waypoint. Every part of it is made
    continuous in the points' positions (so the fitted quadric, hence the step, is a continuous
    function of the waypoint and of ``stp``): a point's weight tapers to 0 at each level's edges
    (:func:`level_weights`), a level's count is the sum of its weights, and the levels are blended,
    each taking the share ``s_k prod_{j<k} (1 - s_j)`` of the choice in the rule's order, with
    ``s_k`` ramping from 0 to 1 as the level's count goes from ``need - 1`` to ``need + 1`` (times
    the weight within :data:`REACH` +- 0.05 of its farthest point, capped at 1). A point entering or
    leaving an ROI enters the fit with weight zero; before (hard masks), one point at the far edge
    of a 12-point ROI across a crease of the origami turned a straight step by 36 degrees.
    ``ok``: some level has a share. The weights reach ``TAPER / 2`` of a level's length beyond its
    far edge (2.5 steps at the largest level). The 27 cells gathered around the query reach at least
    one cell (:data:`CELL_PER_STEP` times the index's largest step) beyond it, 2.05 steps ahead at
    that largest step, so there the outer part of the largest level's far ramp may go ungathered.
    """
    near = jnp.where(valid, _ramp((dist - REACH) * 10.0 + 0.5), 0.0)
    weight = jnp.zeros(loc.shape[0], loc.dtype)
    rest = jnp.ones((), loc.dtype)
    for need in (PREFER_ROI, MIN_ROI):
        for g in GROWTH:
            w = level_weights(loc, valid, g * unit, BAND * unit)
            share = _ramp(0.5 * (jnp.sum(w) - need + 1.0)) * jnp.minimum(jnp.sum(w * near), 1.0)
            weight = weight + rest * share * w
            rest = rest * (1.0 - share)
    ok = rest < 1.0
    return weight / jnp.maximum(1.0 - rest, 1e-12), ok


def roi_fit(grid: neighbors.Grid, cap: int, point, direction, normal, turn, stp, roi_min=0.0,
            inline: bool = False) -> Roi:
    """Steps 1-3 of the module doc: travel direction, ROI, quadric fit.

    The paper's ``stp x stp/2`` ROI (grown by :data:`GROWTH`) is used wherever one of its
    levels qualifies. Where none does (the step is short for the cloud's density), the same
    levels are tried at the length ``roi_min`` (mm) instead, so that the fit still sees a
    dozen points; the walk then never stops on a continuous cloud. ``roi_min = 0`` (the
    default) keeps the paper's ROI only.

    Args:
      point: ``(3,)`` current waypoint, mm (grid frame).
      direction: ``(3,)`` incoming travel direction (made tangent here).
      normal: ``(3,)`` unit surface normal at ``point``.
      turn: signed planar turn at ``point``, rad.
      stp: chord length of the step, mm.
      roi_min: length (mm) of the fallback ROI, at most one grid cell (the 27 cells around the
        query then hold its largest level; :func:`jaxplan.planner.roi_length`).
      inline: static; the fit's normal equations written for one loop kernel (:func:`kernels.quadric.fit`), and
        the gathers' cells counted (:func:`kernels.neighbors.gather_rows`).
    """
    rot = travel_frame(direction, normal, turn)
    pts, valid = neighbors.gather(grid, point + QUERY_AHEAD * stp * rot[0], cap, inline)
    near_local, near_valid = to_local(pts, point, rot, stp), valid
    loc, valid, over = _candidates(grid, near_local, near_valid, 1.0)
    mask, ok = roi_levels(loc, norm3(loc), valid, 1.0)
    if isinstance(roi_min, (int, float)) and roi_min == 0:  # static: the paper's ROI only (the fill)
        return Roi(rot, qd.fit(loc, mask, inline), loc, valid, mask, ok, near_local, near_valid, near_local,
                   near_valid, over)
    # the fallback: its own gather, centred only as far ahead as its largest level needs (the
    # 27 cells reach at least one cell, >= roi_min, either side of the query), so the paper's
    # levels above see exactly the points they saw without it
    # It runs only where no paper level qualified (``lax.cond``; under ``vmap`` both branches run).
    def fallback(_):
        unit, ahead = fallback_query(stp, roi_min, grid.cell)
        pts2, valid2 = neighbors.gather(grid, point + ahead * rot[0], cap, inline)
        all2 = to_local(pts2, point, rot, stp)
        loc2, cand2, over2 = _candidates(grid, all2, valid2, unit)
        wide, wide_ok = roi_levels(loc2, norm3(loc2), cand2, unit)
        return loc2, cand2, wide, wide_ok, all2, valid2, over2

    loc, valid, mask, ok, cloud_local, cloud_valid, over = jax.lax.cond(
        ok, lambda _: (loc, valid, mask, ok, near_local, near_valid, over), fallback, None)
    return Roi(rot, qd.fit(loc, mask, inline), loc, valid, mask, ok, near_local, near_valid, cloud_local, cloud_valid,
               over)


def tangent_points(loc, valid, stp, tangent_r, cell):
    """``(K,)`` the points of the first gather (``loc``: local frame, step units) that :func:`tangent_slope`'s
    cubic is fitted to: within ``max(TANGENT_RADIUS stp, tangent_r)`` mm of the step's midpoint (capped where
    the gather, 27 cells of ``cell`` mm around ``QUERY_AHEAD stp`` ahead, no longer holds the disc) and within
    the ROI's band along the normal."""
    r_mm = jnp.minimum(jnp.maximum(TANGENT_RADIUS * stp, tangent_r), cell - abs(QUERY_AHEAD - 0.5) * stp)
    r = r_mm / stp
    dist = jnp.sqrt((loc[:, 0] - 0.5) ** 2 + loc[:, 1] ** 2)
    return valid & (dist < r) & (jnp.abs(loc[:, 2]) <= BAND * jnp.maximum(r, 1.0))


def near_cloud(loc, valid, x, near, stp):
    """Whether the step's solution ``x`` (local frame, step units) lies within ``max(0.5 stp, near)`` mm of
    one of the gathered points ``loc`` (``valid``): else the step has left the cloud (:data:`OFF_CLOUD`)."""
    nearest = jnp.min(jnp.where(valid, dot3(loc - x, loc - x), jnp.inf))
    return nearest <= jnp.maximum(0.25, (near / stp) ** 2)


def fail_cause(roi_ok, fit_ok, near_ok, feasible):
    """Why a step failed, the first that applies: :data:`NO_ROI`, :data:`FIT_FAILED`, :data:`OFF_CLOUD`,
    :data:`CONSTRAINT`; :data:`OK` where none does."""
    return jnp.where(~roi_ok, NO_ROI, jnp.where(~fit_ok, FIT_FAILED, jnp.where(~near_ok, OFF_CLOUD,
                     jnp.where(feasible, OK, CONSTRAINT))))


def tangent_slope(roi: Roi, grid: neighbors.Grid, stp, tangent_r=0.0, inline: bool = False):
    """Slope ``(df/dx, df/dy)`` at the waypoint (the local origin) for the geodesic method's tangent plane.

    A cubic (:func:`kernels.quadric.cubic_slope_at_origin`) fitted to the points of the first
    gather within ``max(TANGENT_RADIUS stp, tangent_r)`` of the step's midpoint (and within
    the ROI's band along the normal): the quadric of the ROI tilts its tangent plane by the
    surface's third derivatives times the ROI size squared, which does not shrink with the step
    where the ROI is held at a minimum size by the cloud's density, and the tilt turns the
    walk (the deviation from the exact geodesic then stops falling as ``stp^2``). Where fewer
    than :data:`TANGENT_MIN` points qualify (a cloud's edge), the ROI quadric's slope.

    Args:
      stp: the step, mm.
      tangent_r: radius (mm) of the fit where the cloud is too sparse for ``TANGENT_RADIUS``
        steps; it is capped where the first gather (27 cells around ``QUERY_AHEAD stp``
        ahead) no longer holds the whole disc.
    """
    loc = roi.near_local
    inside = tangent_points(loc, roi.near_valid, stp, tangent_r, grid.cell)
    cubic = qd.cubic_slope_at_origin(loc, inside, inline)
    zero = jnp.zeros((), loc.dtype)
    quad = qd.gradient(roi.quad, zero, zero)
    use = (jnp.sum(inside) >= TANGENT_MIN) & jnp.isfinite(cubic[0]) & jnp.isfinite(cubic[1])
    return jnp.where(use, cubic[0], quad[0]), jnp.where(use, cubic[1], quad[1])


def step_status(grid: neighbors.Grid, cap: int, point, direction, normal, previous, has_previous, turn, stp,
                roi_min=0.0, near=0.0, method: str = "conformal", step_solver: str = "exact", tangent_r=0.0,
                constraints=None, inline: bool = False):
    """One step (see the module doc) with the cause of a failure.

    Args:
      roi_min: fallback ROI length, mm (see :func:`roi_fit`).
      near: the solution must lie within ``max(0.5 stp, near)`` mm of a cloud point.
      method: ``"conformal"`` (Eq. 4, :func:`kernels.solver.solve_heading`) or
        ``"geodesic"`` (the planar turn in the tangent plane,
        :func:`kernels.solver.geodesic_heading`, the plane of :func:`tangent_slope`); static.
      step_solver: ``"exact"`` or ``"al"`` (:func:`kernels.al.solve`, either method, the same tangent
        plane); static.
      tangent_r: the geodesic method's least radius (mm) of its tangent-plane fit (:func:`tangent_slope`).
      constraints: with ``"al"``, ``None`` or a :class:`kernels.al.Constraints` (keep-out, slope).
      inline: static; fits written for one loop kernel (:func:`kernels.quadric.fit`).

    Returns:
      ``(next_point (3,), next_normal (3,), ok (), roi_count (), cause (), overflow ())``; ``cause``
      is :data:`OK`, :data:`NO_ROI`, :data:`FIT_FAILED`, :data:`OFF_CLOUD` or :data:`CONSTRAINT`;
      ``overflow``: the ROI had more candidates than ``grid.roi_slots`` holds (:class:`Roi`).
    """
    roi = roi_fit(grid, cap, point, direction, normal, turn, stp, roi_min, inline)
    prev_loc = to_local(previous, point, roi.rot, stp)
    feasible = True
    slope = tangent_slope(roi, grid, stp, tangent_r, inline) if method == "geodesic" else None
    if step_solver == "al":  # the augmented Lagrangian (kernels/al.py), static
        from . import al

        x_al, info = al.solve(roi.quad, prev_loc, turn, 1.0, jnp.asarray(has_previous, prev_loc.dtype), method,
                              al.to_local_constraints(constraints, point, roi.rot, stp), slope)
        phi = jnp.arctan2(x_al[1], x_al[0])
        feasible = info["feasible"]
    elif method == "geodesic":
        phi = solver.geodesic_heading(roi.quad, prev_loc, turn, has_previous, slope)
    else:
        phi = solver.solve_heading(roi.quad, prev_loc, turn, has_previous)
    x = solver.point_at(roi.quad, phi)
    n_loc = qd.normal(roi.quad, x[0], x[1])
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(n_loc))
    near_ok = near_cloud(roi.cloud_local, roi.cloud_valid, x, near, stp)
    ok = roi.ok & finite & near_ok & feasible
    cause = fail_cause(roi.ok, finite, near_ok, feasible)
    world = lambda v: v[0] * roi.rot[0] + v[1] * roi.rot[1] + v[2] * roi.rot[2]
    return point + stp * world(x), world(n_loc), ok, jnp.sum(roi.weight > 0), cause, roi.overflow


def step(grid: neighbors.Grid, cap: int, point, direction, normal, previous, has_previous, turn, stp,
         roi_min=0.0, near=0.0, method: str = "conformal", step_solver: str = "exact", tangent_r=0.0):
    """One step (see the module doc and :func:`step_status`).

    Returns:
      ``(next_point (3,), next_normal (3,), ok (), roi_count ())``; ``ok`` is False
      where the walk has left the cloud.
    """
    return step_status(grid, cap, point, direction, normal, previous, has_previous, turn, stp, roi_min, near,
                       method, step_solver, tangent_r)[:4]


def walk_step(grid: neighbors.Grid, cap: int, s: State, inp: StepInput, roi_min=0.0, near=0.0,
              method: str = "conformal", step_solver: str = "exact", tangent_r=0.0, constraints=None,
              inline: bool = False):
    """One step of a walk (the body of :func:`jaxplan.planner._walk_chunk`'s loop): ``(new_state, (point, normal,
    valid, segment, roi_count, cause, overflow))``; a step with ``inp.stp == 0`` is padding (the state is kept).

    A failed step marks its waypoint invalid and kills the walk; a dead walk restarts at the next step whose
    ``restart_ok`` is set (a new segment). ``cause``: why the step failed (:data:`OK` where it did not or the
    walk was already dead); ``overflow``: a live step's ROI had more candidates than ``grid.roi_slots``
    (:class:`Roi`). The other arguments are those of :func:`step_status`."""
    active = inp.stp > 0
    stp = jnp.where(active, inp.stp, 1.0)
    x, nx, ok, count, cause, over = step_status(grid, cap, s.point, s.direction, s.normal, s.previous,
                                          s.has_previous, inp.turn, stp, roi_min, near, method, step_solver,
                                          tangent_r, constraints, inline)
    advance = s.alive & ok & active
    restart = (~advance) & active & inp.restart_ok
    new_dir_adv = tangent_dir(x - s.point, nx)
    point = jnp.where(advance, x, jnp.where(restart, inp.restart_point, s.point))
    normal = jnp.where(advance, nx, jnp.where(restart, inp.restart_normal, s.normal))
    direction = jnp.where(advance, new_dir_adv, jnp.where(restart, inp.restart_direction, s.direction))
    previous = jnp.where(advance, s.point, s.previous)
    has_previous = jnp.where(advance, True, jnp.where(restart, False, s.has_previous))
    alive = advance | restart | (s.alive & ~active)
    segment = s.segment + jnp.where(restart, 1, 0)
    new = State(point, direction, normal, previous, has_previous, alive, segment)
    failed = jnp.where(s.alive & active & ~ok, cause, OK)
    out = (point, normal, advance | restart, segment, count, failed, over & s.alive & active)
    return new, out
