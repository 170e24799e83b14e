"""The mapping core against analytic truth (planes, spheres, cylinders) and bad input."""

from __future__ import annotations

import numpy as np
import pytest

import jaxplan
from jaxplan import JaxplanError, patterns, planner, surfaces

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)


def _kabsch_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS distance after the best rigid motion taking ``a`` onto ``b``."""
    ca, cb = a.mean(0), b.mean(0)
    h = (a - ca).T @ (b - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    return float(np.sqrt(np.mean(np.sum(((a - ca) @ r.T - (b - cb)) ** 2, axis=1))))


#: The walks of this file are the compiled walks of tests/test_walk.py's (16,384 point rows, tests/clouds.py): the
#: clouds at 20 points/mm² and the steps √2 times those of 40 points/mm² (1.0 mm for 0.7, 0.28 for 0.2, 0.85
#: for 0.6), the same points per ROI, so the same slots (512 at STP, 256 at the short step).
STP = 1.0


@pytest.fixture(scope="module")
def tilted_plane():
    """At 20 points/mm² and stp 0.85-1.0 mm its walks are the compiled walk of the sphere cap's tests (16,384 point
    rows, 512 slots: tests/clouds.py), where 40 points/mm² at 0.6-0.7 mm compiled its own (32,768 rows)."""
    return canon.tilted_plane20()


@pytest.fixture(scope="module")
def sphere():
    return canon.sphere20()


@pytest.mark.parametrize("pattern", ["knot", "zigzag", "spiral"])
def test_tilted_plane_reproduces_planar_path_up_to_rigid_motion(tilted_plane, pattern):
    uv = {"knot": patterns.knot(10.0), "zigzag": patterns.zigzag(1.5, 11.0, 11.0),
          "spiral": patterns.square_spiral(1.5, 3)}[pattern]
    path = jaxplan.map_path(tilted_plane, uv, stp=0.85)
    assert path.n_segments == 1 and not path.gaps
    assert path.metrics["J"] < 1e-4
    planar = np.c_[path.planar[path.source], np.zeros(len(path.source))]
    assert _kabsch_rms(planar, path.points) < 1e-3
    # waypoints lie on the plane, normals are the plane's normal
    n_true = np.array([0.0, -np.sin(np.radians(30)), np.cos(np.radians(30))])
    assert np.max(np.abs((path.points - tilted_plane.points.mean(0)) @ n_true)) < 1e-3
    assert np.min(path.normals @ n_true) > 1 - 1e-5


def test_closed_knot_closes_on_plane(tilted_plane):
    uv = patterns.knot(10.0)
    assert np.allclose(uv[0], uv[-1])
    path = jaxplan.map_path(tilted_plane, uv, stp=STP)  # (not the knot of the rigid-motion test: its stp is 0.85)
    assert len(path.points) == len(path.planar) and not path.gaps
    assert np.linalg.norm(path.points[-1] - path.points[0]) < 0.05


def test_sphere_keeps_chords_and_right_angles_projection_bends_them(sphere):
    uv = patterns.zigzag(2.0, 14.0, 14.0)
    conf = jaxplan.map_path(sphere, uv, stp=STP)
    proj = jaxplan.map_path(sphere, uv, stp=STP, method="projection")
    chords = np.linalg.norm(np.diff(conf.points, axis=0), axis=1)
    assert np.allclose(chords, conf.steps[conf.source[:-1]], rtol=1e-5)
    assert conf.metrics["n_corners"] == 14  # 8 passes, 7 connectors
    assert conf.metrics["max_corner_angle_dev_rad"] < 0.01
    assert proj.metrics["max_corner_angle_dev_rad"] > np.radians(10)
    assert proj.metrics["J"] > 10 * conf.metrics["J"]
    # every waypoint on the sphere of radius 10 (the cap is centred at the origin)
    r = np.linalg.norm(conf.points - np.array([0, 0, 0.0]), axis=1)
    assert np.max(np.abs(r - 10.0)) < 5e-3
    # normals radial, away from the tissue
    assert np.min(np.sum(conf.normals * conf.points / r[:, None], axis=1)) > 0.999


def test_sphere_passes_converge_like_geodesics(sphere):
    """Documented behaviour: preserving steps and angles on a doubly curved surface
    makes parallel planar passes converge (a conformal map is not an equidistant fill)."""
    path = jaxplan.map_path(sphere, patterns.zigzag(2.0, 10.0, 10.0), stp=STP)
    m = path.metrics
    assert m["pass_spacing_max"] == pytest.approx(2.0, rel=0.01)
    assert m["pass_spacing_min"] < 0.8 * 2.0


def test_cylinder_conformal_spacing_is_line_spacing_projection_widens():
    cyl = surfaces.cylinder(radius=10.0, length=24.0, max_angle_deg=60.0, density=20.0, seed=3)
    uv = patterns.zigzag(1.5, 16.0, 12.0, angle_deg=90.0)  # passes along the axis, stacked round the cylinder
    conf = jaxplan.map_path(cyl, uv, stp=0.85)
    proj = jaxplan.map_path(cyl, uv, stp=0.85, method="projection")
    assert conf.metrics["pass_spacing_min"] == pytest.approx(1.5, rel=0.01)
    assert conf.metrics["pass_spacing_max"] == pytest.approx(1.5, rel=0.01)
    assert proj.metrics["pass_spacing_max"] > 1.1 * 1.5


def test_auto_stp_follows_eq5(sphere):
    stp = planner.resolve_stp(sphere, "auto")
    assert sphere.density() * stp * stp / 2 == pytest.approx(20.0, rel=1e-9)


@pytest.mark.parametrize("stp", [STP, 0.28])
def test_batch_matches_single_and_does_not_recompile(sphere, stp):
    """A single pass is walked without ``vmap`` (its fallback ROI under ``lax.cond``, taken at every step
    at stp 0.28 mm, where the paper's largest ROI level holds ~3 points of this 20 points/mm² cloud), a
    batch with ``vmap``: the same waypoints to float32 roundings."""
    uv1 = patterns.zigzag(2.0, 8.0, 8.0)
    uv2 = patterns.square_spiral(1.5, 2)
    single = jaxplan.map_path(sphere, uv2, stp=stp)
    both = jaxplan.map_path(sphere, [uv1, uv2], stp=stp)
    assert len(both) == 2
    assert len(both[1].points) == len(single.points) and not single.gaps
    np.testing.assert_allclose(both[1].points, single.points, atol=1e-4)
    np.testing.assert_allclose(both[1].normals, single.normals, atol=1e-4)
    before = planner.walk_chunk._cache_size()
    again = jaxplan.map_path(sphere, [uv1, uv2], stp=stp)
    assert planner.walk_chunk._cache_size() == before
    np.testing.assert_array_equal(again[0].points, both[0].points)  # deterministic


def test_float64_walk_is_the_same_alone_and_in_a_batch(sphere):
    """``precision="float64"``: one pass alone (no ``vmap``) and the same pass in a batch agree to 1e-9 mm
    (in float32 they differ by XLA's FMA contractions, ~1e-5 mm), the float32 path lies within 1e-3 mm of
    the float64 one, and JAX's own x64 setting is left as it was."""
    import jax

    uv1, uv2 = patterns.zigzag(2.0, 8.0, 8.0), patterns.square_spiral(1.5, 2)
    single = jaxplan.map_path(sphere, uv2, stp=STP, precision="float64")
    both = jaxplan.map_path(sphere, [uv1, uv2], stp=STP, precision="float64")
    assert len(both[1].points) == len(single.points) and not single.gaps
    assert np.abs(both[1].points - single.points).max() < 1e-9
    assert np.abs(both[1].normals - single.normals).max() < 1e-9
    f32 = jaxplan.map_path(sphere, uv2, stp=STP)
    assert len(f32.points) == len(single.points)
    assert 0 < np.abs(f32.points - single.points).max() < 1e-3
    assert not jax.config.jax_enable_x64
    with pytest.raises(JaxplanError, match="precision"):
        jaxplan.map_path(sphere, uv2, stp=STP, precision="float16")


def _walk_args(index, uv, stp):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_planner

    return bench_planner.walk_inputs(index, uv, stp)


def test_packed_roi_candidates_give_the_walk_of_all_gathered_slots(sphere, monkeypatch):
    """The ROI's candidates packed into M < K slots (``planner.roi_slots``) are the same points: a float64
    walk with them equals one without (1e-9 mm); a box holding more points than its slots (here M forced
    to 32) is flagged and the walk redone with all K slots: the same path as never packing."""
    import jax

    stp = STP
    q = planner.SurfaceQuery.of(sphere)
    index = planner.SurfaceIndex.build(sphere, stp, roi_min=planner.roi_length(q.density))
    packed = planner.roi_slots(index.grid, q.density, stp)
    assert packed.roi_slots is not None and packed.roi_slots.shape[0] <= index.grid.slots.shape[0] / 2
    args = _walk_args(index, patterns.square_spiral(1.5, 2), stp)
    run = lambda: planner.walk(index, *args[:5], restart=args[5], precision="float64")
    with_pack = run()
    assert not with_pack.repacked
    monkeypatch.setattr(planner, "roi_slots", lambda grid, density, length: grid._replace(roi_slots=None))
    without = run()
    assert np.abs(with_pack.points - without.points).max() < 1e-9
    np.testing.assert_array_equal(with_pack.roi_count, without.roi_count)
    monkeypatch.setattr(planner, "roi_slots", lambda grid, density, length: grid._replace(
        roi_slots=jax.device_put(np.arange(32, dtype=np.int32))))
    tight = run()
    assert tight.repacked
    np.testing.assert_array_equal(tight.points, without.points)


#: Run with jaxplan's XLA option on (set as the ``jaxplan`` command sets it: ``import jaxplan`` alone does not, so the
#: suite runs without it) and JAXPLAN_AOT=off (the walk
#: through ``jax.jit``, so that lowering it again for its optimized HLO finds the compile in the persistent cache):
#: prints, as JSON, whether the single walks and a batch compiled into one kernel, and the single walks' paths.
ONE_KERNEL_SCRIPT = r"""
import json
from jaxplan import _xla
assert not _xla.in_effect()  # import jaxplan leaves the process's XLA flags alone
_xla.configure()  # what jaxplan.cli.main.run does first
import jaxplan
from jaxplan import patterns, planner, surfaces
calls = []
real = planner.walk_chunk
def spy(*a, **k):
    calls.append((a, k))
    return real(*a, **k)
planner.walk_chunk = spy
cloud = surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, seed=2)
uv = patterns.square_spiral(1.5, 2)
paths = {"f64": jaxplan.map_path(cloud, uv, stp=1.0, precision="float64").points.tolist(),
         "f32": jaxplan.map_path(cloud, uv, stp=1.0).points.tolist(),
         "geodesic": jaxplan.map_path(cloud, uv, stp=1.0, method="geodesic", precision="float64").points.tolist()}
two = [uv, patterns.zigzag(2.0, 8.0, 8.0)]
apart = planner.passes_apart(2)
batch = jaxplan.map_path(cloud, two, stp=1.0)  # two single one-kernel walks, on threads
alone = [jaxplan.map_path(cloud, p, stp=1.0) for p in two]
same = [bool((a.points == b.points).all() and (a.normals == b.normals).all()) for a, b in zip(batch, alone)]
wide = jaxplan.map_path(cloud, two, stp=1.0, precision="float64")  # each thread walks under its own x64 context
same += [bool((a.points == b.points).all()) for a, b in zip(wide, [jaxplan.map_path(cloud, p, stp=1.0,
                                                                                    precision="float64") for p in two])]
planner.passes_apart = lambda b: False
jaxplan.map_path(cloud, two, stp=1.0)  # one batched (vmap) walk
planner.walk_chunk = real
kernel = lambda a, k: "xla_cpu_small_call" in real.jitted.lower(*a, **k).compile().as_text()
print(json.dumps({"applied": _xla.applied and _xla.in_effect(), "inline": [k.get("inline") for _, k in calls],
                  "batched": [k.get("batched") for _, k in calls], "apart": apart, "same": same,
                  "one": kernel(*calls[1]), "batch": kernel(*calls[-1]), **paths}))
"""


def test_one_kernel_walk_is_the_op_by_op_walk(sphere):
    """With jaxplan's XLA option (jaxplan/_xla.py, set by the ``jaxplan`` command, not by ``import jaxplan``),
    XLA:CPU compiles a single pass's ``while_loop`` into one kernel (no thread-pool hand-off per op: 2x faster per
    step; its fits written for it, ``inline``), walks a batch's passes so, apart, on a thread per core
    (``planner.passes_apart``), and keeps a batched (``vmap``) walk's loop on the thread pool (its rows in
    parallel). The one-kernel walk's float64 paths (conformal and geodesic) are the op-by-op walk's (this process:
    the option off, the LAPACK solve) to 1e-9 mm, its float32 path to 1e-4 mm. A LAPACK solve, a scatter or a
    YNNPACK fusion in the single walk's step would keep it op by op."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("JAXPLAN_XLA_FLAGS", "XLA_FLAGS")}
    env["JAXPLAN_AOT"] = "off"
    out = subprocess.run([sys.executable, "-c", ONE_KERNEL_SCRIPT], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["applied"] and res["inline"] == [True] * 11 + [False]
    assert res["batched"] == [False] * 11 + [True]
    # a batch is walked as its passes apart (each alone, on a thread per core), each the pass alone bit for bit
    assert res["apart"] and res["same"] == [True] * 4
    assert res["one"] and not res["batch"]
    uv = patterns.square_spiral(1.5, 2)
    for key, kw, tol in (("f64", {"precision": "float64"}, 1e-9), ("f32", {}, 1e-4),
                         ("geodesic", {"precision": "float64", "method": "geodesic"}, 1e-9)):
        ref = jaxplan.map_path(sphere, uv, stp=STP, **kw).points
        assert np.shape(res[key]) == ref.shape and np.abs(np.array(res[key]) - ref).max() < tol, key


def test_walk_splits_at_a_hole_and_never_maps_into_it():
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(-10, 10, (12000, 2)), np.zeros(12000)]  # 30 points/mm²: 16,384 rows, 256 slots
    hole = np.abs(pts[:, 0]) < 1.5
    cloud = jaxplan.PointCloud(pts[~hole])
    uv = np.array([[-8.0, 0.0], [8.0, 0.0]])
    split = jaxplan.map_path(cloud, uv, stp=0.5)
    assert split.n_segments == 2 and len(split.gaps) == 1
    assert np.all(np.abs(split.points[:, 0]) >= 1.5 - 0.5 * 0.5)
    assert split.points[:, 0].max() > 7.5  # resumed after the hole
    stop = jaxplan.map_path(cloud, uv, stp=0.5, on_gap="stop")
    assert stop.n_segments == 1 and stop.points[:, 0].max() < -1.0


def test_real_scan_maps_in_scanner_coordinates(real_scan_path):
    """The scan's middle 24 mm square (9,362 of its 34,043 points, with their normals): at Eq. (5)'s step (1.33 mm)
    the compiled walk of tests/test_walk.py's Eq. (5) walk (16,384 rows, 1,024 slots, 512 packed: its 5 mm passes
    take steps of 1.25 mm), where the whole scan compiled one of its own (65,536 rows)."""
    scan = jaxplan.load_cloud(real_scan_path("skin-phantom-6-wounds.pcd"))
    centre = scan.points[:, :2].mean(0)
    keep = np.all(np.abs(scan.points[:, :2] - centre) < 12.0, axis=1)
    cloud = jaxplan.PointCloud(scan.points[keep], normals=scan.normals[keep])
    uv = patterns.zigzag(1.25, 5.0, 3.75, center=tuple(centre))
    path = jaxplan.map_path(cloud, uv, stp="auto", on_gap="split")
    assert len(path.points) > 3
    # normals face the scanner (-z) as the scan's own normals do
    assert np.mean(path.normals[:, 2]) < 0
    assert np.max(path.metrics["surface_distance_max"]) < 0.2


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "points, message",
    [
        (np.zeros((0, 3)), "empty"),
        (np.zeros((1, 3)), "only 1"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0], [0, 1, 0], [1, 1, 0], [2, 2, 0]], float), "NaN"),
        (np.tile([[1.0, 2.0, 3.0]], (50, 1)), "distinct"),
        (np.c_[np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)], "line"),
    ],
)
def test_bad_clouds(points, message):
    with pytest.raises(JaxplanError, match=message):
        jaxplan.PointCloud(points)


@pytest.mark.parametrize("stp, message", [(0.0, "positive"), (-1.0, "positive"), (float("nan"), "positive"),
                                          (1e6, "absurd"), ("abc", "number"), (0.01, "too sparse")])
def test_bad_stp(sphere, stp, message):
    with pytest.raises(JaxplanError, match=message):
        jaxplan.map_path(sphere, patterns.zigzag(2.0, 6.0, 6.0), stp=stp)


def test_pattern_outside_cloud(sphere):
    with pytest.raises(JaxplanError, match="outside the cloud"):
        jaxplan.map_path(sphere, patterns.zigzag(1.0, 4.0, 4.0, center=(100.0, 100.0)), stp=STP)


def test_bad_method(sphere):
    with pytest.raises(JaxplanError, match="method"):
        jaxplan.map_path(sphere, patterns.zigzag(1.0, 4.0, 4.0), method="magic")


def test_surface_queries_in_fixed_blocks_do_not_depend_on_the_other_queries(sphere):
    """``block=HIT_BLOCK`` (what map_path asks with): a point's projection, snap and distance are the same
    float32 numbers alone and among 600 others (three blocks), and the projection lies on the sphere."""
    rng = np.random.default_rng(1)
    xy = rng.uniform(-4.0, 4.0, (600, 2))
    blk = planner.HIT_BLOCK
    all_p, all_n, all_ok = planner.project_vertical(sphere, xy, block=blk)
    few_p, few_n, few_ok = planner.project_vertical(sphere, xy[290:300], block=blk)
    assert np.array_equal(all_p[290:300], few_p) and np.array_equal(all_n[290:300], few_n)
    assert np.array_equal(all_ok[290:300], few_ok) and all_ok.all()
    assert np.abs(np.linalg.norm(all_p, axis=1) - 10.0).max() < 1e-3  # the sphere_cap fixture: radius 10 mm
    d_all = planner.distance_to_surface(all_p + 0.1 * all_n, sphere, blk)
    d_few = planner.distance_to_surface(few_p + 0.1 * few_n, sphere, blk)
    assert np.array_equal(d_all[290:300], d_few) and np.abs(d_all - 0.1).max() < 1e-3


def test_surface_index_is_the_shuffled_cloud_sorted_by_cell():
    """The hash holds every point once, shuffled by the seed's permutation and then stably sorted by
    cell key (a cell over its cap is a random subsample), cells with their first point and count."""
    cloud = canon.semi_ellipsoid()
    index = planner.SurfaceIndex.build(cloud, 0.5, seed=3)
    rel = cloud.points - cloud.points.mean(axis=0)
    rel = rel[np.random.default_rng(3).permutation(len(rel))]
    lo = np.asarray(index.grid.lo, np.float64)
    dims = np.asarray(index.grid.dims, np.int64)
    ijk = np.minimum(np.floor((rel - (rel.min(axis=0) - 1e-3 * index.cell)) / index.cell).astype(np.int64), dims - 1)
    key = ijk[:, 0] + dims[0] * (ijk[:, 1] + dims[1] * ijk[:, 2])
    srt = np.argsort(key, kind="stable")
    n = len(rel)
    np.testing.assert_array_equal(np.asarray(index.grid.points)[:n], rel[srt].astype(np.float32))
    assert np.all(np.asarray(index.grid.points)[n:] == np.float32(1e9))
    ukeys, first, counts = np.unique(key[srt], return_index=True, return_counts=True)
    m = len(ukeys)
    np.testing.assert_array_equal(np.asarray(index.grid.keys)[:m], ukeys)
    np.testing.assert_array_equal(np.asarray(index.grid.starts)[:m], first)
    np.testing.assert_array_equal(np.asarray(index.grid.counts)[:m], counts)
    np.testing.assert_allclose(lo, rel.min(axis=0) - 1e-3 * index.cell, rtol=0, atol=1e-6)


def test_grid_padding_and_the_one_cap_gather_the_same_points(monkeypatch):
    """The grid's rows are padded to powers of two (``surface_index.grid_rows``) and every capped grid has the cap
    MAX_CAP (one compiled walk shape for clouds of similar size): a 3x3x3 gather returns the same points, in the
    same slots, with the grid padded four times further, and with the cap of the old ladder (the smallest of CAPS
    that holds the fullest cell), as with the grid the walk gets."""
    import jax

    from jaxplan import surface_index as si
    from jaxplan.kernels import neighbors

    cloud = canon.semi_ellipsoid()
    index = planner.SurfaceIndex.build(cloud, 0.5, seed=3)
    n, m = len(cloud.points), int(np.sum(np.asarray(index.grid.keys) < 2**31 - 1))
    rows, cells = index.grid.points.shape[0], index.grid.keys.shape[0]
    assert index.cap == si.MAX_CAP
    for size, count, least in ((rows, n, si.GRID_MIN_POINTS), (cells, m, max(si.GRID_MIN_CELLS, rows // 2))):
        assert size >= count and size >= least and size % least == 0 and (size // least) & (size // least - 1) == 0
        assert size == least or size < 2 * count
    assert cells == rows // 2  # (the cell rows follow from the point rows: another stp, the same shapes)
    assert si.build_grid(cloud.points, index.origin, 2 * index.cell, seed=3)[0].keys.shape[0] == cells
    counts = np.asarray(index.grid.counts)
    old_cap = next(c for c in si.CAPS if c >= min(si.MAX_CAP, counts.max()))
    assert old_cap < si.MAX_CAP  # (the 20 points/mm² semi-ellipsoid at stp 0.5: the old cap was 16 or 32)
    rows_of = si.grid_rows
    monkeypatch.setattr(si, "grid_rows", lambda k, least: 4 * rows_of(k, least))
    wide, wide_cap, perm = si.build_grid(cloud.points, index.origin, index.cell, seed=3)
    assert wide.points.shape[0] == 4 * rows and wide.keys.shape[0] >= 4 * cells and wide_cap == si.MAX_CAP
    assert wide.slots.shape == index.grid.slots.shape
    q = np.asarray(index.grid.points)[np.random.default_rng(0).choice(n, 300, replace=False)]
    q = q + np.random.default_rng(1).normal(0, 0.3, q.shape).astype(np.float32)
    gathered = jax.jit(jax.vmap(neighbors.gather, in_axes=(None, 0, None)), static_argnums=2)
    gather = lambda grid, cap: [np.asarray(a) for a in gathered(grid, q, cap)]
    pts, valid = gather(index.grid, si.MAX_CAP)
    assert valid.sum(axis=1).min() > 0
    for grid, cap in ((wide, si.MAX_CAP), (index.grid, old_cap)):
        p2, v2 = gather(grid, cap)
        np.testing.assert_array_equal(v2, valid)
        np.testing.assert_array_equal(p2, pts)


def test_neighbour_index_matches_brute_force():
    """k nearest neighbours (scipy's cKDTree): the brute-force sets, sorted by distance, with squared distances."""
    from jaxplan.cloud import NeighborIndex

    rng = np.random.default_rng(0)
    pts = rng.uniform(-5, 5, size=(3000, 3))
    q = rng.uniform(-5, 5, size=(50, 3))
    idx, d2 = NeighborIndex(pts).search(q, 12)
    full = np.sum((pts[None] - q[:, None]) ** 2, axis=2)
    np.testing.assert_array_equal(idx, np.argsort(full, axis=1)[:, :12])
    np.testing.assert_allclose(d2, np.take_along_axis(full, idx, axis=1), rtol=1e-12)
    assert NeighborIndex(pts[:5]).search(q, 12)[0].shape == (50, 5)  # k capped at the cloud's size


@pytest.mark.parametrize("planar", [False, True])
def test_local_neighbours_are_the_full_index_neighbours(planar):
    """The tree-free local search (a big cloud's density, projection and snapping): exactly the full
    index's neighbours, in its order, with its squared distances, for queries on the surface, off it,
    beyond its rim (a second round) and far outside its footprint (the full index)."""
    from jaxplan.cloud import LocalNeighbors, NeighborIndex

    cloud = canon.semi_ellipsoid()  # steep rim: 3-D neighbours reach over several xy cells
    pts = cloud.points
    rng = np.random.default_rng(5)
    q = np.r_[pts[rng.choice(len(pts), 150, replace=False)], pts[:20] + rng.normal(0, 1.5, (20, 3)),
              [[pts[:, 0].max() + 2.0, 0.0, 0.0], [1e4, -1e4, 3.0]]]
    # every query searched locally, except the far one (it compares more than 2,000 points: the full index)
    local = LocalNeighbors(pts, min_points=0, max_query_share=1.0, full_candidates=2000)
    full = NeighborIndex(np.c_[pts[:, :2], np.zeros(len(pts))] if planar else pts)
    for k in (16, 24):
        got = local.search(q, k, planar=planar)
        want = full.search(np.c_[q[:, :2], np.zeros(len(q))] if planar else q, k)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    assert planar in local._full  # the far query went to the full index; the others did not need it


def test_block_capacity_is_the_largest_3x3x3_sum():
    """The separable block sum (cell counts capped) against the sum over every centre's 27 cells."""
    from jaxplan.kernels import neighbors

    rng = np.random.default_rng(0)
    for _ in range(20):
        dims = rng.integers(1, 12, 3)
        m = int(rng.integers(1, min(200, int(np.prod(dims))) + 1))
        lin = rng.choice(int(np.prod(dims)), m, replace=False)
        ijk = np.stack([lin % dims[0], (lin // dims[0]) % dims[1], lin // (dims[0] * dims[1])], axis=1)
        counts = rng.integers(1, 150, m)
        dense = np.zeros(tuple(dims + 2), np.int64)
        dense[tuple((ijk + 1).T)] = np.minimum(counts, 96)
        best = max(dense[i - 1:i + 2, j - 1:j + 2, k - 1:k + 2].sum()
                   for i in range(1, dims[0] + 1) for j in range(1, dims[1] + 1) for k in range(1, dims[2] + 1))
        # centres one cell outside the occupied range hold no more than an inside neighbour's block
        assert neighbors.block_capacity(ijk, counts, 96, dims) == best
