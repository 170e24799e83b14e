"""Piecewise-linear interpolation of scattered 2-D data (scipy's Delaunay ``LinearNDInterpolator``), fast.

Two things made the plain ``LinearNDInterpolator(points, values)(queries)`` call the slowest step of a
wound's raster on the 2-core machine, neither of them the interpolation itself:

* qhull's simplex search scans every triangle for each query outside the convex hull (whose answer is
  NaN anyway): 22-28 s for 21,000 raster cells outside a 12,000-point real-scan support. Only queries
  inside the hull (or within a hair of it) are passed on here.
* the barycentric transforms that the interpolator computes on first use (one tiny LAPACK solve per
  triangle) ran under OpenBLAS's thread pool: 0.46-11 s for 24,000 triangles on a loaded machine, 0.026 s
  on one thread. They run on one BLAS thread here (threadpoolctl).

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
