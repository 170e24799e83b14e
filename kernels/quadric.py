"""Least-squares quadric patches in a local frame (the paper's Eq. 1), pure JAX (``jit``/``vmap``/``grad``).

A patch is the height ``h = f(x, y)`` of a region seen in a local orthonormal frame (``e3`` along the normal),
fitted on centred and scaled in-plane coordinates (``u = (x - mu_x) / sd_x``, likewise ``v``) so that the
normal equations stay well conditioned in float32. Units: the caller's (the planner: mm / stp).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .vec3 import cross3, dot3, norm3

#: Ridge added to the normal equations, relative to the total weight.
RIDGE = 1e-5


class Quadric(NamedTuple):
    """``h(x, y) = c0 u^2 + c1 v^2 + c2 u v + c3 u + c4 v + c5`` with ``u, v`` standardized."""

    coef: jax.Array  # (6,)
    mu: jax.Array  # (2,)
    sd: jax.Array  # (2,)


def frame(normal: jax.Array, direction: jax.Array) -> jax.Array:
    """``(3, 3)`` rows ``(e1, e2 = e3 x e1, e3)`` of a right-handed frame: ``e3 = normal (3,)``, ``e1`` the
    ``direction (3,)`` made tangent and unit."""
    n = normal * (1.0 / norm3(normal))
    d = direction - dot3(direction, n) * n
    e1 = d * (1.0 / jnp.maximum(norm3(d), 1e-20))
    e2 = cross3(n, e1)
    return jnp.stack([e1, e2, n])


def _design(u: jax.Array, v: jax.Array) -> jax.Array:
    return jnp.stack([u * u, v * v, u * v, u, v, jnp.ones_like(u)], axis=-1)


def fit(local: jax.Array, weight: jax.Array, inline: bool = False) -> Quadric:
    """The weighted least-squares (ridge :data:`RIDGE`) :class:`Quadric` ``z = f(x, y)`` of ``local (K, 3)`` with
    weights ``weight (K,)`` (0: padding). ``inline`` (static): the normal equations summed entry by entry and
    solved by :func:`solve_spd` (other roundings; no op that keeps XLA:CPU from compiling an enclosing
    ``while_loop`` into one kernel) instead of a broadcast-and-sum and ``jnp.linalg.solve``."""
    coef, mu, sd = _weighted_fit(local, weight, _design, 6, inline)
    return Quadric(coef, mu, sd)


def _weighted_fit(local: jax.Array, weight: jax.Array, design, n: int, inline: bool = False):
    """Ridge-regularized weighted least squares of ``z`` on ``design`` (``n`` columns) of the
    standardized in-plane coordinates: ``(coef, mu, sd)`` (``inline``: see :func:`fit`)."""
    w = weight.astype(local.dtype)
    wsum = jnp.maximum(jnp.sum(w), 1e-12)
    iw = 1.0 / wsum  # reciprocals multiplied in: no division by a broadcast scalar (kernels.walk.to_local)
    mu = jnp.sum(w[:, None] * local[:, :2], axis=0) * iw
    var = jnp.sum(w[:, None] * (local[:, :2] - mu) ** 2, axis=0) * iw
    sd = jnp.sqrt(jnp.maximum(var, 1e-8))
    uv = (local[:, :2] - mu) * (1.0 / sd)
    a = design(uv[:, 0], uv[:, 1])
    aw = a * w[:, None]
    atb = jnp.sum(aw * local[:, 2:3], axis=0)
    if not inline:
        # broadcast-and-sum rather than matmuls: XLA CPU runs these skinny products slowly
        ata = jnp.sum(aw[:, :, None] * a[:, None, :], axis=0) + RIDGE * wsum * jnp.eye(n, dtype=local.dtype)
        return jnp.linalg.solve(ata, atb), mu, sd
    # the n (n + 1) / 2 distinct entries, each its own sum over the points (one (K, n, n) broadcast-and-sum
    # becomes a YNNPACK fusion, which, like the LAPACK solve's custom calls, keeps XLA:CPU from compiling the
    # enclosing while_loop into one kernel)
    ridge = RIDGE * wsum
    ent = {(i, j): jnp.sum(aw[:, i] * a[:, j]) + (ridge if i == j else 0.0) for i in range(n) for j in range(i + 1)}
    ata = jnp.stack([jnp.stack([ent[max(i, j), min(i, j)] for j in range(n)]) for i in range(n)])
    return solve_spd(ata, atb), mu, sd


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a^-1 b`` for a small symmetric positive definite ``(n, n)`` ``a``: Cholesky written out entry by entry (no
    LAPACK custom call); a non-positive pivot gives NaN (a failed fit)."""
    n = a.shape[-1]
    low = [[None] * n for _ in range(n)]
    inv = [None] * n
    for j in range(n):
        d = a[..., j, j]
        for k in range(j):
            d = d - low[j][k] * low[j][k]
        inv[j] = jax.lax.rsqrt(d)
        for i in range(j + 1, n):
            s = a[..., i, j]
            for k in range(j):
                s = s - low[i][k] * low[j][k]
            low[i][j] = s * inv[j]
    y = [None] * n
    for i in range(n):  # L y = b
        s = b[..., i]
        for k in range(i):
            s = s - low[i][k] * y[k]
        y[i] = s * inv[i]
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = y
        s = y[i]
        for k in range(i + 1, n):
            s = s - low[k][i] * x[k]
        x[i] = s * inv[i]
    return jnp.stack(x, axis=-1)


