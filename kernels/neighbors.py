"""Fixed-size neighbourhood gathers from a sorted spatial hash (jit-able).

The host builds a :class:`Grid` once per cloud (``jaxplan.surface_index``): the points sorted by the key of their
cubic cell, and each occupied cell's key, first row and count; a query touches only the 3x3x3 block of cells
around it (at most ``cap`` points a cell, shuffled: a truncated cell is a random subsample), or reads that block's
rows laid out once per cloud (:func:`block_layout`). Units: millimetres relative to the grid's origin.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

#: Offsets of the 27 cells of a 3x3x3 block.
# (built by numpy and put on the device: no eager conversion kernel at import)
_OFFSETS = jax.device_put(np.array([(i, j, k) for k in (-1, 0, 1) for j in (-1, 0, 1) for i in (-1, 0, 1)], np.int32))


class Grid(NamedTuple):
    """Device arrays of the spatial hash (int32 but ``points``, ``lo``, ``cell``: float32, mm). The *shapes* of
    ``slots`` and ``roi_slots`` are static sizes: the points a query returns (``K``, at least any block's) and the
    ROI candidates the walk keeps of them (``R < K``; ``None``: all ``K``)."""

    points: jax.Array  # (N, 3) sorted by cell key (padding rows far away)
    keys: jax.Array  # (M,) sorted keys of the occupied cells (padding: int32 max)
    starts: jax.Array  # (M,) each cell's first row in ``points``
    counts: jax.Array  # (M,) each cell's points
    lo: jax.Array  # (3,) the grid's lower corner
    cell: jax.Array  # () cell edge
    dims: jax.Array  # (3,) cells along x, y, z
    slots: jax.Array  # (K,) 0 .. K - 1
    roi_slots: jax.Array | None = None  # (R,) 0 .. R - 1
    #: ``(B, K)`` the gather laid out (:func:`block_layout`, built with the grid's ``cap``): row ``b`` is
    #: :func:`gather_rows`' answer in cell ``keys[b]``, or, with ``block_keys``, in the cell of padded key
    #: ``block_keys[b]`` (:func:`padded_keys`; every cell of the occupied cells' :func:`dilation`: no
    #: ``lax.cond``); ``None``: every query searches its 27 cells.
    block_rows: jax.Array | None = None
    block_counts: jax.Array | None = None  # (B,) the points of each laid-out row
    block_keys: jax.Array | None = None  # (B,) sorted (padding: int32 max)


def gather_rows(grid: Grid, query: jax.Array, cap: int, by_count: bool = False) -> tuple[jax.Array, jax.Array]:
    """``(rows (K,), valid (K,))``: the rows of ``grid.points`` in the 27 cells around ``query (3,)`` (mm), at most
    ``cap`` (static) per cell, cell by cell in the first slots (invalid rows 0). ``by_count`` (static): each
    slot's cell found by counting, not a binary search (the same integers; faster in one loop kernel)."""
    base = jnp.floor((query - grid.lo) / grid.cell).astype(jnp.int32)
    if grid.block_keys is not None:  # static: the gather laid out for the dilation of the occupied cells
        return _dilated_rows(grid, base)
    if grid.block_rows is not None:  # static: the gather laid out per occupied cell (block_layout)
        return _laid_out_rows(grid, base, cap, by_count)
    return _searched_rows(grid, base, cap, by_count)


def _searched_rows(grid: Grid, base, cap: int, by_count: bool):
    """:func:`gather_rows` of a query in cell ``base``: its 27 cells searched, each slot's cell found."""
    cells = base[None, :] + _OFFSETS  # (27, 3)
    inside = jnp.all((cells >= 0) & (cells < grid.dims[None, :]), axis=1)
    key = cells[:, 0] + grid.dims[0] * (cells[:, 1] + grid.dims[1] * cells[:, 2])
    pos = jnp.clip(jnp.searchsorted(grid.keys, key, method="scan_unrolled"), 0, grid.keys.shape[0] - 1)
    found = inside & (grid.keys[pos] == key)
    start = grid.starts[pos]
    count = jnp.where(found, jnp.minimum(grid.counts[pos], cap), 0)
    end = jnp.cumsum(count)  # (27,) slot after each cell's last point
    slot = grid.slots
    # the cell of each slot: how many cells end at or before it (a binary search over the 27 ends, or, ``by_count``,
    # all 27 compared: the same integers)
    method = "compare_all" if by_count else "scan_unrolled"
    c = jnp.minimum(jnp.searchsorted(end, slot, side="right", method=method), 26)
    valid = slot < end[-1]
    return jnp.where(valid, start[c] + slot - (end[c] - count[c]), 0), valid


def _block_row(grid: Grid, b, found):
    """Row ``b`` of the laid-out gather as ``(rows (K,), valid (K,))`` (no slot valid where not ``found``)."""
    slot = grid.slots
    k = slot.shape[0]
    rows = grid.block_rows[b]
    rows = rows[:k] if rows.shape[0] >= k else jnp.concatenate([rows, jnp.zeros(k - rows.shape[0], rows.dtype)])
    valid = found & (slot < grid.block_counts[b])
    return jnp.where(valid, rows, 0), valid


def _dilated_rows(grid: Grid, base):
    """:func:`gather_rows` of a query in cell ``base`` from the laid-out rows of the occupied cells' dilation
    (``Grid.block_keys``): one binary search of its padded key, one row; no row found: no slot valid (the same
    integers as the 27 cells' search)."""
    p = base + 1  # padded coordinates: the dilation reaches one cell outside the grid
    pdims = grid.dims + 2
    key = p[0] + pdims[0] * (p[1] + pdims[1] * p[2])
    inside = jnp.all((p >= 0) & (p < pdims))
    nb = grid.block_keys.shape[0]
    pos = jnp.clip(jnp.searchsorted(grid.block_keys, key, method="scan_unrolled"), 0, nb - 1)
    return _block_row(grid, pos, inside & (grid.block_keys[pos] == key))


def _laid_out_rows(grid: Grid, base, cap: int, by_count: bool):
    """:func:`gather_rows` of a query in cell ``base`` from the grid's laid-out blocks where that cell is occupied
    (one binary search of it, one row of ``K`` rows: the same integers as the 27 cells' search), else (a query
    in an empty cell next to the surface, rare) the search (a ``lax.cond``)."""
    key = base[0] + grid.dims[0] * (base[1] + grid.dims[1] * base[2])
    inside = jnp.all((base >= 0) & (base < grid.dims))
    pos = jnp.clip(jnp.searchsorted(grid.keys, key, method="scan_unrolled"), 0, grid.keys.shape[0] - 1)
    b = jnp.minimum(pos, grid.block_rows.shape[0] - 1)
    return jax.lax.cond(inside & (grid.keys[pos] == key) & (pos < grid.block_rows.shape[0]),
                        lambda _: _block_row(grid, b, True), lambda _: _searched_rows(grid, base, cap, by_count), None)


def searched(grid: Grid) -> Grid:
    """``grid`` without its laid-out gather (:attr:`Grid.block_rows`): every query searches its 27 cells, the same
    rows."""
    return grid._replace(block_rows=None, block_counts=None, block_keys=None)


def batchable(grid: Grid) -> Grid:
    """``grid`` for a batched (``vmap``) step: as it is where its laid-out gather needs no ``lax.cond`` (rows of
    the occupied cells' dilation, :attr:`Grid.block_keys`) or it has none, else searched (:func:`searched`: under
    ``vmap`` the ``cond`` of the occupied cells' layout would run both of its branches). The same rows."""
    return grid if grid.block_keys is not None or grid.block_rows is None else searched(grid)


def gather(grid: Grid, query: jax.Array, cap: int, by_count: bool = False) -> tuple[jax.Array, jax.Array]:
    """``(points (K, 3), valid (K,))``: the points of :func:`gather_rows`' rows."""
    idx, valid = gather_rows(grid, query, cap, by_count)
    return grid.points[idx], valid


#: Centres of :func:`block_layout` laid out per numpy pass (bounds its temporaries to ~``LAYOUT_CHUNK * K`` entries).
LAYOUT_CHUNK = 8192


def padded_keys(ijk, dims) -> np.ndarray:
    """Keys of cells ``ijk`` (``(M, 3)``, each coordinate from -1 to ``dims``) in the grid padded by one cell on
    every side: ``(i + 1) + (dims[0] + 2) ((j + 1) + (dims[1] + 2) (k + 1))`` (int64; the keys of
    :attr:`Grid.block_keys`)."""
    p = np.asarray(ijk, np.int64) + 1
    pd = np.asarray(dims, np.int64) + 2
    return p[:, 0] + pd[0] * (p[:, 1] + pd[1] * p[:, 2])


def dilation(keys, dims) -> np.ndarray:
    """The cells of the 3x3x3 dilation of the occupied cells ``keys`` (``i + dims[0] (j + dims[1] k)``): every
    cell that has an occupied cell among its 27, as ``(M', 3)`` int64 coordinates (from -1 to ``dims``) sorted
    by their :func:`padded_keys` (host-side, numpy: three 1-D dilations, along x, y, z, of sorted padded keys)."""
    keys = np.asarray(keys, np.int64)
    dims = np.asarray(dims, np.int64)
    pd = dims + 2
    ijk = np.stack([keys % dims[0], (keys // dims[0]) % dims[1], keys // (dims[0] * dims[1])], axis=1)
    pk = padded_keys(ijk, dims)
    for stride in (1, int(pd[0]), int(pd[0] * pd[1])):  # (a padded cell's neighbours never wrap around a row)
        pk = np.concatenate([pk - stride, pk, pk + stride])
        pk.sort()  # (sorted and deduplicated by a mask: faster than np.unique, which hashes)
        pk = pk[np.r_[True, pk[1:] != pk[:-1]]]
    return np.stack([pk % pd[0], (pk // pd[0]) % pd[1], pk // (pd[0] * pd[1])], axis=1) - 1


def block_layout(keys, starts, counts, dims, cap: int, slots: int, rows: int | None = None, centres=None):
    """``(block_rows (B, slots), block_counts (B,))`` int32 (host side, numpy): for every occupied cell (sorted
    ``keys``, their ``starts`` and ``counts``), or every cell of ``centres (M', 3)``, the rows :func:`gather_rows`
    returns for a query in it, in the same slots (past a block's points: any rows); ``rows``: ``B`` at least."""
    keys = np.asarray(keys, np.int64)
    dims = np.asarray(dims, np.int64)
    counts = np.asarray(counts, np.int64)
    starts = np.asarray(starts, np.int64)
    off = np.asarray(_OFFSETS, np.int64)
    if centres is None:
        ijk = np.stack([keys % dims[0], (keys // dims[0]) % dims[1], keys // (dims[0] * dims[1])], axis=1)
    else:
        ijk = np.asarray(centres, np.int64).reshape(-1, 3)
    nd = len(ijk)
    b = max(nd, rows or 0)
    out = np.empty((b, slots), np.int32)
    out[nd:] = 0
    total = np.zeros(b, np.int64)
    for a in range(0, nd, LAYOUT_CHUNK):
        nb = ijk[a:a + LAYOUT_CHUNK, None, :] + off[None]  # (c, 27, 3)
        inside = np.all((nb >= 0) & (nb < dims), axis=2)
        nk = nb[..., 0] + dims[0] * (nb[..., 1] + dims[1] * nb[..., 2])
        pos = np.minimum(np.searchsorted(keys, nk), len(keys) - 1)
        cnt = np.where(inside & (keys[pos] == nk), np.minimum(counts[pos], cap), 0)
        end = np.cumsum(cnt, axis=1)
        total[a:a + len(nb)] = end[:, -1]
        # each cell's row of ``slots``: its block's runs of rows (cut at ``slots``), then a run of padding; the
        # chunk's rows as one piecewise arange: ones, each run's first value as a jump, one cumulative sum
        run = np.minimum(end, slots) - np.minimum(end - cnt, slots)
        length = np.concatenate([run, slots - np.minimum(end[:, -1:], slots)], axis=1).ravel()
        value = np.concatenate([starts[pos], np.zeros((len(nb), 1), np.int64)], axis=1).ravel()
        keep = length > 0
        length, value = length[keep], value[keep]
        first = np.cumsum(length) - length
        flat = out[a:a + len(nb)].reshape(-1)  # (a view)
        flat[:] = 1
        flat[first[0]] = value[0]
        flat[first[1:]] = value[1:] - (value[:-1] + length[:-1] - 1)
        np.cumsum(flat, out=flat)
    return out, total.astype(np.int32)


def block_capacity(ijk, counts, cap: int, dims) -> int:
    """Most points (at most ``cap`` per cell) any 3x3x3 block holds, of the occupied cells ``ijk (M, 3)`` with
    ``counts (M,)`` in a grid of ``dims`` (host side, numpy): three separable 1-D sums over sorted keys."""
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    if len(ijk) == 0:
        return 0
    vals = np.minimum(np.asarray(counts, dtype=np.int64), cap)
    pad = np.asarray(dims, dtype=np.int64) + 2  # centres may lie one cell outside the occupied range
    keys = (ijk[:, 0] + 1) + pad[0] * ((ijk[:, 1] + 1) + pad[1] * (ijk[:, 2] + 1))
    o = np.argsort(keys)
    keys, vals = keys[o], vals[o]
    for stride in (1, int(pad[0]), int(pad[0] * pad[1])):
        cand = np.concatenate([keys - stride, keys, keys + stride])
        cand.sort()
        cand = cand[np.r_[True, cand[1:] != cand[:-1]]]
        total = np.zeros(len(cand), np.int64)
        for d in (-stride, 0, stride):
            pos = np.minimum(np.searchsorted(keys, cand + d), len(keys) - 1)
            total += np.where(keys[pos] == cand + d, vals[pos], 0)
        keys, vals = cand, total
    return int(vals.max())
