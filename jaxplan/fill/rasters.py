"""Bilinear lookups in many wounds' rasters at once (a batch's host stages as array programs; mm).

A wound's raster lookups (its outline's signed distance, its height map) are
``scipy.ndimage.map_coordinates(raster, c, order=1, mode="nearest")``, one call per wound and per
round of a stage. :class:`Stack` holds the rasters of all wounds of a batch end to end in one flat
array, and :func:`bilinear` looks up points of any of them in one array program, **bit for bit** the
values ``map_coordinates`` gives for each point in its own raster (the same weights, ``w0 = 1 - t``,
``w1 = 1 - w0`` with ``t = c - floor(c)``, the same products ``value * w_row * w_col`` summed in
scipy's order, indices clamped to the raster: ``tests/test_wound.py::test_stacked_lookup_is_map_coordinates``).
So a stage can run for all wounds together and give the numbers it gives wound by wound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def bilinear(flat, start, rows, cols, ci, cj):
    """``(Q,)`` values at raster coordinates ``(ci, cj)`` (``(Q,)`` each, in cells) of the rasters whose
    cells ``flat[start : start + rows * cols]`` (C order) are given per query by ``start``, ``rows``,
    ``cols`` (``(Q,)`` each): ``map_coordinates(raster, [ci, cj], order=1, mode="nearest")`` of each
    query's raster, bit for bit (in float64, cast to ``flat``'s dtype)."""
    ci = np.asarray(ci, dtype=np.float64)
    cj = np.asarray(cj, dtype=np.float64)
    fi, fj = np.floor(ci), np.floor(cj)
    wi0 = 1.0 - (ci - fi)
    wj0 = 1.0 - (cj - fj)
    wi1, wj1 = 1.0 - wi0, 1.0 - wj0
    i0, j0 = fi.astype(np.int64), fj.astype(np.int64)
    last_i, last_j = rows - 1, cols - 1
    r0, r1 = np.clip(i0, 0, last_i), np.clip(i0 + 1, 0, last_i)
    c0, c1 = np.clip(j0, 0, last_j), np.clip(j0 + 1, 0, last_j)
    v = np.asarray(flat, dtype=np.float64)
    a0, a1 = start + r0 * cols, start + r1 * cols
    t = 0.0 + v[a0 + c0] * wi0 * wj0
    t = t + v[a0 + c1] * wi0 * wj1
    t = t + v[a1 + c0] * wi1 * wj0
    t = t + v[a1 + c1] * wi1 * wj1
    return t.astype(np.asarray(flat).dtype, copy=False)


@dataclass(frozen=True, eq=False)
class Stack:
    """Rasters of many wounds end to end (:func:`bilinear`), each with its origin ``(u0, v0)`` and pitch
    ``cell`` (mm): raster ``k``'s cell ``(i, j)`` lies at ``(u0[k] + i cell[k], v0[k] + j cell[k])``."""

    flat: np.ndarray  # all rasters' cells, C order, one after the other
    start: np.ndarray  # (R,) int64 where each raster begins in ``flat``
    rows: np.ndarray  # (R,) int64
    cols: np.ndarray  # (R,) int64
    u0: np.ndarray  # (R,) float64
    v0: np.ndarray  # (R,)
    cell: np.ndarray  # (R,)

    @classmethod
    def of(cls, rasters, u0, v0, cell) -> Stack:
        rasters = [np.asarray(r) for r in rasters]
        sizes = np.array([r.size for r in rasters], np.int64)
        flat = np.concatenate([r.ravel() for r in rasters]) if rasters else np.zeros(0)
        return cls(flat, np.cumsum(sizes) - sizes, np.array([r.shape[0] for r in rasters], np.int64),
                   np.array([r.shape[1] for r in rasters], np.int64), np.asarray(u0, np.float64),
                   np.asarray(v0, np.float64), np.asarray(cell, np.float64))

    def at(self, ids, uv):
        """``(Q,)`` the value of raster ``ids[q]`` at the point ``uv[q]`` (mm, ``(Q, 2)``), as
        ``map_coordinates(raster, [(u - u0) / cell, (v - v0) / cell], order=1, mode="nearest")``."""
        ids = np.asarray(ids, dtype=np.int64)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        cell = self.cell[ids]
        return bilinear(self.flat, self.start[ids], self.rows[ids], self.cols[ids], (uv[:, 0] - self.u0[ids]) / cell,
                        (uv[:, 1] - self.v0[ids]) / cell)


def sdf_stack(regions) -> Stack:
    """The outline signed-distance rasters (:attr:`jaxplan.fill.region.Region.sdf`) of ``regions``."""
    return Stack.of([r.sdf for r in regions], [r.u0 for r in regions], [r.v0 for r in regions],
                    [r.cell for r in regions])


def height_stack(regions) -> Stack:
    """The height-map rasters (:attr:`jaxplan.fill.region.Region.height`, the coarse raster) of ``regions``."""
    return Stack.of([r.height for r in regions], [r.cu0 for r in regions], [r.cv0 for r in regions],
                    [r.coarse for r in regions])