def height(q: Quadric, x: jax.Array, y: jax.Array) -> jax.Array:
    """Height ``f(x, y)`` of the patch at local in-plane coordinates."""
    u = (x - q.mu[0]) * (1.0 / q.sd[0])
    v = (y - q.mu[1]) * (1.0 / q.sd[1])
    c = q.coef
    return ((c[0] * u * u + c[1] * v * v) + (c[2] * u * v + c[3] * u)) + (c[4] * v + c[5])


def gradient(q: Quadric, x: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Partial derivatives ``(df/dx, df/dy)`` at local in-plane coordinates."""
    c = q.coef
    isu, isv = 1.0 / q.sd[0], 1.0 / q.sd[1]
    u = (x - q.mu[0]) * isu
    v = (y - q.mu[1]) * isv
    fu = 2.0 * c[0] * u + c[2] * v + c[3]
    fv = 2.0 * c[1] * v + c[2] * u + c[4]
    return fu * isu, fv * isv


def normal(q: Quadric, x: jax.Array, y: jax.Array) -> jax.Array:
    """Unit normal ``(-f_x, -f_y, 1) / |.|`` of the patch in the local frame (points to +z side)."""
    fx, fy = gradient(q, x, y)
    n = jnp.stack([-fx, -fy, jnp.ones_like(fx)], axis=-1)
    return n * (1.0 / norm3(n))[..., None]


def _cubic_design(u: jax.Array, v: jax.Array) -> jax.Array:
    return jnp.stack([u * u, v * v, u * v, u, v, jnp.ones_like(u), u ** 3, u * u * v, u * v * v, v ** 3], axis=-1)


def cubic_slope_at_origin(local: jax.Array, weight: jax.Array, inline: bool = False) -> tuple[jax.Array, jax.Array]:
    """``(df/dx, df/dy)`` at the local origin of the weighted least-squares *cubic* ``z = f(x, y)`` of ``local
    (K, 3)`` (as :func:`fit`; ten coefficients): its tilt is of order ``D4 L^3`` where a quadric's is ``D3 L^2``
    (docs/method.md, *How the planner works*)."""
    c, mu, sd = _weighted_fit(local, weight, _cubic_design, 10, inline)
    u, v = -mu[0] / sd[0], -mu[1] / sd[1]  # the origin, standardized
    fu = 2 * c[0] * u + c[2] * v + c[3] + 3 * c[6] * u * u + 2 * c[7] * u * v + c[8] * v * v
    fv = 2 * c[1] * v + c[2] * u + c[4] + c[7] * u * u + 2 * c[8] * u * v + 3 * c[9] * v * v
    return fu / sd[0], fv / sd[1]
