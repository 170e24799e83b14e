"""The geometry of one step, pure JAX (the step itself: :func:`kernels.step.step`; docs/method.md, *Step*).

The travel frame (:func:`travel_frame`), the ROI's levels and their continuous fit weights (:func:`roi_levels`),
the packing of the gathered candidates inside the largest level's box into ``grid.roi_slots`` (:func:`roi_box`,
:func:`pack_index`), the geodesic tangent plane's points (:func:`tangent_points`) and why a step fails
(:func:`near_cloud`, :func:`fail_cause`). Units: millimetres relative to the grid origin; turns in radians.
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
    """The smallest step (mm) whose fully grown ROI (``g stp x g stp / 2``, ``g = max(GROWTH)``) expects
    :data:`MIN_ROI` points at ``density`` points/mm²."""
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
    """``((points - origin) @ rot.T) / scale``, elementwise and times the reciprocal (no division by a broadcast
    scalar, which XLA rewrites in some fusions only: a batched walk would round otherwise than a single one)."""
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
    """``(unit, ahead)`` of the fallback ROI: its length in step units (at least 1) and how far ahead (mm) its
    gather is centred (as far as its largest level needs: the 27 cells reach one ``cell`` past the query)."""
    unit = jnp.maximum(1.0, roi_min / stp)
    return unit, jnp.maximum(QUERY_AHEAD * stp, max(GROWTH) * unit * stp - cell)


def _box(length):
    """``(x_lo, x_hi, y_half, z_half)`` of the box where a level of ``length`` (band ``BAND length / max(GROWTH)``)
    weighs more than 0 (:func:`level_weights`)."""
    band = BAND * length / max(GROWTH)
    return -0.5 * TAPER * length, (1.0 + 0.5 * TAPER) * length, (0.25 + 0.25 * TAPER) * length, (1.0 + TAPER) * band


def roi_box(loc, valid, unit):
    """``(K,)`` the candidates ``loc`` (step units) inside the largest level's box (:func:`_box`, grown by 0.1 %):
    a point outside it weighs 0 at every ROI level scaled by ``unit``."""
    x_lo, x_hi, y_half, z_half = (1.001 * e for e in _box(max(GROWTH) * unit))
    x, y, z = loc[:, 0], loc[:, 1], loc[:, 2]
    return valid & (x > x_lo) & (x < x_hi) & (jnp.abs(y) < y_half) & (jnp.abs(z) < z_half)


def box_area(length: float) -> float:
    """Tangent-plane area (mm²) of :func:`roi_box` for levels of unit length ``length`` mm (host side)."""
    x_lo, x_hi, y_half, _ = _box(max(GROWTH) * length)
    return (x_hi - x_lo) * 2.0 * y_half


#: Rows per block of :func:`lower_bound`'s first, counting stage.
SEARCH_BLOCK = 32


def lower_bound(count, s):
    """``min(searchsorted(count, s, side="left"), K - 1)`` for a non-decreasing int ``count (K,)``: each query's
    block of :data:`SEARCH_BLOCK` rows counted, then a binary search within it (fewer dependent gathers)."""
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
    """``(row (size,), valid (size,), overflow ())``: slot ``j`` the first row of ``keep`` whose running count
    reaches ``j + 1`` (:func:`lower_bound`: no scatter, which XLA:CPU keeps out of one loop kernel)."""
    count = jnp.cumsum(keep.astype(jnp.int32))
    slot = jnp.arange(1, size + 1, dtype=jnp.int32)
    return lower_bound(count, slot), slot <= count[-1], count[-1] > size


def pack(loc, keep, size: int):
    """The rows of ``loc`` where ``keep``, in order, in the first of ``size`` slots (:func:`pack_index`):
    ``(packed (size, 3), valid (size,), overflow ())``."""
    row, valid, over = pack_index(keep, size)
    return jnp.where(valid[:, None], loc[row], 0.0), valid, over


#: Why a step failed (:func:`fail_cause`): 0 = it did not; ``CONSTRAINT``: an AL step met no constraint.
OK, NO_ROI, FIT_FAILED, OFF_CLOUD, CONSTRAINT = 0, 1, 2, 3, 4


def _ramp(a):
    """Smoothstep: 0 for ``a <= 0``, 1 for ``a >= 1``, ``3a^2 - 2a^3`` between (continuous slope)."""
    a = jnp.clip(a, 0.0, 1.0)
    return a * a * (3.0 - 2.0 * a)


def level_weights(loc, valid, length, band):
    """Fit weights in ``[0, 1]`` of ``loc`` (step units) for one ROI level of ``length`` (width ``length / 2``)
    and half-thickness ``band``: a smoothstep across each edge over :data:`TAPER` of its extent; 0 in padding."""
    x, y, z = loc[:, 0], loc[:, 1], loc[:, 2]
    # reciprocals of the ramps' widths, multiplied in (no division by a broadcast scalar: :func:`to_local`)
    ix, iy, iz = 1.0 / (TAPER * length), 1.0 / (TAPER * 0.5 * length), 1.0 / (TAPER * 2.0 * band)
    w = _ramp(x * ix + 0.5) * _ramp((length - x) * ix + 0.5) * _ramp((0.25 * length - jnp.abs(y)) * iy + 0.5)
    return jnp.where(valid, w * _ramp((band - jnp.abs(z)) * iz + 0.5), 0.0)


def roi_levels(loc, dist, valid, unit):
    """The ROI's fit weights and ``ok`` (some level has a share) for the levels scaled by ``unit`` (>= 1).

    The rule, the smallest level holding :data:`PREFER_ROI` points, else :data:`MIN_ROI`, with a point at least
    :data:`REACH` out, made continuous: a level's count is the sum of its weights (:func:`level_weights`) and
    level ``k`` takes the share ``s_k prod_{j<k} (1 - s_j)``, ``s_k`` ramping from 0 to 1 as its count goes
    from ``need - 1`` to ``need + 1`` (times its reach weight), so no point at an ROI's edge turns a step.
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
    """``(K,)`` the points of the first gather (``loc``, step units) within ``max(TANGENT_RADIUS stp, tangent_r)``
    mm of the step's midpoint (capped where the gather no longer holds the disc) and the ROI's band."""
    r_mm = jnp.minimum(jnp.maximum(TANGENT_RADIUS * stp, tangent_r), cell - abs(QUERY_AHEAD - 0.5) * stp)
    r = r_mm / stp
    dist = jnp.sqrt((loc[:, 0] - 0.5) ** 2 + loc[:, 1] ** 2)
    return valid & (dist < r) & (jnp.abs(loc[:, 2]) <= BAND * jnp.maximum(r, 1.0))


def near_cloud(loc, valid, x, near, stp):
    """Whether ``x`` (local frame, step units) lies within ``max(0.5 stp, near)`` mm of a valid point of ``loc``."""
    nearest = jnp.min(jnp.where(valid, dot3(loc - x, loc - x), jnp.inf))
    return nearest <= jnp.maximum(0.25, (near / stp) ** 2)


def fail_cause(roi_ok, fit_ok, near_ok, feasible):
    """Why a step failed, the first that applies: :data:`NO_ROI`, :data:`FIT_FAILED`, :data:`OFF_CLOUD`,
    :data:`CONSTRAINT`; :data:`OK` where none does."""
    return jnp.where(~roi_ok, NO_ROI, jnp.where(~fit_ok, FIT_FAILED, jnp.where(~near_ok, OFF_CLOUD,
                     jnp.where(feasible, OK, CONSTRAINT))))
