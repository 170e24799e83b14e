"""The canonical clouds the tests share (docs/development.md, *Tests*): each built once per test process.

A test that walks one of these asks for the compiled walk of its shape class (``surface_index.grid_rows``: the
point rows, the cell rows, the slots set by density x stp², docs/method.md *Compiled shapes*), so tests that take
the same cloud at the same ``stp`` share one compile; and the cloud's host-side preparation (its surface indexes,
``diff`` surfaces and neighbour index, kept on the :class:`jaxplan.PointCloud`) is done once for all of them.
Each function returns the same object on every call: a test must not change it (build a new cloud from its
points instead, as the holed clouds of tests/test_walk.py do).

The clouds, each with the point rows of its compiled walks:

- :func:`semi_ellipsoid`: the demo's and the golden record's semi-ellipsoid (20 points/mm², 12,550 points, 16,384
  rows); ``density=5.0`` the sparse one of the bad-input tests (3,137 points, also 16,384 rows);
- :func:`sphere20`: the 10 mm sphere cap to 70° at 20 points/mm² (8,268 points: 16,384 rows);
- :func:`cosine` and :func:`origami`: the paper's other two surfaces at their built-in densities (16,384 and
  65,536 rows);
- :func:`analytic80`: the cosine surface and the semi-ellipsoid at 80 points/mm² (the geodesic references);
- :func:`tilted_plane20`: a 24 mm plane tilted 30° at 20 points/mm² (11,520 points: 16,384 rows, the walk class of
  :func:`sphere20` and :func:`semi_ellipsoid` at the same ``stp``);
- :func:`diff_surface`: the semi-ellipsoid prepared for ``jaxplan.diff`` at steps up to :data:`DIFF_MAX_STP`, walked
  in :data:`DIFF_SLOTS` step slots: the diff's tests that need no other surface take it (tests/test_diff.py,
  tests/test_al.py), so a method, solver and precision is one compiled walk for all of them.
"""

from __future__ import annotations

from functools import cache

from jaxplan import surfaces


@cache
def semi_ellipsoid(density: float = 20.0):
    """``surfaces.semi_ellipsoid(density=density)`` (seed 0)."""
    return surfaces.semi_ellipsoid(density=density)


#: Largest stp (mm) of :func:`diff_surface`: its cells hold the ROI's box at every stp of the diff's tests on it.
DIFF_MAX_STP = 1.6
#: Step slots of the walks on :func:`diff_surface` (``diff.slots_for`` of the golden zigzag at 0.5 mm: 256).
DIFF_SLOTS = 256


def diff_surface():
    """:func:`semi_ellipsoid` prepared for ``jaxplan.diff`` at steps up to :data:`DIFF_MAX_STP` (the same object
    on every call: ``diff.prepare`` keeps it on the cloud)."""
    from jaxplan import diff

    return diff.prepare(semi_ellipsoid(), DIFF_MAX_STP)


@cache
def sphere20():
    """A 10 mm sphere cap to 70° at 20 points/mm², the density of the built-in surfaces (seed 2)."""
    return surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, seed=2)


@cache
def cosine():
    """``surfaces.cosine_surface()`` (100 points/mm², seed 0)."""
    return surfaces.cosine_surface()


@cache
def origami():
    """``surfaces.origami()`` (60 points/mm², seed 0)."""
    return surfaces.origami()


@cache
def analytic80(name: str):
    """The cosine surface (``"cosine"``) or the semi-ellipsoid (``"ellipsoid"``) at 80 points/mm² (seed 0)."""
    make = {"cosine": surfaces.cosine_surface, "ellipsoid": surfaces.semi_ellipsoid}[name]
    return make(density=80.0, seed=0)


def wall_stroke(wall_x: float):
    """A straight stroke (y = -5..5 mm, 1 mm apart, normals +z) on a floor z = 0 with a wall x = ``wall_x``
    (40 mm high) beside it, points 0.5 mm apart: ``(ToolPath, (N, 3) scan points)`` (mm; the robot's collision
    tests; a new object on each call)."""
    import numpy as np

    from jaxplan.toolpath import ToolPath

    y = np.arange(-5, 5.01, 1.0)
    n = len(y)
    path = ToolPath(np.c_[np.zeros(n), y, np.zeros(n)], np.tile([0.0, 0, 1], (n, 1)), np.zeros(n, int),
                    np.zeros(n, int), np.zeros(n, int))
    g = np.arange(-15, 15 + 1e-9, 0.5)
    X, Y = np.meshgrid(g, g)
    Yw, Zw = np.meshgrid(g, np.arange(0.5, 40 + 1e-9, 0.5))
    cloud = np.r_[np.c_[X.ravel(), Y.ravel(), 0 * X.ravel()], np.c_[np.full(Yw.size, wall_x), Yw.ravel(), Zw.ravel()]]
    return path, cloud


def two_strokes():
    """Two parallel 5-waypoint strokes (x = 0..4 mm, 1 mm apart, at y = 0 and y = 20 mm), in the robot base frame
    at (600, 0, 300) mm, normals +z: ``(points (10, 3), normals (10, 3), stroke (10,), ToolPath)`` (the robot's
    travel and posture-change tests; a new object on each call)."""
    import numpy as np

    from jaxplan.toolpath import ToolPath

    P = np.c_[np.r_[np.arange(5.0), np.arange(5.0)], np.r_[np.zeros(5), np.full(5, 20.0)], np.zeros(10)]
    P += [600.0, 0.0, 300.0]
    N = np.tile([0, 0, 1.0], (10, 1))
    st = np.r_[np.zeros(5, int), np.ones(5, int)]
    return P, N, st, ToolPath(P, N, np.zeros(10, int), st, st)


@cache
def tilted_plane20():
    """``surfaces.plane(size=24.0, tilt_deg=30.0, density=20.0, seed=1)``: normal (0, -sin 30°, cos 30°); 11,520
    points: 16,384 rows, the walk class of :func:`sphere20` and :func:`semi_ellipsoid` (at stp 0.85-1.0 mm the slots
    of 0.6-0.7 mm walks at 40 points/mm², the same points per ROI)."""
    return surfaces.plane(size=24.0, tilt_deg=30.0, density=20.0, seed=1)
