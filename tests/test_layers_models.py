"""The fill planned for the ink's bead model (issue 33): parabolic and rigid beads solved together
(jaxplan/layers/solve.py), the outer ring's touch-ups, the step-over per model; against truth (the rebuilt
skin of a murine wound, an analytic bowl)."""

from __future__ import annotations

import numpy as np
import pytest

from jaxplan.cloud import PointCloud
from jaxplan.murine import murine_back

#: a box (x0, x1, y0, y1, mm) around murine wound 4 (2 layers at h = 1 mm) with its healthy rim
WOUND_4 = (-38.0, -2.0, -42.0, -10.0)


@pytest.fixture(scope="module")
def wound_4():
    cloud, _ = murine_back(density=3.0, noise=0.02)
    P = cloud.points
    x0, x1, y0, y1 = WOUND_4
    m = (P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)
    return PointCloud(P[m], fields={"label": cloud.fields["label"][m]})


@pytest.mark.parametrize("bead", ["parabolic", "rigid"])
def test_murine_wound_meets_the_target_planned_for_its_bead_model(wound_4, bead):
    """Murine wound 4 (2 mm deep, 2 layers) at h = W = 1 mm planned for a parabolic and for a rigid ink: the repair
    that bead model predicts fills >= 97 % of the cavity under the rebuilt skin with no cell more than 1 mm off it
    (the issue's target; before the solve: parabolic 95.3 % / 0.80 mm, the levelled plan printed with rigid beads
    88.4 % / 1.45 mm), the beads' volume is the material raised, and the passes lie the model's step-over apart."""
    from jaxplan import plan_layers

    res = plan_layers(wound_4, bead=bead, progress=False)
    (wl,) = [w for w in res.wounds if w.skipped is None]
    m, dep = wl.metrics, wl.metrics["deposition"]
    assert m["label"] == 4 and m["n_layers"] == 2
    assert dep["bead_model"] == bead
    assert dep["filled_fraction"] >= 0.97, dep["filled_fraction"]
    assert dep["top_deviation_mm"]["max"] <= 1.0, dep["top_deviation_mm"]
    assert dep["raised_volume_mm3"] == pytest.approx(dep["deposited_volume_mm3"], rel=0.02)
    step = {"parabolic": 2.0 / 3.0, "rigid": (1.0 + 1.0 / 8.0) / 2.0}[bead]
    assert all(abs(row["line_space"] - step) < 1e-9 for row in m["layers"])
    b = wl.toolpath.bead_height[wl.toolpath.printed]
    assert b.min() >= 0.0 and b.max() <= 2.0 + 1e-9  # max_bead layer heights


def _bowl_raster(cell=0.0625, radius=5.0, depth=0.8):
    from jaxplan.layers.deposit import Raster

    g = np.arange(-radius - 1.5, radius + 1.5, cell) + cell / 2
    U, V = np.meshgrid(g, g, indexing="ij")
    r2 = (U**2 + V**2) / radius**2
    bed = np.where(r2 < 1.0, -depth * (1.0 - r2), 0.0)
    return Raster(g, g, bed, np.zeros_like(bed), r2 < 1.0, np.array([g[0], g[0]]) - cell / 2, cell)


class _Frame:
    e1, e2, n0 = np.eye(3)

    def to_frame(self, p):
        return np.asarray(p, float)


@pytest.mark.parametrize("bead", ["parabolic", "rigid"])
def test_solved_beads_beat_the_sequential_flow_on_a_bowl(bead):
    """A 0.8 mm deep paraboloid bowl (radius 5 mm) under a flat skin, one layer of straight passes the model's
    step-over apart laid on its bed, the thicknesses solved together against the sequential flow's: parabolic
    beads fill more of the cavity with no worse a worst cell (measured 97.9 -> 98.5 %, 0.125 -> 0.124 mm); rigid
    ones, which the flow lets overfill the bowl's shallow side (99.8 %, worst 1.49 mm above the skin), keep
    their worst cell under half of that with 95 % filled (95.9 %, 0.49 mm). Both within 0 and max_bead h; the
    repair predicted is the one the same beads lay (the matrix is the model)."""
    from jaxplan.layers.deposit import bead_heights, lay_path, segment_footprints
    from jaxplan.layers.solve import rise_matrix, solve_beads
    from jaxplan.toolpath import make_toolpath

    g = _bowl_raster()
    step = 2.0 / 3.0 if bead == "parabolic" else (1.0 + 0.125) / 2.0
    P, S = [], []
    for j, y in enumerate(np.arange(-4.5, 4.5 + 1e-9, step)):
        x = np.sqrt(max(25.0 - y * y, 0.0)) - 0.5
        if x <= 0.5:
            continue
        xs = np.linspace(-x, x, max(3, int(2 * x / 0.25) + 1))
        P.append(np.c_[xs, np.full(len(xs), y), np.zeros(len(xs))])
        S.append(np.full(len(xs), j))
    P = np.concatenate(P)
    iu = np.clip(np.floor((P[:, :2] - g.lo) / g.cell).astype(int), 0, g.bed.shape[0] - 1)
    P[:, 2] = g.bed[iu[:, 0], iu[:, 1]]
    tp = make_toolpath(P, np.tile([0, 0, 1.0], (len(P), 1)), stroke=np.concatenate(S))
    fr = _Frame()
    feet = segment_footprints(g, fr, 1.0, tp)
    t0 = bead_heights(tp, g, fr, 1.0, 1.0, 2.0, feet=feet, model=bead)
    t1 = solve_beads(tp, g, fr, 1.0, 1.0, feet, bead, t0)
    kw = dict(levelled=False, feet=feet, parabolic=bead == "parabolic")

    def figures(t):
        top = lay_path(g, fr, tp, 1.0, t, **kw).top.reshape(g.bed.shape)
        cav = np.clip(g.skin - g.bed, 0, None)[g.inside].sum()
        filled = np.clip(np.minimum(top, g.skin) - g.bed, 0, None)[g.inside].sum() / cav
        d = (top - g.skin)[g.inside]
        return filled, np.abs(d).max(), top

    f0, m0, _ = figures(t0)
    f1, m1, top = figures(t1)
    if bead == "parabolic":
        assert f1 > f0 + 0.003 and m1 <= m0 + 1e-3, (f0, m0, f1, m1)
    else:
        assert m1 < 0.5 * m0 and f1 >= 0.95, (f0, m0, f1, m1)
    assert t1.min() >= 0.0 and t1.max() <= 2.0 + 1e-12
    A = rise_matrix(tp, g, fr, 1.0, feet, bead)
    assert np.allclose(g.bed.ravel() + A @ t1, top.ravel(), atol=1e-9)
