"""Real scanned wounds (../shared/data/wounds): one path per wound, inside the indented outline."""


import numpy as np
import pytest

from jaxplan import fill as W
from jaxplan.config import FillConfig
from jaxplan.coverage import resample

WIDTH = 0.5


@pytest.mark.parametrize("name,n_wounds", [("arm-phantom-2-wounds", 2), ("skin-phantom-6-wounds", 6)])
def test_one_path_per_wound(name, n_wounds, real_scan_path):
    from jaxplan.io import load_cloud

    cloud = load_cloud(real_scan_path(f"{name}.pcd"))
    assert cloud.normals.mean(axis=0)[2] < 0  # these scans face the scanner (-z)
    plans = W.plan_wound(cloud, width=WIDTH)
    assert len(plans) == n_wounds and all(p.skipped is None for p in plans)
    for p in plans:
        m = p.metrics
        assert m["min_indent_margin_mm"] >= -FillConfig.inside_tol * WIDTH
        # waypoints stay on their own wound (two wounds almost touch in the 6-wound scan)
        d = np.linalg.norm(p.points[:, None, :2] - p.wound.points[None, ::50, :2], axis=-1).min(axis=1)
        assert d.max() < 3.0
        # the target; measured 0.9917-0.9953 at this width (0.9905-0.9945 with the heat-method
        # field; 0.887-0.981 before the passes were put on their level sets, carried across holes and
        # notches, and snapped from the field's own surface)
        assert m["coverage"] >= 0.99 and m["gap_fraction"] <= 0.01
        # nor do the moves between waypoints leave the wound: the printed strokes, sampled every 20 µm,
        # stay inside the indented outline to within 15 % of the width (measured: 11 %, a chord across a
        # concave corner of the indented outline)
        sd = [p.wound.region.sdf_at(resample(s, 0.02)).min() for s in p.strokes()]
        assert min(sd) >= p.params.indentation - 0.15 * WIDTH
        # no dabs: a stroke made of one pass piece (a level set grazing the indented outline) is at least a
        # filament long, else it is not worth a nozzle lift (the arm scan's wound 1 had 30 strokes, now 19)
        for s in np.unique(p.stroke):
            m = p.stroke == s
            if not p.connector[m].any() and np.all(p.pass_id[m] >= 0):
                q = p.points[m]
                assert np.linalg.norm(np.diff(q, axis=0), axis=1).sum() >= FillConfig.dab_widths * WIDTH
        # no spikes: seen from above, every pass waypoint stays close to the chord of its neighbours
        # (a snap thrown across a cliff once made a 1.13 mm spike over two passes). Measured: at most
        # 0.27 mm, where the level set itself has a V-shaped notch 0.45 mm deep on a steep wall of the
        # arm scan's wound 1 (0.20 mm with the heat-method field, which rounds such notches)
        for pieces in p.pass_pieces():
            for q in pieces:
                if len(q) < 3:
                    continue
                uv = p.wound.region.to_uv(q)
                a, b, c = uv[:-2], uv[1:-1], uv[2:]
                ac = c - a
                t = np.clip(np.sum((b - a) * ac, 1) / np.maximum(np.sum(ac * ac, 1), 1e-12), 0, 1)
                assert np.linalg.norm(b - (a + t[:, None] * ac), axis=1).max() < 0.6 * p.params.line_space
        assert p.normals.mean(axis=0)[2] < 0  # waypoint normals face the scanner like the cloud's
    areas = sorted(p.metrics["area_mm2"] for p in plans)
    assert areas[0] > 30


def test_level_pieces_no_pass_reached_get_passes(real_scan_path):
    """With a sharper field (a quarter-cell blur) a cliff on the arm scan bends two levels back: their passes
    end there, and beyond it a 24 mm x 1 mm band went unfilled (coverage 94.4 %). The unreached pieces of
    those levels now get passes of their own (99.1 %). Both wounds are planned, as in test_one_path_per_wound:
    the merged surface is that test's grid class (32,768 rows, 512 slots), not one of its own (wound 1 alone:
    16,384 rows)."""
    from jaxplan.io import load_cloud

    cloud = load_cloud(real_scan_path("arm-phantom-2-wounds.pcd"))
    wounds, _ = W.select_wounds(cloud)
    plan = W.plan_wounds(wounds, width=WIDTH, progress=False, config=FillConfig(field_smooth_cells=0.25))[0]
    assert plan.wound is wounds[0]
    assert plan.metrics["coverage"] >= 0.99
    assert plan.metrics["min_indent_margin_mm"] >= -FillConfig.inside_tol * WIDTH
