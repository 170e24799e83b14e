"""Fixed-size neighbourhood gathers from a sorted spatial hash (jit-able).

The host builds a :class:`Grid` once per cloud (see ``jaxplan.planner``): the
points sorted by the linear index of their cubic cell, and for every occupied
cell its key, first position and count. A query then touches only the 3x3x3
block of cells around it, so the cost per query is independent of the cloud
size (a 5-million-point scan costs one ``searchsorted`` of ~23 probes per cell
more than a small one). Each cell contributes at most ``cap`` points; the host
shuffles points before sorting, so a truncated cell is a random subsample.

Units: millimetres, relative to the grid's origin (the cloud centroid).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

#: Offsets of the 27 cells of a 3x3x3 block.
_OFFSETS = jnp.array([(i, j, k) for k in (-1, 0, 1) for j in (-1, 0, 1) for i in (-1, 0, 1)], dtype=jnp.int32)


class Grid(NamedTuple):
    """Device arrays of the spatial hash.

    Attributes:
      points: ``(N, 3)`` float32 points sorted by cell key (padding rows are far away).
      keys: ``(M,)`` int32 sorted keys of occupied cells (padding keys are int32 max).
      starts: ``(M,)`` int32 index of each cell's first point in ``points``.
      counts: ``(M,)`` int32 number of points in each cell.
      lo: ``(3,)`` float32 lower corner of the grid.
      cell: ``()`` float32 cell edge length, mm.
      dims: ``(3,)`` int32 number of cells along x, y, z.
    """

    points: jax.Array
    keys: jax.Array
    starts: jax.Array
    counts: jax.Array
    lo: jax.Array
    cell: jax.Array
    dims: jax.Array


def gather(grid: Grid, query: jax.Array, cap: int) -> tuple[jax.Array, jax.Array]:
    """Points of the 27 cells around ``query``.

    Every point within one cell edge of ``query`` is returned (up to ``cap``
    per cell).

    Args:
      grid: the spatial hash.
      query: ``(3,)`` position, mm.
      cap: static number of slots per cell.
    Returns:
      ``(points (27 * cap, 3), valid (27 * cap,) bool)``.
    """
    base = jnp.floor((query - grid.lo) / grid.cell).astype(jnp.int32)
    cells = base[None, :] + _OFFSETS  # (27, 3)
    inside = jnp.all((cells >= 0) & (cells < grid.dims[None, :]), axis=1)
    key = cells[:, 0] + grid.dims[0] * (cells[:, 1] + grid.dims[1] * cells[:, 2])
    pos = jnp.clip(jnp.searchsorted(grid.keys, key), 0, grid.keys.shape[0] - 1)
    found = inside & (grid.keys[pos] == key)
    start = grid.starts[pos]
    count = jnp.where(found, grid.counts[pos], 0)
    slot = jnp.arange(cap, dtype=jnp.int32)
    idx = start[:, None] + slot[None, :]  # (27, cap)
    valid = slot[None, :] < count[:, None]
    idx = jnp.where(valid, idx, 0).reshape(-1)
    return grid.points[idx], valid.reshape(-1)
