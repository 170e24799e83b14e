"""The bead-height column (issue 13): the ToolPath carries each segment's bead thickness, its files keep it (and
files without it are unchanged), robot resampling keeps it, the G-code extrudes W x bead x length, and the
deposition model conserves that material (analytic cases on a flat bed)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from jaxplan.errors import JaxplanError
from jaxplan.toolpath import COLUMNS, make_toolpath, read_toolpath, write_toolpath, write_toolpath_ply


def beaded(bead=(0.0, 0.5, 1.0, 0.0, 0.7)):
    """Two strokes on z = 0 (normals +z): 0 -> 1 -> 2 mm along x, then 0 -> 3 mm at y = 4."""
    P = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 4, 0], [3, 4, 0]]
    return make_toolpath(P, np.tile([0, 0, 1.0], (5, 1)), [0, 0, 0, 1, 1], [0, 0, 0, 1, 1], [1, 1, 1, 2, 2],
                         meta={"bead_width": 0.8}, bead_height=list(bead))


def test_bead_column_round_trips_and_plain_files_are_unchanged(tmp_path):
    tp = beaded()
    assert tp.bead_volume_mm3(0.8) == pytest.approx(0.8 * (0.5 * 1 + 1.0 * 1 + 0.7 * 3))
    write_toolpath(tmp_path / "a.csv", tp)
    header = (tmp_path / "a.csv").read_text().splitlines()[0]
    assert header == ",".join(COLUMNS) + ",bead_height"
    back = read_toolpath(tmp_path / "a.csv")
    np.testing.assert_allclose(back.bead_height, tp.bead_height)
    write_toolpath_ply(tmp_path / "a.ply", tp)
    np.testing.assert_allclose(read_toolpath(tmp_path / "a.ply").bead_height, tp.bead_height, atol=1e-6)
    # no column: exactly the old layout
    plain = make_toolpath(tp.points, tp.normals, tp.pass_id, tp.stroke, tp.layer)
    write_toolpath(tmp_path / "b.csv", plain, json_sidecar=False)
    assert (tmp_path / "b.csv").read_text().splitlines()[0] == ",".join(COLUMNS)
    assert read_toolpath(tmp_path / "b.csv").bead_height is None
    with pytest.raises(JaxplanError, match="bead_height"):
        make_toolpath(tp.points, tp.normals, bead_height=[0, 1, float("nan"), 0, 1])
    with pytest.raises(JaxplanError, match="bead_height"):
        make_toolpath(tp.points, tp.normals, bead_height=[0, 1, -0.1, 0, 1])


def test_gcode_extrudes_the_bead_volume():
    from jaxplan.robot.export import gcode_text

    tp = beaded()
    R = np.tile(np.eye(3), (len(tp), 1, 1))
    g = gcode_text(tp, R, np.ones(len(tp), bool), 5.0, 10.0, 0.41, 1.0, None)
    e = [float(ln.split(" E")[1].split()[0]) for ln in g.splitlines() if ln.startswith("G1 ") and " E" in ln]
    np.testing.assert_allclose(e, [0.8 * 0.5 * 1, 0.8 * 1.0 * 1, 0.8 * 0.7 * 3], rtol=1e-6)
    # flow and a syringe scale it as for a filament
    g2 = gcode_text(tp, R, np.ones(len(tp), bool), 5.0, 10.0, 0.41, 2.0, 4.0)
    e2 = [float(ln.split(" E")[1].split()[0]) for ln in g2.splitlines() if ln.startswith("G1 ") and " E" in ln]
    np.testing.assert_allclose(e2, np.array(e) * 2.0 / (math.pi / 4 * 16.0), rtol=1e-6)


def test_resampling_keeps_each_segments_bead():
    from jaxplan.robot.trajectory import resample_uniform

    tp = beaded()
    r = resample_uniform(tp, 0.25)
    assert r.bead_height is not None and np.all(r.bead_height[~r.printed] == 0)
    # the same material: each old segment's bead over its length
    assert r.bead_volume_mm3(0.8) == pytest.approx(tp.bead_volume_mm3(0.8), rel=1e-6)
    first = r.points[:, 1] == 0
    x = r.points[first & r.printed, 0]
    b = r.bead_height[first & r.printed]
    assert np.all(b[x <= 1 + 1e-9] == 0.5) and np.all(b[x > 1 + 1e-9] == 1.0)


def _flat_wound(half=6.0, depth=2.0, cell=0.05):
    """A raster over a flat bed at z = -depth under a flat skin z = 0 (frame = world)."""
    from jaxplan.layers.deposit import Raster

    g = np.arange(-half, half, cell) + cell / 2
    shape = (len(g), len(g))
    skin = SimpleNamespace(e1=np.array([1.0, 0, 0]), e2=np.array([0, 1.0, 0]), n0=np.array([0, 0, 1.0]),
                           to_frame=lambda p: np.asarray(p, float))
    grid = Raster(g, g, np.full(shape, -depth), np.zeros(shape), np.ones(shape, bool),
                  np.array([g[0], g[0]]) - cell / 2, cell)
    return grid, skin


def test_levelled_bead_conserves_its_volume_and_fills_to_the_skin():
    """One straight bead on a flat bed: the raised volume is W t L (the stadium footprint, levelled); the flow
    that fills a 0.3 mm deep cavity under the footprint gives t with W t L = the stadium's volume."""
    from jaxplan.layers.deposit import BeadStack, bead_heights

    grid, skin = _flat_wound(depth=0.3)
    W, L = 1.0, 4.0
    tp = make_toolpath([[-2, 0, -0.3], [2, 0, -0.3]], np.tile([0, 0, 1.0], (2, 1)), [0, 0], [0, 0], [1, 1])
    st = BeadStack(grid, skin, W)
    cells = st.footprint(tp.points[0], tp.points[1], np.array([0, 0, 1.0]))
    area = len(cells) * grid.cell ** 2
    r = W / 2 + grid.cell / 2  # the nozzle's disc swept along (a cell it reaches into counts)
    assert area == pytest.approx(2 * r * L + math.pi * r * r, rel=0.02)
    t = bead_heights(tp, grid, skin, h=1.0, width=W)
    assert t[0] == 0 and t[1] == pytest.approx(0.3 * area / (W * L), rel=1e-9)
    st.lay(cells, W * L * t[1])
    rise = st.top.reshape(grid.bed.shape) - grid.bed
    assert rise.sum() * grid.cell ** 2 == pytest.approx(W * L * t[1], rel=1e-9)  # conserved
    assert np.allclose(st.top[cells], 0.0)  # levelled: the footprint filled to the skin
    # rigid beads: raised by t everywhere under the footprint, the same volume
    st2 = BeadStack(grid, skin, W)
    st2.lay(cells, W * L * 0.5, nz=1.0)
    assert np.allclose(st2.top[cells] + 0.3, 0.5 * W * L / area)


