"""The differentiable planner: Eq. (4)'s path objective of a conformal mapping as a pure JAX function.

:func:`mapping_objective` maps a planar pattern onto a cloud with a fixed-length walk (a
``lax.scan`` over a static number of step slots, masked) of the planner's own step
(:func:`kernels.step.step`: the ROI, its quadric, the heading, the status) and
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
active constraint or the stationarity of its objective, :func:`kernels.step.al_heading`) are differentiated by
the implicit function theorem (``jax.custom_jvp``: ``d z = -(dR/dtheta d theta) / (dR/dz)`` at the
solution) instead of through their iterations. Held fixed under differentiation: the discrete
choices (which cloud points are each step's ROI candidates, whether a level qualified, whether a
heading is a corner root or the straightest continuation, the number of whole steps per leg, and
for ``method="geodesic"`` which points the tangent plane's cubic is fitted to,
:func:`kernels.step.tangent_slope`'s selection, the cubic itself differentiated directly). The
ROI points' fit weights are not held: they are continuous in the points' positions (they fall to
zero at the ROI's edges and the ROI levels blend, :func:`kernels.walk.roi_levels`) and differentiated
with them, so the gradient is that of J itself. J is continuous in ``stp`` except where a root
branch switches or a walk parts, and a point entering or leaving an ROI does not turn a step
(BENCHMARKS.md, issue 14, round 5). On a folded surface J is steep and bent at the scale of a small
fraction of stp where a step's ROI straddles a crease, so central differences there agree with the
derivative only at small h (tests/test_diff.py takes central differences in float64, the origami at
h = 1e-5 x Eq. 5's stp, the smooth surfaces at 1e-4).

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
from .config import MapConfig, check_setting
from .errors import JaxplanError
from .kernels import neighbors
from .kernels import objective as obj_kernel
from .kernels import step as step_kernel
from .kernels import surface as surface_kernel
from .kernels import walk as walk_kernel
from .surface_index import (
    K_SURFACE,
    NO_CAP,
    SurfaceIndex,
    SurfaceQuery,
    build_grid,
    grid_rows,
    on_device,
    roi_length,
    walk_params,
)

#: Walking methods of :func:`mapping_objective`.
METHODS = ("conformal", "geodesic")
#: Step solvers: the exact multisection (default) or the augmented Lagrangian of :mod:`kernels.al`.
SOLVERS = ("exact", "al")
#: Waypoints of the walked polyline kept to find the point one stp back.
HISTORY = 4
#: Step slots are padded to a power of two of at least this (fewer compiled shapes).
SLOT_BUCKET = 32
#: A pattern's corners are padded to a power of two of at least this (repeats of its last corner, legs of no
#: step): patterns of up to this many corners share one compiled walk.
CORNER_ROWS = 16
#: The discrete choices of each step held by ``frozen`` (see :func:`mapping_objective`;
#: :class:`kernels.step.Choices`).
CHOICES = step_kernel.Choices._fields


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

    grid: neighbors.Grid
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
        return float(np.asarray(self.params)[0])

    def with_points(self, points) -> DiffSurface:
        """The same surface with the cloud's points replaced by ``points`` (``(N, 3)`` mm, the cloud's
        row order), differentiably: ``jax.grad`` of :func:`mapping_objective` through this gives
        the gradient with respect to every cloud point."""
        points = jnp.asarray(points)
        rel = points - self.origin.astype(points.dtype)
        safe = jnp.maximum(self.order, 0)
        new = jnp.where((self.order >= 0)[:, None], rel[safe], jnp.asarray(1e9, points.dtype))
        return dataclasses.replace(self, grid=self.grid._replace(points=new.astype(self.grid.points.dtype)))

    def padded(self, n_points: int, n_cells: int, n_slots: int, n_blocks: int | None = None) -> DiffSurface:
        """The same surface with its arrays padded to these sizes (same results; lets several clouds
        share one compiled walk): its laid-out gather to ``n_blocks`` rows where it has one for the dilation of
        its occupied cells (``Grid.block_keys``), else (or ``n_blocks`` ``None``) none (each query searches its 27
        cells: the same rows)."""
        g = self.grid
        pn, pm = n_points - g.points.shape[0], n_cells - g.keys.shape[0]
        if pn < 0 or pm < 0 or n_slots < g.slots.shape[0]:
            raise JaxplanError("padded sizes must not be smaller than the surface's")
        # a concrete surface is padded by numpy and put on the device as it is (an eager JAX op compiles a small
        # program per shape); a traced one by JAX
        xp = np if all(_concrete(a) is not None for a in (g.points, self.order)) else jnp
        table: dict = dict(block_rows=None, block_counts=None, block_keys=None)
        if n_blocks is not None and g.block_keys is not None:
            pb = n_blocks - g.block_keys.shape[0]
            if pb < 0:
                raise JaxplanError("padded sizes must not be smaller than the surface's")
            cols = max(0, n_slots - g.block_rows.shape[1])
            table = dict(block_rows=xp.pad(xp.asarray(g.block_rows), ((0, pb), (0, cols))),
                         block_counts=xp.pad(xp.asarray(g.block_counts), (0, pb)),
                         block_keys=xp.concatenate([xp.asarray(g.block_keys),
                                                    xp.full((pb,), 2**31 - 1, g.block_keys.dtype)]))
        grid = dict(table,
                    points=xp.concatenate([xp.asarray(g.points), xp.full((pn, 3), 1e9, g.points.dtype)]),
                    keys=xp.concatenate([xp.asarray(g.keys), xp.full((pm,), 2**31 - 1, g.keys.dtype)]),
                    starts=xp.concatenate([xp.asarray(g.starts), xp.zeros((pm,), g.starts.dtype)]),
                    counts=xp.concatenate([xp.asarray(g.counts), xp.zeros((pm,), g.counts.dtype)]),
                    slots=xp.arange(n_slots, dtype=g.slots.dtype))
        order = xp.concatenate([xp.asarray(self.order), -xp.ones(pn, np.int32)])
        if xp is np:
            grid = {k: None if v is None else jax.device_put(v) for k, v in grid.items()}
            order = jax.device_put(order)
        return dataclasses.replace(self, grid=g._replace(**grid), order=order)


def same_shapes(surfaces: list) -> list:
    """``surfaces`` (:class:`DiffSurface`, equal ``cap``) padded to common array shapes."""
    if len({s.cap for s in surfaces}) > 1 or len({s.adaptive for s in surfaces}) > 1:
        return list(surfaces)
    n = max(s.grid.points.shape[0] for s in surfaces)
    m = max(s.grid.keys.shape[0] for s in surfaces)
    k = max(s.grid.slots.shape[0] for s in surfaces)
    laid = all(s.grid.block_keys is not None for s in surfaces)
    b = max(s.grid.block_keys.shape[0] for s in surfaces) if laid else None
    return [s.padded(n, m, k, b) for s in surfaces]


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
    cache = cloud.prepared.diff_surfaces
    if key in cache:
        return cache[key]
    q = SurfaceQuery.of(cloud)
    cell = max(walk_kernel.CELL_PER_STEP * max_stp, roi_length(q.density) if adaptive else 0.0)
    roi_min, near, tangent_r = walk_params(q, cell, adaptive)  # the planner's (jaxplan.planner.walk)
    origin = cloud.points.mean(axis=0)  # the planner's origin: the centroid
    # the planner's grid builder and padding, without its per-cell cap (every point of a cell is gathered: the
    # planner's index subsamples cells of more than MAX_CAP points, which at long steps thins the ROIs); its
    # float32 coordinates, as the planner's grid holds them (its float64 walk reads them so too)
    grid, _, rows = build_grid(cloud.points, origin, cell, capped=False)
    # cast by numpy and put on the device as they are (an eager JAX conversion compiles a small program per shape)
    grid = grid._replace(**{k: on_device(getattr(grid, k), dtype) for k in ("points", "lo", "cell")})
    order = np.concatenate([rows, -np.ones(grid.points.shape[0] - len(rows), np.int64)])
    surf = DiffSurface(grid, on_device(order, np.int32),
                       on_device([cell / walk_kernel.CELL_PER_STEP, roi_min, near, tangent_r], dtype),
                       on_device(origin, dtype), on_device(q.up, dtype), NO_CAP, bool(adaptive))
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
def _legs(pattern, stp, slots: int, n_legs, held_n=None, use=False):
    """Per-slot ``(turn, fraction, active)`` of the walk, the step count, the planar start direction
    and the steps per leg (``held_n``: an earlier call's, held fixed). ``pattern``'s legs after its first
    ``n_legs`` (its padding, :data:`CORNER_ROWS`) have no step."""
    d = pattern[1:] - pattern[:-1]
    real = jnp.arange(d.shape[0]) < n_legs
    length = jnp.sqrt(jnp.where(real, jnp.sum(d * d, axis=1), 1.0))  # (no NaN derivative at a padding leg)
    u = jnp.where(real[:, None], d / length[:, None], jnp.asarray([1.0, 0.0], d.dtype))  # (nor at its turn)
    cross = u[:-1, 0] * u[1:, 1] - u[:-1, 1] * u[1:, 0]
    dot = jnp.sum(u[:-1] * u[1:], axis=1)
    turns = jnp.concatenate([jnp.zeros((1,), pattern.dtype), jnp.arctan2(cross, dot)])  # at each leg's start
    turns = jnp.where(real, turns, 0.0)
    x = length / stp
    n = jnp.maximum(jnp.ceil(jax.lax.stop_gradient(x) - 1e-9), 1.0)  # steps per leg (held fixed)
    if held_n is not None:
        n = jnp.where(use, held_n.astype(n.dtype), n)
    n = jnp.where(real, n, 0.0)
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


def _walk(surf: DiffSurface, pattern, n_legs, stp, slots: int, method: str, step_solver: str, constraints, held):
    """The fractional-step walk: a ``scan`` of :func:`kernels.step.step` at chord ``c`` (the slot's fraction)
    from the point one whole ``stp`` back along the walked polyline, and its J (see the module doc)."""
    dtype = surf.grid.points.dtype
    # no constant folding of the cloud's arrays when a caller's jit closes over them (slow compiles)
    surf, pattern = jax.lax.optimization_barrier((surf, pattern))
    o = surf.origin.astype(dtype)
    pattern = jnp.asarray(pattern, dtype)
    stp = jnp.asarray(stp, dtype)
    use = held["use"]
    turn, frac, active, total, u0, n_legs = _legs(pattern, stp, slots, n_legs, held["n"], use)
    start, n0, gap0 = _project_start(surf.grid, pattern[0] - o[:2], surf.up.astype(dtype), dtype)
    d0 = jnp.concatenate([u0, jnp.zeros((1,), dtype)])
    hist = start[None, :] + (jnp.arange(HISTORY, dtype=dtype) - (HISTORY - 1))[:, None] * stp * d0
    s_hist = jnp.arange(HISTORY, dtype=dtype) - (HISTORY - 1)
    roi_min = surf.params[1] if surf.adaptive else 0.0
    near, tangent_r = surf.params[2], surf.params[3]

    def body(carry, inp):
        point, direction, normal, hist, s_hist, hp, alive = carry
        t, c, act, h = inp
        s = s_hist[-1]
        back = _back_point(hist, s_hist, s - 1.0)
        xw, nw, ok, _, cause, _, choice = step_kernel.step(
            surf.grid, surf.cap, point, direction, normal, back, hp, t, stp, c, roi_min, near, method, step_solver,
            tangent_r, constraints, (use, h))
        chord = jnp.sqrt(jnp.sum((xw - point) ** 2))
        e_d = jnp.abs(chord - c * stp) / stp  # = fraction * relative chord error
        e_a = jnp.abs(obj_kernel.cos_angle(back, point, xw) + jnp.cos(t)) / 2.0
        adv = alive & ok & act
        w = jnp.where(adv, c, 0.0)
        new_hist = jnp.concatenate([hist[1:], xw[None]])
        new_s = jnp.concatenate([s_hist[1:], (s + c)[None]])
        new_dir = walk_kernel.tangent_dir(xw - _back_point(new_hist, new_s, s + c - 1.0), nw)
        keep = lambda a, b: jnp.where(adv, a, b)
        carry = (keep(xw, point), keep(new_dir, direction), keep(nw, normal), keep(new_hist, hist),
                 keep(new_s, s_hist), jnp.where(adv, 1.0, hp), alive & (ok | ~act))
        failed = jnp.where(act & alive & ~ok, cause, walk_kernel.OK)
        lost = jnp.where(act & ~adv, c, 0.0)  # a step of the pattern the walk did not make
        return carry, (keep(xw, point) + o, adv, w * e_d, w * e_a * hp, w * hp, w, failed, choice, lost)

    carry0 = (start, d0, n0, hist, s_hist, jnp.zeros((), dtype), jnp.ones((), bool))
    per_step = step_kernel.Choices(*(held[k] for k in CHOICES))
    _, (pts, valid, wd, wa, wa_w, w, failed, choice, lost) = jax.lax.scan(body, carry0,
                                                                         (turn, frac, active, per_step))
    # the steps the walk did not make (a failed step and every one after it) count at the worst
    # per-step values, relative chord error 1 and angle error 1, so a walk that parts never looks
    # better than one that maps the whole pattern (their terms would otherwise drop out of the means)
    lost = jnp.sum(lost)
    jd = (jnp.sum(wd) + lost) / jnp.maximum(jnp.sum(w) + lost, 1e-30)
    ja = (jnp.sum(wa) + lost) / jnp.maximum(jnp.sum(wa_w) + lost, 1e-30)
    j = jnp.where(total <= slots, jd + ja, jnp.nan)  # more steps than slots: only reachable under tracing
    return dict(J=j, J_d=jd, J_a=ja, points=jnp.concatenate([(start + o)[None], pts]),
                valid=jnp.concatenate([jnp.ones((1,), bool), valid]), weights=w, n_steps=total,
                n_failed=jnp.sum(failed > 0), cause=failed, start_gap=gap0, planar_length=jnp.sum(stp * w),
                lost_length=stp * lost, choices=dict(choice._asdict(), n=n_legs, use=jnp.asarray(True)))


@partial(jax.jit, static_argnames=("slots", "method", "step_solver"))
def _walk_jit(surf, pattern, n_legs, stp, constraints, held, slots, method, step_solver):
    return _walk(surf, pattern, n_legs, stp, slots, method, step_solver, constraints, held)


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


def steps_for(pattern, min_stp: float) -> int:
    """Steps (and the start) a walk of ``pattern`` takes at steps down to ``min_stp`` mm."""
    p = check_pattern(pattern)
    legs = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return int(np.sum(np.maximum(np.ceil(legs / float(min_stp) - 1e-9), 1))) + 1


def slots_for(pattern, min_stp: float) -> int:
    """Step slots :func:`mapping_objective` needs for steps down to ``min_stp`` mm (bucketed: a power of two of
    at least :data:`SLOT_BUCKET`)."""
    return grid_rows(steps_for(pattern, min_stp), SLOT_BUCKET)


def corner_rows(n: int) -> int:
    """The corners a pattern of ``n`` corners is padded to: a power of two of at least :data:`CORNER_ROWS`."""
    return grid_rows(n, CORNER_ROWS)


def _pad_corners(pattern):
    """``pattern`` (``(N, 2)``, may be traced) with its last corner repeated up to :func:`corner_rows` corners,
    and its leg count ``N - 1`` (an array: patterns of every size up to the padding share one compiled walk)."""
    n = jnp.shape(pattern)[0]
    xp = np if _concrete(pattern) is not None else jnp  # (numpy: no eager op, no small compile per shape)
    pattern = xp.asarray(pattern)
    return xp.concatenate([pattern, xp.repeat(pattern[-1:], corner_rows(n) - n, axis=0)]), np.int32(n - 1)


def no_choices(surface: DiffSurface, pattern, max_steps: int) -> dict:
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
    legs = corner_rows(jnp.shape(pattern)[0]) - 1
    # outside a trace numpy zeros, put on the device as they are (an eager jnp.zeros compiles a small program per
    # shape); under one the traced zeros (no array constants in the caller's program)
    xp = np if _concrete(pattern) is not None and _concrete(surf.params) is not None else jnp
    held = dict(use=xp.asarray(False), idx=xp.zeros((slots, k), np.int32), valid=xp.zeros((slots, k), bool),
                mask=xp.zeros((slots, k), dtype), wide=xp.zeros(slots, bool), roi_ok=xp.zeros(slots, bool),
                straight=-xp.ones(slots, _float()), ok=xp.zeros(slots, bool), tan_idx=xp.zeros((slots, k), np.int32),
                tan_mask=xp.zeros((slots, k), bool), tan_cubic=xp.zeros(slots, bool), n=xp.ones(legs, _float()))
    return held if xp is jnp else {key: jax.device_put(v) for key, v in held.items()}


def check_solver(solver: str):
    """Check that step solver ``solver`` is one of :data:`SOLVERS` and available in this build (one clear
    :class:`JaxplanError` if not), without a walk; returns :mod:`kernels.al` for ``"al"``, else ``None``."""
    if solver not in SOLVERS:
        raise JaxplanError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if solver != "al":
        return None
    try:
        from .kernels import al
    except ImportError:
        raise JaxplanError("solver 'al' (the augmented-Lagrangian step solver, kernels/al.py) is not "
                           "available in this build; use solver='exact'") from None
    return al


def _constraints(surf: DiffSurface, solver: str, keepout, max_slope_deg, pattern):
    """The AL solver's :class:`kernels.al.Constraints` (``None`` with the exact one), the concrete ``pattern``
    (or ``None``) checked clear of the keep-outs."""
    if solver != "al":
        if keepout is not None or max_slope_deg is not None:
            raise JaxplanError("keepout and max_slope_deg need solver='al'")
        return None
    al = check_solver(solver)
    origin, up = _concrete(surf.origin), _concrete(surf.up)
    if origin is None and keepout:  # (a surface passed into jit: its origin is traced)
        raise JaxplanError("keep-out regions need a concrete surface (its origin places them): pass the cloud "
                           "or the prepared surface as a constant, not as an argument of a jitted function")
    check_setting(MapConfig, "max_slope", max_slope_deg)
    constraints = al.make_constraints(keepout, max_slope_deg, origin, surf.up if up is None else up)
    if pattern is not None:
        al.check_pattern_clear(constraints, pattern, surf.origin)
    return constraints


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
    check_solver(solver)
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
    constraints = _constraints(surf, solver, keepout, max_slope_deg, pattern if pat_c is not None else None)
    held = _held(surf, pattern, int(max_steps), frozen)
    padded, n_legs = _pad_corners(pattern)
    out = _walk_jit(surf, padded, n_legs, stp, constraints, held, slots=int(max_steps), method=method,
                    step_solver=solver)
    return (out["J"], out) if aux else out["J"]


__all__ = ["DiffSurface", "mapping_objective", "prepare", "no_choices", "slots_for", "steps_for", "corner_rows",
           "planar_length", "check_pattern", "check_solver"]
