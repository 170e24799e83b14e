"""kernels/al.py, the augmented-Lagrangian step solver: the exact solver's J per step without
constraints, and a keep-out disc on the semi-ellipsoid."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import diff, patterns, planner, tune
from jaxplan.errors import JaxplanError
from jaxplan.kernels import al
from jaxplan.kernels import objective as obj
from jaxplan.kernels import step as kstep
from jaxplan.kernels import walk as wk

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)

STP = 0.75
PATTERN = patterns.zigzag(1.5, 6.0, 6.0)  # 0.75 divides every leg: full steps only


@pytest.fixture(scope="module")
def walk():
    cloud = canon.semi_ellipsoid()
    # on the shared diff surface (tests/clouds.py: steps up to 1.6 mm, 256 step slots): the compiled walk of
    # tests/test_diff.py, not one of its own (the same points gathered: a wider cell holds the ROI's box at any stp
    # up to 1.6)
    j, d = diff.mapping_objective(cloud, PATTERN, STP, max_stp=canon.DIFF_MAX_STP, max_steps=canon.DIFF_SLOTS,
                                  aux=True)
    return cloud, diff.prepare(cloud, STP), d


def test_same_step_objective_as_the_exact_solver(walk):
    cloud, surf, d = walk
    pts = jnp.asarray(np.asarray(d["points"]) - np.asarray(surf.origin), jnp.float32)
    path = planner.map_path(cloud, PATTERN, stp=STP)
    normals = jnp.asarray(path.normals, jnp.float32)
    turns = jnp.asarray(patterns.resample(PATTERN, STP)[2], jnp.float32)

    @jax.jit
    def both(k):
        point, back = pts[k], pts[k - 1]
        direction = wk.tangent_dir(point - back, normals[k])
        roi = kstep.roi_fit(surf.grid, surf.cap, point, direction, normals[k], turns[k], STP, surf.params[1])
        q, _ = kstep.fit_safe(roi.local, roi.weight, roi.ok)
        prev = wk.to_local(back, point, roi.rot, STP)
        x_exact = kstep.heading(q, prev, turns[k], 1.0, 1.0)[1]
        x_al, info = al.solve(q, prev, turns[k], 1.0, 1.0)
        z = jnp.zeros(3)
        cos_t = -jnp.cos(turns[k])
        return (obj.step_objective(x_exact, z, prev, 1.0, cos_t, True),
                obj.step_objective(x_al, z, prev, 1.0, cos_t, True), info["feasible"])

    ks = [k for k in range(1, 21)]  # straight steps and the corners at 8, 10, 18, 20
    rows = np.array([[float(v) for v in both(k)] for k in ks])
    assert rows[:, 2].all()
    assert np.abs(rows[:, 0] - rows[:, 1]).max() < 1e-6
    assert rows[:, 0].max() > 1e-4  # the straight steps bend on the ellipsoid: not a trivial J


@pytest.fixture(scope="module")
def al_walk(walk):
    """The AL walk with a keep-out disc (r 0.8 mm) on the middle pass, on the shared diff surface (tests/clouds.py,
    steps up to 1.6 mm): one compiled walk for every call (``no_choices`` has the structure of held choices)."""
    cloud = walk[0]
    surf, slots = canon.diff_surface(), canon.DIFF_SLOTS
    top = planner.project_vertical(cloud, np.array([[0.2, 0.0]]))[0][0]
    none = diff.no_choices(surf, PATTERN, slots)
    f = lambda s, fr=none: diff.mapping_objective(surf, PATTERN, s, max_steps=slots, solver="al", frozen=fr,
                                                  keepout=[(top, 0.8)], aux=True)
    return f, top


def test_keep_out_disc_on_the_semi_ellipsoid(walk, al_walk):
    cloud, surf, free = walk
    f, top = al_walk
    r = 0.8
    j, d = f(STP)
    assert int(d["n_failed"]) == 0
    pts = np.asarray(d["points"])[np.asarray(d["valid"])]
    free_pts = np.asarray(free["points"])[np.asarray(free["valid"])]
    assert np.linalg.norm(free_pts - top, axis=1).min() < 0.5 * r  # without it the path runs over the disc
    assert np.linalg.norm(pts - top, axis=1).min() >= r - 1e-3
    legs = np.linalg.norm(np.diff(PATTERN, axis=0), axis=1)
    corners = np.cumsum(np.round(legs / STP).astype(int))[:-1]
    c = obj.cos_angle(jnp.asarray(pts[corners - 1]), jnp.asarray(pts[corners]), jnp.asarray(pts[corners + 1]))
    dev = np.abs(np.arccos(np.clip(np.asarray(c), -1, 1)) - np.pi / 2)
    assert dev.max() < 0.01


def test_keep_out_that_blocks_the_pattern_is_one_clear_error():
    cloud = canon.semi_ellipsoid(5.0)
    with pytest.raises(JaxplanError, match="cover the whole pattern"):
        diff.mapping_objective(cloud, PATTERN, 1.0, solver="al", keepout=[((0.0, 0.0, 9.0), 20.0)])
    with pytest.raises(JaxplanError, match="clearance"):
        diff.mapping_objective(cloud, PATTERN, 1.0, solver="al", keepout=[((0.0, 0.0, 9.0), -1.0)])
    with pytest.raises(JaxplanError, match="slope"):
        diff.mapping_objective(cloud, PATTERN, 1.0, solver="al", max_slope_deg=120.0)
    with pytest.raises(JaxplanError, match="solver='al'"):
        diff.mapping_objective(cloud, PATTERN, 1.0, keepout=[((0.0, 0.0, 9.0), 1.0)])
    # a prepared surface passed into jit is traced: keep-outs cannot be placed on it (said before any compile)
    surf = diff.prepare(cloud, 1.0)
    traced = jax.jit(lambda sf: diff.mapping_objective(sf, PATTERN, 1.0, max_steps=64, solver="al",
                                                       keepout=[((0.0, 0.0, 9.0), 1.0)]))
    with pytest.raises(JaxplanError, match="concrete surface"):
        traced(surf)


def test_al_solves_the_geodesic_step_like_the_multisection():
    """``solver="al"`` with ``method="geodesic"``: the AL's objective is the tangent-plane angle's
    deviation from the geodesic target; on the semi-ellipsoid zigzag its path is the multisection's
    (same waypoints within 1e-4 mm, float32), and ``jaxplan.diff`` takes it too."""
    cloud = canon.semi_ellipsoid()
    exact = planner.map_path(cloud, PATTERN, stp=STP, method="geodesic")
    by_al = planner.map_path(cloud, PATTERN, stp=STP, method="geodesic", solver="al")
    assert exact.points.shape == by_al.points.shape and not by_al.gaps
    assert np.abs(exact.points - by_al.points).max() < 1e-4
    conformal = planner.map_path(cloud, PATTERN, stp=STP)
    assert np.abs(conformal.points - by_al.points).max() > 1e-2  # a different method, not the conformal path
    # J through jaxplan.tune's route (the prepared surface an argument of the jitted, vmapped walk: traced), which
    # ``jaxplan tune --solver al`` took and which failed on the traced origin; the same J as the exact solver's
    # (on the shared diff surface, tests/clouds.py). The exact solver's J is the diff walk's (the compiled walk of
    # tests/test_diff.py's geodesic test; tune's vmapped route of the exact solver is the same walk, and was a
    # compile of its own here)
    surf, slots = canon.diff_surface(), canon.DIFF_SLOTS
    (j_al,) = tune.sweep_objective(surf, PATTERN, [STP], 1e-3, method="geodesic", solver="al", max_steps=slots)
    j_exact, d_exact = diff.mapping_objective(surf, PATTERN, STP, method="geodesic", max_steps=slots, aux=True)
    assert int(d_exact["n_failed"]) == j_al["n_failed"] == 0
    assert abs(float(j_exact) - j_al["J"]) < 1e-5


def test_al_gradient_is_implicit_through_the_heading_with_a_keep_out(al_walk):
    """``solver="al"``: dJ/dstp (the AL's heading differentiated implicitly, the keep-out active at
    the steps beside the disc; forward mode) against central differences with the discrete choices
    held: within 3 %."""
    f, top = al_walk
    j, d = f(0.9)
    assert int(d["n_failed"]) == 0
    pts = np.asarray(d["points"])[np.asarray(d["valid"])]
    assert np.linalg.norm(pts - top, axis=1).min() < 0.8 + 1e-3  # the keep-out is active somewhere
    fr = d["choices"]
    g = float(jax.jvp(lambda s: f(s, fr)[0], (jnp.float32(0.9),), (jnp.float32(1.0),))[1])
    # the AL's inexact solves put ~1e-7 of noise on J: at h = 1e-3 mm it moved the difference by 4 %
    # between two float-equivalent builds (0.01420, 0.01451; h = 2e-3: 0.01396, 4e-3: 0.01415,
    # 1e-2: 0.01410 against the gradient's 0.01397); 4e-3 mm keeps the truncation error far below 1 %
    h = 4e-3
    fd = (float(f(0.9 + h, fr)[0]) - float(f(0.9 - h, fr)[0])) / (2 * h)
    assert abs(g - fd) <= 0.03 * abs(fd), (g, fd)
