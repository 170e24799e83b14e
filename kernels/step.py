"""The one step of every walk (:func:`step`), pure JAX, and its loop body :func:`walk_step`.

Its callers are thin drivers: :func:`jaxplan.planner.walk` (chunks of a ``while_loop``, gaps, restarts),
:func:`jaxplan.fill.batch.walk_straight` (the fill's rows, vmapped) and :func:`jaxplan.diff.mapping_objective`
(fractional steps under ``scan``, the discrete choices optionally held). One step from waypoint ``point``
(the geometry of :mod:`kernels.walk`):

1. the ROI (:func:`roi_fit`): the first gather, ``QUERY_AHEAD stp`` ahead along the turned travel
   direction, its candidates (packed where the grid carries ``roi_slots``) and ROI levels; where none
   qualifies, the fallback ROI's own gather (a ``lax.cond``); its quadric (:func:`fit_safe`);
2. the geodesic method's tangent plane (:func:`tangent_slope`, a cubic fitted to the first gather);
3. the heading (:func:`heading`): the exact multisection of :mod:`kernels.solver` or the AL of
   :mod:`kernels.al`, conformal or geodesic, at chord ``chord`` step lengths (1 in the planner), then
   one Newton polish of the root;
4. the status: the next point and normal, ``ok`` and why it failed (:func:`kernels.walk.fail_cause`).

Derivatives: the step's root solves (the chord radius, the heading of either solver) are
``jax.custom_jvp`` functions (:func:`implicit_root`): their values are the solvers' own, their
derivatives come from the implicit function theorem at the root, never through the iterations, and
cost nothing where no derivative is taken. ``held`` (``(use, Choices)``): where ``use``, an earlier
step's discrete choices (the ROI's candidate rows and scale, whether it qualified, the root branch, the
tangent plane's points, whether the step succeeded) replace this step's; the fit weights are always
recomputed where the points now lie (they are continuous, :func:`kernels.walk.roi_levels`).

Units: millimetres relative to the grid origin; the ROI's frame in step units; turns in radians.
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
    """``z(theta)`` with ``residual(z, *theta) = 0``: computed by ``solve(*theta)``, differentiated by
    the implicit function theorem (``jax.custom_jvp``), never through ``solve``'s iterations.

    ``solve`` returns ``z`` (``n_out == 1``) or a tuple whose first entry is ``z`` and whose others
    are discrete by-products (flags, held fixed; they are passed to ``residual`` after ``z``).
    ``residual`` must be a scalar function, differentiable in ``z`` and ``theta``.
    """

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
    """The point of patch ``q`` at heading ``phi`` and chord ``c`` from the origin (step units),
    differentiable in ``q``, ``phi`` and ``c`` (the radius by the implicit function theorem). ``unroll``
    (static): the radius's Newton steps unrolled (:func:`kernels.solver.chord_radius`)."""
    c = jnp.asarray(c, q.coef.dtype)
    r = _RADIUS[unroll](q.coef, q.mu, q.sd, phi, c)
    x, y = r * jnp.cos(phi), r * jnp.sin(phi)
    return jnp.stack([x, y, qd.height(q, x, y)])


def _scaled(q: qd.Quadric, c) -> qd.Quadric:
    """``q`` seen in units of ``c`` step lengths: ``h'(x) = h(c x) / c`` (chord ``c`` becomes 1)."""
    return qd.Quadric(q.coef / c, q.mu / c, q.sd / c)


