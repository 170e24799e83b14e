"""Where a line meets a locally fitted quadric: vertical projection and snapping.

Given the ``K`` nearest cloud points of a query, fit a quadric in the frame of
their principal plane (centred, scaled by their radius) and intersect a line
through the query with it:

* *vertical projection* (the direct-projection baseline, and the mapped start
  point ``SP_0``): the line is the z axis through ``(x, y)``;
* *snapping*: the line is the fitted normal through the query point.

Pure and ``vmap``-able over queries. Units: millimetres (relative to whatever
origin the caller chose).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import quadric as qd

NEWTON = 8


def line_hit(neighbors: jax.Array, query: jax.Array, direction: jax.Array, use_normal: jax.Array, up: jax.Array):
    """Intersect the line ``query + t * direction`` with the quadric of ``neighbors``.

    Args:
      neighbors: ``(K, 3)`` nearest cloud points of the query.
      query: ``(3,)`` a point on the line.
      direction: ``(3,)`` line direction (ignored when ``use_normal``).
      use_normal: if True, the line runs along the fitted normal (snapping).
      up: ``(3,)`` the side the returned normal faces.
    Returns:
      ``(point (3,), normal (3,), inplane (2,))`` — the hit, its unit normal and
      the hit's in-plane offset from the neighbours' centroid in units of
      their radius (large values mean extrapolation).
    """
    c = jnp.mean(neighbors, axis=0)
    cov = (neighbors - c).T @ (neighbors - c)
    _, vec = jnp.linalg.eigh(cov)
    nrm = vec[:, 0]
    nrm = jnp.where(jnp.dot(nrm, up) < 0, -nrm, nrm)
    ref = jnp.where(jnp.abs(nrm[0]) < 0.9, jnp.array([1.0, 0.0, 0.0], nrm.dtype), jnp.array([0.0, 1.0, 0.0], nrm.dtype))
    rot = qd.frame(nrm, ref)
    rel = (neighbors - c) @ rot.T
    scale = jnp.sqrt(jnp.mean(jnp.sum(rel[:, :2] ** 2, axis=1))) + 1e-12
    loc = rel / scale
    quad = qd.fit(loc, jnp.ones(neighbors.shape[0], neighbors.dtype))
    q0 = ((query - c) @ rot.T) / scale
    dirv = jnp.where(use_normal, jnp.array([0.0, 0.0, 1.0], nrm.dtype), direction @ rot.T)

    def newton(_, t):
        p = q0 + t * dirv
        h = p[2] - qd.height(quad, p[0], p[1])
        fx, fy = qd.gradient(quad, p[0], p[1])
        dh = dirv[2] - fx * dirv[0] - fy * dirv[1]
        return t - h / jnp.where(jnp.abs(dh) > 1e-6, dh, 1e-6)

    t = jax.lax.fori_loop(0, NEWTON, newton, jnp.zeros((), loc.dtype))
    p = q0 + t * dirv
    n_loc = qd.normal(quad, p[0], p[1])
    point = c + scale * (p @ rot)
    normal = n_loc @ rot
    normal = jnp.where(jnp.dot(normal, up) < 0, -normal, normal)
    return point, normal, p[:2]


line_hits = jax.jit(jax.vmap(line_hit, in_axes=(0, 0, 0, None, None)))
