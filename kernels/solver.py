"""The per-step solve on a quadric patch, exact in chord length (docs/method.md, *Solve*).

Candidates are parameterized by their heading ``phi`` and placed on the quadric at chord exactly 1
(:func:`chord_radius`), so Eq. (4)'s shape term is zero and the solve is one-dimensional: at a corner the
cosine's root on the side of the signed turn (:func:`multisect`), where the planar angle is not attainable the
straightest heading (the root of ``d cos / d phi``, :func:`straightest_heading`); the geodesic method's heading
in the tangent plane (:func:`geodesic_heading`). Units: step units (local coordinates / stp).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import quadric as qd
from .vec3 import cross3, dot3, norm3

#: Candidate headings evaluated together in one multisection round.
SEEDS = 48
#: Multisection rounds (the bracket shrinks by SEEDS - 1 per round).
ROUNDS = 2
#: Newton iterations for the chord radius.
NEWTON = 6
#: Widest heading (radians, either side of the ROI direction) the root is sought in.
MAX_HEADING = 1.25


def chord_radius(q: qd.Quadric, phi: jax.Array, c=1.0, iterations: int = NEWTON, tiny=1e-6,
                 unroll: bool = False) -> jax.Array:
    """The in-plane radius ``r`` of the point of patch ``q`` at heading ``phi`` and chord ``c``:
    ``r^2 + f(r cos phi, r sin phi)^2 = c^2`` by ``iterations`` Newton steps from ``r = c``, each clipped to
    ``[0.05 c, c]``, ``|dg/dr|`` held at least ``tiny``. A ``lax.fori_loop``; ``unroll`` (static) writes the
    steps out (the AL's, and a batched step's: their programs as they always were, bit for bit)."""
    cs, sn = jnp.cos(phi), jnp.sin(phi)

    def newton(_, r):
        x, y = r * cs, r * sn
        h = qd.height(q, x, y)
        fx, fy = qd.gradient(q, x, y)
        g = r * r + h * h - c * c
        dg = 2.0 * r + 2.0 * h * (fx * cs + fy * sn)
        return jnp.clip(r - g / jnp.where(jnp.abs(dg) > tiny, dg, tiny), 0.05 * c, c)

    r = c * jnp.ones_like(phi)
    if unroll:  # (a Python loop: the program of the steps written out, as XLA has always compiled it)
        for i in range(iterations):
            r = newton(i, r)
        return r
    return jax.lax.fori_loop(0, iterations, newton, r)


def point_at(q: qd.Quadric, phi: jax.Array, unroll: bool = False, c=1.0, iterations: int = NEWTON) -> jax.Array:
    """``(3,)`` the point ``(r cos phi, r sin phi, f)`` of patch ``q`` at heading ``phi`` and chord ``c``
    (:func:`chord_radius`'s ``r``)."""
    r = chord_radius(q, phi, c, iterations, unroll=unroll)
    x, y = r * jnp.cos(phi), r * jnp.sin(phi)
    return jnp.stack([x, y, qd.height(q, x, y)])


def cos_at(q: qd.Quadric, previous: jax.Array, phi: jax.Array, unroll: bool = False) -> jax.Array:
    """Cosine of the angle at the origin between ``previous`` and the candidate at ``phi``."""
    return cos_and_slope(q, previous, phi, unroll=unroll)[0]


def cos_and_slope(q: qd.Quadric, previous: jax.Array, phi: jax.Array, x=None,
                  tiny=1e-6, unroll: bool = False) -> tuple[jax.Array, jax.Array]:
    """The cosine of :func:`cos_at` and its derivative in ``phi``, exact for the converged radius (implicit
    function theorem on ``r^2 + f^2 = c^2``). ``x``: the point at ``phi`` (default :func:`point_at`'s);
    ``tiny``: the least ``|dg/dr|``."""
    x = point_at(q, phi, unroll) if x is None else x
    c, s = jnp.cos(phi), jnp.sin(phi)
    r = jnp.sqrt(x[0] ** 2 + x[1] ** 2)
    fx, fy = qd.gradient(q, x[0], x[1])
    h = x[2]
    g_r = 2.0 * r + 2.0 * h * (fx * c + fy * s)
    g_phi = 2.0 * h * r * (fy * c - fx * s)
    dr = -g_phi / jnp.where(jnp.abs(g_r) > tiny, g_r, tiny)
    dx = dr * c - r * s
    dy = dr * s + r * c
    dxyz = jnp.stack([dx, dy, fx * dx + fy * dy])
    npv = jnp.maximum(norm3(previous), 1e-30)
    nx = jnp.maximum(norm3(x), 1e-30)
    px = dot3(previous, x)
    cosv = px / (npv * nx)
    slope = dot3(previous, dxyz) / (npv * nx) - px * dot3(x, dxyz) / (npv * nx ** 3)
    return cosv, slope


def multisect(fn, lo, hi, prefer, rounds=ROUNDS, k=SEEDS, unroll: bool = False):
    """A sign change of ``fn`` on ``[lo, hi]`` by ``rounds`` of ``k`` evaluations, the last bracket closed by
    linear interpolation; the first round keeps the change nearest ``prefer`` (none: the point of least
    ``|fn|``). ``unroll`` (static): the rounds written out, not a ``lax.fori_loop`` (a batched program)."""
    t = jnp.linspace(0.0, 1.0, k)

    def one_round(carry, first):
        lo, hi, _, _ = carry
        xs = lo + (hi - lo) * t
        vs = jax.vmap(fn)(xs)
        change = (jnp.sign(vs[:-1]) * jnp.sign(vs[1:])) <= 0
        mid = 0.5 * (xs[:-1] + xs[1:])
        rank = jnp.where(first, jnp.abs(mid - prefer), jnp.arange(k - 1, dtype=xs.dtype))
        i = jnp.argmin(jnp.where(change, rank, jnp.inf))
        any_change = jnp.any(change)
        j = jnp.argmin(jnp.abs(vs))
        new = (
            jnp.where(any_change, xs[i], xs[j]),
            jnp.where(any_change, xs[i + 1], xs[j]),
            jnp.where(any_change, vs[i], vs[j]),
            jnp.where(any_change, vs[i + 1], vs[j]),
        )
        return new, None

    zero = jnp.zeros_like(lo)
    carry = (lo, hi, zero, zero)
    if rounds == 1 or unroll:
        for r in range(rounds):
            carry, _ = one_round(carry, r == 0)
    else:  # a loop: one round's K evaluations of ``fn`` in the program, whatever the rounds
        carry = jax.lax.fori_loop(0, rounds, lambda r, c: one_round(c, r == 0)[0], carry)
    lo, hi, flo, fhi = carry
    denom = fhi - flo
    safe = jnp.abs(denom) > 0
    w = jnp.where(safe, -flo / jnp.where(safe, denom, 1.0), 0.5)
    return lo + jnp.clip(w, 0.0, 1.0) * (hi - lo)


def straightest_heading(q: qd.Quadric, previous: jax.Array, turn: jax.Array, unroll: bool = False) -> jax.Array:
    """Heading of smallest cosine (the straightest continuation) near ``-turn``, where the incoming direction
    points in the turned ROI frame."""
    fc = lambda p: cos_at(q, previous, p, unroll)
    dfc = lambda p: cos_and_slope(q, previous, p, unroll=unroll)[1]
    # coarse argmin of the cosine itself, then the root of its derivative around it
    span = 1.0  # wide enough for fold crossings (a 0.6 rad window clipped the minimizer on origami)
    xs = -turn + span * jnp.linspace(-1.0, 1.0, SEEDS)
    i = jnp.argmin(jax.vmap(fc)(xs))
    lo = xs[jnp.maximum(i - 1, 0)]
    hi = xs[jnp.minimum(i + 1, SEEDS - 1)]
    return multisect(dfc, lo, hi, xs[i], rounds=ROUNDS - 1, unroll=unroll)


def corner_bracket(q: qd.Quadric, previous: jax.Array, turn: jax.Array, unroll: bool = False):
    """``(phi_s, c_min, lo, hi)``: the straightest heading (:func:`straightest_heading`), its cosine, and the
    bracket ``[lo, hi]`` of :func:`solve_heading`'s corner root on the side of the signed planar ``turn``
    (within :data:`MAX_HEADING` of the ROI direction). ``unroll``: :func:`multisect`'s."""
    phi_s = straightest_heading(q, previous, turn, unroll)
    c_min = cos_at(q, previous, phi_s, unroll)
    left = turn >= 0
    lo = jnp.where(left, jnp.maximum(phi_s, -MAX_HEADING), jnp.maximum(phi_s - jnp.pi + 1e-3, -MAX_HEADING))
    hi = jnp.where(left, jnp.minimum(phi_s + jnp.pi - 1e-3, MAX_HEADING), jnp.minimum(phi_s, MAX_HEADING))
    return phi_s, c_min, lo, hi


def solve_heading(q: qd.Quadric, previous: jax.Array, turn: jax.Array, has_previous: jax.Array) -> jax.Array:
    """Heading (rad, ROI frame) of the Eq. (4) minimizer at chord 1 on patch ``q``, ``previous (3,)`` one step
    back, after the signed planar ``turn`` (+ left); 0 where not ``has_previous``."""
    cos_target = -jnp.cos(turn)
    phi_s, c_min, lo, hi = corner_bracket(q, previous, turn)
    g = lambda p: cos_at(q, previous, p) - cos_target
    phi_root = multisect(g, lo, hi, jnp.zeros_like(turn))
    phi = jnp.where(cos_target <= c_min, phi_s, phi_root)
    return jnp.where(has_previous, phi, 0.0)


def wrap_angle(a: jax.Array) -> jax.Array:
    """``a`` (rad) wrapped into ``[-pi, pi]``."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def geodesic_frame(slope, previous: jax.Array, turn: jax.Array, has_previous):
    """``(t1, t2, target)``: the tangent frame at the origin of the plane of ``slope`` (``(df/dx, df/dy)``) and the
    target angle in it: the incoming direction (``-previous``; at a first step the start direction) turned by
    ``turn``."""
    fx0, fy0 = slope[0], slope[1]
    nq = jnp.stack([-fx0, -fy0, jnp.ones_like(fx0)])
    nq = nq * (1.0 / norm3(nq))
    e1 = jnp.array([1.0, 0.0, 0.0], dtype=nq.dtype)
    t1 = e1 - nq[0] * nq
    t1 = t1 * (1.0 / norm3(t1))
    t2 = cross3(nq, t1)
    start = jnp.stack([jnp.cos(turn), -jnp.sin(turn), jnp.zeros_like(turn)])
    incoming = jnp.where(jnp.asarray(has_previous) > 0, -previous, start)
    a_in = jnp.arctan2(dot3(incoming, t2), dot3(incoming, t1))
    return t1, t2, a_in + turn


def geodesic_heading(q: qd.Quadric, previous: jax.Array, turn: jax.Array, has_previous: jax.Array,
                     slope=None, unroll: bool = False) -> jax.Array:
    """Heading (rad, ROI frame) of the geodesic step at chord 1: the outgoing chord, projected onto the tangent
    plane of ``slope`` (default the patch's own), along the incoming direction turned by ``turn``
    (:func:`geodesic_frame`; docs/method.md, *Conformal or geodesic*), by multisection of the wrapped angle."""
    slope = qd.gradient(q, jnp.zeros_like(turn), jnp.zeros_like(turn)) if slope is None else slope
    t1, t2, target = geodesic_frame(slope, previous, turn, has_previous)

    def g(p):
        x = point_at(q, p, unroll)
        return wrap_angle(jnp.arctan2(dot3(x, t2), dot3(x, t1)) - target)

    return multisect(g, target - 0.5, target + 0.5, target, unroll=unroll)