def test_flow_stops_where_material_lies_already():
    """A second pass over the first one's footprint extrudes nothing there (a zigzag turn over the perimeter)."""
    from jaxplan.layers.deposit import bead_heights

    grid, skin = _flat_wound(depth=0.5)
    P = [[-2, 0, -0.5], [2, 0, -0.5], [-2, 0, -0.5], [2, 0, -0.5]]
    tp = make_toolpath(P, np.tile([0, 0, 1.0], (4, 1)), [0] * 4, [0, 0, 1, 1], [1] * 4)
    t = bead_heights(tp, grid, skin, h=1.0, width=1.0)
    assert t[1] > 0.5 and t[3] == pytest.approx(0.0, abs=1e-12)


def test_repeated_waypoint_extrudes_nothing():
    """A zero-length segment (a repeated waypoint) gets bead height 0, never NaN."""
    from jaxplan.layers.deposit import bead_heights

    grid, skin = _flat_wound(depth=0.5)
    P = [[-2, 0, -0.5], [0, 0, -0.5], [0, 0, -0.5], [2, 0, -0.5]]
    tp = make_toolpath(P, np.tile([0, 0, 1.0], (4, 1)), [0] * 4, [0] * 4, [1] * 4)
    t = bead_heights(tp, grid, skin, h=1.0, width=1.0)
    assert np.all(np.isfinite(t)) and t[2] == 0.0 and t[1] > 0 and t[3] > 0
