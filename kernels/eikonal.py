"""Geodesic distance on height-map surfaces by fast sweeping (batched, pure JAX).

A surface ``z = h(u, v)`` sampled on a raster is the grid of nodes ``X[i, j] = (u_i, v_j, h[i, j])``; the distance
``T`` from source nodes along it is the fixed point of the Hopf-Lax update (Tsitsiklis; without the
acute-triangle condition, which an iterative solver does not need)

    T(x) = min over the 8 triangles (x, a, b) of the node's ring of
           min_{l in [0, 1]}  l T(a) + (1 - l) T(b) + |x - (l a + (1 - l) b)|

(the inner minimum in closed form), found by Gauss-Seidel sweeps: raster lines updated one after the other along
``+v``, ``-v``, ``+u`` and ``-u``, rounds of the four repeated until no node moves by more than ``tol``. Every
function works on a batch of equally shaped rasters (padding inactive). Units: millimetres.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

#: "Not reached yet" (mm). Finite, so that differences stay finite in float32.
FAR = 1.0e9

# the ring of 8 neighbours, in order around the node (consecutive pairs span its 8 triangles)
_RING = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))


def segment_update(x, a, b, ta, tb):
    """``min_l l ta + (1 - l) tb + |x - (l a + (1 - l) b)|`` over ``l in [0, 1]``: the shortest arrival at
    ``x`` through the segment ``[a, b]`` (points ``(..., 3)`` mm; arrival times ``ta``, ``tb`` ``(...)`` mm)."""
    norm = lambda d: jnp.linalg.norm(d, axis=-1)  # noqa: E731
    return _update(norm(a - b), norm(x - a), norm(x - b), ta, tb)


def ring_lengths(points):
    """``(16, B, nu, nv)`` edge lengths (mm) of every node's 8 ring triangles (all the update needs besides ``T``)
    of raster nodes ``points (B, nu, nv, 3)``: ``[k]`` node to ring neighbour ``k``, ``[8 + k]`` neighbour ``k``
    to ``k + 1`` (the raster extended linearly past its edges)."""
    x = jnp.pad(points, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect", reflect_type="odd")
    nu, nv = points.shape[1:3]
    centre = x[:, 1:nu + 1, 1:nv + 1]
    ring = [x[:, 1 + di:nu + 1 + di, 1 + dj:nv + 1 + dj] for di, dj in _RING]
    spokes = [jnp.linalg.norm(q - centre, axis=-1) for q in ring]
    rims = [jnp.linalg.norm(ring[(k + 1) % len(_RING)] - ring[k], axis=-1) for k in range(len(_RING))]
    return jnp.stack(spokes + rims)


def _update(le, da, db, ta, tb):
    """:func:`segment_update` from the triangle's side lengths ``|a - b|``, ``|x - a|``, ``|x - b|``."""
    le = jnp.maximum(le, 1e-10)
    p = 0.5 * (db * db + le * le - da * da) / (le * le)  # foot of x on the line b + l (a - b)
    r = jnp.sqrt(jnp.maximum(db * db - p * p * le * le, 0.0))  # distance of x from that line
    c = jnp.clip((ta - tb) / le, -0.999, 0.999)
    lam = jnp.clip(p - c * r / (le * jnp.sqrt(1.0 - c * c)), 0.0, 1.0)
    inner = lam * ta + (1.0 - lam) * tb + jnp.sqrt(((p - lam) * le) ** 2 + r * r)
    # through a segment with an end not reached (or inactive) only the other end counts: its geometry
    # then does not matter, so padding a raster does not change its distances by a rounding
    inner = jnp.where(jnp.maximum(ta, tb) < 0.5 * FAR, inner, FAR)
    return jnp.minimum(inner, jnp.minimum(ta + da, tb + db))


def _sweep(t, gt, active, axis, reverse):
    """One Gauss-Seidel sweep of padded ``(B, nu + 2, nv + 2)`` distances along ``axis`` (1 or 2; ``gt``:
    :func:`ring_lengths` with ``axis`` first): each line from the one before it (new), itself and the one after
    (old), through the triangles with a vertex on the line before."""
    up = 1 if reverse else -1  # offset (across the lines) of the line updated before this one
    tris = [k for k in range(len(_RING)) if up in (_RING[k][axis - 1], _RING[(k + 1) % len(_RING)][axis - 1])]
    tt = jnp.moveaxis(t, axis, 0)  # (n + 2, B, m + 2)
    at = jnp.moveaxis(active, axis, 0)
    m = tt.shape[2] - 2

    def step(done, xs):
        cur, after, g, act = xs
        lines = {up: done, 0: cur, -up: after}

        def val(k):
            di, dj = _RING[k % len(_RING)]
            across, along = (di, dj) if axis == 1 else (dj, di)
            return lines[across][:, 1 + along:m + 1 + along]

        best = cur[:, 1:m + 1]
        for k in tris:
            best = jnp.minimum(best, _update(g[8 + k], g[k], g[(k + 1) % len(_RING)], val(k), val(k + 1)))
        new = cur.at[:, 1:m + 1].set(jnp.where(act[:, 1:m + 1], best, cur[:, 1:m + 1]))
        return new, new

    if reverse:
        _, mid = jax.lax.scan(step, tt[-1], (tt[1:-1], tt[:-2], gt, at[1:-1]), reverse=True)
    else:
        _, mid = jax.lax.scan(step, tt[0], (tt[1:-1], tt[2:], gt, at[1:-1]))
    out = jnp.concatenate([tt[:1], mid, tt[-1:]], axis=0)
    return jnp.moveaxis(out, 0, axis)


def _round(t, gu, gv, active):
    """Four sweeps: ``+v``, ``-v``, ``+u``, ``-u``."""
    for axis, reverse in ((2, False), (2, True), (1, False), (1, True)):
        t = _sweep(t, gv if axis == 2 else gu, active, axis, reverse)
    return t


@jax.jit
def surface_distance(points, sources, active, tol=1e-5, max_rounds=24):
    """``(T (B, nu, nv), rounds)``: the distance (mm; ``FAR`` unreached and inactive) along each raster of nodes
    ``points (B, nu, nv, 3)`` from its ``sources`` over its ``active`` nodes (bool ``(B, nu, nv)``), and the
    sweep rounds run (at most ``max_rounds``; a raster whose round moved no node by ``tol`` mm is left alone)."""
    padw = ((0, 0), (1, 1), (1, 1))
    act = jnp.pad(active & ~sources, padw)
    t0 = jnp.pad(jnp.where(sources & active, 0.0, FAR).astype(points.dtype), padw, constant_values=FAR)
    geom = ring_lengths(points)
    gu, gv = jnp.moveaxis(geom, 2, 0), jnp.moveaxis(geom, 3, 0)

    def cond(state):
        _, moving, k = state
        return jnp.any(moving) & (k < max_rounds)

    def body(state):
        t, moving, k = state
        t2 = _round(t, gu, gv, act)
        # a raster that has converged is left as it is, so its result does not depend on the batch
        t2 = jnp.where(moving[:, None, None], t2, t)
        return t2, jnp.max(t - t2, axis=(1, 2)) > tol, k + 1

    moving = jnp.ones(points.shape[0], bool)
    t, _, rounds = jax.lax.while_loop(cond, body, (t0, moving, jnp.asarray(0)))
    return t[:, 1:-1, 1:-1], rounds
