"""Direct zigzag generation on wounds (paper Section 2.2.1), against truth. Lengths in mm."""

import math

import numpy as np
import pytest

from jaxplan import fill as W
from jaxplan.cloud import PointCloud
from jaxplan.config import FillConfig
from jaxplan.errors import JaxplanError
from jaxplan.fill.batch import row_chunks, step_batch
from jaxplan.fill.field import signed_geodesic_field
from jaxplan.fill.passes import drop_hairpins

WIDTH = 0.5
CFG = FillConfig()


def flat_disc_cloud(R=5.0, pitch=0.25, size=8.0, seed=0):
    rng = np.random.default_rng(seed)
    g = np.arange(-size, size, pitch) + pitch / 2
    X, Y = np.meshgrid(g, g)
    xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.5, 0.5, (X.size, 2)) * pitch
    lab = (np.hypot(*xy.T) < R).astype(int)
    return PointCloud(np.c_[xy, np.zeros(len(xy))], fields={"label": lab})


def ideal_coverage(R, w, ls, ind, cell=0.01):
    """Coverage of a disc by ideal straight passes at v = k ls (and at the indented
    outline when the last one stops short of it by > ls/4), clipped to the indented
    circle, with chord connectors: evaluated on an exact raster of the disc."""
    r_in = R - ind
    ks = np.arange(-math.floor(r_in / ls), math.floor(r_in / ls) + 1)
    vs = list(ks * ls)
    if r_in - vs[-1] > 0.25 * ls:
        vs = [-r_in] + vs + [r_in]
    g = np.arange(-R, R, cell) + cell / 2
    X, Y = np.meshgrid(g, g)
    inside = np.hypot(X, Y) < R
    cov = np.zeros_like(inside)
    ends = []
    for v in vs:
        c = math.sqrt(max(r_in**2 - v**2, 0.0))
        dx = np.clip(np.abs(X) - c, 0, None)
        cov |= dx**2 + (Y - v) ** 2 <= (w / 2) ** 2
        ends.append((c, v))
    for (c0, v0), (c1, v1) in zip(ends[:-1], ends[1:]):  # connectors, on both sides (the zigzag alternates)
        for s in (1, -1):
            a, b = np.array([s * c0, v0]), np.array([s * c1, v1])
            d = b - a
            t = np.clip(((X - a[0]) * d[0] + (Y - a[1]) * d[1]) / max(d @ d, 1e-12), 0, 1)
            cov |= (X - a[0] - t * d[0]) ** 2 + (Y - a[1] - t * d[1]) ** 2 <= (w / 2) ** 2
    return (cov & inside).sum() / inside.sum()


@pytest.fixture(scope="module")
def disc_plan():
    cloud = flat_disc_cloud()
    [plan] = W.plan_wound(cloud, width=WIDTH, point_space=1.0)
    return plan


def test_flat_disc_pass_spacing_equals_line_space(disc_plan):
    passes = disc_plan.passes()
    # the regular passes (not the extra ones on the indented outline) are line_space apart
    mids = np.array([np.median(disc_plan.wound.region.to_uv(p)[:, 1]) for p in passes])
    gaps = np.diff(np.sort(mids))
    regular = gaps[gaps > 0.75 * WIDTH]
    assert np.allclose(regular, WIDTH, atol=0.02 * WIDTH)
    assert disc_plan.metrics["pass_spacing"]["mean"] == pytest.approx(WIDTH, rel=0.05)


def test_flat_disc_coverage_matches_analytic(disc_plan):
    m = disc_plan.metrics
    assert m["area_mm2"] == pytest.approx(math.pi * 25, rel=0.015)
    ideal = ideal_coverage(5.0, WIDTH, WIDTH, WIDTH / 2)
    # perimeter loop + zigzag: at least the target, within 1 % of the ideal zigzag
    assert ideal > 0.99 and m["coverage"] >= 0.99
    assert m["coverage"] == pytest.approx(ideal, abs=0.01)
    assert m["gap_area_mm2"] < 0.01 * m["area_mm2"]
    assert m["min_indent_margin_mm"] > -CFG.inside_tol * WIDTH
    assert m["n_strokes"] == 2  # the perimeter loop, then one continuous zigzag
    assert np.all(disc_plan.pass_id[disc_plan.stroke == disc_plan.stroke[0]] == -1)


