"""Touch-up strokes (issue 13): a spot a layer's fill left out is found with the bead model and printed by a
short extra stroke, whose bead the G-code extrudes and the deposition model lays (analytic flat bed)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from jaxplan.toolpath import make_toolpath


def _flat(half=4.0, depth=1.0, cell=0.1):
    """A raster over a flat bed z = -depth under a flat skin z = 0 (frame = world)."""
    from jaxplan.layers.deposit import Raster

    g = np.arange(-half, half, cell) + cell / 2
    shape = (len(g), len(g))
    skin = SimpleNamespace(e1=np.array([1.0, 0, 0]), e2=np.array([0, 1.0, 0]), n0=np.array([0, 0, 1.0]),
                           to_frame=lambda p: np.asarray(p, float), to_world=lambda p: np.asarray(p, float))
    inside = np.zeros(shape, bool)
    core = np.abs(g) < half - 1.0
    inside[np.ix_(core, core)] = True  # the wound: a 6 x 6 mm square (the raster is W wider on each side)
    grid = Raster(g, g, np.full(shape, -depth), np.zeros(shape), inside, np.array([g[0], g[0]]) - cell / 2, cell)
    return grid, skin


def _raster(ys, depth, x=3.0):
    """One layer of straight passes at heights -depth, one stroke per pass from x = -x to +x."""
    P, S = [], []
    for j, y in enumerate(ys):
        P += [[-x, y, -depth], [x, y, -depth]]
        S += [j, j]
    n = len(P)
    return make_toolpath(P, np.tile([0, 0, 1.0], (n, 1)), S, S, [1] * n)


def _metrics(grid, skin, tp, bead):
    from jaxplan.layers.deposit import _replay
    from jaxplan.toolpath import ToolPath

    tb = ToolPath(tp.points, tp.normals, tp.layer, tp.pass_id, tp.stroke, tp.meta, tp.material, bead)
    return _replay(grid, skin, tb, 1.0, 1.0, levelled=True)[0], tb


def test_left_out_pass_gets_a_touch_up():
    """A 1 mm deep square wound rastered at W = 1 mm with the pass at y = 0.5 left out: a 1 mm slot as deep as
    the wound (the murine wound 1 case). The touch-up finds it, prints one stroke along the slot on the bed at
    the start of layer 1, and the repaired surface ends within h/2 of the skin; the extruded material is what
    the bead model lays."""
    from jaxplan.layers.deposit import bead_heights
    from jaxplan.layers.touchup import TOUCH_UP_PASS, touch_up

    grid, skin = _flat()
    ys = [-2.5, -1.5, -0.5, 1.5, 2.5]  # y = 0.5 left out
    tp = _raster(ys, 1.0)
    before, _ = _metrics(grid, skin, tp, bead_heights(tp, grid, skin, 1.0, 1.0))
    assert before["top_deviation_mm"]["max"] > 0.9  # the slot: nothing reaches its middle
    out, bead, tu, feet = touch_up(tp, grid, skin, h=1.0, width=1.0, line_space=1.0)
    assert tu.spots[0] == 1 and tu.spots[-1] == 0 and tu.n_strokes == 1 and tu.strokes_by_layer == {1: 1}
    sel = out.pass_id == TOUCH_UP_PASS
    assert np.flatnonzero(sel)[0] == 0  # printed first: the bed is the surface there
    P = out.points[sel]
    assert np.allclose(P[:, 2], -1.0) and np.all(np.abs(P[:, 1] - 0.5) < 0.06)  # on the bed, along the slot
    assert np.ptp(P[:, 0]) > 5.5  # end to end of the slot (a 6 mm wound)
    assert len(out) == len(tp) + int(sel.sum()) and out.n_strokes == tp.n_strokes + 1
    # the original passes are kept, in order, after it
    assert np.array_equal(out.points[~sel], tp.points) and np.array_equal(out.pass_id[~sel], tp.pass_id)
    after, tb = _metrics(grid, skin, out, bead)
    assert after["top_deviation_mm"]["max"] <= 0.5 + 1e-9
    assert after["filled_fraction"] > before["filled_fraction"] + 0.1
    assert after["raised_volume_mm3"] == pytest.approx(tb.bead_volume_mm3(1.0), rel=1e-9)  # conserved
    assert bead[sel][1:].min() > 0.3  # the touch-up's bead carries material


def test_nothing_to_touch_up_keeps_the_path():
    """Every pass present (and the wound's edge reached): no spot deeper than h/2, the path unchanged."""
    from jaxplan.layers.touchup import touch_up

    grid, skin = _flat()
    tp = _raster([-2.5, -1.5, -0.5, 0.5, 1.5, 2.5], 1.0)
    out, bead, tu, _ = touch_up(tp, grid, skin, h=1.0, width=1.0, line_space=1.0)
    assert tu.n_strokes == 0 and tu.spots == (0,)
    assert out is tp and bead.shape == (len(tp),)
    none, _ = touch_up(tp, grid, skin, h=1.0, width=1.0, line_space=1.0, rounds=0)[:2]
    assert none is tp
