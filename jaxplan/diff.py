"""The differentiable planner: Eq. (4)'s path objective of a conformal mapping as a pure JAX function.

:func:`mapping_objective` maps a planar pattern onto a cloud with its own fixed-length walk (a
``lax.scan`` over a static number of step slots, masked) built from the planner's kernels
(:func:`kernels.walk.roi_fit` for the ROI and its quadric, :mod:`kernels.solver` for the step) and
returns the path objective ``J = J_d + J_a`` as a JAX scalar. It is ``jit``-, ``vmap``- and
``grad``-able in ``stp``, in the pattern's vertices (hence in any continuous parameter the pattern is
built from: offset, rotation, pass spacing) and in the cloud's points (:meth:`DiffSurface.with_points`).

How J is made continuous in ``stp`` (the planner's :func:`jaxplan.planner.map_path` resamples every
leg to a whole number of equal steps, so its J jumps where that number changes):

* every leg ``k`` of the pattern (length ``L_k`` mm) is walked in ``ceil(L_k / stp) - 1`` steps of
  chord exactly ``stp`` and one final step of chord ``f_k stp`` with ``f_k = L_k / stp - (ceil(L_k /
  stp) - 1)`` in ``(0, 1]``; the final step's ROI is the full ``stp x stp/2`` one;
* each step's terms are weighted by its fraction (1 for a full step, ``f_k`` for the final one):
  ``J_d = sum_j w_j |chord_j - w_j stp| / (w_j stp) / sum_j w_j`` and ``J_a`` likewise over the
  angles at the waypoints a step leaves from (the first step has none), so a step that appears
  as ``stp`` shrinks enters with weight zero;
* the angle at a waypoint, and the travel direction the next ROI is oriented by, are measured from
  the point one whole ``stp`` back along the walked polyline (interpolated between waypoints)
  rather than from the previous waypoint, which may be a fraction of a step back. With every
  fraction 1 (``stp`` divides every leg) this is exactly the previous waypoint, and the walk and
  its J are those of :func:`jaxplan.planner.map_path` at that ``stp``;
* the walk has ``max_steps`` slots; slots after the pattern's last step are masked out;
* where a step fails (no ROI, a failed fit, off the cloud, a constraint) the walk stops, and that
  step and every later one of the pattern count at the worst per-step values (relative chord error
  1, angle error 1, with their fractions as weights): a parted walk's J is never lowered by the
  steps it dropped.

Differentiation: the quadric least-squares fit (:func:`kernels.quadric.fit`) is differentiated
directly in the points' coordinates. The two fixed points of a step (the chord radius ``r`` with
``r^2 + f(r cos phi, r sin phi)^2 = c^2``, solved by Newton's method, and the heading ``phi``, a
root of ``cos - cos_target`` at a corner or of ``d cos / d phi`` on a straight run, solved by the
multisection of :mod:`kernels.solver`, or with ``solver="al"`` the AL's heading, pinned by its
active constraint or the stationarity of its objective, :func:`al_heading`) are differentiated by
the implicit function theorem (``jax.custom_jvp``: ``d z = -(dR/dtheta d theta) / (dR/dz)`` at the
solution) instead of through their iterations. Held fixed under differentiation: the discrete
choices (which cloud points are each step's ROI candidates, whether a level qualified, whether a
heading is a corner root or the straightest continuation, the number of whole steps per leg, and
for ``method="geodesic"`` which points the tangent plane's cubic is fitted to,
:func:`kernels.walk.tangent_slope`'s selection, the cubic itself differentiated directly). The
ROI points' fit weights are not held: they are continuous in the points' positions (they fall to
zero at the ROI's edges and the ROI levels blend, :func:`kernels.walk.roi_levels`) and differentiated
with them, so the gradient is that of J itself. J is continuous in ``stp`` except where a root
branch switches or a walk parts, and a point entering or leaving an ROI no longer turns a step: on
the origami, paths at stp and stp + 0.00025 mm differ by at most 2 degrees in any step (63 degrees
before, BENCHMARKS.md, round 5). On a folded surface J is steep and bent at the scale of 0.01-0.1 %
of stp where a step's ROI straddles a crease: at 0.6465 mm on the origami dJ/dstp is 0.0715, and
central differences give 0.0365, 0.0473, 0.0653, 0.0726 at h = 1e-3, 5e-4, 2.5e-4, 1e-4 x Eq. 5's
stp (tests/test_diff.py takes central differences in float64, the origami at h = 1e-5 x Eq. 5's stp,
the smooth surfaces at 1e-4).

Units: millimetres; turns and headings in radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .cloud import PointCloud
from .errors import JaxplanError
from .kernels import neighbors
from .kernels import objective as obj_kernel
from .kernels import quadric as qd
from .kernels import solver
from .kernels import surface as surface_kernel
from .kernels import walk as walk_kernel
from .kernels.vec3 import norm3
from .surface_index import K_SURFACE, NEAR_SPACINGS, NO_CAP, SurfaceIndex, SurfaceQuery, build_grid, roi_length

#: Walking methods of :func:`mapping_objective`.
METHODS = ("conformal", "geodesic")
#: Step solvers: the exact multisection (default) or the augmented Lagrangian of :mod:`kernels.al`.
SOLVERS = ("exact", "al")
#: Newton iterations that polish the multisection's heading (quadratic convergence).
POLISH = 1
#: Waypoints of the walked polyline kept to find the point one stp back.
HISTORY = 4
#: Step slots are padded to a multiple of this (fewer compiled shapes).
SLOT_BUCKET = 32
#: The discrete choices of each step held by ``frozen`` (see :func:`mapping_objective`): the ROI's
#: candidate grid rows, their validity, their fit weights (reported, not held: recomputed and differentiated),
#: whether the fallback ROI was used (``wide``), whether a level qualified, the root branch, whether the
#: step succeeded, and the geodesic tangent plane's cubic fit (its grid rows, point mask, and
#: whether the cubic or the ROI quadric gave the slope).
CHOICES = ("idx", "valid", "mask", "wide", "roi_ok", "straight", "ok", "tan_idx", "tan_mask", "tan_cubic")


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
    q = qd.Quadric(coef, mu, sd)
    h = qd.height(q, r * jnp.cos(phi), r * jnp.sin(phi))
    return r * r + h * h - c * c


def _radius_solve(coef, mu, sd, phi, c):
    return solver.chord_radius(qd.Quadric(coef, mu, sd), phi, c, solver.NEWTON + 2, 1e-6 * c)


_radius = implicit_root(_radius_residual, _radius_solve)


def point_at(q: qd.Quadric, phi, c):
    """The point of patch ``q`` at heading ``phi`` and chord ``c`` from the origin (step units),
    differentiable in ``q``, ``phi`` and ``c`` (the radius by the implicit function theorem)."""
    r = _radius(q.coef, q.mu, q.sd, phi, c)
    x, y = r * jnp.cos(phi), r * jnp.sin(phi)
    return jnp.stack([x, y, qd.height(q, x, y)])


def _cos(phi, coef, mu, sd, prev, c):
    x = point_at(qd.Quadric(coef, mu, sd), phi, c)
    return obj_kernel.cos_angle(prev, jnp.zeros_like(x), x)


def _scaled(q: qd.Quadric, c) -> qd.Quadric:
    """``q`` seen in units of ``c`` step lengths: ``h'(x) = h(c x) / c`` (chord ``c`` becomes 1)."""
    return qd.Quadric(q.coef / c, q.mu / c, q.sd / c)


