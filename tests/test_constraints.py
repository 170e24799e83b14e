"""Keep-out regions and the slope limit of a whole mapped path (jaxplan.constraints, map_path, jaxplan map)."""

import math

import numpy as np
import pytest

from jaxplan import constraints, patterns, planner
from jaxplan.cli.main import main
from jaxplan.errors import JaxplanError
from jaxplan.kernels import al

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)

STP = 0.75
PATTERN = patterns.zigzag(1.5, 6.0, 6.0)  # centred on the semi-ellipsoid's top, passes at y = -3 .. 3


@pytest.fixture(scope="module")
def cloud():
    return canon.semi_ellipsoid()


@pytest.fixture(scope="module")
def free(cloud):
    return planner.map_path(cloud, PATTERN, stp=STP)


def _slope_deg(normals):
    return np.degrees(np.arccos(np.clip(normals[:, 2], -1.0, 1.0)))


def test_cli_keep_out_polyline_keeps_its_clearance(tmp_path, cloud, free):
    """``jaxplan map --keep-out`` of a polyline (a drain across the middle pass): every waypoint keeps
    at least r - 1e-3 mm from the polyline's segments (the exact segment distance), and the path
    still maps most of the pattern."""
    r = 0.5
    ends = planner.project_vertical(cloud, np.array([[0.2, -0.3], [0.2, 0.3]]))[0]
    f = tmp_path / "drain.csv"
    f.write_text("x,y,z,id\n" + "".join(f"{p[0]},{p[1]},{p[2]},7\n" for p in ends))
    out = tmp_path / "path.csv"
    rc = main(["map", "semi-ellipsoid", "--pattern", "zigzag", "--length", "6", "--width", "6", "--stp", str(STP),
               "--solver", "al", "--keep-out", str(f), "--keep-out-radius", str(r), "--out", str(out)])
    assert rc == 0
    pts = np.loadtxt(out, delimiter=",", skiprows=1, usecols=(0, 1, 2))
    dist = al.segment_distance(pts, ends[:1], ends[1:]).min(axis=1)
    assert dist.min() >= r - 1e-3
    free_dist = al.segment_distance(free.points, ends[:1], ends[1:]).min(axis=1)
    assert free_dist.min() < r - 0.2  # without the keep-out the path runs over the drain
    assert len(pts) >= 0.8 * len(free.points)


def test_slope_limit_every_accepted_step_respects_it_and_the_rest_are_gaps(cloud, free):
    """On the semi-ellipsoid the 6 x 6 mm zigzag spans slopes 0-21 degrees; with a 12-degree limit
    every waypoint's surface normal is within the limit and the parts beyond it are gaps with the cause
    ``constraint``.

    Tolerance: the AL accepts a step whose constraint ``cos(max) - n . up`` is at most
    ``kernels.al.FEASIBLE`` (1e-3), i.e. a slope up to ``1e-3 / sin(max)`` rad = 0.28 degrees over the
    limit at 12 degrees; restarts (vertical projections) are checked exactly on the host."""
    limit = 12.0
    assert _slope_deg(free.normals).max() > limit + 5  # the unconstrained path crosses steeper ground
    p = planner.map_path(cloud, PATTERN, stp=STP, solver="al", max_slope=limit)
    tol = math.degrees(al.FEASIBLE / math.sin(math.radians(limit)))
    assert _slope_deg(p.normals).max() <= limit + tol
    causes = [g["cause"] for g in p.gaps]
    # the pattern lies well inside the cloud: every gap, the steep start skipped included, is the limit's
    assert len(causes) >= 2 and set(causes) == {"constraint"}, causes
    # what the limit allows is mapped: every waypoint of the free path on ground below 10 degrees has a
    # mapped waypoint within one step
    gentle = free.points[_slope_deg(free.normals) < limit - 2.0]
    near = np.linalg.norm(gentle[:, None] - p.points[None], axis=2).min(axis=1)
    assert len(gentle) > 10 and np.quantile(near, 0.9) < STP


@pytest.mark.parametrize("kw, match", [
    (dict(keep_out=np.zeros((1, 3)), keep_out_radius=1.0), "solver='al'"),
    (dict(max_slope=20.0), "solver='al'"),
    (dict(keep_out=np.zeros((1, 3)), keep_out_radius=1.0, solver="al", method="projection"), "conformal or geodesic"),
    (dict(keep_out=np.zeros((1, 3)), solver="al"), "clearance"),
    (dict(keep_out=np.zeros((1, 3)), keep_out_radius=-1.0, solver="al"), "positive"),
    (dict(keep_out=np.zeros((1, 3)), keep_out_radius=0.0, solver="al"), "positive"),
    (dict(keep_out_radius=1.0, solver="al"), "without keep-out"),
    (dict(max_slope=0.0, solver="al"), r"\(0, 90\]"),
    (dict(max_slope=120.0, solver="al"), r"\(0, 90\]"),
    (dict(keep_out=np.array([[0.0, np.nan, 1.0]]), keep_out_radius=1.0, solver="al"), "finite"),
    (dict(keep_out=[[0.0, 0.0, 9.0]], keep_out_radius=40.0, solver="al"), "exclude every waypoint"),
])
def test_bad_constraints_are_one_clear_error(kw, match):
    cloud = canon.semi_ellipsoid(5.0)
    with pytest.raises(JaxplanError, match=match):
        planner.map_path(cloud, PATTERN, stp=1.5, **kw)


@pytest.mark.parametrize("text, match", [
    ("", "no x,y,z rows"),
    ("1,2\n", "x,y,z or x,y,z,id"),
    ("1,2,3\n4,5\n", "x,y,z or x,y,z,id"),
    ("1,2,3\n4,abc,6\n", "finite number"),
    ("1,2,3,0.5\n", "integer"),
])
def test_bad_keep_out_files(tmp_path, text, match):
    f = tmp_path / "k.csv"
    f.write_text(text)
    with pytest.raises(JaxplanError, match=match):
        constraints.read_keep_out(f)


def test_keep_out_file_points_and_polylines(tmp_path):
    f = tmp_path / "k.csv"
    f.write_text("x,y,z,id\n0,0,1,1\n1,0,1,1\n2,0,1,1\n5,5,1,2\n0,0,0,1\n")
    groups = constraints.read_keep_out(f)
    assert [len(g) for g in groups] == [3, 1, 1]  # consecutive rows of one id: one polyline
    f.write_text("0,0,1\n1,0,1\n")
    assert [len(g) for g in constraints.read_keep_out(f)] == [1, 1]  # three columns: points


def test_cli_constraints_without_al_are_one_line(tmp_path, capsys):
    f = tmp_path / "k.csv"
    f.write_text("0,0,9\n")
    out = tmp_path / "p.csv"
    rc = main(["map", "semi-ellipsoid", "--pattern", "zigzag", "--keep-out", str(f), "--keep-out-radius", "1",
               "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and err[0].startswith("jaxplan: error:") and "--solver al" in err[0]
    assert not out.exists()


def test_cli_keep_out_that_blocks_the_whole_pattern_is_one_line(tmp_path, capsys):
    f = tmp_path / "k.csv"
    f.write_text("0,0,9\n")
    out = tmp_path / "p.csv"
    rc = main(["map", "semi-ellipsoid", "--pattern", "zigzag", "--solver", "al", "--keep-out", str(f),
               "--keep-out-radius", "30", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and err[0].startswith("jaxplan: error:") and "every waypoint" in err[0]
    assert not out.exists() and not out.with_suffix(".json").exists()
