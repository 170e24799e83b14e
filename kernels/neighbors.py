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
      slots: ``(K,)`` int32 ``0 .. K-1``; its *shape* is the static number of
        points a query returns (at least the most any 3x3x3 block holds, with
        at most ``cap`` per cell), so that a query's points are packed
        into ``K`` slots instead of ``27 * cap`` mostly empty ones.
    """

    points: jax.Array
    keys: jax.Array
    starts: jax.Array
    counts: jax.Array
    lo: jax.Array
    cell: jax.Array
    dims: jax.Array
    slots: jax.Array


def gather_rows(grid: Grid, query: jax.Array, cap: int) -> tuple[jax.Array, jax.Array]:
    """Rows of ``grid.points`` in the 27 cells around ``query``, packed.

    Every point within one cell edge of ``query`` is returned (up to ``cap``
    per cell), cell by cell in a fixed order, in the first slots; the rest
    are padding.

    Args:
      grid: the spatial hash.
      query: ``(3,)`` position, mm.
      cap: static number of points a cell contributes at most.
    Returns:
      ``(rows (K,) int, valid (K,) bool)`` with ``K = grid.slots.shape[0]`` (invalid rows are 0).
    """
    base = jnp.floor((query - grid.lo) / grid.cell).astype(jnp.int32)
    cells = base[None, :] + _OFFSETS  # (27, 3)
    inside = jnp.all((cells >= 0) & (cells < grid.dims[None, :]), axis=1)
    key = cells[:, 0] + grid.dims[0] * (cells[:, 1] + grid.dims[1] * cells[:, 2])
    pos = jnp.clip(jnp.searchsorted(grid.keys, key), 0, grid.keys.shape[0] - 1)
    found = inside & (grid.keys[pos] == key)
    start = grid.starts[pos]
    count = jnp.where(found, jnp.minimum(grid.counts[pos], cap), 0)
    end = jnp.cumsum(count)  # (27,) slot after each cell's last point
    slot = grid.slots
    # the cell of each slot: how many cells end at or before it (a binary search over the 27 ends,
    # the same integers as counting them all)
    c = jnp.minimum(jnp.searchsorted(end, slot, side="right", method="scan_unrolled"), 26)
    valid = slot < end[-1]
    return jnp.where(valid, start[c] + slot - (end[c] - count[c]), 0), valid


def gather(grid: Grid, query: jax.Array, cap: int) -> tuple[jax.Array, jax.Array]:
    """Points of the 27 cells around ``query``, packed (:func:`gather_rows`'s rows of ``grid.points``).

    Returns:
      ``(points (K, 3), valid (K,) bool)`` with ``K = grid.slots.shape[0]``.
    """
    idx, valid = gather_rows(grid, query, cap)
    return grid.points[idx], valid


def block_capacity(ijk, counts, cap: int, dims) -> int:
    """Most points (at most ``cap`` per cell) any 3x3x3 block of cells holds (host-side, numpy).

    Args:
      ijk: ``(M, 3)`` integer coordinates of the occupied cells.
      counts: ``(M,)`` their point counts.
      cap: per-cell limit.
      dims: ``(3,)`` grid size in cells.
    """
    import numpy as np

    ijk = np.asarray(ijk, dtype=np.int64)
    cnt = np.minimum(np.asarray(counts, dtype=np.int64), cap)
    dims = np.asarray(dims, dtype=np.int64)
    pad = dims + 2  # centres may lie one cell outside the occupied range
    lin = lambda a: (a[:, 0] + 1) + pad[0] * ((a[:, 1] + 1) + pad[1] * (a[:, 2] + 1))
    offs = np.array([(i, j, k) for k in (-1, 0, 1) for j in (-1, 0, 1) for i in (-1, 0, 1)])
    step = max(1, 2_000_000 // 27)
    keys_all, sums_all = [], []
    for s in range(0, len(ijk), step):
        blk = (ijk[s:s + step, None, :] + offs[None]).reshape(-1, 3)
        w = np.repeat(cnt[s:s + step], 27)
        k, inv = np.unique(lin(blk), return_inverse=True)
        keys_all.append(k)
        sums_all.append(np.bincount(inv.ravel(), weights=w))
    k = np.concatenate(keys_all)
    v = np.concatenate(sums_all)
    if len(keys_all) > 1:
        k, inv = np.unique(k, return_inverse=True)
        v = np.bincount(inv.ravel(), weights=v)
    return int(v.max()) if len(v) else 0
