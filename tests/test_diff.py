"""jaxplan.diff.mapping_objective: the planner's J where they agree, continuity in stp, and the
gradient (implicit differentiation) against central finite differences on the paper's surfaces."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan
from jaxplan import diff, patterns, planner
from jaxplan.errors import JaxplanError

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)

PATTERN = patterns.zigzag(1.5, 6.0, 6.0)  # legs of 6 and 1.5 mm
CASES = {  # the paper's three surfaces; on the origami the raster sits beside the apex
    "semi-ellipsoid": (canon.semi_ellipsoid, PATTERN),
    "cosine": (canon.cosine, PATTERN),
    "origami": (canon.origami, patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0))),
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

    def f(surf, moved, uv, s, held):  # the surface's points moved by ``moved`` (zeros: the same points, exactly)
        surf = dataclasses.replace(surf, grid=surf.grid._replace(points=surf.grid.points + moved))
        return diff.mapping_objective(surf, uv, s, max_steps=slots, frozen=held, aux=True)

    # J's gradient in the pattern, stp and the surface's points in one compiled walk (test_gradient_in_the_cloud_
    # points takes the last; a compile of its own before)
    jitted = jax.jit(jax.value_and_grad(f, argnums=(1, 2, 3), has_aux=True))

    def vg(surf, uv, s, held, points=False):
        """``(J, details), (dJ/duv, dJ/dstp)``, with ``points`` also dJ/d(the grid's points) last."""
        # nothing held is passed as diff.no_choices (the structure of held choices): one compile for both
        held = diff.no_choices(surf, uv, slots) if held is None else held
        (j, d), (g_pts, g_uv, g_s) = jitted(surf, np.zeros(surf.grid.points.shape, surf.grid.points.dtype), uv, s, held)
        return ((j, d), (g_uv, g_s, g_pts)) if points else ((j, d), (g_uv, g_s))

    return clouds, surfs, autos, vg


def test_equals_the_planner_where_stp_divides_every_leg(setup):
    clouds, surfs, autos, vg = setup  # the compiled walk of the gradient tests (same J, any max_stp)
    (j, d), _ = vg(surfs["semi-ellipsoid"], jnp.asarray(PATTERN, jnp.float32), 0.75, None)  # 6/0.75 = 8, 1.5/0.75 = 2
    path = jaxplan.map_path(clouds["semi-ellipsoid"], PATTERN, stp=0.75)
    assert int(d["n_failed"]) == 0 and path.gaps == []
    pts = np.asarray(d["points"])[np.asarray(d["valid"])]
    assert pts.shape == path.points.shape
    assert np.abs(pts - path.points).max() < 1e-4  # mm
    assert abs(float(j) - path.metrics["J"]) < 1e-6
    assert float(d["n_steps"]) == len(path.points) - 1


@pytest.fixture(scope="module")
def setup64(setup):
    """The same objective, its value only, compiled in float64 (``jax.enable_x64``; jaxplan.diff follows
    JAX's float type): ``value(surf, uv, s, held) -> (J, aux)``.

    Central differences are taken there: J's float32 roundings (~1e-7 of J, and they move whenever XLA
    fuses the walk's kernels differently) are as large as the difference a small h makes, so float32
    central differences were 5-10 % off the gradient after a change to the walk's kernels that left the
    gradient itself the same to 1e-4. In float64 they meet the (float64) gradient to <= 2.5e-5 relative
    at the h below (BENCHMARKS.md, issue 17)."""
    clouds, _, autos, _ = setup
    with jax.enable_x64(True):
        surfs = dict(zip(CASES, diff.same_shapes([diff.prepare(clouds[n], 2.0 * autos[n]) for n in CASES])))
        slots = max(diff.slots_for(CASES[n][1], 0.5 * autos[n]) for n in CASES)
        jitted = jax.jit(lambda surf, uv, s, held: diff.mapping_objective(surf, uv, s, max_steps=slots, frozen=held,
                                                                          aux=True))

    def value(surf, uv, s, held):
        with jax.enable_x64(True):
            uv = jnp.asarray(uv, jnp.float64)
            out = jitted(surf, uv, jnp.float64(s), diff.no_choices(surf, uv, slots) if held is None else held)
            return jax.tree_util.tree_map(np.asarray, out)

    return surfs, value


@pytest.mark.parametrize("name", list(CASES))
def test_gradient_matches_central_differences(setup, setup64, name):
    clouds, surfs, autos, vg = setup
    surfs64, value64 = setup64
    uv = CASES[name][1]
    a = autos[name]
    # the fit weights are differentiated, so J's own derivative is checked: on the origami J bends within
    # 0.1 % of stp where a step's ROI straddles a crease (float64 central differences at 0.81 Eq. 5 stp are
    # 3.5 % off dJ/dstp at h = 1e-3 Eq. 5 on the worst factor, 0.09 % at 1e-4, 0.002 % at 1e-5), so it takes a
    # smaller h there
    h = (1e-5 if name == "origami" else 1e-4) * a
    for k in FACTORS:
        s = k * a
        (_, d), (_, g) = vg(surfs[name], jnp.asarray(uv, jnp.float32), s, None)  # float32, as used
        assert int(d["n_failed"]) == 0
        _, d64 = value64(surfs64[name], uv, s, None)
        # the same function with its discrete choices (ROI points, root branch, steps per leg) held
        jp = value64(surfs64[name], uv, s + h, d64["choices"])[0]
        jm = value64(surfs64[name], uv, s - h, d64["choices"])[0]
        fd = (float(jp) - float(jm)) / (2 * h)
        assert abs(fd) > 1e-4  # J really varies with stp
        assert abs(float(g) - fd) <= 0.02 * abs(fd), (name, s, float(g), fd)


def test_gradient_in_the_pattern_offset(setup, setup64):
    clouds, surfs, autos, vg = setup
    surfs64, value64 = setup64
    name = "semi-ellipsoid"
    uv = PATTERN + np.array([2.5, 1.5])  # off the axes: J varies with the offset
    s = 0.93 * autos[name]
    (_, d), (g_uv, _) = vg(surfs[name], jnp.asarray(uv, jnp.float32), s, None)
    g = np.asarray(g_uv).sum(axis=0)  # d J / d (offset of every corner), float32
    _, d64 = value64(surfs64[name], uv, s, None)
    h = 1e-4  # mm; the choices are held, so only the O(h^2) truncation error remains (the weights move with
    # the points: in float64 the v-offset's central difference is 7 % off its 8.6e-6 at h = 1e-2 mm, 22 % at
    # 1e-3 (a bend of J within a micrometre), 5e-7 at 1e-4)
    for axis in (0, 1):
        e = np.zeros(2)
        e[axis] = h
        jp = value64(surfs64[name], uv + e, s, d64["choices"])[0]
        jm = value64(surfs64[name], uv - e, s, d64["choices"])[0]
        fd = (float(jp) - float(jm)) / (2 * h)
        assert abs(fd) > 5e-6  # J really varies with the offset (dJ/dv is 8.6e-6 here, dJ/du 6.7e-5)
        assert abs(g[axis] - fd) <= 0.02 * abs(fd), (axis, g[axis], fd)


def test_continuous_in_stp_where_the_planner_jumps():
    cloud = canon.semi_ellipsoid()  # the walk of the shared diff surface (tests/clouds.py)
    f = lambda s: float(diff.mapping_objective(cloud, PATTERN, s, max_stp=canon.DIFF_MAX_STP,
                                               max_steps=canon.DIFF_SLOTS))
    below, above = f(1.0 - 1e-4), f(1.0 + 1e-4)  # 6 mm legs: 7 steps (the last tiny) vs 6
    assert abs(below - above) < 2e-6
    p1 = jaxplan.map_path(cloud, PATTERN, stp=1.0 - 1e-4).metrics["J"]
    p2 = jaxplan.map_path(cloud, PATTERN, stp=1.0 + 1e-4).metrics["J"]
    assert abs(p1 - p2) > 10 * abs(below - above)  # the resampled planner is not continuous there


def test_gradient_in_the_cloud_points(setup):
    """dJ/d(every cloud point) through ``DiffSurface.with_points``: the gradient in the (padded) surface's grid
    points, from the compiled walk of the gradient tests, taken back to the cloud's rows by ``with_points``'
    own derivative (the chain rule of ``jax.grad`` of J(with_points(P)), without a compiled walk of its own)."""
    clouds, surfs, autos, vg = setup
    name = "semi-ellipsoid"
    surf = surfs[name]
    pts = jnp.asarray(clouds[name].points, jnp.float32)
    s = autos[name]
    (_, d), (_, _, g_grid) = vg(surf, jnp.asarray(PATTERN, jnp.float32), s, None, points=True)
    assert int(d["n_failed"]) == 0
    _, back = jax.vjp(lambda p: surf.with_points(p).grid.points, pts)
    g = np.asarray(back(g_grid)[0])
    assert np.all(np.isfinite(g))
    moved = np.linalg.norm(g, axis=1) > 0
    assert 10 < moved.sum() < len(pts) // 2  # only points of the ROIs along the path matter
    near = np.linalg.norm(clouds[name].points[moved, :2], axis=1).max()
    assert near < 6.0  # the 6 x 6 mm raster's ROIs


def test_vmap_over_stp():
    cloud = canon.semi_ellipsoid()
    # the shared diff surface's walk (tests/clouds.py): the single call's walk is compiled once
    kw = dict(max_stp=canon.DIFF_MAX_STP, max_steps=canon.DIFF_SLOTS)
    f = jax.vmap(lambda s: diff.mapping_objective(cloud, PATTERN, s, **kw))
    js = np.asarray(f(jnp.array([1.1, 1.3])))
    assert js[0] == pytest.approx(float(diff.mapping_objective(cloud, PATTERN, 1.1, **kw)), rel=1e-4)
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
    cloud = canon.semi_ellipsoid(5.0)
    pattern = kwargs.pop("pattern", patterns.zigzag(1.5, 3.0, 3.0))
    with pytest.raises(JaxplanError, match=match):
        diff.mapping_objective(cloud, pattern, **kwargs)


def test_geodesic_equals_the_planner_and_its_gradient_matches_central_differences():
    """``method="geodesic"`` measures its turns in the tangent plane of the cubic fitted around the
    step's midpoint (:func:`kernels.step.tangent_slope`), as the planner does: the same waypoints
    and J where stp divides every leg (within float32 rounding; the ROI quadric's plane, used
    before, was 1.1e-4 mm and 1.2e-7 in J off), and dJ/dstp through the cubic's fit (forward mode)
    matches central differences of the same function with its point selection held."""
    cloud = canon.semi_ellipsoid()
    surf, slots = canon.diff_surface(), canon.DIFF_SLOTS  # the shared diff surface (tests/clouds.py)
    f = lambda s, held=None: diff.mapping_objective(surf, PATTERN, s, method="geodesic", max_steps=slots,
                                                    frozen=held, aux=True)  # one compiled walk for all calls
    j, d = f(0.75)  # 6 / 0.75 = 8, 1.5 / 0.75 = 2
    path = jaxplan.map_path(cloud, PATTERN, stp=0.75, method="geodesic")
    pts = np.asarray(d["points"])[np.asarray(d["valid"])]
    assert int(d["n_failed"]) == 0 and pts.shape == path.points.shape
    assert int(np.asarray(d["choices"]["tan_cubic"]).sum()) >= len(pts) - 1  # the cubic's plane at every step
    assert np.abs(pts - path.points).max() < 1e-5  # mm
    assert abs(float(j) - path.metrics["J"]) < 5e-8
    s, h = 0.83, 1e-3
    (j, d), (g, _) = jax.jvp(f, (jnp.float32(s),), (jnp.float32(1.0),))
    fd = (float(f(s + h, d["choices"])[0]) - float(f(s - h, d["choices"])[0])) / (2 * h)
    assert abs(fd) > 1e-4 and abs(float(g) - fd) <= 0.02 * abs(fd), (float(g), fd)


def test_a_parted_walk_counts_the_steps_it_did_not_make():
    """A line that runs off the semi-ellipsoid (radius 11 mm along x): the walk fails near the edge,
    and J counts every step it did not make at the worst per-step values, so the parted walk is
    far worse than the part it mapped (the dropped steps used to leave the means, J no worse)."""
    surf = canon.diff_surface()  # the shared diff surface (tests/clouds.py): one compile, shared
    f = lambda uv: diff.mapping_objective(surf, np.array(uv), 1.0, max_steps=canon.DIFF_SLOTS, aux=True)
    j_off, d_off = f([[4.0, 0.5], [20.0, 0.5]])  # 16 mm, the last 4 of them off the cloud
    j_on, d_on = f([[4.0, 0.5], [9.0, 0.5]])
    assert int(d_on["n_failed"]) == 0 and float(d_on["lost_length"]) == 0.0
    assert int(d_off["n_failed"]) == 1
    lost = float(d_off["lost_length"])
    assert 2.0 < lost < 12.0 and float(d_off["planar_length"]) + lost == pytest.approx(16.0, abs=1e-3)
    # J_d and J_a each at least the lost share of the pattern's steps
    assert float(d_off["J_d"]) >= lost / 16.0 - 1e-6 and float(d_off["J_a"]) >= lost / 16.0 - 1e-6
    assert float(j_off) > 100 * float(j_on)


@pytest.mark.parametrize("wide", [False, True])
def test_no_choices_has_the_structure_of_held_choices_under_jit(wide):
    """A jitted caller that takes ``frozen`` compiles once for ``no_choices`` and for an earlier call's
    ``choices`` (the same pytree structure, shapes and dtypes: ``choices`` carries ``use``), in float32 and
    float64; and a prepared surface closed over by ``jit`` (a constant, not an argument) traces. Traced only
    (``jax.eval_shape``): nothing is compiled."""
    cloud = canon.semi_ellipsoid(5.0)
    uv = patterns.zigzag(1.5, 3.0, 3.0)
    with jax.enable_x64(wide):
        surf = diff.prepare(cloud, 1.0)
        held = jax.eval_shape(lambda: diff.mapping_objective(surf, uv, 1.0, max_steps=32, aux=True)[1]["choices"])
        none = diff.no_choices(surf, uv, 32)
    assert jax.tree_util.tree_structure(held) == jax.tree_util.tree_structure(none)
    for k in none:
        assert (held[k].shape, held[k].dtype) == (none[k].shape, none[k].dtype), k


def test_patterns_of_up_to_16_corners_share_one_compiled_walk():
    """A pattern's corners are padded (repeats of its last corner, legs of no step: ``diff.corner_rows``), so a
    line (2 corners), the zigzag of these tests (10) and the golden zigzag (16) on one surface and in the same
    step slots are one compiled walk: after the first, no call compiles (nor loads a compiled program), and each
    is the walk of its own corners (the line's steps, the zigzag's waypoints where stp divides every leg)."""
    from jax import monitoring

    compiles = []
    recording = [False]

    def listen(event, duration, **kwargs):
        if recording[0] and event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kwargs.get("fun_name"))

    monitoring.register_event_duration_secs_listener(listen)
    surf, slots = canon.diff_surface(), canon.DIFF_SLOTS
    f = lambda uv, s: diff.mapping_objective(surf, uv, s, max_steps=slots, aux=True)
    f(PATTERN, 0.75)  # compiled here, or by the tests above
    recording[0] = True
    try:
        _, line = f(np.array([[0.0, 0.5], [6.0, 0.5]]), 0.75)
        _, golden = f(patterns.zigzag(1.5, 11.0, 11.0), 0.5)
    finally:
        recording[0] = False
    assert compiles == []
    assert float(line["n_steps"]) == 8 and int(line["n_failed"]) == 0
    assert int(np.asarray(golden["valid"]).sum()) == 22 * 8 + 3 * 7 + 1 and int(golden["n_failed"]) == 0
