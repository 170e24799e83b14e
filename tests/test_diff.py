"""jaxplan.diff.mapping_objective: the planner's J where they agree, continuity in stp, and the
gradient (implicit differentiation) against central finite differences on the paper's surfaces."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan
from jaxplan import diff, patterns, planner, surfaces
from jaxplan.errors import JaxplanError

PATTERN = patterns.zigzag(1.5, 6.0, 6.0)  # legs of 6 and 1.5 mm
CASES = {  # the paper's three surfaces; on the origami the raster sits beside the apex
    "semi-ellipsoid": (surfaces.semi_ellipsoid, PATTERN),
    "cosine": (surfaces.cosine_surface, PATTERN),
    "origami": (surfaces.origami, patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0))),
}
#: stp values as multiples of Eq. 5's, none at a whole number of steps per leg (J has kinks there)
FACTORS = (0.62, 0.8, 0.93, 1.17, 1.37)


@pytest.fixture(scope="module")
def setup():
    clouds, surfs, autos = {}, [], {}
    for name, (make, _) in CASES.items():
        clouds[name] = make()
        autos[name] = planner.auto_stp(planner.SurfaceQuery.of(clouds[name]).density)
        surfs.append(diff.prepare(clouds[name], 2.0 * autos[name]))
    surfs = dict(zip(CASES, diff.same_shapes(surfs)))  # one compiled walk for all three
    slots = max(diff.slots_for(CASES[n][1], 0.5 * autos[n]) for n in CASES)
    f = lambda surf, uv, s, held: diff.mapping_objective(surf, uv, s, max_steps=slots, frozen=held, aux=True)
    vg = jax.jit(jax.value_and_grad(f, argnums=(1, 2), has_aux=True))
    return clouds, surfs, autos, vg


def test_equals_the_planner_where_stp_divides_every_leg():
    cloud = surfaces.semi_ellipsoid()
    j, d = diff.mapping_objective(cloud, PATTERN, 0.75, aux=True)  # 6 / 0.75 = 8, 1.5 / 0.75 = 2
    path = jaxplan.map_path(cloud, PATTERN, stp=0.75)
    assert int(d["n_failed"]) == 0 and path.gaps == []
    pts = np.asarray(d["points"])[np.asarray(d["valid"])]
    assert pts.shape == path.points.shape
    assert np.abs(pts - path.points).max() < 1e-4  # mm
    assert abs(float(j) - path.metrics["J"]) < 1e-6
    assert float(d["n_steps"]) == len(path.points) - 1


@pytest.mark.parametrize("name", list(CASES))
def test_gradient_matches_central_differences(setup, name):
    clouds, surfs, autos, vg = setup
    uv = jnp.asarray(CASES[name][1], jnp.float32)
    a = autos[name]
    h = 1e-3 * a
    for k in FACTORS:
        s = k * a
        (j, d), (_, g) = vg(surfs[name], uv, s, None)
        assert int(d["n_failed"]) == 0
        # the same function with its discrete choices (ROI points, root branch, steps per leg) held
        jp = vg(surfs[name], uv, s + h, d["choices"])[0][0]
        jm = vg(surfs[name], uv, s - h, d["choices"])[0][0]
        fd = (float(jp) - float(jm)) / (2 * h)
        assert abs(float(g) - fd) <= 0.02 * abs(fd), (name, s, float(g), fd)
        assert abs(fd) > 1e-4  # J really varies with stp


def test_gradient_in_the_pattern_offset(setup):
    clouds, surfs, autos, vg = setup
    name = "semi-ellipsoid"
    uv = jnp.asarray(PATTERN + np.array([2.5, 1.5]), jnp.float32)  # off the axes: J varies with the offset
    s = 0.93 * autos[name]
    (j, d), (g_uv, _) = vg(surfs[name], uv, s, None)
    g = np.asarray(g_uv).sum(axis=0)  # d J / d (offset of every corner)
    h = 5e-2  # mm; the choices are held, so only the O(h^2) truncation error remains
    for axis in (0, 1):
        e = np.zeros(2, np.float32)
        e[axis] = h
        jp = vg(surfs[name], uv + e, s, d["choices"])[0][0]
        jm = vg(surfs[name], uv - e, s, d["choices"])[0][0]
        fd = (float(jp) - float(jm)) / (2 * h)
        assert abs(fd) > 1e-5
        assert abs(g[axis] - fd) <= 0.02 * abs(fd), (axis, g[axis], fd)


def test_continuous_in_stp_where_the_planner_jumps():
    cloud = surfaces.semi_ellipsoid()
    f = lambda s: float(diff.mapping_objective(cloud, PATTERN, s, max_stp=1.6, min_stp=0.9))
    below, above = f(1.0 - 1e-4), f(1.0 + 1e-4)  # 6 mm legs: 7 steps (the last tiny) vs 6
    assert abs(below - above) < 2e-6
    p1 = jaxplan.map_path(cloud, PATTERN, stp=1.0 - 1e-4).metrics["J"]
    p2 = jaxplan.map_path(cloud, PATTERN, stp=1.0 + 1e-4).metrics["J"]
    assert abs(p1 - p2) > 10 * abs(below - above)  # the resampled planner is not continuous there


def test_gradient_in_the_cloud_points(setup):
    clouds, surfs, autos, vg = setup
    name = "semi-ellipsoid"
    surf = diff.prepare(clouds[name], 2.0 * autos[name])
    pts = jnp.asarray(clouds[name].points, jnp.float32)
    s = autos[name]
    g = jax.grad(lambda p: diff.mapping_objective(surf.with_points(p), PATTERN, s))(pts)
    g = np.asarray(g)
    assert np.all(np.isfinite(g))
    moved = np.linalg.norm(g, axis=1) > 0
    assert 10 < moved.sum() < len(pts) // 2  # only points of the ROIs along the path matter
    near = np.linalg.norm(clouds[name].points[moved, :2], axis=1).max()
    assert near < 6.0  # the 6 x 6 mm raster's ROIs


def test_vmap_over_stp():
    cloud = surfaces.semi_ellipsoid()
    f = jax.vmap(lambda s: diff.mapping_objective(cloud, PATTERN, s, max_stp=1.6, min_stp=1.0))
    js = np.asarray(f(jnp.array([1.1, 1.3])))
    assert js[0] == pytest.approx(float(diff.mapping_objective(cloud, PATTERN, 1.1, max_stp=1.6, min_stp=1.0)),
                                  rel=1e-4)
    assert js[1] > js[0] > 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(stp=-1.0), "finite positive"),
    (dict(stp=30.0), "shorter"),
    (dict(stp=1.0, method="spline"), "method"),
    (dict(stp=1.0, solver="newton"), "solver"),
    (dict(stp=1.0, pattern=np.zeros((1, 2))), "2 distinct"),
    (dict(stp=1.0, pattern=np.full((3, 2), np.nan)), "NaN"),
])
def test_bad_input_is_one_clear_error(kwargs, match):
    cloud = surfaces.semi_ellipsoid(density=5.0)
    pattern = kwargs.pop("pattern", patterns.zigzag(1.5, 3.0, 3.0))
    with pytest.raises(JaxplanError, match=match):
        diff.mapping_objective(cloud, pattern, **kwargs)
