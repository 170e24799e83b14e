"""Built-in analytic substrate surfaces as point clouds with exact analytic normals, mm.

Every generator samples its surface *area-uniformly* (a homogeneous Poisson
pattern conditioned on the count): ``round(density * area)`` points, where
``density`` is in points per mm² of the true (curved) surface area, drawn with
``numpy.random.default_rng(seed)``. Normals are the exact analytic normals of
the noiseless surface, oriented up (+z side, away from the tissue). Optional
isotropic Gaussian noise of standard deviation ``noise`` mm is then added to
the point coordinates only (normals stay those of the underlying surface
point). Same arguments and seed give bit-identical clouds.

The paper's substrates (section 2.1.4 / 2.3): :func:`semi_ellipsoid` (axes
11:10:9), :func:`cosine_surface` (``z = 0.5 cos(x + cos y)``) and
:func:`origami` (folded hexagram protrusion). :func:`plane`,
:func:`sphere_cap` and :func:`cylinder` have closed-form geometry for tests.
Their exact areas: :func:`semi_ellipsoid_area`, :func:`cosine_surface_area`,
:func:`origami_area`, :func:`plane_area`, :func:`sphere_cap_area`,
:func:`cylinder_area`.

The registry of surfaces by name and the sampling of triangle meshes are in
:mod:`jaxplan.surfaces.registry`; :mod:`jaxplan.surfaces` holds both.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..cloud import MIN_POINTS, PointCloud
from ..errors import JaxplanError

#: Most points a generated cloud may have.
MAX_POINTS = 20_000_000


# ------------------------------------------------------------------ validation
def _number(name: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise JaxplanError(f"{name} must be a number, got {value!r}") from None


def _positive(name: str, value) -> float:
    v = _number(name, value)
    if not math.isfinite(v) or v <= 0:
        raise JaxplanError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _nonneg(name: str, value) -> float:
    v = _number(name, value)
    if not math.isfinite(v) or v < 0:
        raise JaxplanError(f"{name} must be finite and >= 0, got {value!r}")
    return v


def _angle(name: str, value, lo: float, hi: float, lo_open=True) -> float:
    v = _number(name, value)
    bad = not math.isfinite(v) or v > hi or (v <= lo if lo_open else v < lo)
    if bad:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise JaxplanError(f"{name} must be in {rng} degrees, got {value!r}")
    return v


def point_count(density, area: float) -> int:
    """Number of points for ``density`` points/mm² over ``area`` mm², validated."""
    density = _positive("density", density)
    n = density * area
    if not math.isfinite(n) or n > MAX_POINTS:
        raise JaxplanError(
            f"density {density:g} points/mm² over {area:.6g} mm² would give {n:.3g} points (limit {MAX_POINTS})"
        )
    n = int(round(n))
    if n < MIN_POINTS:
        raise JaxplanError(
            f"density {density:g} points/mm² over {area:.6g} mm² gives only {n} points; "
            f"at least {MIN_POINTS} are needed"
        )
    return n


def _finish(points: np.ndarray, normals: np.ndarray, noise, rng: np.random.Generator) -> PointCloud:
    """Add the point noise and build the cloud, keeping the analytic normals as given.

    :class:`PointCloud` orients normals towards their mean direction, which
    flips near-horizontal normals (e.g. at a hemisphere's equator) whenever
    the sample mean is slightly tilted; the analytic normals here are already
    on the +z side, so they are put back unchanged.
    """
    noise = _nonneg("noise", noise)
    if noise > 0:
        points = points + rng.normal(scale=noise, size=points.shape)
    cloud = PointCloud(points, normals=normals)
    if cloud.n_duplicates == 0 and cloud.n == len(normals):
        object.__setattr__(cloud, "normals", np.asarray(normals, dtype=np.float64))
    return cloud


def _rejection(rng, n: int, propose: Callable, accept_prob: Callable, batch_min: int = 1024):
    """Draw exactly ``n`` accepted proposals: ``propose(rng, k) -> (k, d)``, ``accept_prob(x) -> (k,)``."""
    out, have = [], 0
    while have < n:
        k = max(batch_min, int(1.3 * (n - have)) + 16)
        x = propose(rng, k)
        x = x[rng.random(len(x)) < accept_prob(x)]
        out.append(x)
        have += len(x)
    return np.concatenate(out)[:n]


# ------------------------------------------------------------------ areas
def semi_ellipsoid_area(a=11.0, b=10.0, c=9.0) -> float:
    """Exact area of the upper half of the ellipsoid with semi-axes a, b, c (mm²).

    Uses ``S = 4 pi a b c R_G(a^-2, b^-2, c^-2)`` (Carlson's symmetric
    integral); the half is ``S / 2``.
    """
    from scipy.special import elliprg

    a, b, c = _positive("a", a), _positive("b", b), _positive("c", c)
    return float(2.0 * math.pi * a * b * c * elliprg(a**-2, b**-2, c**-2))


def plane_area(size=20.0, tilt_deg=0.0) -> float:
    """Area (mm²) of :func:`plane`: the square ``size`` x ``size`` mm (any tilt)."""
    return _positive("size", size) ** 2


def sphere_cap_area(radius=10.0, max_polar_deg=70.0) -> float:
    """Area (mm²) of :func:`sphere_cap`: ``2 pi r² (1 - cos max_polar)``."""
    r = _positive("radius", radius)
    tmax = math.radians(_angle("max_polar_deg", max_polar_deg, 0.0, 90.0))
    return 2.0 * math.pi * r**2 * (1.0 - math.cos(tmax))


def cylinder_area(radius=10.0, length=20.0, max_angle_deg=60.0) -> float:
    """Area (mm²) of :func:`cylinder`: ``2 max_angle r length`` (the angle in radians)."""
    amax = math.radians(_angle("max_angle_deg", max_angle_deg, 0.0, 90.0))
    return 2.0 * amax * _positive("radius", radius) * _positive("length", length)


def cosine_surface_area(extent=6.0) -> float:
    """Area of ``z = 0.5 cos(x + cos y)`` over ``[-extent, extent]²`` (mm²), by Gauss-Legendre quadrature."""
    e = _positive("extent", extent)
    n = max(64, int(16 * e) + 64)
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = x * e, w * e
    X, Y = np.meshgrid(x, x, indexing="ij")
    return float(w @ _cosine_area_factor(X, Y) @ w)


def _cosine_area_factor(x, y):
    s = np.sin(x + np.cos(y))
    return np.sqrt(1.0 + 0.25 * s * s * (1.0 + np.sin(y) ** 2))


def _origami_geometry(outer_radius, height):
    """The 12 facet planes of the hexagram pyramid: returns (normals (12, 3), area factor)."""
    R, h = outer_radius, height
    r = R / math.sqrt(3.0)
    ang = np.arange(12) * (math.pi / 6.0)
    rad = np.where(np.arange(12) % 2 == 0, R, r)  # even: star tip, odd: inner vertex
    ring = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(12)], axis=1)
    apex = np.array([0.0, 0.0, h])
    n = np.cross(ring - apex, np.roll(ring, -1, axis=0) - apex)  # sector k: ring[k] -> ring[k+1]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, 1.0 / float(n[0, 2])


def origami_area(outer_radius=10.0, height=4.0, margin=4.0) -> float:
    """Area of the folded hexagram on its square base (mm²): flat base + 12 tilted facets."""
    R, h = _positive("outer_radius", outer_radius), _positive("height", height)
    m = _nonneg("margin", margin)
    star = 3.0 * R * (R / math.sqrt(3.0))  # projected hexagram area
    _, factor = _origami_geometry(R, h)
    return (2.0 * (R + m)) ** 2 - star + star * factor


# ------------------------------------------------------------------ generators
def semi_ellipsoid(a=11.0, b=10.0, c=9.0, density=20.0, noise=0.0, seed=0) -> PointCloud:
    """The paper's semi-ellipsoid ``(x/a)² + (y/b)² + (z/c)² = 1, z >= 0``, centred at the origin, mm.

    Points are uniform on the upper unit hemisphere mapped by ``diag(a, b, c)``,
    thinned by the map's area factor ``abc * |(x/a, y/b, z/c)|`` so the result is
    area-uniform. Normals: the normalised gradient ``(x/a², y/b², z/c²)``.

    Args:
      a, b, c: semi-axes along x, y, z, mm (default 11:10:9).
      density: points per mm² of surface area.
      noise: standard deviation of isotropic Gaussian point noise, mm.
      seed: random seed.
    """
    a, b, c = _positive("a", a), _positive("b", b), _positive("c", c)
    n = point_count(density, semi_ellipsoid_area(a, b, c))
    rng = np.random.default_rng(seed)
    inv = np.array([1.0 / a, 1.0 / b, 1.0 / c])

    def propose(rng, k):
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        u[:, 2] = np.abs(u[:, 2])
        return u

    def accept(u):
        return np.linalg.norm(u * inv, axis=1) / inv.max()

    u = _rejection(rng, n, propose, accept)
    pts = u * np.array([a, b, c])
    nrm = pts * inv**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return _finish(pts, nrm, noise, rng)


def cosine_surface(extent=6.0, density=100.0, noise=0.0, seed=0) -> PointCloud:
    """The paper's mathematical surface ``z = 0.5 cos(x + cos y)`` over ``[-extent, extent]²``, mm.

    Points are uniform in ``(x, y)`` thinned by the area factor
    ``sqrt(1 + z_x² + z_y²)``. Normals: ``(-z_x, -z_y, 1)`` normalised.

    Args:
      extent: half side of the square domain, mm.
      density: points per mm² of surface area.
      noise: standard deviation of isotropic Gaussian point noise, mm.
      seed: random seed.
    """
    e = _positive("extent", extent)
    n = point_count(density, cosine_surface_area(e))
    rng = np.random.default_rng(seed)
    xy = _rejection(
        rng,
        n,
        lambda rng, k: rng.uniform(-e, e, size=(k, 2)),
        lambda p: _cosine_area_factor(p[:, 0], p[:, 1]) / math.sqrt(1.5),
    )
    x, y = xy[:, 0], xy[:, 1]
    phase = x + np.cos(y)
    z = 0.5 * np.cos(phase)
    zx = -0.5 * np.sin(phase)
    zy = 0.5 * np.sin(phase) * np.sin(y)
    nrm = np.stack([-zx, -zy, np.ones_like(x)], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return _finish(np.stack([x, y, z], axis=1), nrm, noise, rng)


def origami(outer_radius=10.0, height=4.0, margin=4.0, density=60.0, noise=0.0, seed=0) -> PointCloud:
    """A folded hexagram (six-pointed star) protrusion on a flat square base, mm.

    The star has 6 outer tips at radius ``outer_radius`` (angles 0, 60, ...
    degrees) and 6 inner vertices at ``outer_radius / sqrt(3)`` (angles 30, 90,
    ... degrees), all at z = 0. The apex sits at ``(0, 0, height)``; straight
    creases run from it to the 12 star vertices (ridges to the tips, valleys to
    the inner vertices), making 12 congruent triangular facets with sharp
    folds: ridges along the tip creases, valleys along the inner ones. (Each
    star edge is part of a side of one of the two interlaced big triangles,
    so facets pair up in a plane, e.g. the sectors 0-30 and 90-120 degrees:
    the 12 facets lie in 6 planes, the faces of two interpenetrating
    triangular pyramids whose upper envelope the star is.)
    Around the star, the flat base z = 0 fills the square
    ``|x|, |y| <= outer_radius + margin``.

    Points are uniform in ``(x, y)``, thinned on the base by ``cos`` of the
    facet tilt so the result is area-uniform. Normals: the facet normal or +z.

    Args:
      outer_radius: tip radius of the star, mm.
      height: apex height, mm.
      margin: base extent beyond the tips, mm (>= 0).
      density: points per mm² of surface area.
      noise: standard deviation of isotropic Gaussian point noise, mm.
      seed: random seed.
    """
    R, h = _positive("outer_radius", outer_radius), _positive("height", height)
    m = _nonneg("margin", margin)
    n = point_count(density, origami_area(R, h, m))
    facet_n, factor = _origami_geometry(R, h)
    half = R + m
    rng = np.random.default_rng(seed)

    def height_and_sector(xy):
        theta = np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2.0 * math.pi)
        k = np.minimum((theta // (math.pi / 6.0)).astype(np.int64), 11)
        nk = facet_n[k]
        z = h - (nk[:, 0] * xy[:, 0] + nk[:, 1] * xy[:, 1]) / nk[:, 2]
        return z, k

    def accept(xy):
        z, _ = height_and_sector(xy)
        return np.where(z > 0.0, 1.0, 1.0 / factor)

    xy = _rejection(rng, n, lambda rng, k: rng.uniform(-half, half, size=(k, 2)), accept)
    z, k = height_and_sector(xy)
    on_star = z > 0.0
    z = np.where(on_star, z, 0.0)
    nrm = np.where(on_star[:, None], facet_n[k], np.array([0.0, 0.0, 1.0]))
    return _finish(np.column_stack([xy, z]), nrm, noise, rng)


def plane(size=20.0, tilt_deg=0.0, density=20.0, noise=0.0, seed=0) -> PointCloud:
    """A square of side ``size`` centred at the origin, tilted about the x axis, mm.

    Points ``(u, v cos t, v sin t)`` with ``u, v`` uniform in
    ``[-size/2, size/2]``; normal ``(0, -sin t, cos t)``.

    Args:
      size: side length, mm.
      tilt_deg: rotation about +x, degrees, in (-90, 90).
      density: points per mm².
      noise: standard deviation of isotropic Gaussian point noise, mm.
      seed: random seed.
    """
    s = _positive("size", size)
    t = _angle("tilt_deg", tilt_deg, -90.0, 90.0)
    if t >= 90.0:
        raise JaxplanError(f"tilt_deg must be in (-90, 90) degrees, got {tilt_deg!r}")
    n = point_count(density, s * s)
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-s / 2, s / 2, size=(n, 2))
    tr = math.radians(t)
    pts = np.column_stack([uv[:, 0], uv[:, 1] * math.cos(tr), uv[:, 1] * math.sin(tr)])
    nrm = np.tile([0.0, -math.sin(tr), math.cos(tr)], (n, 1))
    return _finish(pts, nrm, noise, rng)


def sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, noise=0.0, seed=0) -> PointCloud:
    """The cap of the sphere of ``radius`` centred at the origin within ``max_polar_deg`` of +z, mm.

    Area ``2 pi R² (1 - cos max_polar)``; sampled with ``cos(polar)`` uniform
    (Archimedes) and uniform azimuth. Normal: ``p / R``.

    Args:
      radius: sphere radius, mm.
      max_polar_deg: cap half-angle from +z, degrees, in (0, 90].
      density: points per mm².
      noise: standard deviation of isotropic Gaussian point noise, mm.
      seed: random seed.
    """
    r = _positive("radius", radius)
    tmax = math.radians(_angle("max_polar_deg", max_polar_deg, 0.0, 90.0))
    n = point_count(density, 2.0 * math.pi * r * r * (1.0 - math.cos(tmax)))
    rng = np.random.default_rng(seed)
    cz = rng.uniform(math.cos(tmax), 1.0, size=n)
    phi = rng.uniform(0.0, 2.0 * math.pi, size=n)
    sz = np.sqrt(np.maximum(0.0, 1.0 - cz * cz))
    nrm = np.column_stack([sz * np.cos(phi), sz * np.sin(phi), cz])
    return _finish(r * nrm, nrm, noise, rng)


def cylinder(radius=10.0, length=20.0, max_angle_deg=60.0, density=20.0, noise=0.0, seed=0) -> PointCloud:
    """The upper part of the cylinder ``x² + z² = R²`` with its axis along y, mm.

    Points ``(R sin a, y, R cos a)`` with ``|a| <= max_angle_deg`` (angle from +z)
    and ``|y| <= length / 2``, uniform in ``(a, y)`` (the area element is
    constant). Normal: ``(sin a, 0, cos a)``.

    Args:
      radius: cylinder radius, mm.
      length: extent along y, mm.
      max_angle_deg: half-angle of the patch from +z, degrees, in (0, 90].
      density: points per mm².
      noise: standard deviation of isotropic Gaussian point noise, mm.
      seed: random seed.
    """
    r, L = _positive("radius", radius), _positive("length", length)
    amax = math.radians(_angle("max_angle_deg", max_angle_deg, 0.0, 90.0))
    n = point_count(density, 2.0 * amax * r * L)
    rng = np.random.default_rng(seed)
    a = rng.uniform(-amax, amax, size=n)
    y = rng.uniform(-L / 2, L / 2, size=n)
    nrm = np.column_stack([np.sin(a), np.zeros(n), np.cos(a)])
    pts = np.column_stack([r * nrm[:, 0], y, r * nrm[:, 2]])
    return _finish(pts, nrm, noise, rng)


__all__ = [
    "MAX_POINTS",
    "semi_ellipsoid",
    "cosine_surface",
    "origami",
    "plane",
    "sphere_cap",
    "cylinder",
    "semi_ellipsoid_area",
    "cosine_surface_area",
    "origami_area",
    "plane_area",
    "sphere_cap_area",
    "cylinder_area",
    "point_count",
]