def _cos_slope(phi, coef, mu, sd, prev, c):
    """The cosine at the origin between ``prev`` and the point at heading ``phi`` (chord ``c``), and its
    derivative in ``phi`` (:func:`kernels.solver.cos_and_slope` on this module's differentiable
    point), both differentiable."""
    q = qd.Quadric(coef, mu, sd)
    return solver.cos_and_slope(q, prev, phi, point_at(q, phi, c), tiny=1e-9)


def _conformal_residual(phi, straight, coef, mu, sd, prev, turn, c, hp, force=-1.0):
    cosv, slope = _cos_slope(phi, coef, mu, sd, prev, c)
    corner = cosv + jnp.cos(turn)  # cos - cos_target, cos_target = -cos(turn)
    return jnp.where(straight > 0, slope, corner) * hp + (1.0 - hp) * phi


def _polish(res, phi):
    for _ in range(POLISH):
        g, dg = jax.jvp(res, (phi,), (jnp.ones_like(phi),))
        step = g / jnp.where(jnp.abs(dg) > 1e-9, dg, 1e-9)
        phi = phi - jnp.clip(step, -0.05, 0.05)
    return phi


def _conformal_solve(coef, mu, sd, prev, turn, c, hp, force):
    """The exact multisection of :func:`kernels.solver.solve_heading` at chord ``c`` (on the patch
    scaled by ``1/c``), with which root it took, polished by Newton's method."""
    q = _scaled(qd.Quadric(coef, mu, sd), c)
    p = prev / c
    cos_target = -jnp.cos(turn)
    phi_s, c_min, lo, hi = solver.corner_bracket(q, p, turn)
    phi_root = solver.multisect(lambda a: solver.cos_at(q, p, a) - cos_target, lo, hi, jnp.zeros_like(turn))
    straight = jnp.where(force >= 0, force, (cos_target <= c_min).astype(phi_s.dtype))
    phi = jnp.where(straight > 0, phi_s, phi_root)
    phi = _polish(lambda a: _conformal_residual(a, straight, coef, mu, sd, prev, turn, c, 1.0), phi)
    return jnp.where(hp > 0, phi, 0.0), straight


_conformal_heading = implicit_root(_conformal_residual, _conformal_solve, n_out=2)


def _geodesic_residual(phi, coef, mu, sd, slope, prev, turn, c, hp):
    t1, t2, target = solver.geodesic_frame(slope, prev, turn, hp)
    x = point_at(qd.Quadric(coef, mu, sd), phi, c)
    return solver.wrap_angle(jnp.arctan2(jnp.sum(x * t2), jnp.sum(x * t1)) - target)


def _geodesic_solve(coef, mu, sd, slope, prev, turn, c, hp):
    q = _scaled(qd.Quadric(coef, mu, sd), c)  # the slope at the origin is the same in step units of c
    phi = solver.geodesic_heading(q, prev / c, turn, hp > 0, (slope[0], slope[1]))
    return _polish(lambda a: _geodesic_residual(a, coef, mu, sd, slope, prev, turn, c, hp), phi)


_geodesic_heading = implicit_root(_geodesic_residual, _geodesic_solve)