def test_coverage_map_matches_the_metrics(disc_plan):
    cm, m = disc_plan.coverage_map, disc_plan.metrics
    a = cm["cell"] ** 2
    ins, cov, f = cm["grid_inside"], cm["grid_covered"], cm["grid_factor"]
    assert ins.shape == (len(cm["grid_u"]), len(cm["grid_v"])) == cov.shape == f.shape
    assert np.sum(f[ins]) * a == pytest.approx(m["area_mm2"], rel=1e-9)
    assert np.sum(f[ins & ~cov]) * a == pytest.approx(m["gap_area_mm2"], rel=1e-9)
    assert np.sum(f[~ins & cov]) * a == pytest.approx(m["overfill_area_mm2"], rel=1e-9)


def test_flat_disc_without_perimeter_is_one_zigzag_with_scalloped_edge():
    [plan] = W.plan_wound(flat_disc_cloud(), width=WIDTH, point_space=1.0, perimeter=False)
    m = plan.metrics
    assert m["n_strokes"] == 1 and np.all(plan.pass_id >= 0)
    # alternate pass ends without connectors leave the edge band scalloped
    assert 0.95 < m["coverage"] < 0.99


def test_every_waypoint_has_a_unit_normal(disc_plan):
    n = disc_plan.normals
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(n[:, 2] > 0.99)


@pytest.fixture(scope="module")
def murine_plans():
    """The murine back of the golden record (tests/golden/record.py: 6 points/mm², noise 0.02 mm, width 0.5 mm):
    the same plan as test_golden.py's, so that the suite compiles its kernel shapes once."""
    import sys
    from pathlib import Path

    from jaxplan.murine import murine_back

    sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))
    import record

    cloud, info = murine_back(**record.MURINE)
    return cloud, info, W.plan_wound(cloud, width=record.WIDTH)


def test_murine_waypoints_inside_indented_outline_and_on_surface(murine_plans):
    from jaxplan.murine import surface_z

    cloud, info, plans = murine_plans
    assert [p.wound.label for p in plans] == [1, 2, 3, 4]
    for p in plans:
        assert p.skipped is None
        sdf = p.wound.region.sdf_at(p.points)
        assert sdf.min() >= p.params.indentation - CFG.inside_tol * WIDTH
        # on the true surface, within a tolerance set by the noise (0.02 mm) and the point spacing
        dz = np.abs(p.points[:, 2] - surface_z(p.points[:, 0], p.points[:, 1]))
        assert np.percentile(dz, 99) < 0.15
        truth = {w["label"]: w["area_mm2"] for w in info["wounds"]}[p.wound.label]
        assert p.metrics["area_mm2"] == pytest.approx(truth, rel=0.03)
        # measured 0.995-0.997 on this sparse (2 points/mm^2) noisy model (0.959-0.986 before the passes
        # were put on their level sets)
        assert p.metrics["coverage"] >= 0.99


def test_murine_conformal_fill_beats_projected_zigzag(murine_plans):
    """The naive bounding-box zigzag projected along the mean normal covers measurably less."""
    _, _, plans = murine_plans
    for p in plans[:2]:  # the two deepest (most curved) wounds
        q = W.plan_projection(p.wound, point_space=p.params.point_space, line_space=p.params.line_space,
                              indentation=p.params.indentation, width=p.params.width)
        assert p.metrics["coverage"] > q.metrics["coverage"] + 0.03  # measured +7.6 and +4.2 points


