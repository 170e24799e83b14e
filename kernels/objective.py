"""The paper's normalized shape-and-angle objective (Eq. 4), pure JAX.

For waypoints ``SP_0 .. SP_L`` with target chord lengths ``stp_i`` and target
planar angles ``theta_i`` (the angle at waypoint i between its neighbours;
pi on a straight run, pi/2 at a right-angle corner)::

    J_d = mean_i | |SP_i - SP_{i-1}| - stp_i | / stp_i          (i = 1..L)
    J_a = mean_i | cos(angle at SP_i) - cos(theta_i) | / 2        (i = 1..L-1)
    J   = J_d + J_a

Dividing by ``stp_i`` makes ``J_d`` a relative error, so both parts lie in
[0, 1] and weigh equally, as the paper intends. ``step_objective`` is the same
objective restricted to one unknown waypoint, which is what the greedy walk
minimizes at every step. Units: millimetres (any consistent unit works).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def cos_angle(prev: jax.Array, mid: jax.Array, nxt: jax.Array) -> jax.Array:
    """Cosine of the angle at ``mid`` between ``prev - mid`` and ``nxt - mid`` (broadcasts)."""
    a = prev - mid
    b = nxt - mid
    na = jnp.linalg.norm(a, axis=-1)
    nb = jnp.linalg.norm(b, axis=-1)
    return jnp.sum(a * b, axis=-1) / jnp.maximum(na * nb, 1e-30)


def step_objective(x: jax.Array, current: jax.Array, previous: jax.Array, stp: jax.Array, cos_target: jax.Array,
                   has_previous: jax.Array) -> jax.Array:
    """Eq. (4) for one new waypoint ``x`` after ``current`` (and ``previous``).

    Returns ``| |x - current| - stp | / stp + |cos(angle at current) - cos_target| / 2``,
    the angle term dropped when ``has_previous`` is False (the first step).
    """
    jd = jnp.abs(jnp.linalg.norm(x - current) - stp) / stp
    ja = jnp.abs(cos_angle(previous, current, x) - cos_target) / 2.0
    return jd + jnp.where(has_previous, ja, 0.0)


def path_objective(points: jax.Array, stp: jax.Array, cos_targets: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(J_d, J_a)`` of a whole path.

    Args:
      points: ``(L + 1, 3)`` waypoints.
      stp: ``(L,)`` target chord length of each step.
      cos_targets: ``(L - 1,)`` cosine of the target angle at each interior waypoint.
    """
    chord = jnp.linalg.norm(points[1:] - points[:-1], axis=-1)
    jd = jnp.mean(jnp.abs(chord - stp) / stp)
    c = cos_angle(points[:-2], points[1:-1], points[2:])
    ja = jnp.mean(jnp.abs(c - cos_targets)) / 2.0
    return jd, ja