def _cos_slope(phi, coef, mu, sd, prev, c, unroll: bool = False):
    """The cosine at the origin between ``prev`` and the point at heading ``phi`` (chord ``c``), and its
    derivative in ``phi`` (:func:`kernels.solver.cos_and_slope` on the differentiable point)."""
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
    """The exact multisection of :func:`kernels.solver.solve_heading` at chord ``c`` (on the patch
    scaled by ``1/c``), with which root it took (``force`` >= 0: that one), polished by Newton's method."""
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
    """The condition that pins the AL's heading (a 1-D problem: the chord holds exactly): the active
    inequality ``g_k(X(phi)) = 0`` where one is active (``active = k``), else the stationarity of the
    unconstrained objective, ``(cos - cos_target) * dcos/dphi = 0`` (conformal) or the geodesic angle
    residual; ``phi = 0`` at a path's first step (conformal)."""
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
    """The heading of the AL step (:func:`kernels.al.solve`) and whether it met its constraints,
    differentiated by the implicit function theorem on :func:`_al_residual` (the active set held
    fixed), not through the AL's iterations. ``slope``: the geodesic method's tangent plane
    (default the patch's own at the origin)."""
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
    """Heading and point (step units, local frame) of one step at chord ``c``, differentiable.

    Args:
      q: the ROI's quadric patch (local frame, step units).
      prev: ``(3,)`` the point one step back (local frame, step units).
      turn: signed planar turn (rad) at the origin.
      c: chord of the step in step units (``(0, 1]``; 1 in the planner).
      has_previous: 1.0, or 0.0 at a path's first step (heading 0).
      method: ``"conformal"`` (Eq. 4) or ``"geodesic"``; static. step_solver: ``"exact"`` or ``"al"``; static.
      constraints: with ``"al"``, :func:`kernels.al.to_local_constraints`'s tuple or ``None``.
      slope: geodesic only: ``(2,)`` the tangent plane's ``(df/dx, df/dy)`` at the origin
        (:func:`tangent_slope`; default the patch's own gradient there).
      force: the exact conformal solver only: 1.0 takes the straightest heading, 0.0 the corner root,
        -1.0 (default) whichever Eq. (4) asks for (a held choice).
      unroll: static; the exact solver's loops (the chord radius's Newton steps, the multisection's rounds) written
        out rather than ``lax.fori_loop`` s: for a batched (``vmap``) program, where XLA:CPU would run such a loop
        as a small call off its thread pool (with jaxplan's XLA option, :mod:`jaxplan._xla`).
    Returns:
      ``(phi, x (3,), straight, feasible)``; ``straight``: 1.0 where the heading is the straightest one.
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
    """The region of interest of one step (step units, local frame).

    ``rows``, ``local``, ``valid`` and ``weight`` are the ROI's candidates: the gathered points inside the
    box of its largest level (:func:`kernels.walk.roi_box`), packed into ``M`` slots (``grid.roi_slots``; all
    ``K`` gathered slots without it); ``cloud_local`` and ``cloud_valid`` are all ``K`` points of the gather
    the ROI was taken from, ``near_*`` those of the first gather (``QUERY_AHEAD stp`` ahead).
    """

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
    """The candidates of one gather (packed where the grid carries ``roi_slots``) and their ROI levels:
    ``(rows, local, valid, weight, ok, overflow)``."""
    if grid.roi_slots is None or grid.roi_slots.shape[0] >= loc.shape[0]:  # static: no packing
        over = jnp.zeros((), bool)
    else:
        i, valid, over = wk.pack_index(wk.roi_box(loc, valid, unit), grid.roi_slots.shape[0])
        rows, loc = rows[i], jnp.where(valid[:, None], loc[i], 0.0)
    weight, ok = wk.roi_levels(loc, norm3(loc), valid, unit)
    return rows, loc, valid, weight, ok, over


def roi_fit(grid: neighbors.Grid, cap: int, point, direction, normal, turn, stp, roi_min=0.0, inline: bool = False,
            held=None) -> Roi:
    """The travel frame, the ROI of a step and its quadric (:func:`fit_safe`; see the module doc).

    The paper's ``stp x stp/2`` ROI (grown by ``GROWTH``) is used wherever one of its levels
    qualifies; where none does, the same levels at the length ``roi_min`` (mm, at most one grid cell),
    on their own gather; ``roi_min = 0`` (static) keeps the paper's ROI only.
    ``inline``: static, the gathers' cells counted (:func:`kernels.neighbors.gather_rows`).
    ``held``: ``None`` or ``(use, Choices)`` (see the module doc).
    """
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
    """The ROI's quadric and whether it is usable: refitted on a flat stand-in where the ROI is not (no
    level qualified, fewer than ``MIN_ROI`` points), so that a failed step stays finite (a NaN there
    would poison a gradient through ``where``)."""
    k = local.shape[0]
    g, h = jnp.arange(k) % 4, (jnp.arange(k) // 4) % 4
    flat = jnp.stack([0.2 + 0.25 * g, 0.25 * h - 0.4, jnp.zeros(k)], axis=1).astype(local.dtype)
    use = ok & (jnp.sum(weight > 0) >= wk.MIN_ROI)
    return qd.fit(jnp.where(use, local, flat), jnp.where(use, weight, jnp.arange(k) < 16), inline), use


def tangent_slope(roi: Roi, grid: neighbors.Grid, point, stp, quad, tangent_r=0.0, inline: bool = False, held=None):
    """Slope ``(df/dx, df/dy)`` at the waypoint (the local origin) for the geodesic method's tangent plane.

    A cubic (:func:`kernels.quadric.cubic_slope_at_origin`) fitted to the first gather's points within
    ``max(TANGENT_RADIUS stp, tangent_r)`` mm of the step's midpoint (:func:`kernels.walk.tangent_points`):
    the ROI quadric tilts its tangent plane by the surface's third derivatives times the ROI size squared,
    which does not shrink with the step where the ROI is held at a minimum size by the cloud's density.
    Where fewer than ``TANGENT_MIN`` points qualify (a cloud's edge), the quadric ``quad``'s own slope (the
    cubic is then fitted to a flat stand-in, so that the unused branch stays finite).
    Returns ``(slope (2,), rows, mask, cubic)``: the choices (``held``: see the module doc).
    """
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
    """One step (see the module doc) from ``point`` (mm, grid frame), ``previous`` the point one ``stp`` back.

    Args:
      chord: the step's chord in step lengths (``(0, 1]``; the planner's steps are whole, 1).
      roi_min: fallback ROI length, mm (:func:`roi_fit`).
      near: the solution must lie within ``max(0.5 stp, near)`` mm of a cloud point.
      method: ``"conformal"`` (Eq. 4) or ``"geodesic"`` (the planar turn in the tangent plane of
        :func:`tangent_slope`); step_solver: ``"exact"`` or ``"al"``; both static.
      tangent_r: the geodesic method's least radius (mm) of its tangent-plane fit.
      constraints: with ``"al"``, ``None`` or a :class:`kernels.al.Constraints` (keep-out, slope).
      held: ``None`` or ``(use, Choices)``: an earlier step's choices, used where ``use``.
      inline: static; the fits written for one loop kernel (:func:`kernels.quadric.fit`).
      unroll: static; the heading's loops written out (:func:`heading`; a batched step).
    Returns:
      ``(next_point (3,), next_normal (3,), ok (), roi_count (), cause (), overflow (), Choices)``; ``cause`` is
      :data:`kernels.walk.OK` or why the step failed; ``overflow``: the ROI had more candidates than
      ``grid.roi_slots`` holds.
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
    """One step of a walk (the body of :func:`jaxplan.planner.walk_chunk`'s loop): ``(new_state, (point, normal,
    valid, segment, roi_count, cause, overflow))``; a step with ``inp.stp == 0`` is padding (the state is kept).

    A failed step marks its waypoint invalid and kills the walk; a dead walk restarts at the next step whose
    ``restart_ok`` is set (a new segment). ``cause``: why the step failed (``OK`` where it did not or the
    walk was already dead); ``overflow``: a live step's ROI had more candidates than ``grid.roi_slots``.
    The other arguments are those of :func:`step`."""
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
