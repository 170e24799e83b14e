"""The geometry of one conformal step, pure JAX (the step itself: :func:`kernels.step.step`).

A step (the paper's Section 2.1) from the current waypoint ``o`` with unit
normal ``n`` and incoming tangent direction ``e_in``:

1. the travel direction ``d`` is ``e_in`` turned by the signed planar turn about ``n``
   (:func:`travel_frame`);
2. the region of interest is the ``l x w = stp x stp/2`` rectangle ahead of
   ``o`` along ``d`` in the tangent plane (within ``BAND * stp`` of it along the
   normal), grown by up to ``max(GROWTH)`` when it holds fewer than six points or
   none near its far end;
3. a quadric is fitted to it in the local frame ``(d, n x d, n)``, in step units, each point
   weighted by how deep inside the ROI it lies (:func:`roi_levels`: the weights fall to zero at the
   ROI's edges and the levels blend, so the fit and the step are continuous in the waypoint);
4. the next waypoint is the Eq. (4) minimizer on that quadric
   (:func:`kernels.solver.solve_heading`), and its normal the quadric's.

The ``K`` points gathered around the query (:func:`kernels.neighbors.gather_rows`, the 27 grid cells)
are mostly outside the ROI: where the grid carries ``roi_slots`` (``M < K``), the ones inside the
box of the largest ROI level (:func:`roi_box`; a point outside it weighs 0 at every level) are
packed into ``M`` slots (:func:`pack_index`) before the levels and the fit are computed on them, the
same points in the same order (a step whose box holds more than ``M`` is flagged, and
:func:`jaxplan.planner.walk` walks again unpacked).

A step *fails* (the walk has left the cloud) when no ROI level qualifies or the
solution is farther than ``0.5 stp`` from every cloud point (:func:`near_cloud`,
:func:`fail_cause`): the walk never invents waypoints in empty space.

Units: millimetres relative to the grid origin; turns in radians.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import quadric as qd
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


#: Rows per block of :func:`lower_bound`'s first, counting stage.
SEARCH_BLOCK = 32


def lower_bound(count, s):
    """``min(searchsorted(count, s, side="left"), K - 1)`` for a non-decreasing int ``count (K,)`` and queries
    ``s``, the same integers in half the dependent gathers of a binary search: each query's block of
    :data:`SEARCH_BLOCK` rows counted among the blocks' last values (all compared at once), then a binary
    search of the 32 rows of that block (5 gathers, not ``log2 K``)."""
    k = count.shape[0]
    nb = -(-k // SEARCH_BLOCK)
    last = count[jnp.minimum(jnp.arange(1, nb + 1) * SEARCH_BLOCK - 1, k - 1)]
    b = jnp.sum(last[None, :] < s[:, None], axis=1).astype(jnp.int32)
    pos = b * SEARCH_BLOCK
    t = SEARCH_BLOCK // 2
    while t >= 1:  # (invariant: every row before pos holds less than s)
        pos = jnp.where(count[jnp.minimum(pos + t - 1, k - 1)] < s, pos + t, pos)
        t //= 2
    return jnp.where(b >= nb, k - 1, jnp.minimum(pos, k - 1))


def pack_index(keep, size: int):
    """``(row (size,), valid (size,), overflow ())``: slot ``j`` takes the first row of ``keep`` whose running
    count of kept rows reaches ``j + 1`` (:func:`lower_bound` of the cumulative sum: no scatter, which XLA:CPU
    would not compile into the walk's one loop kernel); rows past ``size`` are dropped."""
    count = jnp.cumsum(keep.astype(jnp.int32))
    slot = jnp.arange(1, size + 1, dtype=jnp.int32)
    return lower_bound(count, slot), slot <= count[-1], count[-1] > size


def pack(loc, keep, size: int):
    """The rows of ``loc`` where ``keep``, in order, in the first of ``size`` slots (:func:`pack_index`):
    ``(packed (size, 3), valid (size,), overflow ())``."""
    row, valid, over = pack_index(keep, size)
    return jnp.where(valid[:, None], loc[row], 0.0), valid, over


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
    leaving an ROI enters the fit with weight zero, so no single point at an ROI's edge can turn a step
    (with hard masks, one could: BENCHMARKS.md, issue 14, round 5).
    ``ok``: some level has a share. The weights reach ``TAPER / 2`` of a level's length beyond its
    far edge (2.5 steps at the largest level). The 27 cells gathered around the query reach at least
    one cell (:data:`CELL_PER_STEP` times the index's largest step) beyond it, 2.05 steps ahead at
    that largest step, so there the outer part of the largest level's far ramp may go ungathered.
    """
    near = jnp.where(valid, _ramp((dist - REACH) * 10.0 + 0.5), 0.0)
    weight = jnp.zeros(loc.shape[0], loc.dtype)
    rest = jnp.ones((), loc.dtype)
    levels = [level_weights(loc, valid, g * unit, BAND * unit) for g in GROWTH]  # (each traced once: both rules)
    counts = [(jnp.sum(w), jnp.minimum(jnp.sum(w * near), 1.0)) for w in levels]
    for need in (PREFER_ROI, MIN_ROI):
        for w, (count, reach) in zip(levels, counts):
            share = _ramp(0.5 * (count - need + 1.0)) * reach
            weight = weight + rest * share * w
            rest = rest * (1.0 - share)
    ok = rest < 1.0
    return weight / jnp.maximum(1.0 - rest, 1e-12), ok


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