def _al_residual(phi, active, coef, mu, sd, slope, prev, turn, c, hp, cons, method: str):
    """The condition that pins the AL's heading (a 1-D problem: the chord holds exactly): the active
    inequality ``g_k(X(phi)) = 0`` where one is active (``active = k``), else the stationarity of the
    unconstrained objective, ``(cos - cos_target) * dcos/dphi = 0`` (conformal: the corner root or
    the straightest heading, whichever the AL found) or the geodesic angle residual; ``phi = 0`` at
    a path's first step (conformal)."""
    from .kernels import al

    if method == "geodesic":
        free = _geodesic_residual(phi, coef, mu, sd, slope, prev, turn, c, hp)
    else:
        cosv, slope = _cos_slope(phi, coef, mu, sd, prev, c)
        free = jnp.where(hp > 0, (cosv + jnp.cos(turn)) * slope, phi)
    if cons is None:
        return free
    q = qd.Quadric(coef, mu, sd)
    x = point_at(q, phi, c)
    _, g = al.constraint_values(q, x[:2], c, cons)
    k = jnp.maximum(active, 0.0).astype(jnp.int32)
    return jnp.where(active >= 0, g[k], free)


def al_heading(q: qd.Quadric, prev, turn, c, hp, method: str, cons, slope=None):
    """The heading of the AL step (:func:`kernels.al.solve`) and whether it met its constraints,
    differentiated by the implicit function theorem on :func:`_al_residual` (the active set held
    fixed), not through the AL's iterations. ``slope``: the geodesic method's tangent plane
    (default the patch's own at the origin)."""
    from .kernels import al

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


def solve_step(q: qd.Quadric, prev, turn, c, has_previous, method: str = "conformal", force=-1.0, slope=None):
    """Heading and point (step units, local frame) of one step at chord ``c``, differentiable.

    Args:
      q: the ROI's quadric patch (local frame, step units).
      prev: ``(3,)`` the point one step back (local frame, step units).
      turn: signed planar turn (rad) at the origin.
      c: chord of the step in step units (``(0, 1]``).
      has_previous: 1.0, or 0.0 at a path's first step (heading 0).
      method: ``"conformal"`` (Eq. 4) or ``"geodesic"``; static.
      force: conformal only: 1.0 takes the straightest heading, 0.0 the corner root, -1.0 (default)
        whichever Eq. (4) asks for (a held discrete choice, see :func:`mapping_objective`'s ``frozen``).
      slope: geodesic only: ``(2,)`` the tangent plane's ``(df/dx, df/dy)`` at the origin
        (:func:`kernels.walk.tangent_slope`'s cubic; default the patch's own gradient there).
    Returns:
      ``(phi, x (3,), straight)``; ``straight`` is 1.0 where the heading is the straightest one.
    """
    hp = jnp.asarray(has_previous, q.coef.dtype)
    if method == "geodesic":
        if slope is None:
            zero = jnp.zeros((), q.coef.dtype)
            slope = jnp.stack(qd.gradient(q, zero, zero))
        phi = _geodesic_heading(q.coef, q.mu, q.sd, jnp.asarray(slope, q.coef.dtype), prev, turn, c, hp)
        straight = jnp.zeros_like(phi)
    else:
        phi, straight = _conformal_heading(q.coef, q.mu, q.sd, prev, turn, c, hp,
                                           jnp.asarray(force, q.coef.dtype))
    return phi, point_at(q, phi, c), straight


# --------------------------------------------------------------------------------- the surface
@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False)
class DiffSurface:
    """A cloud prepared for :func:`mapping_objective` (a pytree: pass it through ``jit``/``vmap``).

    ``grid`` is the planner's spatial hash (:class:`kernels.neighbors.Grid`, points in mm relative to
    ``origin``); ``order[i]`` is the cloud row of grid row ``i`` (-1: padding); ``params`` holds
    ``(max_step, roi_min, near, tangent_r)`` in mm. Surfaces whose arrays have the same shapes (see
    :meth:`padded`) share one compiled walk. The cell structure is fixed at preparation:
    :meth:`with_points` moves the points (differentiably) but keeps each in its cell.
    """

    grid: object
    order: jax.Array
    params: jax.Array
    origin: jax.Array
    up: jax.Array
    cap: int
    adaptive: bool

    def tree_flatten(self):
        return (self.grid, self.order, self.params, self.origin, self.up), (self.cap, self.adaptive)

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(*children, *aux)

    @property
    def max_step(self) -> float:
        """Largest step (mm) the surface supports (host side)."""
        return float(np.asarray(self.params[0]))

    def with_points(self, points) -> "DiffSurface":
        """The same surface with the cloud's points replaced by ``points`` (``(N, 3)`` mm, the cloud's
        row order), differentiably: ``jax.grad`` of :func:`mapping_objective` through this gives
        the gradient with respect to every cloud point."""
        points = jnp.asarray(points)
        rel = points - self.origin.astype(points.dtype)
        safe = jnp.maximum(self.order, 0)
        new = jnp.where((self.order >= 0)[:, None], rel[safe], jnp.asarray(1e9, points.dtype))
        return dataclasses.replace(self, grid=self.grid._replace(points=new.astype(self.grid.points.dtype)))

    def padded(self, n_points: int, n_cells: int, n_slots: int) -> "DiffSurface":
        """The same surface with its arrays padded to these sizes (same results; lets several clouds
        share one compiled walk)."""
        g = self.grid
        pn, pm = n_points - g.points.shape[0], n_cells - g.keys.shape[0]
        if pn < 0 or pm < 0 or n_slots < g.slots.shape[0]:
            raise JaxplanError("padded sizes must not be smaller than the surface's")
        grid = g._replace(
            points=jnp.concatenate([g.points, jnp.full((pn, 3), 1e9, g.points.dtype)]),
            keys=jnp.concatenate([g.keys, jnp.full((pm,), 2**31 - 1, g.keys.dtype)]),
            starts=jnp.concatenate([g.starts, jnp.zeros((pm,), g.starts.dtype)]),
            counts=jnp.concatenate([g.counts, jnp.zeros((pm,), g.counts.dtype)]),
            slots=jnp.arange(n_slots, dtype=g.slots.dtype))
        return dataclasses.replace(self, grid=grid, order=jnp.concatenate([self.order, -jnp.ones(pn, jnp.int32)]))


