"""The one step of every walk (:func:`step`), pure JAX, and its loop body :func:`walk_step`.

Its callers: :func:`jaxplan.planner.walk` (chunks of a ``while_loop``), :func:`jaxplan.fill.batch.walk_straight`
(vmapped rows) and :func:`jaxplan.diff.mapping_objective` (fractional steps under ``scan``, choices optionally
held). A step: the ROI and its quadric (:func:`roi_fit`), the geodesic tangent plane (:func:`tangent_slope`), the
heading (:func:`heading`, exact or AL, at chord ``chord`` step lengths) and the status (docs/method.md, *Step*).
The root solves are ``jax.custom_jvp`` functions (:func:`implicit_root`): derivatives by the implicit function
theorem at the root. ``held`` (``(use, Choices)``): where ``use``, an earlier step's discrete choices replace this
step's (the fit weights are always recomputed). Units: mm relative to the grid origin; the ROI's frame in step
units; turns in radians.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import neighbors, quadric as qd, solver
from . import walk as wk
from .vec3 import norm3

#: Newton iterations that polish the multisection's heading (quadratic convergence).
POLISH = 1


# ----------------------------------------------------------------- implicit differentiation
def implicit_root(residual, solve, n_out: int = 1):
    """``z(theta)`` with ``residual(z, *theta) = 0``: computed by ``solve(*theta)``, differentiated by the implicit
    function theorem (``jax.custom_jvp``). ``n_out > 1``: ``solve`` also returns discrete by-products (held fixed,
    passed to the scalar ``residual`` after ``z``)."""

    @jax.custom_jvp
    def f(*theta):
        return solve(*theta)

    @f.defjvp
    def f_jvp(primals, tangents):
        out = f(*primals)
        z, extra = (out, ()) if n_out == 1 else (out[0], tuple(out[1:]))
        res = lambda zz, *t: residual(zz, *extra, *t)
        rz = jax.grad(res, argnums=0)(z, *primals)
        _, rt = jax.jvp(lambda *t: res(z, *t), primals, tangents)
        rz = jnp.where(jnp.abs(rz) > 1e-12, rz, 1e-12)
        dz = -rt / rz
        if n_out == 1:
            return z, dz
        return out, (dz,) + tuple(jnp.zeros_like(e) for e in extra)

    return f


# ------------------------------------------------------------------------ the step at chord c
def _radius_residual(r, coef, mu, sd, phi, c):
    h = qd.height(qd.Quadric(coef, mu, sd), r * jnp.cos(phi), r * jnp.sin(phi))
    return r * r + h * h - c * c


_RADIUS = {unroll: implicit_root(_radius_residual, lambda coef, mu, sd, phi, c, unroll=unroll: solver.chord_radius(
    qd.Quadric(coef, mu, sd), phi, c, solver.NEWTON + 2, 1e-6 * c, unroll)) for unroll in (False, True)}


def point_at(q: qd.Quadric, phi, c=1.0, unroll: bool = False):
    """The point of patch ``q`` at heading ``phi`` and chord ``c`` (step units), differentiable (the radius by
    the implicit function theorem); ``unroll``: :func:`kernels.solver.chord_radius`'s."""
    c = jnp.asarray(c, q.coef.dtype)
    r = _RADIUS[unroll](q.coef, q.mu, q.sd, phi, c)
    x, y = r * jnp.cos(phi), r * jnp.sin(phi)
    return jnp.stack([x, y, qd.height(q, x, y)])


def _scaled(q: qd.Quadric, c) -> qd.Quadric:
    """``q`` seen in units of ``c`` step lengths: ``h'(x) = h(c x) / c`` (chord ``c`` becomes 1)."""
    return qd.Quadric(q.coef / c, q.mu / c, q.sd / c)


def _cos_slope(phi, coef, mu, sd, prev, c, unroll: bool = False):
    """:func:`kernels.solver.cos_and_slope` at the differentiable point at heading ``phi``, chord ``c``."""
    q = qd.Quadric(coef, mu, sd)
    return solver.cos_and_slope(q, prev, phi, point_at(q, phi, c, unroll), tiny=1e-9)