def test_batch_equals_one_by_one(murine_plans):
    cloud, _, plans = murine_plans
    wounds, _ = W.select_wounds(cloud)
    single = W.plan_wounds([wounds[2]], width=WIDTH, metrics=False)[0]
    assert len(single.points) == len(plans[2].points)
    # the batch's step calls are padded to other row counts than the single wound's, so XLA sums the ROI's
    # tapered fit weights (kernels.walk.roi_levels) in another order: float32 roundings that the walk carries
    # along a pass. Measured on this model: 1.3e-3 mm at most on this wound, 0.0185 mm on wounds[0], and
    # wounds[1] planned alone has one waypoint fewer; with hard ROI masks (before the weights) 1e-4 mm held.
    assert np.allclose(single.points, plans[2].points, atol=5e-3)


# ------------------------------------------------------------------ bad input
def test_empty_selection():
    cloud = flat_disc_cloud()
    empty = PointCloud(cloud.points, fields={"label": np.zeros(len(cloud), int)})
    with pytest.raises(JaxplanError, match="no wound points"):
        W.plan_wound(empty)
    with pytest.raises(JaxplanError, match="no per-point field"):
        W.plan_wound(cloud, labels="tissue")


def test_wound_smaller_than_filament():
    cloud = flat_disc_cloud(R=0.6)
    with pytest.raises(JaxplanError, match="smaller than the filament|no wound found|larger than"):
        W.plan_wound(cloud, width=1.5, point_space=1.0)


def test_line_space_limits():
    cloud = flat_disc_cloud()
    with pytest.raises(JaxplanError, match="smaller than half the filament"):
        W.plan_wound(cloud, width=0.5, line_space=0.2)
    with pytest.raises(JaxplanError, match="larger than wound"):
        W.plan_wound(cloud, width=0.5, line_space=20.0, point_space=1.0)


def test_touching_wounds_split_and_holes(tmp_path):
    # two discs 0.6 mm apart in a wound-only cloud: two wounds, two paths, none crossing
    pts = flat_disc_cloud(R=3.0, size=3.2).points
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < 3.0]
    both = np.r_[pts - [3.3, 0, 0], pts + [3.3, 0, 0]]
    wounds, _ = W.select_wounds(PointCloud(both))
    assert len(wounds) == 2
    plans = W.plan_wounds(wounds, width=WIDTH, point_space=1.0)
    for p, sign in zip(sorted(plans, key=lambda p: p.wound.centroid[0]), (-1, 1)):
        assert np.all(np.sign(p.points[:, 0]) == sign)
        assert p.wound.region.sdf_at(p.points).min() >= WIDTH / 2 - CFG.inside_tol * WIDTH


def test_cli_writes_outputs(tmp_path):
    import json

    from jaxplan.cli.main import main
    from jaxplan.io import save_cloud

    path = tmp_path / "disc.ply"
    save_cloud(path, flat_disc_cloud())
    out = tmp_path / "out"
    assert main(["wound", str(path), "--width", "0.5", "--point-space", "1.0", "--out", str(out)]) == 0
    m = json.loads((out / "wound_1.json").read_text())
    for key in ("area_mm2", "coverage", "gap_area_mm2", "overfill_area_mm2", "n_waypoints", "n_passes",
                "line_space", "point_space", "time_s"):
        assert key in m
    rows = (out / "wound_1.csv").read_text().splitlines()
    assert rows[0] == "x,y,z,nx,ny,nz,layer,pass,stroke" and len(rows) == m["n_waypoints"] + 1
    assert (out / "wound_1.png").stat().st_size > 1000
    assert json.loads((out / "summary.json").read_text())["n_wounds"] == 1
    assert main(["wound", str(path), "--labels", "nope", "--out", str(out)]) == 2


@pytest.mark.parametrize("method", ["sweep", "heat"])
def test_signed_geodesic_field_on_a_cylinder_is_the_arc_distance(method):
    """The distance field behind the passes, against the analytic geodesic distance on a
    cylinder z = sqrt(R^2 - v^2) from its crest line v = 0: R asin(v / R), signed."""
    R, pitch = 10.0, 0.1
    v = np.arange(-60, 61) * pitch
    u = np.arange(0, 80) * pitch
    height = np.broadcast_to(np.sqrt(R**2 - v**2), (len(u), len(v))).copy()
    row = 60  # v = 0
    D = signed_geodesic_field(height, pitch, row, method=method)
    truth = R * np.arcsin(v / R)[None, :]
    inner = slice(10, -10)  # the heat method is least accurate at the raster's border
    assert np.all(D[:, row] == 0.0)
    err = np.abs(D - truth)[inner]
    assert err.mean() < 0.003 and err.max() < 0.01  # measured 0.0007 / 0.0041
    # no jump across the source line: the two sides mirror each other
    assert np.abs(D[inner, row + 5] + D[inner, row - 5]).max() < 0.005