def same_shapes(surfaces: list) -> list:
    """``surfaces`` (:class:`DiffSurface`, equal ``cap``) padded to common array shapes."""
    if len({s.cap for s in surfaces}) > 1 or len({s.adaptive for s in surfaces}) > 1:
        return list(surfaces)
    n = max(s.grid.points.shape[0] for s in surfaces)
    m = max(s.grid.keys.shape[0] for s in surfaces)
    k = max(s.grid.slots.shape[0] for s in surfaces)
    return [s.padded(n, m, k) for s in surfaces]


def _float():
    return jnp.zeros(()).dtype  # float64 under jax_enable_x64, else float32


def prepare(cloud, max_stp: float, adaptive: bool = True) -> DiffSurface:
    """Prepare ``cloud`` (a :class:`PointCloud` or :class:`jaxplan.planner.SurfaceIndex`) for steps up
    to ``max_stp`` mm (cached on the cloud). ``adaptive``: the walk's fallback ROI and off-cloud
    tolerance of :func:`jaxplan.planner.walk` (its default), else the paper's ROI only."""
    if isinstance(cloud, DiffSurface):
        return cloud
    if isinstance(cloud, SurfaceIndex):
        cloud = cloud.cloud
    if not isinstance(cloud, PointCloud):
        try:
            cloud = PointCloud(np.asarray(cloud, dtype=np.float64))
        except (TypeError, ValueError):
            raise JaxplanError("cloud must be a PointCloud, a SurfaceIndex or an (N, 3) array of mm") from None
    try:
        max_stp = float(max_stp)
    except (TypeError, ValueError):
        raise JaxplanError(f"max_stp must be a number of mm, got {max_stp!r}") from None
    if not (math.isfinite(max_stp) and max_stp > 0):
        raise JaxplanError(f"max_stp must be a finite positive length in mm, got {max_stp!r}")
    dtype = _float()
    key = (max_stp, bool(adaptive), str(dtype))
    cache = cloud.__dict__.setdefault("_diff_surfaces", {})
    if key in cache:
        return cache[key]
    q = SurfaceQuery.of(cloud)
    roi_min = roi_length(q.density) if adaptive else 0.0
    cell = max(walk_kernel.CELL_PER_STEP * max_stp, roi_min)
    if adaptive:
        roi_min = min(roi_min, cell)
    near = NEAR_SPACINGS * q.mean_spacing if adaptive else 0.0
    # the geodesic tangent plane's least fit radius, as jaxplan.planner.walk
    tangent_r = math.sqrt(walk_kernel.TANGENT_POINTS / (math.pi * q.density)) if adaptive else 0.0
    origin = cloud.points.mean(axis=0)  # the planner's origin: the centroid
    # the planner's grid builder and padding, without its per-cell cap (every point of a cell is gathered: the
    # planner's index subsamples cells of more than MAX_CAP points, which at long steps thins the ROIs)
    grid, _, rows = build_grid(cloud.points, origin, cell, capped=False, dtype=np.dtype(dtype))
    order = np.concatenate([rows, -np.ones(grid.points.shape[0] - len(rows), np.int64)])
    surf = DiffSurface(grid, jnp.asarray(order, jnp.int32),
                       jnp.asarray([cell / walk_kernel.CELL_PER_STEP, roi_min, near, tangent_r], dtype),
                       jnp.asarray(origin, dtype), jnp.asarray(q.up, dtype), NO_CAP, bool(adaptive))
    cache[key] = surf
    return surf


def _project_start(grid, xy, up, dtype):
    """The vertical projection of planar point ``xy`` (mm, grid frame) onto the surface, in JAX (the
    :func:`jaxplan.planner.project_vertical` rule: a quadric through the ``K_SURFACE`` points nearest
    in xy), differentiable in ``xy`` and the points. Returns ``(point, normal, xy distance to the
    nearest point)``."""
    pts = grid.points
    d2 = jnp.sum((pts[:, :2] - xy) ** 2, axis=1)
    neg, idx = jax.lax.top_k(-jax.lax.stop_gradient(d2), K_SURFACE)
    nb = pts[idx]
    query = jnp.concatenate([xy, jnp.zeros((1,), dtype)])
    p, n, _ = surface_kernel.line_hit(nb, query, jnp.array([0.0, 0.0, 1.0], dtype), False, up)
    return p, n, jnp.sqrt(-neg[0])


