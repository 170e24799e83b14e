"""Built-in substrates: analytic geometry, normals, area-uniform density (mm)."""

import argparse
import math

import numpy as np
import pytest

from jaxplan.errors import JaxplanError
from jaxplan.surfaces import (
    SURFACES,
    cosine_surface,
    cosine_surface_area,
    cylinder,
    make_surface,
    origami,
    origami_area,
    plane,
    register_surface,
    sample_mesh,
    semi_ellipsoid,
    semi_ellipsoid_area,
    sphere_cap,
    surface_area,
)


def _ellipsoid_area_quad(a, b, c, theta_max=math.pi / 2, n=400):
    """Area of the ellipsoid part with polar angle <= theta_max, by Gauss-Legendre on (theta, phi)."""
    t, wt = np.polynomial.legendre.leggauss(n)
    t, wt = 0.5 * theta_max * (t + 1), 0.5 * theta_max * wt
    p, wp = np.polynomial.legendre.leggauss(n)
    p, wp = math.pi * (p + 1), math.pi * wp
    T, P = np.meshgrid(t, p, indexing="ij")
    rt = np.stack([a * np.cos(T) * np.cos(P), b * np.cos(T) * np.sin(P), -c * np.sin(T)], -1)
    rp = np.stack([-a * np.sin(T) * np.sin(P), b * np.sin(T) * np.cos(P), np.zeros_like(T)], -1)
    return float(wt @ np.linalg.norm(np.cross(rt, rp), axis=-1) @ wp)


# ------------------------------------------------------------------ densities
@pytest.mark.parametrize(
    "name,kwargs",
    [
        ("semi-ellipsoid", dict(density=15.0)),
        ("cosine", dict(density=80.0)),
        ("origami", dict(density=30.0)),
        ("plane", dict(density=20.0, tilt_deg=40.0)),
        ("sphere", dict(density=25.0)),
        ("cylinder", dict(density=25.0)),
    ],
)
def test_density_matches_request(name, kwargs):
    cloud = make_surface(name, **kwargs)
    area = surface_area(name, **kwargs)
    assert cloud.n == round(kwargs["density"] * area)
    assert cloud.density() == pytest.approx(kwargs["density"], rel=0.10)
    assert cloud.normals is not None and np.all(cloud.normals[:, 2] >= -1e-12)  # oriented up


def test_deterministic_seed():
    a, b = semi_ellipsoid(density=2.0, seed=3), semi_ellipsoid(density=2.0, seed=3)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.normals, b.normals)
    c = semi_ellipsoid(density=2.0, seed=4)
    assert not np.array_equal(a.points, c.points)


# ------------------------------------------------------------------ semi-ellipsoid
def test_semi_ellipsoid_on_surface_with_gradient_normals():
    a, b, c = 11.0, 10.0, 9.0
    cloud = semi_ellipsoid(density=5.0)
    p = cloud.points
    np.testing.assert_allclose(((p / [a, b, c]) ** 2).sum(1), 1.0, atol=1e-12)
    assert p[:, 2].min() >= 0.0
    grad = p / np.array([a, b, c]) ** 2
    np.testing.assert_allclose(cloud.normals, grad / np.linalg.norm(grad, axis=1, keepdims=True), atol=1e-12)


def test_semi_ellipsoid_area_exact():
    assert semi_ellipsoid_area(11, 10, 9) == pytest.approx(_ellipsoid_area_quad(11, 10, 9), rel=1e-9)
    assert semi_ellipsoid_area(3, 3, 3) == pytest.approx(2 * math.pi * 9, rel=1e-12)


def test_semi_ellipsoid_is_area_uniform():
    # the share of points above polar angle 40 deg equals that cap's share of the area
    a, b, c = 11.0, 10.0, 9.0
    cloud = semi_ellipsoid(a, b, c, density=40.0, seed=1)
    p = cloud.points
    theta = np.arccos(np.clip(p[:, 2] / c, -1, 1))
    frac = np.mean(theta <= math.radians(40))
    expected = _ellipsoid_area_quad(a, b, c, math.radians(40)) / semi_ellipsoid_area(a, b, c)
    sigma = math.sqrt(expected * (1 - expected) / cloud.n)
    assert abs(frac - expected) < 4 * sigma


