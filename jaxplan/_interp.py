"""Piecewise-linear interpolation of scattered 2-D data (scipy's Delaunay ``LinearNDInterpolator``), fast.

Two things make the plain ``LinearNDInterpolator(points, values)(queries)`` call slow on a wound's
raster, neither of them the interpolation itself (figures: BENCHMARKS.md, *Latest results*, issue 32):

* qhull's simplex search scans every triangle for each query outside the convex hull (whose answer is
  NaN anyway). Only queries inside the hull (or within a hair of it) are passed on here.
* the barycentric transforms that the interpolator computes on first use (one tiny LAPACK solve per
  triangle) run under OpenBLAS's thread pool, where each tiny solve waits for the pool. They run on one
  BLAS thread here (threadpoolctl).

The values are those of ``LinearNDInterpolator`` bit for bit (NaN outside the hull).
"""

from __future__ import annotations

import numpy as np


def linear(points: np.ndarray, values: np.ndarray, queries: np.ndarray,
           nearest: np.ndarray | None = None) -> np.ndarray:
    """``(Q,)`` values at ``queries`` ``(Q, 2)`` linearly interpolated from ``points`` ``(N, 2)``; outside
    their convex hull NaN, or with ``nearest`` (``(Q,)``: each query's nearest point) that point's value.
    Raises scipy's error for a degenerate (collinear) set of points."""
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import ConvexHull
    from threadpoolctl import threadpool_limits

    points = np.asarray(points, dtype=np.float64)
    queries = np.asarray(queries, dtype=np.float64)
    out = np.full(len(queries), np.nan)
    eq = ConvexHull(points).equations  # (F, 3): n . x + c <= 0 inside
    inside = np.flatnonzero((queries @ eq[:, :2].T + eq[:, 2]).max(axis=1)
                            <= 1e-6 * max(1.0, float(np.abs(points).max())))
    with threadpool_limits(limits=1, user_api="blas"):
        out[inside] = LinearNDInterpolator(points, values)(queries[inside])
    if nearest is not None:
        bad = ~np.isfinite(out)
        out[bad] = np.asarray(values)[nearest[bad]]
    return out