def _conformal_residual(phi, straight, coef, mu, sd, prev, turn, c, hp, unroll: bool = False):
    cosv, slope = _cos_slope(phi, coef, mu, sd, prev, c, unroll)
    corner = cosv + jnp.cos(turn)  # cos - cos_target, cos_target = -cos(turn)
    return jnp.where(straight > 0, slope, corner) * hp + (1.0 - hp) * phi


def _polish(res, phi):
    for _ in range(POLISH):
        g, dg = jax.jvp(res, (phi,), (jnp.ones_like(phi),))
        phi = phi - jnp.clip(g / jnp.where(jnp.abs(dg) > 1e-9, dg, 1e-9), -0.05, 0.05)
    return phi


def _conformal_solve(coef, mu, sd, prev, turn, c, hp, force, unroll: bool = False):
    """The exact multisection at chord ``c`` (the patch scaled by ``1/c``), polished by Newton's method, and
    which root it took (``force >= 0``: that one)."""
    q = _scaled(qd.Quadric(coef, mu, sd), c)
    p = prev / c
    cos_target = -jnp.cos(turn)
    phi_s, c_min, lo, hi = solver.corner_bracket(q, p, turn, unroll)
    phi_root = solver.multisect(lambda a: solver.cos_at(q, p, a, unroll) - cos_target, lo, hi, jnp.zeros_like(turn),
                                unroll=unroll)
    straight = jnp.where(force >= 0, force, (cos_target <= c_min).astype(phi_s.dtype))
    phi = jnp.where(straight > 0, phi_s, phi_root)
    phi = _polish(lambda a: _conformal_residual(a, straight, coef, mu, sd, prev, turn, c, 1.0, unroll), phi)
    return jnp.where(hp > 0, phi, 0.0), straight


def _geodesic_residual(phi, coef, mu, sd, slope, prev, turn, c, hp, unroll: bool = False):
    t1, t2, target = solver.geodesic_frame(slope, prev, turn, hp)
    x = point_at(qd.Quadric(coef, mu, sd), phi, c, unroll)
    return solver.wrap_angle(jnp.arctan2(jnp.sum(x * t2), jnp.sum(x * t1)) - target)


def _geodesic_solve(coef, mu, sd, slope, prev, turn, c, hp, unroll: bool = False):
    q = _scaled(qd.Quadric(coef, mu, sd), c)  # the slope at the origin is the same in step units of c
    phi = solver.geodesic_heading(q, prev / c, turn, hp > 0, (slope[0], slope[1]), unroll)
    return _polish(lambda a: _geodesic_residual(a, coef, mu, sd, slope, prev, turn, c, hp, unroll), phi)


#: The exact headings, by ``unroll`` (static: the loops of :mod:`kernels.solver` written out, :func:`heading`).
_CONFORMAL = {u: implicit_root(lambda phi, straight, coef, mu, sd, prev, turn, c, hp, force, u=u: _conformal_residual(
    phi, straight, coef, mu, sd, prev, turn, c, hp, u), functools.partial(_conformal_solve, unroll=u), n_out=2)
    for u in (False, True)}
_GEODESIC = {u: implicit_root(functools.partial(_geodesic_residual, unroll=u), functools.partial(_geodesic_solve,
                                                                                                  unroll=u))
             for u in (False, True)}


def _al_residual(phi, active, coef, mu, sd, slope, prev, turn, c, hp, cons, method: str):
    """The condition that pins the AL's heading: the active inequality ``g_k(X(phi)) = 0`` (``active = k >= 0``),
    else the stationarity of the unconstrained objective (conformal; ``phi = 0`` at a first step) or the
    geodesic angle residual."""
    from . import al

    if method == "geodesic":
        free = _geodesic_residual(phi, coef, mu, sd, slope, prev, turn, c, hp)
    else:
        cosv, dcos = _cos_slope(phi, coef, mu, sd, prev, c)
        free = jnp.where(hp > 0, (cosv + jnp.cos(turn)) * dcos, phi)
    if cons is None:
        return free
    q = qd.Quadric(coef, mu, sd)
    _, g = al.constraint_values(q, point_at(q, phi, c)[:2], c, cons)
    k = jnp.maximum(active, 0.0).astype(jnp.int32)
    return jnp.where(active >= 0, g[k], free)


