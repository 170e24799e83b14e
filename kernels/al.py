"""The augmented-Lagrangian step solver: Eq. (4)'s step problem with general constraints, pure JAX.

In the ROI's local frame and step units, over the in-plane ``u = (x, y)`` of ``X(u) = (x, y, f(x, y))``: minimise
``(cos(angle at the origin between prev and X) - cos_target)^2`` (conformal) or ``2 (1 - cos(a(X) - a_target))``
(geodesic, the angle in the tangent plane, :func:`kernels.solver.geodesic_frame`) subject to the chord
``(|X|^2 - c^2) / c^2 = 0`` and ``g_i(X) <= 0``: keep-outs ``r_k - dist(X, S_k)`` (points or polyline segments)
and the slope limit ``cos(max_slope) - n(X) . up``. Powell-Hestenes-Rockafellar rounds, each minimising
``L = f + lam e + mu/2 e^2 + 1/(2 mu) sum(max(0, nu_i + mu g_i)^2 - nu_i^2)`` by Adam (``optax``) with the
candidate projected onto the chord after every update, over :data:`SEEDS` vmapped initial headings; the seed
that ends feasible with the least objective wins (ties: nearest heading 0). Units: step units in the solve;
constraints in mm (:func:`to_local_constraints`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import quadric as qd
from . import solver

#: Initial headings (radians, either side of the planar heading 0), solved together with vmap.
SEEDS = 8
SEED_SPAN = 0.6
#: Outer (multiplier) rounds and inner (optax) iterations per round.
OUTER = 6
INNER = 60
#: Adam's step on the unknowns (step units, times the chord): it decays by DECAY within a round
#: and starts each round ROUND_DECAY times lower (the last steps are ~1e-7: float32 precision).
LEARNING_RATE = 0.05
DECAY = 0.05
ROUND_DECAY = 0.25
#: Penalty growth per outer round, and its start.
MU0, MU_GROWTH = 10.0, 4.0
#: A constraint counts as met within this (step units).
FEASIBLE = 1e-3
#: Keep-out points at most (padded).
MAX_KEEPOUT = 256
#: Keep-out segments are padded to the first of these that holds them (few compiled shapes, little padding).
KEEPOUT_BUCKETS = (8, 32, MAX_KEEPOUT)


class Constraints(NamedTuple):
    """Inequality constraints of the AL step (a pytree; mm relative to the grid origin): keep-out segments
    ``start``, ``end (P, 3)`` (a point: ``start == end``) with clearances ``radius (P,)`` (0: padding), and
    ``cos_slope``, the cosine of the largest angle between the surface normal and ``up (3,)`` (-2: none)."""

    start: jax.Array
    end: jax.Array
    radius: jax.Array
    cos_slope: jax.Array
    up: jax.Array


def make_constraints(keepout=None, max_slope_deg=None, origin=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> Constraints:
    """Constraints from user input (host side, checked): ``keepout``, ``None`` or a list of ``(points (M, 3) mm,
    clearance mm)`` (one point, or a polyline whose segments are kept out); ``max_slope_deg`` in (0, 90];
    ``origin`` the grid origin (mm; read only with keep-outs); ``up`` the nozzle axis (may be traced)."""
    from jaxplan.errors import JaxplanError

    o = np.asarray(origin, np.float64) if keepout else None
    a, b, rad = [], [], []
    for item in keepout or []:
        try:
            p, r = item
            p = np.asarray(p, np.float64).reshape(-1, 3)
            r = float(r)
        except (TypeError, ValueError):
            raise JaxplanError("keepout must be a list of (points (M, 3) mm, clearance mm)") from None
        if not (np.all(np.isfinite(p)) and math.isfinite(r) and r > 0 and len(p)):
            raise JaxplanError("keep-out points must be finite and their clearance a positive length in mm")
        seg_a, seg_b = (p, p) if len(p) == 1 else (p[:-1], p[1:])
        a.append(seg_a - o)
        b.append(seg_b - o)
        rad.append(np.full(len(seg_a), r))
    a = np.concatenate(a) if a else np.zeros((0, 3))
    b = np.concatenate(b) if b else np.zeros((0, 3))
    rad = np.concatenate(rad) if rad else np.zeros(0)
    if len(a) > MAX_KEEPOUT:
        raise JaxplanError(f"keep-out regions need {len(a)} points and segments; at most {MAX_KEEPOUT}")
    pad = next(k for k in KEEPOUT_BUCKETS if k >= len(a)) - len(a)
    a = np.concatenate([a, np.zeros((pad, 3))])
    b = np.concatenate([b, np.zeros((pad, 3))])
    rad = np.concatenate([rad, np.zeros(pad)])
    cs = -2.0
    if max_slope_deg is not None:  # checked by the caller (jaxplan.config.check_setting, MapConfig.max_slope)
        cs = math.cos(math.radians(float(max_slope_deg)))
    xp, dtype = (jnp, jnp.float32) if isinstance(up, jax.core.Tracer) else (np, np.float64)
    u = xp.asarray(up, dtype)
    u = u / xp.linalg.norm(u)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return Constraints(f32(a), f32(b), f32(rad), f32(cs), f32(u))


def segment_distance(x, a, b):
    """Distance (same units as the inputs) from points ``x (..., 3)`` to segments ``[a, b] (P, 3)``:
    ``(..., P)`` (numpy or jax arrays)."""
    xp = jnp if isinstance(x, jax.Array) or isinstance(a, jax.Array) else np
    x = x[..., None, :]
    d = b - a
    t = xp.clip(xp.sum((x - a) * d, axis=-1) / xp.maximum(xp.sum(d * d, axis=-1), 1e-12), 0.0, 1.0)
    v = x - a - t[..., None] * d
    return xp.sqrt(xp.sum(v * v, axis=-1) + 1e-12)


def check_pattern_clear(constraints: Constraints, pattern, origin) -> None:
    """Refuse keep-out regions that cover every corner of the pattern (in xy): no path exists."""
    from jaxplan.errors import JaxplanError

    rad = np.asarray(constraints.radius, np.float64)
    live = rad > 0
    if not live.any():
        return
    o = np.asarray(origin, np.float64)[:2]
    a = np.asarray(constraints.start, np.float64)[live, :2] + o
    b = np.asarray(constraints.end, np.float64)[live, :2] + o
    p = np.asarray(pattern, np.float64)
    seg = np.linspace(0.0, 1.0, 9)[:-1]
    samples = np.concatenate([p[:-1] + (p[1:] - p[:-1]) * t for t in seg] + [p[-1:]])
    pad = lambda v: np.c_[v, np.zeros(len(v))]
    d = segment_distance(pad(samples), pad(a), pad(b))
    blocked = np.any(d < rad[None, live], axis=1)
    if blocked.all():
        raise JaxplanError("the keep-out regions cover the whole pattern: no path keeps its clearance")


def to_local_constraints(c: Constraints | None, point, rot, stp, up=None):
    """``c`` in the local frame of a step (step units): ``(start (P, 3), end (P, 3), radius (P,),
    cos_slope, up (3,))`` (``up``: overrides ``c.up``)."""
    if c is None:
        return None
    local = lambda v: ((v.astype(point.dtype) - point) / stp) @ rot.T
    up = c.up if up is None else up
    return (local(c.start), local(c.end), c.radius.astype(point.dtype) / stp, c.cos_slope.astype(point.dtype),
            rot @ up.astype(point.dtype))


def _point(q, u):
    return jnp.stack([u[0], u[1], qd.height(q, u[0], u[1])])


def _geodesic_objective(q, u, frame):
    t1, t2, target = frame
    x = _point(q, u)
    return 2.0 * (1.0 - jnp.cos(jnp.arctan2(jnp.sum(x * t2), jnp.sum(x * t1)) - target))


def _objective(q, u, prev, cos_t, hp):
    x = _point(q, u)
    cosv = jnp.sum(prev * x) / jnp.maximum(jnp.linalg.norm(prev) * jnp.linalg.norm(x), 1e-30)
    first = (u[1] / jnp.maximum(jnp.abs(u[0]), 1e-6)) ** 2  # first step: straight along e1
    return jnp.where(hp > 0, (cosv - cos_t) ** 2, first)


def constraint_values(q, u, c, cons):
    """``(eq, g)`` at the point of patch ``q`` above ``u`` (``(2,)``, step units): the chord constraint's
    relative residual ``(|x|^2 - c^2) / c^2`` and the inequalities ``g <= 0`` of ``cons``
    (:func:`to_local_constraints`'s tuple: each keep-out's clearance, then the slope limit; ``[-1]`` without)."""
    x = _point(q, u)
    eq = (jnp.sum(x * x) - c * c) / (c * c)
    if cons is None:
        return eq, jnp.zeros((1,), u.dtype) - 1.0
    ka, kb, kr, cs, up = cons
    keep = jnp.where(kr > 0, kr - segment_distance(x, ka, kb), -1.0)
    n = qd.normal(q, x[0], x[1])
    slope = cs - jnp.sum(n * up)
    return eq, jnp.concatenate([keep, slope[None]])


def solve(q: qd.Quadric, prev, turn, c, has_previous, method: str = "conformal", constraints=None, slope=None):
    """``(x (3,), {"feasible", "objective", "violation"})``: the AL solution of one step (the module doc) on
    patch ``q`` (step units), ``prev (3,)`` one step back, chord ``c``; ``method`` static; ``constraints``:
    :func:`to_local_constraints`'s tuple; ``slope``: the geodesic tangent plane (default the patch's)."""
    hp = jnp.asarray(has_previous, q.coef.dtype)
    cos_t = -jnp.cos(turn)
    opt = optax.adam(1.0)  # unit step, scaled per round below (the schedule restarts each round)
    n_g = 1 if constraints is None else constraints[0].shape[0] + 1

    if method == "geodesic":
        z = jnp.zeros_like(turn)
        frame = solver.geodesic_frame(qd.gradient(q, z, z) if slope is None else slope, prev, turn, hp)
        objective = lambda u: _geodesic_objective(q, u, frame)
    elif method == "conformal":
        objective = lambda u: _objective(q, u, prev, cos_t, hp)
    else:
        raise ValueError(f"AL step method must be conformal or geodesic, got {method!r}")

    def lagrangian(u, lam, nu, mu):
        eq, g = constraint_values(q, u, c, constraints)
        f = objective(u)
        return (f + lam * eq + 0.5 * mu * eq * eq
                + jnp.sum(jnp.maximum(0.0, nu + mu * g) ** 2 - nu * nu) / (2.0 * mu))

    grad = jax.grad(lagrangian)

    def inner(u, lam, nu, mu, lr0):
        state = opt.init(u)
        decay = DECAY ** (1.0 / INNER)

        def it(carry, _):
            u, state, lr = carry
            upd, state = opt.update(grad(u, lam, nu, mu), state, u)
            u = optax.apply_updates(u, jax.tree_util.tree_map(lambda v: lr * v, upd))
            u = solver.point_at(q, jnp.arctan2(u[1], u[0]), True, c, 8)[:2]  # the projection onto the chord
            return (u, state, lr * decay), None

        (u, _, _), _ = jax.lax.scan(it, (u, state, lr0), None, length=INNER)
        return u

    def one(phi0):
        u = c * jnp.stack([jnp.cos(phi0), jnp.sin(phi0)])

        def outer(carry, _):
            u, lam, nu, mu, lr = carry
            u = inner(u, lam, nu, mu, lr)
            eq, g = constraint_values(q, u, c, constraints)
            return (u, lam + mu * eq, jnp.maximum(0.0, nu + mu * g), mu * MU_GROWTH, lr * ROUND_DECAY), None

        init = (u, jnp.zeros((), u.dtype), jnp.zeros((n_g,), u.dtype), jnp.asarray(MU0, u.dtype),
                jnp.asarray(LEARNING_RATE, u.dtype) * c)
        (u, _, _, _, _), _ = jax.lax.scan(outer, init, None, length=OUTER)
        # the projection onto the chord: the heading kept, the radius exact
        phi = jnp.arctan2(u[1], u[0])
        x = solver.point_at(q, phi, True, c, 8)
        ux = x[:2]
        eq, g = constraint_values(q, ux, c, constraints)
        return x, objective(ux), jnp.max(g), phi

    seeds = SEED_SPAN * jnp.linspace(-1.0, 1.0, SEEDS).astype(q.coef.dtype)
    xs, fs, gs, phis = jax.vmap(one)(seeds)
    feasible = gs <= FEASIBLE
    rank = jnp.where(feasible, fs + 1e-9 * jnp.abs(phis), jnp.inf)
    rank = jnp.where(jnp.any(feasible), rank, gs)  # none feasible: the least violating
    i = jnp.argmin(rank)
    return xs[i], {"feasible": feasible[i], "objective": fs[i], "violation": gs[i]}