# ------------------------------------------------------------------ cosine
def test_cosine_surface_equation_normals_area():
    cloud = cosine_surface(extent=3.0, density=50.0)
    x, y, z = cloud.points.T
    np.testing.assert_allclose(z, 0.5 * np.cos(x + np.cos(y)), atol=1e-14)
    assert np.abs(cloud.points[:, :2]).max() <= 3.0
    # normals are perpendicular to both tangents (1, 0, z_x) and (0, 1, z_y)
    s = np.sin(x + np.cos(y))
    tx = np.stack([np.ones_like(x), np.zeros_like(x), -0.5 * s], 1)
    ty = np.stack([np.zeros_like(x), np.ones_like(x), 0.5 * s * np.sin(y)], 1)
    np.testing.assert_allclose(np.einsum("ij,ij->i", cloud.normals, tx), 0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", cloud.normals, ty), 0, atol=1e-12)
    # area against an independent fine midpoint rule
    g = (np.arange(2000) + 0.5) / 2000 * 6.0 - 3.0
    X, Y = np.meshgrid(g, g)
    S = np.sin(X + np.cos(Y))
    mid = np.sqrt(1 + 0.25 * S**2 * (1 + np.sin(Y) ** 2)).sum() * (6.0 / 2000) ** 2
    assert cosine_surface_area(3.0) == pytest.approx(mid, rel=1e-6)


# ------------------------------------------------------------------ origami
def test_origami_facets_creases_and_base():
    R, h, m = 10.0, 4.0, 4.0
    cloud = origami(R, h, m, density=20.0)
    p, n = cloud.points, cloud.normals
    assert np.abs(p[:, :2]).max() <= R + m
    assert p[:, 2].min() == 0.0 and p[:, 2].max() <= h
    normals = np.unique(np.round(n, 12), axis=0)
    # 12 triangular facets in 6 planes (two interlaced triangular pyramids) + the flat base
    assert len(normals) == 7
    r = R / math.sqrt(3)
    apex = np.array([0, 0, h])
    tips = [np.array([R * math.cos(k * math.pi / 3), R * math.sin(k * math.pi / 3), 0]) for k in range(6)]
    inner = [np.array([r * math.cos((k + 0.5) * math.pi / 3), r * math.sin((k + 0.5) * math.pi / 3), 0])
             for k in range(6)]
    star = p[:, 2] > 0
    ang = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * math.pi)
    ring = [v for k in range(6) for v in (tips[k], inner[k])]  # 0, 30, 60, ... degrees
    facet_normals, on = [], 0
    for k in range(12):
        a, b = ring[k], ring[(k + 1) % 12]
        nk = np.cross(a - apex, b - apex)
        nk /= np.linalg.norm(nk)
        facet_normals.append(nk)
        sector = star & (ang >= k * math.pi / 6) & (ang < (k + 1) * math.pi / 6)
        assert sector.sum() > 0
        # each star point lies on its facet plane (apex, star vertex k, star vertex k+1), with its normal
        np.testing.assert_allclose((p[sector] - apex) @ nk, 0, atol=1e-12)
        np.testing.assert_allclose(n[sector], np.tile(nk, (sector.sum(), 1)), atol=1e-12)
        on += sector.sum()
    assert on == star.sum()
    # sharp creases: adjacent facets fold; ridges (convex) at the tips, valleys at the inner vertices
    for k in range(12):
        n1, n2 = facet_normals[k - 1], facet_normals[k]
        assert n1 @ n2 < 1 - 1e-3
        crease = ring[k] - apex
        convex = np.cross(n1, n2) @ crease  # sign of the fold about the crease direction
        assert (convex < 0) if k % 2 == 0 else (convex > 0)
    np.testing.assert_array_equal(n[~star], np.tile([0, 0, 1.0], ((~star).sum(), 1)))
    # area-uniform: the star's share of points is its share of the true area
    slope_factor = 1 / nk[2]
    star_area = 3 * R * r * slope_factor
    expected = star_area / origami_area(R, h, m)
    sigma = math.sqrt(expected * (1 - expected) / cloud.n)
    assert abs(star.mean() - expected) < 4 * sigma


