"""The core walk (issue 15): no silent restarts on a continuous cloud, gaps with their cause,
and the geodesic method against exact geodesic polygons integrated by scipy (lengths in mm)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import jaxplan
from jaxplan import JaxplanError, patterns, planner

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)
from geodesic_reference import cosine_graph, ellipsoid_graph, geodesic_polygon

PATTERNS = {"zigzag": lambda: patterns.zigzag(1.5, 11.0, 11.0), "spiral": lambda: patterns.square_spiral(1.5, 3)}


@pytest.fixture(scope="module")
def sphere20():
    """A 10 mm sphere cap at 20 points/mm², the density of the built-in surfaces."""
    return canon.sphere20()


def _chord_and_corner_errors(path):
    ch = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    step_err = np.abs(ch / path.steps[path.source[:-1]] - 1.0)
    return float(step_err.max()), path.metrics["max_corner_angle_dev_rad"]


@pytest.mark.parametrize("stp", [0.5, 0.3])
@pytest.mark.parametrize("pattern", ["zigzag", "spiral"])
def test_sphere_at_20_points_per_mm2_is_one_exact_segment(sphere20, stp, pattern):
    uv = PATTERNS[pattern]()
    path = jaxplan.map_path(sphere20, uv, stp=stp)
    assert path.n_segments == 1 and path.gaps == []
    assert len(path.points) == len(path.planar)  # every planar waypoint walked, none restarted
    step_err, corner_err = _chord_and_corner_errors(path)
    assert step_err <= 1e-4 and corner_err <= 0.01
    assert path.metrics["n_corners"] == {"zigzag": 14, "spiral": 11}[pattern]
    # on the sphere itself
    assert np.max(np.abs(np.linalg.norm(path.points, axis=1) - 10.0)) < 5e-3
    # the paper's ROI alone restarted here (the behaviour issue 15 reported), and every restart is a reported gap
    old = jaxplan.map_path(sphere20, uv, stp=stp, adaptive=False) if stp == 0.5 else None
    if old is not None:
        assert old.n_segments > 1 and len(old.gaps) == old.n_segments - 1


def test_paper_roi_is_kept_where_it_holds_enough_points(sphere20):
    """At Eq. (5)'s step the fallback never engages: the waypoints are those of the paper's ROI alone."""
    uv = PATTERNS["zigzag"]()
    a = jaxplan.map_path(sphere20, uv, stp="auto")
    b = jaxplan.map_path(sphere20, uv, stp="auto", adaptive=False)
    np.testing.assert_allclose(a.points, b.points, atol=1e-6, rtol=0)


def test_a_real_hole_still_splits_and_is_reported_with_its_cause(sphere20):
    pts = sphere20.points
    hole = np.hypot(pts[:, 0] - 0.5, pts[:, 1]) < 2.0  # a 4 mm wide hole in the middle of the cap
    cloud = jaxplan.PointCloud(pts[~hole], normals=sphere20.normals[~hole])
    path = jaxplan.map_path(cloud, PATTERNS["zigzag"](), stp=0.3)
    assert path.n_segments >= 2
    holes = [g for g in path.gaps if g["cause"] == "hole"]
    assert holes and all(g["cause"] in planner.GAP_CAUSES for g in path.gaps)
    # no waypoint inside the hole (beyond the acceptance radius of a waypoint near the cloud)
    near = max(0.5 * 0.3, planner.NEAR_SPACINGS * planner.SurfaceQuery.of(cloud).mean_spacing)
    assert np.min(np.hypot(path.points[:, 0] - 0.5, path.points[:, 1])) > 2.0 - near - 0.05
    # the unmapped planar waypoints of the hole gaps lie over the hole
    for g in holes:
        uv = path.planar[g["planar_from"]:g["planar_to"] + 1]
        assert np.all(np.hypot(uv[:, 0] - 0.5, uv[:, 1]) < 2.0 + 2 * 0.3)


def test_leaving_the_cloud_is_an_edge_gap(sphere20):
    path = jaxplan.map_path(sphere20, np.array([[0.0, 0.0], [14.0, 0.0]]), stp=0.5, on_gap="stop")
    assert len(path.gaps) == 1 and path.gaps[0]["cause"] == "edge" and path.gaps[0]["resumed_at"] is None
    assert 8.0 < path.points[:, 0].max() < 10.0


def test_check_density_states_what_the_walk_needs(sphere20):
    d = planner.SurfaceQuery.of(sphere20).density
    assert planner.check_density(sphere20, planner.auto_stp(d)) == []
    (warning,) = planner.check_density(sphere20, 0.3)
    assert f"{planner.roi_length(d):.3g} mm" in warning and "bridge holes" in warning
    assert d * planner.roi_length(d) ** 2 / 2 == pytest.approx(planner.ROI_FALLBACK_POINTS)
    spacing = planner.SurfaceQuery.of(sphere20).mean_spacing
    with pytest.raises(JaxplanError, match="too sparse"):
        planner.check_density(sphere20, 0.2 * spacing)
    path = jaxplan.map_path(sphere20, PATTERNS["spiral"](), stp=0.3)
    assert path.metrics["warnings"] == [warning]


# ------------------------------------------------------------------------- geodesic
@pytest.fixture(scope="module")
def analytic():
    """The analytic surfaces with their graphs, and the stp (mm) their geodesic runs take: the cosine surface at 80
    points/mm² at stp 0.5 mm, the semi-ellipsoid at 20 points/mm² at stp 1.0 mm (the same points per ROI as 80
    points/mm² at 0.5 mm): the compiled geodesic walk of the cosine surface's run (16,384 point rows, 512 slots),
    where 40 points/mm² at 0.7 mm compiled one of its own (32,768 rows)."""
    return {"cosine": (canon.analytic80("cosine"), cosine_graph(), 0.5),
            "ellipsoid": (canon.semi_ellipsoid(), ellipsoid_graph(), 1.0)}


def _deviation(path, graph):
    ref = geodesic_polygon(graph, path.planar, path.steps, path.turns)
    return float(np.max(np.linalg.norm(path.points - ref[path.source], axis=1)))


def test_reference_is_a_geodesic_polygon_on_the_sphere():
    """The ODE reference itself: on a sphere a straight run is a great circle (its plane holds the centre)."""
    from geodesic_reference import Graph

    r = 10.0
    w = lambda x, y: r * r - x * x - y * y
    g = Graph(lambda x, y: np.sqrt(w(x, y)), lambda x, y: -x / np.sqrt(w(x, y)), lambda x, y: -y / np.sqrt(w(x, y)),
              lambda x, y: -1 / np.sqrt(w(x, y)) - x * x / w(x, y) ** 1.5, lambda x, y: -x * y / w(x, y) ** 1.5,
              lambda x, y: -1 / np.sqrt(w(x, y)) - y * y / w(x, y) ** 1.5)
    planar, steps, turns = patterns.resample(np.array([[1.0, -3.0], [3.0, 4.0]]), 0.5)
    ref = geodesic_polygon(g, planar, steps, turns)
    normal = np.cross(ref[0], ref[-1])
    assert np.max(np.abs(ref @ normal / np.linalg.norm(normal))) < 1e-8
    assert np.max(np.abs(np.linalg.norm(ref, axis=1) - r)) < 1e-9


@pytest.mark.parametrize("surface", ["cosine", "ellipsoid"])
def test_geodesic_runs_follow_the_exact_geodesic_polygon(analytic, surface):
    cloud, graph, stp = analytic[surface]
    uv = PATTERNS["spiral"]()
    geo = jaxplan.map_path(cloud, uv, stp=stp, method="geodesic")
    assert geo.method == "geodesic" and geo.n_segments == 1 and not geo.gaps
    assert _chord_and_corner_errors(geo)[0] <= 1e-4  # the same exact chords
    dev = _deviation(geo, graph)
    assert dev < 0.1
    if surface == "cosine":  # Eq. (4)'s straightest chord is not a geodesic on an unevenly curved surface
        conf = jaxplan.map_path(cloud, uv, stp=stp)
        assert _deviation(conf, graph) > 10 * dev


def test_geodesic_error_is_second_order_in_the_step(analytic):
    """The deviation from the exact polygon falls about 4x when stp halves, at 80 points/mm² (cosine
    surface): at stp 0.25 the ROI is held at its density minimum, and its quadric's tangent plane
    alone (a tilt of third derivatives x ROI size², not shrinking with stp) fell only 2.3x; the
    cubic tangent plane of ``kernels.step.tangent_slope`` restores the second order (4.0x here,
    3.6-5.1x over seeds 1-3)."""
    cloud, graph, _ = analytic["cosine"]
    uv = PATTERNS["spiral"]()
    d = [_deviation(jaxplan.map_path(cloud, uv, stp=s, method="geodesic"), graph) for s in (0.5, 0.25)]
    assert d[0] < 0.1 and d[0] / d[1] >= 3.3


def test_cubic_tangent_plane_is_exact_on_a_cubic():
    """``cubic_slope_at_origin`` recovers the slope at the origin of a cubic graph from points ahead of
    it only (the walk's one-sided disc); the quadric fitted to the same points is tilted by ~D3 L²."""
    import jax.numpy as jnp

    from jaxplan.kernels import quadric as qd

    rng = np.random.default_rng(0)
    xy = rng.uniform([0.0, -0.8], [1.6, 0.8], size=(40, 2))
    f = lambda x, y: 0.3 * x - 0.2 * y + 0.4 * x * x - 0.3 * x * y + 0.5 * x ** 3 - 0.7 * x * x * y + 0.2 * y ** 3
    local = jnp.asarray(np.c_[xy, f(xy[:, 0], xy[:, 1])], jnp.float32)
    w = jnp.ones(40)
    fx, fy = (float(v) for v in qd.cubic_slope_at_origin(local, w))
    assert abs(fx - 0.3) < 2e-3 and abs(fy + 0.2) < 2e-3
    gx, gy = (float(v) for v in qd.gradient(qd.fit(local, w), jnp.float32(0.0), jnp.float32(0.0)))
    assert max(abs(gx - 0.3), abs(gy + 0.2)) > 0.05  # the quadric's tilt that the cubic removes


def test_geodesic_is_differentiable_like_conformal(sphere20):
    import jax
    import jax.numpy as jnp

    from jaxplan.kernels import step as ks

    index = planner.as_index(sphere20, 0.5)
    p0, n0, _ = planner.snap(index, np.array([[0.0, 0.0, 10.0]]))
    o = index.origin
    f = lambda grid, t, m: ks.step(grid, index.cap, jnp.asarray(p0[0] - o, jnp.float32), jnp.array([1.0, 0, 0]),
                                   jnp.asarray(n0[0], jnp.float32), jnp.asarray(p0[0] - o - [0.5, 0, 0], jnp.float32),
                                   jnp.array(True), t, jnp.float32(0.5), method=m)[0][1]
    for m in ("conformal", "geodesic"):
        # forward mode, jitted: one cheap compile (reverse mode through the solver loops compiles for minutes); the
        # grid an argument, not a constant of the compiled function (XLA folded the gathers from its 16,384 constant
        # points for 3-7 minutes at load ~13: BENCHMARKS.md, issue 30, branch i30suite)
        g = jax.jit(lambda grid, t: jax.jvp(lambda s: f(grid, s, m), (t,), (jnp.ones_like(t),))[1])(  # noqa: B023
            index.grid, jnp.float32(0.3))
        # y of the next point moves by about stp per radian of turn
        assert np.isfinite(float(g)) and 0.3 < float(g) < 0.7


def test_cli_geodesic_method_warning_and_gap_causes(tmp_path, capsys):
    from jaxplan.cli.main import main

    cloud = tmp_path / "sphere.ply"
    jaxplan.save_cloud(cloud, canon.sphere20())
    out = tmp_path / "g.csv"
    assert main(["map", str(cloud), "--pattern", "zigzag", "--spacing", "1.5", "--length", "30", "--width", "4",
                 "--stp", "0.3", "--method", "geodesic", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "jaxplan: warning: stp 0.3 mm is short" in cap.err
    m = json.loads(out.with_suffix(".json").read_text())
    assert m["gaps"] and {g["cause"] for g in m["gaps"]} == {"edge"}  # the 30 mm passes leave the cap
    assert "gap(s) where the path left the cloud: edge at planar" in cap.out
    assert m["warnings"] and "short" in m["warnings"][0]


def test_cli_reports_a_hole_in_the_json_and_the_summary(tmp_path, capsys, sphere20):
    """A real hole: the CLI's summary and the JSON name it (cause ``hole``), the path resumes after it."""
    from jaxplan.cli.main import main

    pts = sphere20.points
    keep = np.hypot(pts[:, 0] - 0.5, pts[:, 1]) >= 2.0
    cloud = tmp_path / "holed.ply"
    jaxplan.save_cloud(cloud, jaxplan.PointCloud(pts[keep], normals=sphere20.normals[keep]))
    out = tmp_path / "h.csv"
    assert main(["map", str(cloud), "--pattern", "zigzag", "--spacing", "1.5", "--length", "11", "--width", "11",
                 "--stp", "0.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    m = json.loads(out.with_suffix(".json").read_text())
    holes = [g for g in m["gaps"] if g["cause"] == "hole"]
    assert holes and all(g["resumed_at"] is not None for g in holes)
    assert "hole at planar" in text


def test_pack_keeps_the_kept_rows_in_order_and_flags_overflow():
    import jax.numpy as jnp

    from jaxplan.kernels import walk as walk_kernel

    rng = np.random.default_rng(3)
    loc = rng.normal(size=(200, 3)).astype(np.float32)
    keep = rng.uniform(size=200) < 0.3
    out, valid, over = walk_kernel.pack(jnp.asarray(loc), jnp.asarray(keep), 96)
    n = int(keep.sum())
    assert n <= 96 and not bool(over)
    np.testing.assert_array_equal(np.asarray(valid), np.arange(96) < n)
    np.testing.assert_array_equal(np.asarray(out)[:n], loc[keep])
    assert np.all(np.asarray(out)[n:] == 0)
    out, valid, over = walk_kernel.pack(jnp.asarray(loc), jnp.asarray(keep), n - 5)
    assert bool(over) and bool(np.all(valid))
    np.testing.assert_array_equal(np.asarray(out), loc[keep][: n - 5])


def test_lower_bound_is_numpys_searchsorted():
    """The packing's two-stage search (:func:`kernels.walk.lower_bound`) gives numpy's left ``searchsorted``
    (clipped to the last row) on running counts of any length, block-aligned or not, empty, full or sparse."""
    import jax
    import jax.numpy as jnp

    from jaxplan.kernels import walk as walk_kernel

    rng = np.random.default_rng(5)
    search = jax.jit(jax.vmap(walk_kernel.lower_bound, in_axes=(0, None)))
    for k in (1, 33, 1000, 1024):
        count = np.cumsum(rng.uniform(size=(5, k)) < np.array([0.0, 0.1, 0.5, 0.9, 1.0])[:, None], axis=1)
        s = np.arange(k + 40, dtype=np.int32)
        want = np.minimum([np.searchsorted(c, s, side="left") for c in count], k - 1)
        np.testing.assert_array_equal(np.asarray(search(jnp.asarray(count, jnp.int32), jnp.asarray(s))), want)


def test_laid_out_gather_is_the_searched_gather():
    """The gather laid out once per cloud (``Grid.block_rows``, :func:`kernels.neighbors.block_layout`) returns
    the 27-cell search's rows and slots, for queries near the surface (occupied cells), in the empty cells
    around it (the search's fallback) and far away (none), capped (a dense cloud whose cells exceed the cap)
    and uncapped."""
    import jax

    from jaxplan import surface_index as si
    from jaxplan.kernels import neighbors

    cloud = canon.semi_ellipsoid(density=80.0)
    rng = np.random.default_rng(2)
    for cell, capped in ((0.65, True), (0.5, False), (2.0, True)):
        grid, cap, _ = si.build_grid(cloud.points, cloud.points.mean(axis=0), cell, capped=capped)
        assert grid.block_rows is not None and grid.block_rows.shape[1] == grid.slots.shape[0]
        n = len(cloud.points)
        near = np.asarray(grid.points)[rng.choice(n, 400, replace=False)]
        q = np.concatenate([near + rng.normal(0.0, cell, near.shape), rng.uniform(-9, 9, (100, 3))]).astype(np.float32)
        f = jax.jit(jax.vmap(neighbors.gather_rows, in_axes=(None, 0, None)), static_argnums=2)
        laid = [np.asarray(a) for a in f(grid, q, cap)]
        searched = [np.asarray(a) for a in f(neighbors.searched(grid), q, cap)]
        np.testing.assert_array_equal(laid[1], searched[1])
        np.testing.assert_array_equal(laid[0], searched[0])
        assert 0 < laid[1].any(axis=1).sum() < len(q)
        if cell == 2.0:
            assert np.asarray(grid.counts).max() > cap  # (subsampled cells: the cap holds in the layout too)


@pytest.mark.parametrize("dilated", [True, False])
def test_dilated_layout_gives_the_searched_rows_in_empty_cells(monkeypatch, dilated):
    """The gather laid out for the 3x3x3 dilation of the occupied cells (``Grid.block_keys``) returns the 27-cell
    search's rows and slots for queries in empty cells beside the surface (some rows), in the cells just outside
    the grid (its padded keys; a key of the unpadded grid there would alias another cell) and far from it (no
    row), with no ``lax.cond`` in the batched gather; above ``LAYOUT_DILATED_MAX`` the grid lays out its occupied
    cells only (the same rows, a ``cond``) and a batched step searches (``neighbors.batchable``)."""
    import jax

    from jaxplan import surface_index as si
    from jaxplan.kernels import neighbors

    if not dilated:
        monkeypatch.setattr(si, "LAYOUT_DILATED_MAX", 0)
    cloud = canon.semi_ellipsoid()
    cell = 1.3
    grid, cap, _ = si.build_grid(cloud.points, cloud.points.mean(axis=0), cell)
    assert (grid.block_keys is not None) == dilated and grid.block_rows is not None
    dims, lo = np.asarray(grid.dims), np.asarray(grid.lo)
    keys = np.asarray(grid.keys)
    occ = keys[keys < 2**31 - 1]
    ijk = np.stack([occ % dims[0], (occ // dims[0]) % dims[1], occ // (dims[0] * dims[1])], axis=1)
    dil = neighbors.dilation(occ, dims)
    assert len(dil) > 2 * len(occ)  # (a surface: its dilation is a few times its cells)
    empty = dil[~np.isin(neighbors.padded_keys(dil, dims), neighbors.padded_keys(ijk, dims))]
    outside = empty[np.any((empty < 0) | (empty >= dims), axis=1)]
    assert len(outside) > 0
    rng = np.random.default_rng(4)
    far = rng.uniform(lo - 5 * cell, lo + (dims + 5) * cell, (300, 3))
    q = np.concatenate([(c + rng.uniform(0.05, 0.95, c.shape)) * cell + lo for c in (empty, outside, ijk)] + [far])
    f = jax.jit(jax.vmap(neighbors.gather_rows, in_axes=(None, 0, None)), static_argnums=2)
    laid = [np.asarray(a) for a in f(neighbors.batchable(grid), q.astype(np.float32), cap)]
    want = [np.asarray(a) for a in f(neighbors.searched(grid), q.astype(np.float32), cap)]
    np.testing.assert_array_equal(laid[1], want[1])
    np.testing.assert_array_equal(laid[0], want[0])
    assert laid[1][:len(empty)].any(axis=1).all()  # (every empty dilation cell has an occupied neighbour)
    assert laid[1][len(empty):len(empty) + len(outside)].any(axis=1).all()
    assert not laid[1][-300:][~np.all((far >= lo - cell) & (far < lo + (dims + 1) * cell), axis=1)].any()
    single = str(jax.make_jaxpr(neighbors.gather_rows, static_argnums=2)(grid, q[0].astype(np.float32), cap))
    assert ("cond[" in single) != dilated  # (the occupied cells' layout falls back to the search by a cond)
    assert (neighbors.batchable(grid).block_rows is not None) == dilated


@pytest.mark.parametrize("unit", [1.0, 1.7])
def test_roi_box_holds_every_point_with_a_fit_weight(unit):
    """A candidate outside :func:`kernels.walk.roi_box` has weight 0 at every ROI level (so packing only the
    box's points changes no fit), and the box is tight: points just inside its faces can weigh > 0."""
    import jax.numpy as jnp

    from jaxplan.kernels import walk as walk_kernel

    rng = np.random.default_rng(5)
    loc = rng.uniform([-1.0, -1.2, -2.0], [3.0, 1.2, 2.0], size=(20000, 3)) * unit
    valid = np.ones(len(loc), bool)
    box = np.asarray(walk_kernel.roi_box(jnp.asarray(loc), jnp.asarray(valid), unit))
    weights = [np.asarray(walk_kernel.level_weights(jnp.asarray(loc), jnp.asarray(valid), g * unit,
                                                    walk_kernel.BAND * unit)) for g in walk_kernel.GROWTH]
    for w in weights:
        assert np.all(w[~box] == 0)
    assert np.any(weights[-1][box] > 0)
    # its faces: 0.1 % beyond where the largest level's weights reach 0 (1.001 times the zero-weight box)
    g = max(walk_kernel.GROWTH) * unit
    edge = np.array([[-0.25 * g * 0.999, 0, 0], [-0.25 * g * 1.002, 0, 0], [0.5 * g, 0.375 * g * 1.002, 0],
                     [0.5 * g, 0, 1.5 * walk_kernel.BAND * unit * 0.999]])
    inside = np.asarray(walk_kernel.roi_box(jnp.asarray(edge), jnp.ones(4, bool), unit))
    np.testing.assert_array_equal(inside, [True, False, False, True])


def test_cholesky_solve_matches_lapack():
    import jax.numpy as jnp

    from jaxplan.kernels import quadric

    rng = np.random.default_rng(7)
    for n in (6, 10):
        a = rng.normal(size=(40, n))
        m = a.T @ a + 1e-3 * np.eye(n)
        b = rng.normal(size=n)
        x = np.asarray(quadric.solve_spd(jnp.asarray(m, jnp.float32), jnp.asarray(b, jnp.float32)))
        ref = np.linalg.solve(m, b)
        assert np.abs(x - ref).max() <= 1e-3 * np.abs(ref).max()


@pytest.mark.parametrize("method,most", [("conformal", 3500), ("geodesic", 2000)])
def test_heading_solve_holds_each_loop_body_once(method, most):
    """The heading's loops (the chord radius's Newton steps, the multisection's rounds) are loops in the program,
    not unrolled copies: XLA compiles every copy of a candidate evaluation again, in every walk, diff and fill
    program; unrolled, each heading lowered to more than twice the bound (BENCHMARKS.md, issue 30, branch
    i30c)."""
    import re

    import jax
    import jax.numpy as jnp

    from jaxplan.kernels import quadric, step

    q = quadric.Quadric(jnp.array([0.1, 0.05, 0.0, 0.0, 0.0, 0.0], jnp.float32), jnp.zeros(2, jnp.float32),
                        jnp.ones(2, jnp.float32))
    f = jax.jit(lambda q, p, t: step.heading(q, p, t, 1.0, 1.0, method, "exact")[1])
    text = f.lower(q, jnp.array([-1.0, 0.0, 0.0], jnp.float32), jnp.float32(0.3)).as_text()
    assert "stablehlo.while" in text
    assert len(re.findall(r"= stablehlo\.", text)) <= most


@pytest.mark.parametrize("method", ["conformal", "geodesic"])
def test_batched_heading_writes_its_loops_out(method):
    """``unroll=True`` (a batched step: walk_chunk's batched walk, the fill's rows) writes the heading's loops out:
    under jaxplan's XLA option XLA:CPU would compile a loop there into a small call off its thread pool
    (tests/test_planner.py::test_one_kernel_walk_is_the_op_by_op_walk); the heading is the rolled one's to float
    rounding."""
    import jax
    import jax.numpy as jnp

    from jaxplan.kernels import quadric, step

    q = quadric.Quadric(jnp.array([0.1, 0.05, 0.0, 0.0, 0.0, 0.0], jnp.float32), jnp.zeros(2, jnp.float32),
                        jnp.ones(2, jnp.float32))
    args = (q, jnp.array([-1.0, 0.0, 0.0], jnp.float32), jnp.float32(0.3))
    f = {u: jax.jit(lambda q, p, t, u=u: step.heading(q, p, t, 1.0, 1.0, method, "exact", unroll=u)[1])
         for u in (False, True)}
    assert "stablehlo.while" not in f[True].lower(*args).as_text()
    np.testing.assert_allclose(f[True](*args), f[False](*args), atol=1e-6)