def al_heading(q: qd.Quadric, prev, turn, c, hp, method: str, cons, slope=None):
    """The AL step's heading (:func:`kernels.al.solve`) and whether it met its constraints, differentiated on
    :func:`_al_residual` (the active set held). ``slope``: the geodesic tangent plane (default the patch's)."""
    from . import al

    if slope is None:
        zero = jnp.zeros((), q.coef.dtype)
        slope = jnp.stack(qd.gradient(q, zero, zero))

    def solve(coef, mu, sd, slope, prev, turn, c, hp, cons):
        qq = qd.Quadric(coef, mu, sd)
        x, info = al.solve(qq, prev, turn, c, hp, method=method, constraints=cons, slope=(slope[0], slope[1]))
        phi = jnp.arctan2(x[1], x[0])
        active = -jnp.ones((), phi.dtype)
        if cons is not None:
            _, g = al.constraint_values(qq, x[:2], c, cons)
            k = jnp.argmax(g)
            active = jnp.where(g[k] > -al.FEASIBLE, k.astype(phi.dtype), -1.0)
        return phi, active, info["feasible"].astype(phi.dtype)

    def residual(phi, active, feasible, coef, mu, sd, slope, prev, turn, c, hp, cons):
        return _al_residual(phi, active, coef, mu, sd, slope, prev, turn, c, hp, cons, method)

    f = implicit_root(residual, solve, n_out=3)
    phi, _, feasible = f(q.coef, q.mu, q.sd, slope, prev, turn, c, jnp.asarray(hp, q.coef.dtype), cons)
    return phi, feasible > 0


def heading(q: qd.Quadric, prev, turn, c, has_previous, method: str = "conformal", step_solver: str = "exact",
            constraints=None, slope=None, force=-1.0, unroll: bool = False):
    """``(phi, x (3,), straight, feasible)``: heading and point (local frame, step units) of one step at chord
    ``c`` (step units, ``(0, 1]``) on patch ``q`` from the origin, ``prev (3,)`` one step back; differentiable.

    ``has_previous``: 0.0 at a path's first step (heading 0); ``method``, ``step_solver``: static; ``constraints``:
    :func:`kernels.al.to_local_constraints`'s tuple (AL only); ``slope``: the geodesic tangent plane's
    ``(df/dx, df/dy)`` (default the patch's); ``force``: exact conformal only, 1.0 the straightest heading, 0.0
    the corner root, -1.0 Eq. (4)'s choice; ``unroll`` (static): the exact solver's loops written out (a batched
    program, :mod:`jaxplan._xla`). ``straight``: 1.0 where the heading is the straightest one.
    """
    dt = q.coef.dtype
    hp = jnp.asarray(has_previous, dt)
    c = jnp.asarray(c, dt)
    zero = jnp.zeros((), dt)
    if slope is None and method == "geodesic":
        slope = jnp.stack(qd.gradient(q, zero, zero))
    if step_solver == "al":
        phi, feasible = al_heading(q, prev, turn, c, hp, method, constraints, slope)
        straight = zero
    elif method == "geodesic":
        phi, straight, feasible = _GEODESIC[unroll](q.coef, q.mu, q.sd, jnp.asarray(slope, dt), prev, turn, c,
                                                    hp), zero, True
    else:
        (phi, straight), feasible = _CONFORMAL[unroll](q.coef, q.mu, q.sd, prev, turn, c, hp,
                                                       jnp.asarray(force, dt)), True
    return phi, point_at(q, phi, c, unroll or step_solver == "al"), straight, feasible