# ------------------------------------------------------------------ test substrates
def test_plane_tilted():
    t = math.radians(30)
    cloud = plane(size=10.0, tilt_deg=30.0, density=10.0)
    nrm = np.array([0, -math.sin(t), math.cos(t)])
    np.testing.assert_allclose(cloud.points @ nrm, 0, atol=1e-12)
    np.testing.assert_allclose(cloud.normals, np.tile(nrm, (cloud.n, 1)), atol=1e-15)
    assert np.abs(cloud.points[:, 0]).max() <= 5.0


def test_sphere_cap_geometry_and_uniformity():
    cloud = sphere_cap(radius=8.0, max_polar_deg=70.0, density=30.0, seed=2)
    p = cloud.points
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 8.0, atol=1e-12)
    np.testing.assert_allclose(cloud.normals, p / 8.0, atol=1e-12)
    assert p[:, 2].min() >= 8.0 * math.cos(math.radians(70)) - 1e-12
    # Archimedes: area above height z is proportional to (R - z)
    z0 = 8.0 * math.cos(math.radians(40))
    expected = (8.0 - z0) / (8.0 - 8.0 * math.cos(math.radians(70)))
    sigma = math.sqrt(expected * (1 - expected) / cloud.n)
    assert abs(np.mean(p[:, 2] >= z0) - expected) < 4 * sigma


def test_cylinder_geometry():
    cloud = cylinder(radius=5.0, length=12.0, max_angle_deg=60.0, density=10.0)
    x, y, z = cloud.points.T
    np.testing.assert_allclose(x**2 + z**2, 25.0, atol=1e-11)
    assert np.abs(y).max() <= 6.0
    assert np.abs(np.arctan2(x, z)).max() <= math.radians(60) + 1e-12
    np.testing.assert_allclose(cloud.normals, np.stack([x / 5, 0 * y, z / 5], 1), atol=1e-12)


def test_noise_has_requested_sigma():
    cloud = plane(size=20.0, density=10.0, noise=0.05, seed=7)
    assert np.std(cloud.points[:, 2]) == pytest.approx(0.05, rel=0.1)
    np.testing.assert_array_equal(cloud.normals, np.tile([0, 0, 1.0], (cloud.n, 1)))


# ------------------------------------------------------------------ sample_mesh
def test_sample_mesh_square_face_and_vertex_normals():
    v = np.array([[0, 0, 1.0], [4, 0, 1], [4, 5, 1], [0, 5, 1]])
    t = np.array([[0, 1, 2], [0, 2, 3], [0, 0, 1]])  # last one degenerate: ignored
    cloud = sample_mesh(v, t, density=40.0, seed=1)
    assert cloud.n == 800
    np.testing.assert_allclose(cloud.points[:, 2], 1.0)
    assert cloud.points[:, 0].min() >= 0 and cloud.points[:, 0].max() <= 4
    np.testing.assert_allclose(cloud.normals, np.tile([0, 0, 1.0], (800, 1)))
    assert cloud.density() == pytest.approx(40.0, rel=0.1)
    # halves of the square get equal shares (area-weighted triangle choice)
    upper = cloud.points[:, 1] > cloud.points[:, 0] * 5 / 4
    assert abs(upper.mean() - 0.5) < 4 * math.sqrt(0.25 / 800)
    vn = np.array([[0, 0, 1.0], [1, 0, 0], [1, 0, 0], [0, 0, 1]])
    c2 = sample_mesh(v, t, density=40.0, seed=1, vertex_normals=vn)
    np.testing.assert_array_equal(c2.points, cloud.points)
    np.testing.assert_allclose(np.linalg.norm(c2.normals, axis=1), 1.0)
    assert c2.normals[:, 0].max() > 0.9  # interpolated towards +x near vertices 1, 2


