"""jaxplan.diff.mapping_objective against ``map_path`` on the golden record's cloud: the same waypoints and J for
both methods and both step solvers, in float32 and float64 (issue 30's "diff and map_path give the same J on the
golden cases"). Its own file (not tests/test_diff.py): it compiles its own 8 diff and 8 planner walks (a user's
preparation at 0.5 mm), so under ``pytest -n 2 --dist loadfile`` it runs beside test_diff.py's gradient tests."""

import jax
import numpy as np
import pytest

import jaxplan
from jaxplan import diff, patterns

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)


@pytest.fixture(scope="module")
def golden_cloud():
    """The cloud of the golden record's mapping cases (tests/golden/record.py: the demo's semi-ellipsoid)."""
    return canon.semi_ellipsoid()


@pytest.mark.parametrize("method", ["conformal", "geodesic"])
@pytest.mark.parametrize("solver", ["exact", "al"])
def test_same_j_as_map_path_on_the_golden_cloud(golden_cloud, method, solver):
    """The golden record's zigzag (tests/golden/record.py, 11 x 11 mm, passes 1.5 mm apart, on the demo's
    semi-ellipsoid) at an stp that divides every leg (0.5 mm: 22 and 3 steps), where ``diff``'s walk is the
    planner's: for both methods and both step solvers the same waypoints and the same J as ``map_path``, because
    both drive the same step (``kernels.step.step``: frame, ROI, fit, tangent plane, heading, status) on the same
    grid (``diff`` prepared as a user's call prepares it, for this stp; not the shared diff surface of
    tests/clouds.py). In float64
    (``map_path(precision="float64")``, ``diff`` under ``jax.enable_x64``) they part only by the rounding of the
    planner's start, projected in float32: every waypoint within 1e-6 mm, J within 1e-6 of itself. In float32
    (as used) the walks' own roundings differ (their kernels are fused differently; the planner packs the ROI's
    candidates): the exact solver to 1e-4 mm and 1e-5 in J, the AL, whose Adam iterations stop short of float
    precision, to 1e-2 mm and 1e-3."""
    uv = patterns.zigzag(1.5, 11.0, 11.0)
    for wide in (False, True):
        with jax.enable_x64(wide):
            j, d = diff.mapping_objective(golden_cloud, uv, 0.5, method=method, solver=solver, aux=True)
            j, d = float(j), jax.tree_util.tree_map(np.asarray, d)
        path = jaxplan.map_path(golden_cloud, uv, stp=0.5, method=method, solver=solver,
                                precision="float64" if wide else "float32")
        assert int(d["n_failed"]) == 0 and path.gaps == []
        pts = d["points"][d["valid"]]
        assert pts.shape == path.points.shape == (22 * 8 + 3 * 7 + 1, 3)
        exact = wide or solver == "exact"
        assert np.abs(pts - path.points).max() < (1e-6 if wide else 1e-4 if exact else 1e-2)  # mm
        rel = 1e-6 if wide else 1e-5 if exact else 1e-3
        assert j == pytest.approx(path.metrics["J"], rel=rel, abs=1e-7 if not wide else 1e-12)
        assert float(d["J_a"]) == pytest.approx(path.metrics["J_a"], rel=rel, abs=1e-7 if not wide else 1e-12)
        assert float(d["J_d"]) == pytest.approx(path.metrics["J_d"], rel=1e-4, abs=1e-7 if not wide else 1e-12)