def test_curved_wound_coverage_meets_the_target():
    """A disc-shaped wound on the paper's semi-ellipsoid (11:10:9 mm): the fill covers >= 99 %
    with gaps under 1 % (at 25 points/mm²: measured 99.25 %; 98.5 % with the walked waypoints as they came out of
    the walk, 98.7 % with the heat-method field's source-line offset left in). At 16 points/mm², the flat disc's
    density, the merged surface is the grid class of the flat disc's fill (16,384 rows, 256 slots at its stp of
    0.8 mm): no walk or step program of its own (25 points/mm² was a class of 512 slots)."""
    from jaxplan import surfaces

    cloud = surfaces.make_surface("semi-ellipsoid", density=16.0)
    lab = (np.hypot(cloud.points[:, 0], cloud.points[:, 1]) < 8.0).astype(int)
    [p] = W.plan_wound(PointCloud(cloud.points, normals=cloud.normals, fields={"label": lab}), width=WIDTH)
    m = p.metrics
    assert m["coverage"] >= 0.99 and m["gap_area_mm2"] < 0.01 * m["area_mm2"]
    assert m["min_indent_margin_mm"] >= -CFG.inside_tol * WIDTH
    # passes stay line_space apart on the surface
    assert m["pass_spacing"]["mean"] == pytest.approx(WIDTH, rel=0.02) and m["pass_spacing"]["cv"] < 0.05


def test_hairpins_are_dropped_and_smooth_passes_kept():
    """A pass that runs past a notch of its level set and back (a fold) loses the fold's waypoint;
    a pass that turns gently (a circle walked in 36 steps) keeps every waypoint."""
    fold = np.array([[0.0, 0, 0], [0.4, 0, 0], [0.9, 0.05, 0], [0.6, 0.03, 0], [1.0, 0.0, 0], [1.4, 0, 0]])
    out = drop_hairpins(fold)
    assert len(out) == len(fold) - 1 and not np.any(np.all(out == fold[2], axis=1))
    assert np.all(np.diff(out[:, 0]) > 0)  # the pass runs one way again
    a = np.linspace(0, 2 * np.pi, 37)
    circle = np.c_[np.cos(a), np.sin(a), 0 * a]
    assert np.array_equal(drop_hairpins(circle), circle)


