"""Exact geodesic polygons on analytic graphs ``z = f(x, y)`` (mm), for the walk's tests and benchmark.

A geodesic of the graph satisfies, in arc length ``s`` (``u = dx/ds``, ``v = dy/ds``),
``x'' = -f_x Q / (1 + |grad f|^2)`` and ``y'' = -f_y Q / (1 + |grad f|^2)`` with
``Q = f_xx u^2 + 2 f_xy u v + f_yy v^2`` (the Christoffel symbols of the metric
``I + grad f grad f^T``). The polygon of a planar path starts above its first waypoint
with the planar heading made tangent, runs each step's planar length along the
geodesic, and at each waypoint turns its tangent by the planar turn about the upward
normal. Integrated with :func:`scipy.integrate.solve_ivp` (DOP853, rtol 1e-11):
independent of the planner's quadrics, grids and solvers.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


class Graph:
    """``z = f(x, y)`` with first and second derivatives (callables of arrays)."""

    def __init__(self, f, fx, fy, fxx, fxy, fyy):
        self.f, self.fx, self.fy, self.fxx, self.fxy, self.fyy = f, fx, fy, fxx, fxy, fyy

    def point(self, x, y):
        return np.array([x, y, self.f(x, y)])

    def normal(self, x, y):
        n = np.array([-self.fx(x, y), -self.fy(x, y), 1.0])
        return n / np.linalg.norm(n)

    def tangent(self, x, y, u, v):
        t = np.array([u, v, self.fx(x, y) * u + self.fy(x, y) * v])
        return t / np.linalg.norm(t)

    def rhs(self, _s, st):
        x, y, u, v = st
        gx, gy = self.fx(x, y), self.fy(x, y)
        q = self.fxx(x, y) * u * u + 2.0 * self.fxy(x, y) * u * v + self.fyy(x, y) * v * v
        k = q / (1.0 + gx * gx + gy * gy)
        return [u, v, -gx * k, -gy * k]


def cosine_graph() -> Graph:
    """The paper's ``z = 0.5 cos(x + cos y)`` (:func:`jaxplan.surfaces.cosine_surface`)."""
    ph = lambda x, y: x + np.cos(y)
    return Graph(
        lambda x, y: 0.5 * np.cos(ph(x, y)),
        lambda x, y: -0.5 * np.sin(ph(x, y)),
        lambda x, y: 0.5 * np.sin(ph(x, y)) * np.sin(y),
        lambda x, y: -0.5 * np.cos(ph(x, y)),
        lambda x, y: 0.5 * np.cos(ph(x, y)) * np.sin(y),
        lambda x, y: -0.5 * np.cos(ph(x, y)) * np.sin(y) ** 2 + 0.5 * np.sin(ph(x, y)) * np.cos(y),
    )


def ellipsoid_graph(a=11.0, b=10.0, c=9.0) -> Graph:
    """The upper half of ``(x/a)^2 + (y/b)^2 + (z/c)^2 = 1`` (:func:`jaxplan.surfaces.semi_ellipsoid`)."""
    w = lambda x, y: 1.0 - x * x / a**2 - y * y / b**2
    return Graph(
        lambda x, y: c * np.sqrt(w(x, y)),
        lambda x, y: -c * x / (a**2 * np.sqrt(w(x, y))),
        lambda x, y: -c * y / (b**2 * np.sqrt(w(x, y))),
        lambda x, y: -c / (a**2 * np.sqrt(w(x, y))) - c * x * x / (a**4 * w(x, y) ** 1.5),
        lambda x, y: -c * x * y / (a**2 * b**2 * w(x, y) ** 1.5),
        lambda x, y: -c / (b**2 * np.sqrt(w(x, y))) - c * y * y / (b**4 * w(x, y) ** 1.5),
    )


def geodesic_polygon(graph: Graph, planar: np.ndarray, steps: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """Waypoints ``(P, 3)`` (mm) of the exact geodesic polygon of a resampled planar path.

    Args:
      planar: ``(P, 2)`` planar waypoints (only the first and the first direction are used).
      steps: ``(P - 1,)`` arc length of each step, mm.
      turns: ``(P,)`` signed planar turn at each waypoint, rad (positive: left, seen from above).
    """
    x, y = planar[0]
    d = planar[1] - planar[0]
    t = graph.tangent(x, y, d[0], d[1])
    u, v = t[0], t[1]
    out = [graph.point(x, y)]
    for j, s in enumerate(steps):
        if j > 0 and turns[j] != 0.0:
            t, n = graph.tangent(x, y, u, v), graph.normal(x, y)
            t = np.cos(turns[j]) * t + np.sin(turns[j]) * np.cross(n, t)
            u, v = t[0], t[1]
        sol = solve_ivp(graph.rhs, (0.0, float(s)), [x, y, u, v], method="DOP853", rtol=1e-11, atol=1e-12)
        x, y, u, v = sol.y[:, -1]
        out.append(graph.point(x, y))
    return np.array(out)