# ------------------------------------------------------------------------------------ the walk
def _legs(pattern, stp, slots: int, held_n=None, use=False):
    """Per-slot ``(turn, fraction, active)`` of the walk, the step count, the planar start direction
    and the steps per leg (``held_n``: an earlier call's, held fixed)."""
    d = pattern[1:] - pattern[:-1]
    length = jnp.sqrt(jnp.sum(d * d, axis=1))
    u = d / length[:, None]
    cross = u[:-1, 0] * u[1:, 1] - u[:-1, 1] * u[1:, 0]
    dot = jnp.sum(u[:-1] * u[1:], axis=1)
    turns = jnp.concatenate([jnp.zeros((1,), pattern.dtype), jnp.arctan2(cross, dot)])  # at each leg's start
    x = length / stp
    n = jnp.maximum(jnp.ceil(jax.lax.stop_gradient(x) - 1e-9), 1.0)  # steps per leg (held fixed)
    if held_n is not None:
        n = jnp.where(use, held_n.astype(n.dtype), n)
    last = x - (n - 1.0)  # fraction of the final step, (0, 1]
    ends = jnp.cumsum(n)
    j = jnp.arange(slots, dtype=pattern.dtype)
    k = jnp.minimum(jnp.searchsorted(ends, j, side="right"), len(length) - 1)
    i = j - (ends[k] - n[k])
    frac = jnp.where(i < n[k] - 1.0, 1.0, last[k])
    active = j < ends[-1]
    turn = jnp.where(i == 0, turns[k], 0.0)
    return turn, jnp.where(active, frac, 1.0), active, ends[-1], u[0], n


def _back_point(hist, s_hist, s):
    """The point at step coordinate ``s`` on the polyline ``hist`` (``(H, 3)`` at coordinates
    ``s_hist``, increasing), extrapolated along the first segment before its start."""
    seg = jnp.clip(jnp.sum(s_hist[1:-1] <= s), 0, HISTORY - 2)
    s0, s1 = s_hist[seg], s_hist[seg + 1]
    t = (s - s0) / jnp.maximum(s1 - s0, 1e-12)
    return hist[seg] + t * (hist[seg + 1] - hist[seg])


def _roi(grid, cap: int, point, direction, normal, turn, stp, roi_min, adaptive: bool, held):
    """:func:`kernels.walk.roi_fit` (the same ROI levels and fallback) with the ROI's grid rows;
    ``held = (use, idx, valid, wide, ok)``: where ``use``, an earlier choice of candidate points and of
    the ROI's scale (``wide``: the fallback ROI) is reused. The fit weights (:func:`kernels.walk.roi_levels`,
    continuous in the points' positions) are always recomputed and differentiated: see the module doc.
    Returns ``(rot, local, valid, weight, ok, idx, idx0, valid0, wide)`` (``idx0, valid0``: the first gather,
    centred ``QUERY_AHEAD stp`` ahead, whose points the geodesic tangent plane is fitted to)."""
    rot = walk_kernel.travel_frame(direction, normal, turn)
    local = lambda idx: walk_kernel.to_local(grid.points[idx], point, rot, stp)
    idx, valid = neighbors.gather_rows(grid, point + walk_kernel.QUERY_AHEAD * stp * rot[0], cap)
    idx0, valid0 = idx, valid
    loc = local(idx)
    _, ok = walk_kernel.roi_levels(loc, norm3(loc), valid, 1.0)
    wide = jnp.zeros((), bool)
    unit = jnp.ones((), loc.dtype)
    if adaptive:
        unit, ahead = walk_kernel.fallback_query(stp, roi_min, grid.cell)
        idx2, valid2 = neighbors.gather_rows(grid, point + ahead * rot[0], cap)
        loc2 = local(idx2)
        _, wide_ok = walk_kernel.roi_levels(loc2, norm3(loc2), valid2, unit)
        idx, valid = jnp.where(ok, idx, idx2), jnp.where(ok, valid, valid2)
        wide = ~ok
        ok = ok | wide_ok
    use, h_idx, h_valid, h_wide, h_ok = held
    idx, valid, wide, ok = (jnp.where(use, a, b) for a, b in ((h_idx, idx), (h_valid, valid), (h_wide, wide),
                                                              (h_ok, ok)))
    loc = local(idx)
    # the weights are smooth in the candidates' positions and differentiated with them (held: the same
    # candidates and ROI scale, the weights recomputed where the points now lie)
    weight, _ = walk_kernel.roi_levels(loc, norm3(loc), valid, jnp.where(wide, unit, 1.0))
    return rot, loc, valid, weight, ok, idx, idx0, valid0, wide