def test_step_rows_run_in_chunks_each_row_its_own_step():
    """A set of at most FillConfig.step_min_rows rows runs as one call of that many rows, a larger one as calls of
    FillConfig.step_chunk_rows rows (the last padded): at most two row classes whatever the row count. Every row
    still gets its own step: on the tilted plane z = 0.2 x, a straight step of stp from (x0, y0) along +x lands
    at chord stp along the plane, x0 + stp / sqrt(1.04), whatever the call it ran in. (The plane's 10,000 points
    at stp 0.8 are the grid class of the flat disc's fill: no compile of its own.)"""
    from jaxplan import planner

    g = np.arange(-10.0, 10.0, 0.2)
    X, Y = np.meshgrid(g, g)
    cloud = PointCloud(np.c_[X.ravel(), Y.ravel(), 0.2 * X.ravel()])
    index = planner.SurfaceIndex.build(cloud, 0.8)
    for cfg in (CFG, CFG.replace(step_min_rows=8, step_chunk_rows=64)):
        small, big = cfg.step_min_rows, cfg.step_chunk_rows
        for b in (1, small, small + 1, big + 1, 3 * big + 7):
            chunks = row_chunks(b, cfg)
            assert chunks[0][0] == 0 and chunks[-1][1] == b and all(c[1] == d[0] for c, d in zip(chunks, chunks[1:]))
            assert all(p >= e - s > 0 for s, e, p in chunks)
            assert [p for _, _, p in chunks] == ([small] if b <= small else [big] * -(-b // big))
    b = CFG.step_chunk_rows + 150
    rng = np.random.default_rng(3)
    xy = rng.uniform(-7.0, 7.0, (b, 2))
    P = np.c_[xy, 0.2 * xy[:, 0]]
    n = np.array([-0.2, 0.0, 1.0]) / math.sqrt(1.04)
    t = np.array([1.0, 0.0, 0.2]) / math.sqrt(1.04)
    stp = rng.uniform(0.5, 0.8, b)
    x, nx, ok = step_batch(index, P, np.tile(t, (b, 1)), np.tile(n, (b, 1)), P, np.zeros(b, bool),
                            np.zeros(b), stp, CFG)
    assert ok.all()
    np.testing.assert_allclose(x, P + stp[:, None] * t, atol=2e-4)
    np.testing.assert_allclose(nx, np.tile(n, (b, 1)), atol=1e-4)


def test_short_point_space_on_a_noisy_cloud_uses_the_adaptive_roi():
    """A step short for the cloud (the paper's stp x stp/2 ROI holds ~2 points) on a noisy wavy bowl: the fill's
    steps fit their quadrics over the fallback ROI, as the mapping walk does (issue 15), instead of failing
    ("the initial dot array could not be walked" before); every waypoint lies on the surface and the passes
    stay line_space apart. (Its 128 gathered slots, density x stp², are its own walk class: the sparse ROI this
    test needs is what sets them; at 80 points/mm², the 256 slots of the other fills, it passes with the fallback
    ROI turned off, so it would no longer test it.)"""
    rng = np.random.default_rng(3)
    half, density, noise = 4.5, 40.0, 0.02
    n = int(density * (2 * half) ** 2)
    xy = rng.uniform(-half, half, (n, 2))
    r = np.hypot(*xy.T)
    truth = lambda x, y: -1.2 * np.exp(-(np.hypot(x, y) / 2.5) ** 2) + 0.2 * np.cos(x)  # noqa: E731
    cloud = PointCloud(np.c_[xy, truth(*xy.T) + rng.normal(0, noise, n)], fields={"label": (r < 3.0).astype(int)})
    (plan,) = W.plan_wound(cloud, width=0.4, point_space=0.3, line_space=0.4, progress=False)
    assert not plan.skipped
    assert plan.metrics["coverage"] > 0.97
    off = np.abs(plan.points[:, 2] - truth(plan.points[:, 0], plan.points[:, 1]))
    assert np.percentile(off, 99) < 4 * noise
    spacing = plan.metrics["pass_spacing"]
    assert abs(spacing["mean"] - 0.4) < 0.04 and spacing["cv"] < 0.15


def _rdp(poly, tol, max_len, i=0, j=None, keep=None):
    """Ramer-Douglas-Peucker, depth first, written plainly (the reference of geom.simplify)."""
    j = len(poly) - 1 if j is None else j
    keep = {0, len(poly) - 1} if keep is None else keep
    if j - i >= 2:
        a, ab = poly[i], poly[j] - poly[i]
        L = math.hypot(*ab)
        d = [abs(ab[0] * (p[1] - a[1]) - ab[1] * (p[0] - a[0])) / L if L > 0 else math.hypot(*(p - a))
             for p in poly[i + 1:j]]
        k = int(np.argmax(d))
        if d[k] > tol or L > max_len:
            m = i + 1 + k if d[k] > tol else (i + j) // 2
            keep.add(m)
            _rdp(poly, tol, max_len, i, m, keep)
            _rdp(poly, tol, max_len, m, j, keep)
    return sorted(keep)


def test_simplify_keeps_the_corners_and_its_guarantees():
    from jaxplan.fill.geom import simplify, simplify_all

    # a square outline (side 4 mm) sampled every 0.05 mm with 2 µm of noise: its corners and nothing else
    # at tol 0.01 mm; with max_len 1.5 mm every side is split once more
    t = np.linspace(0, 4, 81)[:-1]
    sq = np.concatenate([np.c_[t, 0 * t], np.c_[4 + 0 * t, t], np.c_[4 - t, 4 + 0 * t], np.c_[0 * t, 4 - t]])
    sq = np.r_[sq, sq[:1]] + np.random.default_rng(0).normal(0, 0.002, (len(sq) + 1, 2))
    corners = [0, 80, 160, 240, 320]
    assert list(simplify(sq, 0.01, np.inf)) == corners
    kept = simplify(sq, 0.01, 1.5)
    assert set(corners) < set(kept) and len(kept) == 4 * 4 + 1
    for poly, tol, ml in ((sq, 0.01, 1.5), (np.cumsum(np.random.default_rng(1).normal(size=(300, 2)), 0), 0.5, 4.0)):
        kept = simplify(poly, tol, ml)
        assert list(kept) == _rdp(poly, tol, ml)  # breadth first keeps the depth-first set
        for a, b in zip(kept[:-1], kept[1:]):  # every dropped vertex within tol of its chord; no chord too long
            ab = poly[b] - poly[a]
            assert np.hypot(*ab) <= ml
            mid = poly[a + 1:b] - poly[a]
            assert np.all(np.abs(ab[0] * mid[:, 1] - ab[1] * mid[:, 0]) / np.hypot(*ab) <= tol)
    # many polylines in one call: each its own kept set (an empty and a one-point polyline too)
    rng = np.random.default_rng(2)
    polys = [np.cumsum(rng.normal(size=(n, 2)), 0) for n in (50, 0, 1, 2, 3, 200, 7)] + [sq]
    tols, lens = rng.uniform(0.05, 1.0, len(polys)), rng.uniform(1.0, 8.0, len(polys))
    together = simplify_all(polys, tols, lens)
    assert [list(k) for k in together[1:3]] == [[], [0]]
    for q, t, m, k in zip(polys, tols, lens, together):
        if len(q) >= 2:
            assert list(k) == _rdp(q, t, m)


def test_stacked_lookup_is_map_coordinates():
    """The stacked raster lookup of a batch's host stages is each raster's ``map_coordinates`` (order 1,
    mode nearest) bit for bit: inside, on the cell lines, at the edges and far outside."""
    from scipy import ndimage

    from jaxplan.fill.rasters import Stack

    rng = np.random.default_rng(7)
    for _ in range(8):
        r = int(rng.integers(1, 5))
        rs = [rng.normal(size=tuple(rng.integers(1, 40, 2))) * 10.0 ** rng.uniform(-3, 3) for _ in range(r)]
        for a in rs:
            a[rng.random(a.shape) < 0.1] = 0.0
        u0, v0, cell = rng.uniform(-5, 5, r), rng.uniform(-5, 5, r), rng.uniform(0.01, 0.5, r)
        stack = Stack.of(rs, u0, v0, cell)
        ids = rng.integers(0, r, 20000)
        uv = np.c_[rng.uniform(-8, 25, len(ids)), rng.uniform(-8, 25, len(ids))]
        on = rng.random(len(ids)) < 0.3  # exactly on a cell line
        uv[on, 0] = u0[ids[on]] + np.round((uv[on, 0] - u0[ids[on]]) / cell[ids[on]]) * cell[ids[on]]
        got = stack.at(ids, uv)
        for k in range(r):
            m = ids == k
            ref = ndimage.map_coordinates(rs[k], np.stack([(uv[m, 0] - u0[k]) / cell[k], (uv[m, 1] - v0[k]) / cell[k]]),
                                          order=1, mode="nearest")
            assert np.array_equal(got[m].view(np.int64), ref.view(np.int64))  # the same bits, signed zeros too


def test_fill_stages_for_all_wounds_are_each_wounds_alone():
    """The host stages that work on all wounds (or all of a wound's connectors) at once give each wound
    (each connector) what it gets alone, bit for bit: the pass extension, the connectors, the perimeters
    and the strokes (clipping and connectors of all wounds together). (Wounds of 7.6 x 6.6 mm: the batch's field
    raster is the layered cylinder's of tests/test_layers.py, 4 x 128 x 128, no compile of its own.)"""
    from jaxplan.fill import passes, seeds, strokes
    from jaxplan.fill.batch import merged_index, prepare
    from jaxplan.fill.field import Fields

    rng = np.random.default_rng(4)
    wounds = []
    for k in range(3):
        g = np.arange(-4.2, 4.2, 0.29)
        X, Y = np.meshgrid(g, g)
        xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.14, 0.14, (X.size, 2))
        a, b = 3.8 * rng.uniform(0.95, 1.05), 3.3 * rng.uniform(0.95, 1.05)
        r = np.hypot(xy[:, 0] / a, xy[:, 1] / b)
        m = r < 1
        cloud = PointCloud(np.c_[xy[m], -0.6 * (1 - r[m] ** 2) + 0.05 * xy[m, 0]] + [20.0 * k, 0, 0])
        wounds.append(W.select_wounds(cloud, labels="all")[0][0])
    params = [W.resolve_params(w, width=WIDTH) for w in wounds]
    slots = prepare(wounds, params)
    index = merged_index(slots, max(j.params.point_space for j in slots))
    starts, _ = seeds.starts(slots)
    dots, _ = seeds.dot_arrays(index, starts)
    fields = Fields([d.start.slot for d in dots], [d.start.p_init for d in dots], slots[0].config)
    seed_sets, _ = seeds.seed_sets(index, dots, fields)
    pass_sets = passes.march(index, seed_sets, fields)
    assert len(pass_sets) == 3
    together = passes.extend_all(pass_sets, fields)
    grown = 0
    for ps, polys in zip(pass_sets, together):
        alone = passes.extend_all([ps], fields)[0]
        assert len(alone) == len(polys) and all(np.array_equal(x, y) for x, y in zip(alone, polys))
        grown += sum(len(y) - len(x) for x, y in zip(ps.polylines, polys))
    assert grown > 0  # the ends were carried on
    ps = passes.complete(pass_sets[0], fields, WIDTH / 2, together[0])
    j, p = ps.slot, ps.slot.params
    ends = [(q[-1], r[-1]) for q, r in zip(ps.polylines[:-1], ps.polylines[1:])]
    ends += [(q[0], r[0]) for q, r in zip(ps.polylines[:-1], ps.polylines[1:])]
    step = 0.5 * min(p.point_space, p.line_space)
    made = strokes.connectors(j, ends, WIDTH / 2, step, follow=True)
    n = 0
    for (a, b), c in zip(ends, made):
        one = strokes.connector(j, a, b, WIDTH / 2, step, follow=True)
        assert (c is None) == (one is None) and (c is None or np.array_equal(c, one))
        n += c is not None and len(c) > 0
    assert n >= 2  # some connectors have interior points
    # the perimeters, the clipping and the connectors of all three wounds at once: each wound's strokes alone
    done = [passes.complete(q, fields, WIDTH / 2, e) for q, e in zip(pass_sets, together)]
    loops = strokes.perimeters([q.slot for q in done])
    levels = [strokes.pass_level(q.slot.params, bool(lp)) for q, lp in zip(done, loops)]
    built = strokes.build_all(done, loops, levels)
    for q, lp, level, b in zip(done, loops, levels, built):
        alone = strokes.perimeter(q.slot)
        assert len(alone) == len(lp) >= 1 and all(np.array_equal(x, y) for x, y in zip(alone, lp))
        one = strokes.build(q, alone, level)
        assert len(one.strokes) == len(b.strokes) > 1 and one.walk_points == b.walk_points
        for s1, s2 in zip(one.strokes, b.strokes):
            assert [(i, c) for _, i, c in s1] == [(i, c) for _, i, c in s2]
            assert all(np.array_equal(x, y) for (x, _, _), (y, _, _) in zip(s1, s2))
