"""The batched fast-sweeping distance solver (kernels.eikonal) against analytic distances (mm)."""

from __future__ import annotations

import numpy as np

from jaxplan.fill.field import signed_geodesic_field
from jaxplan.kernels.eikonal import FAR, segment_update, surface_distance


def _raster(nu, nv, pitch, height):
    uu, vv = np.meshgrid(np.arange(nu) * pitch, np.arange(nv) * pitch, indexing="ij")
    return np.stack([uu, vv, height(uu, vv)], -1).astype(np.float32), uu, vv


#: The raster every test solves on (a test's raster in its corner, the rest inactive): one compiled shape for the
#: file, the fill's for a small wound (jaxplan.fill.field.raster_side).
SIDE = 64


def _padded(points, sources, active, batch=1):
    X = np.zeros((batch, SIDE, SIDE, 3), np.float32)
    S = np.zeros((batch, SIDE, SIDE), bool)
    A = np.zeros((batch, SIDE, SIDE), bool)
    nu, nv = sources.shape
    X[0, :nu, :nv], S[0, :nu, :nv], A[0, :nu, :nv] = points, sources, active
    return X, S, A


def _solve(points, sources, active=None):
    active = np.ones(sources.shape, bool) if active is None else active
    t, rounds = surface_distance(*_padded(points, sources, active))
    nu, nv = sources.shape
    return np.asarray(t)[0, :nu, :nv].astype(np.float64), int(rounds)


def test_segment_update_is_the_shortest_way_through_the_segment():
    """Against a brute-force minimum over 20001 points of the segment, far values included."""
    rng = np.random.default_rng(0)
    x, a, b = (rng.normal(size=(200, 3)) for _ in range(3))
    ta, tb = rng.uniform(0, 3, 200), rng.uniform(0, 3, 200)
    ta[:20] = FAR  # one end not reached yet: only the other end counts
    lam = np.linspace(0, 1, 20001)[:, None]
    pts = lam[..., None] * a + (1 - lam[..., None]) * b
    brute = np.min(lam * ta + (1 - lam) * tb + np.linalg.norm(x - pts, axis=-1), axis=0)
    got = np.asarray(segment_update(x, a, b, ta, tb))
    assert np.allclose(got[20:], brute[20:], atol=1e-5)
    assert np.allclose(got[:20], tb[:20] + np.linalg.norm(x[:20] - b[:20], axis=1), atol=1e-5)


def test_distance_from_a_line_on_a_tilted_plane_is_exact():
    """z = 0.4 u - 0.7 v, sources on the raster line v = 1 mm: the distance is the 3-D distance
    to that straight line, a piecewise linear field that the update reproduces exactly."""
    pitch = 0.1
    pts, uu, vv = _raster(40, 50, pitch, lambda u, v: 0.4 * u - 0.7 * v)
    src = np.zeros((40, 50), bool)
    src[:, 10] = True
    t, rounds = _solve(pts, src)
    p0 = np.array([0.0, 1.0, -0.7])
    d = np.array([1.0, 0.0, 0.4]) / np.hypot(1.0, 0.4)
    rel = pts.astype(np.float64) - p0
    truth = np.linalg.norm(rel - (rel @ d)[..., None] * d, axis=-1)
    # where the perpendicular from the line runs 1 mm clear of the raster's ends u = 0 and 3.9 mm
    # (beyond, the shortest way on the raster ends at its corner, not on the line's unseen
    # extension, and the scheme's numerical diffusion carries a little of that sideways)
    foot_u = (rel @ d) * d[0]
    on = (np.minimum(foot_u, uu) >= 1.0) & (np.maximum(foot_u, uu) <= uu.max() - 1.0)
    assert on.mean() > 0.25
    assert np.abs(t - truth)[on].max() < 2e-4  # float32 arithmetic
    assert rounds <= 3


def test_point_source_on_a_flat_raster_within_the_stencil_error():
    """Euclidean distance from one node: exact along the axes and diagonals, within the 8-neighbour
    stencil's error elsewhere (largest between an axis and a diagonal: 3.6 % measured at 2:1)."""
    pts, uu, vv = _raster(41, 41, 0.25, lambda u, v: 0.0 * u)
    src = np.zeros((41, 41), bool)
    src[20, 20] = True
    t, _ = _solve(pts, src)
    truth = np.hypot(uu - 5.0, vv - 5.0)
    axes = (uu == 5.0) | (vv == 5.0) | np.isclose(np.abs(uu - 5.0), np.abs(vv - 5.0))
    assert np.abs(t - truth)[axes].max() < 1e-5
    rel = np.abs(t - truth)[~axes] / truth[~axes]
    assert rel.max() < 0.05 and np.all(t >= truth - 1e-5)


def test_inactive_nodes_are_walked_around():
    """A wall of inactive nodes with one opening: the distance behind it is the detour's length."""
    pitch = 1.0
    pts, uu, vv = _raster(40, 16, pitch, lambda u, v: 0.0 * u)
    src = np.zeros((40, 16), bool)
    src[:, 0] = True
    active = np.ones((40, 16), bool)
    active[:21, 5] = False  # wall along u from 0 to 20 at v = 5; the opening starts at u = 21
    t, _ = _solve(pts, src, active)
    assert np.all(t[~active] == FAR)
    # from the source line straight up to the wall's end (21, 5), then straight to (0, 10)
    detour = 5.0 + np.hypot(21.0, 5.0)
    assert abs(t[0, 10] - detour) / detour < 0.04
    assert np.allclose(t[30:, 10], 10.0, atol=1e-4)  # beyond the wall's end: unobstructed


def test_a_raster_s_distances_do_not_depend_on_its_batch():
    """Padded into a batch beside a bigger raster that needs more sweep rounds, a raster's
    distances are those of solving it alone (to float32 rounding: the batch's compiled code
    may round a division differently)."""
    small, _, _ = _raster(20, 18, 0.2, lambda u, v: 0.3 * np.sin(u) * np.cos(2 * v))
    big, _, _ = _raster(32, 32, 0.2, lambda u, v: 2.0 * np.sin(2 * u) * np.cos(2 * v))
    s_small = np.zeros((20, 18), bool)
    s_small[:, 9] = True
    s_big = np.zeros((32, 32), bool)
    s_big[5, 5] = True
    alone, _ = _solve(small, s_small)
    X, S, A = _padded(small, s_small, np.ones((20, 18), bool), batch=2)
    X[1, :32, :32], S[1, :32, :32], A[1, :32, :32] = big, s_big, True
    both, rounds = surface_distance(X, S, A)
    assert int(rounds) > 2
    assert np.abs(np.asarray(both)[0, :20, :18] - alone).max() < 1e-6


def test_field_methods_agree_on_a_bowl():
    """The wound field's two solvers (sweeping, heat method) on a paraboloid bowl (12 x 10 mm,
    2 mm deep): a median difference under 0.02 mm (0.002-0.007 mm on the real scans)."""
    pitch = 0.1
    uu, vv = np.meshgrid(np.arange(121) * pitch, np.arange(101) * pitch, indexing="ij")
    height = 2.0 * (((uu - 6) / 6) ** 2 + ((vv - 5) / 5) ** 2)
    d = signed_geodesic_field(height, pitch, 50, method="sweep")
    other = signed_geodesic_field(height, pitch, 50, method="heat")
    assert np.median(np.abs(d - other)) < 0.02
    assert np.all(d[:, 50] == 0.0) and np.all(d[:, :50] < 0) and np.all(d[:, 51:] > 0)