def _tangent_slope(grid, idx0, valid0, point, rot, stp, quad, tangent_r, held):
    """:func:`kernels.walk.tangent_slope` (the same point selection, cubic and fallback) on the first
    gather's rows ``idx0``, differentiable in the points (the cubic's least-squares fit directly);
    ``held = (use, idx, mask, cubic)``: where ``use``, an earlier step's selection is reused.
    Returns ``(slope (2,), idx, mask, cubic)`` (``cubic``: whether the cubic's slope was used)."""
    loc = walk_kernel.to_local(grid.points[idx0], point, rot, stp)
    inside = walk_kernel.tangent_points(loc, valid0, stp, tangent_r, grid.cell)
    enough = jnp.sum(inside) >= walk_kernel.TANGENT_MIN
    use, h_idx, h_mask, h_cubic = held
    idx = jnp.where(use, h_idx, idx0)
    mask = jnp.where(use, h_mask, inside)
    loc = jnp.where(use, walk_kernel.to_local(grid.points[idx], point, rot, stp), loc)
    # too few points: fit a flat stand-in instead, so that the unused branch stays finite (a NaN
    # there would poison the gradient through ``where``)
    k = loc.shape[0]
    g, h = jnp.arange(k) % 4, (jnp.arange(k) // 4) % 4
    flat = jnp.stack([0.25 * g - 0.375, 0.25 * h - 0.375, jnp.zeros(k)], axis=1).astype(loc.dtype)
    fit_ok = jnp.where(use, h_cubic, enough)
    sx, sy = qd.cubic_slope_at_origin(jnp.where(fit_ok, loc, flat), jnp.where(fit_ok, mask, jnp.arange(k) < 16))
    cubic = jnp.where(use, h_cubic, enough & jnp.isfinite(sx) & jnp.isfinite(sy))
    zero = jnp.zeros((), loc.dtype)
    qx, qy = qd.gradient(quad, zero, zero)
    return jnp.stack([jnp.where(cubic, sx, qx), jnp.where(cubic, sy, qy)]), idx, mask, cubic


def _fit_safe(local, mask, ok):
    """The ROI's quadric, refitted on a flat stand-in where the ROI is unusable, so that the
    masked-out steps stay finite (a NaN there would poison the gradient through ``where``)."""
    k = local.shape[0]
    g = jnp.arange(k) % 4
    h = (jnp.arange(k) // 4) % 4
    flat = jnp.stack([0.2 + 0.25 * g, 0.25 * h - 0.4, jnp.zeros(k)], axis=1).astype(local.dtype)
    use = ok & (jnp.sum(mask > 0) >= walk_kernel.MIN_ROI)
    loc = jnp.where(use, local, flat)
    w = jnp.where(use, mask, jnp.arange(k) < 16)
    return qd.fit(loc, w), use


def _walk(surf: DiffSurface, pattern, stp, slots: int, method: str, step_solver: str, constraints, held):
    dtype = surf.grid.points.dtype
    # no constant folding of the cloud's arrays when a caller's jit closes over them (slow compiles)
    surf, pattern = jax.lax.optimization_barrier((surf, pattern))
    o = surf.origin.astype(dtype)
    up = surf.up.astype(dtype)
    pattern = jnp.asarray(pattern, dtype)
    stp = jnp.asarray(stp, dtype)
    use = held["use"]
    turn, frac, active, total, u0, n_legs = _legs(pattern, stp, slots, held["n"], use)
    start, n0, gap0 = _project_start(surf.grid, pattern[0] - o[:2], up, dtype)
    d0 = jnp.concatenate([u0, jnp.zeros((1,), dtype)])
    hist = start[None, :] + (jnp.arange(HISTORY, dtype=dtype) - (HISTORY - 1))[:, None] * stp * d0
    s_hist = jnp.arange(HISTORY, dtype=dtype) - (HISTORY - 1)
    roi_min, near, tangent_r = surf.params[1], surf.params[2], surf.params[3]
    per_step = tuple(held[k] for k in CHOICES)

    def body(carry, inp):
        point, direction, normal, hist, s_hist, hp, alive = carry
        t, c, act, (h_idx, h_valid, _, h_wide, h_rok, h_straight, h_ok, h_tidx, h_tmask, h_tcubic) = inp
        rot, local, valid, mask, roi_ok, idx, idx0, valid0, wide = _roi(
            surf.grid, surf.cap, point, direction, normal, t, stp, roi_min, surf.adaptive,
            (use, h_idx, h_valid, h_wide, h_rok))
        quad, usable = _fit_safe(local, mask, roi_ok)
        if method == "geodesic":
            slope, t_idx, t_mask, t_cubic = _tangent_slope(surf.grid, idx0, valid0, point, rot, stp, quad, tangent_r,
                                                           (use, h_tidx, h_tmask, h_tcubic))
        else:
            slope, t_idx, t_mask, t_cubic = None, h_tidx, h_tmask, h_tcubic
        s = s_hist[-1]
        back = _back_point(hist, s_hist, s - 1.0)
        prev_loc = walk_kernel.to_local(back, point, rot, stp)
        if step_solver == "al":
            from .kernels import al

            phi, feasible = al_heading(quad, prev_loc, t, c, hp, method,
                                       al.to_local_constraints(constraints, point, rot, stp, up), slope)
            x = point_at(quad, phi, c)
            straight = jnp.zeros((), dtype)
        else:
            _, x, straight = solve_step(quad, prev_loc, t, c, hp, method, jnp.where(use, h_straight, -1.0), slope)
            feasible = True
        n_loc = qd.normal(quad, x[0], x[1])
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(n_loc))
        near_ok = walk_kernel.near_cloud(local, valid, x, near, stp)
        ok = jnp.where(use, h_ok, roi_ok & usable & finite & near_ok & feasible)
        world = lambda v: v[0] * rot[0] + v[1] * rot[1] + v[2] * rot[2]
        xw = point + stp * world(x)
        nw = world(n_loc)
        chord = jnp.sqrt(jnp.sum((xw - point) ** 2))
        e_d = jnp.abs(chord - c * stp) / stp  # = fraction * relative chord error
        cos_t = -jnp.cos(t)
        e_a = jnp.abs(obj_kernel.cos_angle(back, point, xw) - cos_t) / 2.0
        adv = alive & ok & act
        w = jnp.where(adv, c, 0.0)
        new_hist = jnp.concatenate([hist[1:], xw[None]])
        new_s = jnp.concatenate([s_hist[1:], (s + c)[None]])
        back_new = _back_point(new_hist, new_s, s + c - 1.0)
        new_dir = walk_kernel.tangent_dir(xw - back_new, nw)
        keep = lambda a, b: jnp.where(adv, a, b)
        carry = (keep(xw, point), keep(new_dir, direction), keep(nw, normal), keep(new_hist, hist),
                 keep(new_s, s_hist), jnp.where(adv, 1.0, hp), alive & (ok | ~act))
        cause = walk_kernel.fail_cause(roi_ok, usable & finite, near_ok, feasible)
        failed = jnp.where(act & alive & ~ok, cause, walk_kernel.OK)
        choice = (idx, valid, mask, wide, roi_ok, straight, ok, t_idx, t_mask, t_cubic)
        lost = jnp.where(act & ~adv, c, 0.0)  # a step of the pattern the walk did not make
        out = (keep(xw, point) + o, adv, w * e_d, w * e_a * hp, w * hp, w, failed, choice, lost)
        return carry, out

    carry0 = (start, d0, n0, hist, s_hist, jnp.zeros((), dtype), jnp.ones((), bool))
    _, (pts, valid, wd, wa, wa_w, w, failed, choice, lost) = jax.lax.scan(body, carry0,
                                                                         (turn, frac, active, per_step))
    # the steps the walk did not make (a failed step and every one after it) count at the worst
    # per-step values, relative chord error 1 and angle error 1, so a walk that parts never looks
    # better than one that maps the whole pattern (their terms would otherwise drop out of the means)
    lost = jnp.sum(lost)
    jd = (jnp.sum(wd) + lost) / jnp.maximum(jnp.sum(w) + lost, 1e-30)
    ja = (jnp.sum(wa) + lost) / jnp.maximum(jnp.sum(wa_w) + lost, 1e-30)
    j = jd + ja
    j = jnp.where(total <= slots, j, jnp.nan)  # more steps than slots: only reachable under tracing
    choices = dict(zip(CHOICES, choice), n=n_legs)
    return dict(J=j, J_d=jd, J_a=ja, points=jnp.concatenate([(start + o)[None], pts]),
                valid=jnp.concatenate([jnp.ones((1,), bool), valid]), weights=w, n_steps=total,
                n_failed=jnp.sum(failed > 0), cause=failed, start_gap=gap0, planar_length=jnp.sum(stp * w),
                lost_length=stp * lost,
                choices=choices)


@partial(jax.jit, static_argnames=("slots", "method", "step_solver"))
def _walk_jit(surf, pattern, stp, constraints, held, slots, method, step_solver):
    return _walk(surf, pattern, stp, slots, method, step_solver, constraints, held)


# ----------------------------------------------------------------------------- the objective
def _concrete(x):
    """``x`` as a numpy array when it is concrete (not traced), else None."""
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def check_pattern(pattern) -> np.ndarray:
    """A concrete pattern as ``(N, 2)`` float64 corners (mm), consecutive duplicates removed."""
    try:
        p = np.asarray(pattern, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxplanError("pattern must be an (N, 2) array of planar corners in mm") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise JaxplanError(f"pattern must have shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise JaxplanError("pattern has NaN or infinite coordinates")
    keep = np.r_[True, np.any(np.diff(p, axis=0) != 0, axis=1)]
    p = p[keep]
    if len(p) < 2:
        raise JaxplanError("pattern needs at least 2 distinct corners")
    return p


def planar_length(pattern) -> float:
    """Length (mm) of a concrete planar polyline."""
    p = check_pattern(pattern)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def slots_for(pattern, min_stp: float) -> int:
    """Step slots :func:`mapping_objective` needs for steps down to ``min_stp`` mm (bucketed)."""
    p = check_pattern(pattern)
    legs = np.linalg.norm(np.diff(p, axis=0), axis=1)
    n = int(np.sum(np.maximum(np.ceil(legs / float(min_stp) - 1e-9), 1))) + 1
    return int(math.ceil(n / SLOT_BUCKET) * SLOT_BUCKET)


def no_choices(surface: "DiffSurface", pattern, max_steps: int) -> dict:
    """A ``frozen`` argument of :func:`mapping_objective` that holds nothing (J as with
    ``frozen=None``) but has the pytree structure of ``details["choices"]``: a ``jit``-ted function
    that takes either then compiles once, not twice."""
    return _held(surface, pattern, int(max_steps), None)


def _held(surf, pattern, slots: int, frozen):
    """The ``held`` input of the walk: ``frozen`` (an earlier call's ``choices``; or
    :func:`no_choices`, which carries ``use=False``) or nothing held."""
    if frozen is not None:
        return dict(frozen) if "use" in frozen else dict(frozen, use=jnp.asarray(True))
    k = surf.grid.slots.shape[0]
    dtype = surf.grid.points.dtype
    legs = jnp.shape(pattern)[0] - 1
    return dict(use=jnp.asarray(False), idx=jnp.zeros((slots, k), jnp.int32), valid=jnp.zeros((slots, k), bool),
                mask=jnp.zeros((slots, k), dtype), wide=jnp.zeros(slots, bool), roi_ok=jnp.zeros(slots, bool), straight=-jnp.ones(slots),
                ok=jnp.zeros(slots, bool), tan_idx=jnp.zeros((slots, k), jnp.int32),
                tan_mask=jnp.zeros((slots, k), bool), tan_cubic=jnp.zeros(slots, bool), n=jnp.ones(legs))


def mapping_objective(cloud, pattern, stp, *, method: str = "conformal", solver: str = "exact",
                      max_stp: float | None = None, min_stp: float | None = None, max_steps: int | None = None,
                      adaptive: bool = True, keepout=None, max_slope_deg: float | None = None,
                      frozen: dict | None = None, aux: bool = False):
    """Eq. (4)'s path objective ``J = J_d + J_a`` of the conformal mapping of ``pattern``, a JAX scalar.

    See the module doc for how the walk makes J continuous in ``stp`` and what is differentiated
    how. Differentiable (``jax.grad``/``jax.jvp``), ``jax.vmap``-able and ``jax.jit``-able in ``stp``,
    in ``pattern`` and in the cloud's points (pass ``prepare(cloud, max_stp).with_points(P)``).

    Args:
      cloud: a :class:`PointCloud`, a :class:`jaxplan.planner.SurfaceIndex` or a prepared
        :class:`DiffSurface` (:func:`prepare`; a pytree, so it may be a ``jit`` argument).
      pattern: ``(N, 2)`` planar polyline of corners in the cloud's xy plane, mm (may be traced;
        consecutive corners must then be distinct).
      stp: step length, mm (may be traced).
      method: ``"conformal"`` (Eq. 4) or ``"geodesic"`` (the planar turn in the tangent plane).
      solver: ``"exact"`` (the 48-heading multisection) or ``"al"`` (the augmented Lagrangian of
        :mod:`kernels.al`, which also takes ``keepout`` and ``max_slope_deg``).
      max_stp: largest ``stp`` the prepared surface must support, mm (default: ``stp``; needed when
        ``stp`` is traced and ``cloud`` is not prepared).
      min_stp: smallest ``stp`` (mm) the step slots must hold (default: ``stp``); or give
        ``max_steps``. Under tracing, an ``stp`` below it gives NaN (it cannot raise).
      adaptive: the walk's fallback ROI where the paper's holds too few points (as
        :func:`jaxplan.planner.map_path`); False: the paper's ROI only.
      keepout, max_slope_deg: constraints of the AL solver (see :func:`kernels.al.Constraints`).
      frozen: the ``choices`` of an earlier call's details: evaluate with its discrete choices held
        (each step's ROI points and level, its root branch, the steps per leg, which steps
        failed), i.e. the smooth piece of J that ``jax.grad`` differentiates (finite differences
        of it check the gradient exactly; same ``max_steps`` needed).
      aux: also return a dict of details (``J_d``, ``J_a``, ``points`` (M+1, 3) mm, ``valid``,
        ``weights``, ``n_steps`` (the continuous step count, L / stp), ``n_failed``, ``cause``,
        ``planar_length`` (mm walked), ``lost_length`` (mm of the pattern not walked), ``choices``).
    Returns:
      ``J`` (a JAX scalar), or ``(J, details)`` with ``aux``.
    """
    if method not in METHODS:
        raise JaxplanError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if solver not in SOLVERS:
        raise JaxplanError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    stp_c = _concrete(stp)
    if stp_c is not None:
        if stp_c.ndim != 0 or not (math.isfinite(float(stp_c)) and float(stp_c) > 0):
            raise JaxplanError(f"stp must be a finite positive length in mm, got {stp!r}")
        stp_c = float(stp_c)
    pat_c = _concrete(pattern)
    if pat_c is not None:
        pattern = check_pattern(pat_c)
        length = planar_length(pattern)
        if stp_c is not None and stp_c > length:
            raise JaxplanError(f"pattern is shorter ({length:.4g} mm) than one step (stp {stp_c:.4g} mm)")
    if isinstance(cloud, DiffSurface):
        surf = cloud
    else:
        if max_stp is None:
            if stp_c is None:
                raise JaxplanError("stp is traced: pass max_stp (mm), or a surface prepared with prepare()")
            max_stp = stp_c
        with jax.ensure_compile_time_eval():  # host work on the concrete cloud, also under jit
            surf = prepare(cloud, max_stp, adaptive)
    if stp_c is not None and _concrete(surf.params) is not None and stp_c > surf.max_step * (1 + 1e-6):
        raise JaxplanError(f"stp {stp_c:.4g} mm exceeds the prepared surface's maximum {surf.max_step:.4g} mm")
    if max_steps is None:
        lo = min_stp if min_stp is not None else stp_c
        if lo is None or pat_c is None:
            raise JaxplanError("stp or pattern is traced: pass max_steps (or min_stp)")
        max_steps = slots_for(pattern, lo)
    constraints = None
    if solver == "al":
        try:
            from .kernels import al
        except ImportError:
            raise JaxplanError("solver 'al' (the augmented-Lagrangian step solver, kernels/al.py) is not "
                               "available in this build; use solver='exact'") from None

        origin, up = _concrete(surf.origin), _concrete(surf.up)
        if origin is None and keepout:  # (a surface passed into jit: its origin is traced)
            raise JaxplanError("keep-out regions need a concrete surface (its origin places them): pass the cloud "
                               "or the prepared surface as a constant, not as an argument of a jitted function")
        constraints = al.make_constraints(keepout, max_slope_deg, origin, surf.up if up is None else up)
        if pat_c is not None:
            al.check_pattern_clear(constraints, pattern, surf.origin)
    elif keepout is not None or max_slope_deg is not None:
        raise JaxplanError("keepout and max_slope_deg need solver='al'")
    held = _held(surf, pattern, int(max_steps), frozen)
    out = _walk_jit(surf, pattern, stp, constraints, held, slots=int(max_steps), method=method, step_solver=solver)
    return (out["J"], out) if aux else out["J"]


__all__ = ["DiffSurface", "mapping_objective", "prepare", "no_choices", "implicit_root", "point_at", "solve_step",
           "slots_for", "planar_length", "check_pattern"]