# --------------------------------------------------------------------------------- the ROI
class Roi(NamedTuple):
    """The region of interest of one step (step units, local frame): its ``M`` candidates (packed,
    :func:`kernels.walk.roi_box`; ``M = K`` unpacked) and the ``K`` points of its gathers."""

    rot: jax.Array  # (3, 3) rows e1 (travel direction), e2, e3 (normal)
    quad: qd.Quadric  # the ROI's quadric patch (:func:`fit_safe`)
    usable: jax.Array  # () the quadric was fitted to the ROI (not to the flat stand-in)
    rows: jax.Array  # (M,) grid rows of the candidates
    local: jax.Array  # (M, 3) candidate points in the local frame
    valid: jax.Array  # (M,) candidate slots holding a cloud point
    weight: jax.Array  # (M,) fit weights in [0, 1] (:func:`kernels.walk.roi_levels`; 0: not in the ROI)
    ok: jax.Array  # () some ROI level has enough points reaching far enough
    wide: jax.Array  # () the fallback ROI was used
    near_rows: jax.Array  # (K,) the first gather
    near_local: jax.Array  # (K, 3)
    near_valid: jax.Array  # (K,)
    cloud_local: jax.Array  # (K, 3) the gather the ROI was taken from
    cloud_valid: jax.Array  # (K,)
    overflow: jax.Array  # () more candidates than M slots (some were dropped: the walk is redone unpacked)

    @property
    def mask(self) -> jax.Array:
        """``(M,)`` the candidates with a positive fit weight: the ROI's points."""
        return self.weight > 0


class Choices(NamedTuple):
    """A step's discrete choices (held by ``held``; ``mask``, the fit weights, is reported, not held)."""

    idx: jax.Array  # (M,) the ROI's candidate grid rows
    valid: jax.Array  # (M,)
    mask: jax.Array  # (M,) their fit weights
    wide: jax.Array  # () the fallback ROI
    roi_ok: jax.Array  # () some level qualified
    straight: jax.Array  # () the straightest heading (exact conformal solver), else the corner root
    ok: jax.Array  # () the step succeeded
    tan_idx: jax.Array  # (K,) the geodesic tangent plane's gather rows ...
    tan_mask: jax.Array  # (K,) ... the points its cubic is fitted to ...
    tan_cubic: jax.Array  # () ... and whether the cubic (else the ROI quadric) gave its slope


def _level(grid: neighbors.Grid, rows, loc, valid, unit):
    """``(rows, local, valid, weight, ok, overflow)``: one gather's candidates (packed by ``roi_slots``), levels."""
    if grid.roi_slots is None or grid.roi_slots.shape[0] >= loc.shape[0]:  # static: no packing
        over = jnp.zeros((), bool)
    else:
        i, valid, over = wk.pack_index(wk.roi_box(loc, valid, unit), grid.roi_slots.shape[0])
        rows, loc = rows[i], jnp.where(valid[:, None], loc[i], 0.0)
    weight, ok = wk.roi_levels(loc, norm3(loc), valid, unit)
    return rows, loc, valid, weight, ok, over


def roi_fit(grid: neighbors.Grid, cap: int, point, direction, normal, turn, stp, roi_min=0.0, inline: bool = False,
            held=None) -> Roi:
    """The travel frame, the ROI of a step and its quadric (:func:`fit_safe`): the paper's levels where one
    qualifies, else the same levels at length ``roi_min`` mm on their own gather (``roi_min = 0``, static: the
    paper's only). ``inline``: static (:func:`kernels.neighbors.gather_rows`'s ``by_count``)."""
    rot = wk.travel_frame(direction, normal, turn)
    local = lambda rows: wk.to_local(grid.points[rows], point, rot, stp)
    rows0, valid0 = neighbors.gather_rows(grid, point + wk.QUERY_AHEAD * stp * rot[0], cap, inline)
    near = local(rows0)
    first = _level(grid, rows0, near, valid0, 1.0) + (near, valid0, jnp.zeros((), bool))
    unit = None
    if isinstance(roi_min, (int, float)) and roi_min == 0:  # static: the paper's ROI only
        chosen = first
    else:  # the fallback, centred only as far ahead as its largest level needs (run where no paper level qualified)
        unit, ahead = wk.fallback_query(stp, roi_min, grid.cell)

        def fallback(_):
            rows2, valid2 = neighbors.gather_rows(grid, point + ahead * rot[0], cap, inline)
            all2 = local(rows2)
            return _level(grid, rows2, all2, valid2, unit) + (all2, valid2, jnp.ones((), bool))

        chosen = jax.lax.cond(first[4], lambda _: first, fallback, None)
    rows, loc, valid, weight, ok, over, cloud_local, cloud_valid, wide = chosen
    if held is not None:
        use, h = held
        rows, valid, wide, ok = (jnp.where(use, a, b) for a, b in ((h.idx, rows), (h.valid, valid), (h.wide, wide),
                                                                  (h.roi_ok, ok)))
        loc = local(rows)
        weight, _ = wk.roi_levels(loc, norm3(loc), valid, 1.0 if unit is None else jnp.where(wide, unit, 1.0))
    quad, usable = fit_safe(loc, weight, ok, inline)
    return Roi(rot, quad, usable, rows, loc, valid, weight, ok, wide, rows0, near, valid0, cloud_local, cloud_valid,
               over)