@pytest.mark.parametrize(
    "v,t",
    [
        (np.zeros((3, 2)), [[0, 1, 2]]),
        ([[0, 0, 0], [1, 0, 0], [0, 1, np.nan]], [[0, 1, 2]]),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]]),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0.0, 1.0, 2.0]]),
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]]),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.zeros((0, 3), int)),
    ],
)
def test_sample_mesh_bad_input(v, t):
    with pytest.raises(JaxplanError):
        sample_mesh(v, t, density=10.0)


# ------------------------------------------------------------------ validation / registry
@pytest.mark.parametrize("density", [0.0, -1.0, float("nan"), float("inf"), 1e9, 1e-6, "x"])
def test_bad_density(density):
    with pytest.raises(JaxplanError, match="density"):
        semi_ellipsoid(density=density)


@pytest.mark.parametrize(
    "fn,kwargs",
    [
        (semi_ellipsoid, dict(a=0)),
        (cosine_surface, dict(extent=-1)),
        (origami, dict(margin=-1)),
        (origami, dict(height=0)),
        (plane, dict(tilt_deg=90)),
        (sphere_cap, dict(max_polar_deg=120)),
        (cylinder, dict(max_angle_deg=0)),
        (plane, dict(noise=-0.1)),
        (plane, dict(noise=float("nan"))),
    ],
)
def test_bad_shape_parameters(fn, kwargs):
    with pytest.raises(JaxplanError):
        fn(**kwargs)


def test_registry_and_make_surface():
    assert {"semi-ellipsoid", "cosine", "origami", "plane", "sphere", "cylinder"} <= set(SURFACES)
    with pytest.raises(JaxplanError, match="semi-ellipsoid") as exc:
        make_surface("torus")
    assert "cosine" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(JaxplanError, match="wobble"):
        make_surface("plane", wobble=1)

    def tiny(density=1.0, noise=0.0, seed=0):
        return plane(size=3.0, density=density, noise=noise, seed=seed)

    register_surface("test-tiny", tiny)
    try:
        assert make_surface("test-tiny", density=2.0).n == 18
        assert surface_area("test-tiny") is None
    finally:
        SURFACES.pop("test-tiny")
    with pytest.raises(JaxplanError):
        register_surface("", tiny)


# ------------------------------------------------------------------ CLI
def _parser():
    from jaxplan.cli import surface as surface_cli

    parser = argparse.ArgumentParser(prog="jaxplan")
    sub = parser.add_subparsers(dest="command")
    surface_cli.add_parser(sub)
    return parser


def test_surface_cli_writes_cloud(tmp_path, capsys):
    from jaxplan.io import load_cloud

    out = tmp_path / "sub" / "cosine.ply"
    args = _parser().parse_args(["surface", "cosine", "--density", "20", "--seed", "1", "--out", str(out)])
    assert args.func(args) == 0
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "points" in line and "mm²" in line
    cloud = load_cloud(out)
    ref = cosine_surface(density=20.0, seed=1)
    assert str(ref.n) in line
    np.testing.assert_allclose(cloud.points, ref.points)
    np.testing.assert_allclose(cloud.normals, ref.normals)
    assert not list((tmp_path / "sub").glob(".*"))  # no temporary left behind


def test_surface_cli_errors(tmp_path):
    parser = _parser()
    args = parser.parse_args(["surface", "nope", "--out", str(tmp_path / "a.ply")])
    with pytest.raises(JaxplanError, match="unknown surface"):
        args.func(args)
    args = parser.parse_args(["surface", "plane", "--density", "-3", "--out", str(tmp_path / "a.ply")])
    with pytest.raises(JaxplanError, match="density"):
        args.func(args)
    assert not (tmp_path / "a.ply").exists()
    with pytest.raises(SystemExit):
        parser.parse_args(["surface", "plane"])  # --out is required