def fit_safe(local, weight, ok, inline: bool = False):
    """The ROI's quadric and whether it is usable (else fitted to a flat stand-in: a failed step stays finite, no
    NaN reaches a gradient through ``where``)."""
    k = local.shape[0]
    g, h = jnp.arange(k) % 4, (jnp.arange(k) // 4) % 4
    flat = jnp.stack([0.2 + 0.25 * g, 0.25 * h - 0.4, jnp.zeros(k)], axis=1).astype(local.dtype)
    use = ok & (jnp.sum(weight > 0) >= wk.MIN_ROI)
    return qd.fit(jnp.where(use, local, flat), jnp.where(use, weight, jnp.arange(k) < 16), inline), use


def tangent_slope(roi: Roi, grid: neighbors.Grid, point, stp, quad, tangent_r=0.0, inline: bool = False, held=None):
    """``(slope (2,), rows, mask, cubic)``: the geodesic tangent plane's ``(df/dx, df/dy)`` at the waypoint, of a
    cubic (:func:`kernels.quadric.cubic_slope_at_origin`) fitted to :func:`kernels.walk.tangent_points`, or,
    with fewer than ``TANGENT_MIN`` of them, ``quad``'s own (the cubic then fitted to a finite flat stand-in)."""
    rows, loc = roi.near_rows, roi.near_local
    mask = wk.tangent_points(loc, roi.near_valid, stp, tangent_r, grid.cell)
    enough = jnp.sum(mask) >= wk.TANGENT_MIN
    if held is not None:
        use, h = held
        rows, mask, enough = jnp.where(use, h.tan_idx, rows), jnp.where(use, h.tan_mask, mask), \
            jnp.where(use, h.tan_cubic, enough)
        loc = jnp.where(use, wk.to_local(grid.points[rows], point, roi.rot, stp), loc)
    k = loc.shape[0]
    g, h = jnp.arange(k) % 4, (jnp.arange(k) // 4) % 4
    flat = jnp.stack([0.25 * g - 0.375, 0.25 * h - 0.375, jnp.zeros(k)], axis=1).astype(loc.dtype)
    sx, sy = qd.cubic_slope_at_origin(jnp.where(enough, loc, flat), jnp.where(enough, mask, jnp.arange(k) < 16),
                                      inline)
    cubic = enough & jnp.isfinite(sx) & jnp.isfinite(sy)
    if held is not None:
        cubic = jnp.where(held[0], held[1].tan_cubic, cubic)
    zero = jnp.zeros((), loc.dtype)
    qx, qy = qd.gradient(quad, zero, zero)
    return jnp.stack([jnp.where(cubic, sx, qx), jnp.where(cubic, sy, qy)]), rows, mask, cubic


# -------------------------------------------------------------------------------- the step
def step(grid: neighbors.Grid, cap: int, point, direction, normal, previous, has_previous, turn, stp, chord=1.0,
         roi_min=0.0, near=0.0, method: str = "conformal", step_solver: str = "exact", tangent_r=0.0,
         constraints=None, held=None, inline: bool = False, unroll: bool = False):
    """One step from ``point`` (mm, grid frame), ``previous`` the point one ``stp`` back: ``(next_point (3,),
    next_normal (3,), ok, roi_count, cause, overflow, Choices)`` (``cause``: :func:`kernels.walk.fail_cause`).

    ``chord``: in step lengths (``(0, 1]``); ``roi_min``: fallback ROI length, mm; ``near``: the solution lies
    within ``max(0.5 stp, near)`` mm of a cloud point; ``tangent_r``: the geodesic fit's least radius, mm;
    ``constraints``: a :class:`kernels.al.Constraints` (AL only); ``inline``, ``unroll``: static
    (:func:`kernels.quadric.fit`, :func:`heading`).
    """
    roi = roi_fit(grid, cap, point, direction, normal, turn, stp, roi_min, inline, held)
    quad, usable = roi.quad, roi.usable
    if method == "geodesic":
        slope, *tan = tangent_slope(roi, grid, point, stp, quad, tangent_r, inline, held)
    else:
        slope, tan = None, (jnp.zeros_like(roi.near_rows), jnp.zeros_like(roi.near_valid), jnp.zeros((), bool))
    prev_loc = wk.to_local(previous, point, roi.rot, stp)
    cons = None
    if step_solver == "al":
        from . import al

        cons = al.to_local_constraints(constraints, point, roi.rot, stp)
    force = -1.0 if held is None else jnp.where(held[0], held[1].straight, -1.0)
    _, x, straight, feasible = heading(quad, prev_loc, turn, chord, has_previous, method, step_solver, cons, slope,
                                       force, unroll)
    n_loc = qd.normal(quad, x[0], x[1])
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(n_loc))
    near_ok = wk.near_cloud(roi.cloud_local, roi.cloud_valid, x, near, stp)
    ok = roi.ok & usable & finite & near_ok & feasible
    cause = wk.fail_cause(roi.ok, usable & finite, near_ok, feasible)
    if held is not None:
        ok = jnp.where(held[0], held[1].ok, ok)
    world = lambda v: v[0] * roi.rot[0] + v[1] * roi.rot[1] + v[2] * roi.rot[2]
    choices = Choices(roi.rows, roi.valid, roi.weight, roi.wide, roi.ok, straight, ok, *tan)
    return point + stp * world(x), world(n_loc), ok, jnp.sum(roi.weight > 0), cause, roi.overflow, choices


def walk_step(grid: neighbors.Grid, cap: int, s: wk.State, inp: wk.StepInput, roi_min=0.0, near=0.0,
              method: str = "conformal", step_solver: str = "exact", tangent_r=0.0, constraints=None,
              inline: bool = False, unroll: bool = False):
    """One step of a walk (:func:`jaxplan.planner.walk_chunk`'s loop body, arguments as :func:`step`):
    ``(new_state, (point, normal, valid, segment, roi_count, cause, overflow))``. ``inp.stp == 0``: padding; a
    failed step kills the walk, which restarts (a new segment) at the next step with ``restart_ok``."""
    active = inp.stp > 0
    stp = jnp.where(active, inp.stp, 1.0)
    x, nx, ok, count, cause, over, _ = step(grid, cap, s.point, s.direction, s.normal, s.previous, s.has_previous,
                                            inp.turn, stp, 1.0, roi_min, near, method, step_solver, tangent_r,
                                            constraints, None, inline, unroll)
    advance = s.alive & ok & active
    restart = (~advance) & active & inp.restart_ok
    pick = lambda a, r, b: jnp.where(advance, a, jnp.where(restart, r, b))
    point = pick(x, inp.restart_point, s.point)
    normal = pick(nx, inp.restart_normal, s.normal)
    direction = pick(wk.tangent_dir(x - s.point, nx), inp.restart_direction, s.direction)
    previous = jnp.where(advance, s.point, s.previous)
    has_previous = pick(True, False, s.has_previous)
    alive = advance | restart | (s.alive & ~active)
    segment = s.segment + jnp.where(restart, 1, 0)
    new = wk.State(point, direction, normal, previous, has_previous, alive, segment)
    failed = jnp.where(s.alive & active & ~ok, cause, wk.OK)
    return new, (point, normal, advance | restart, segment, count, failed, over & s.alive & active)
