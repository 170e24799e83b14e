"""The paper's Eq. 4 as a pure JAX function (kernels/objective.py) against the path metrics (mm, rad)."""

import numpy as np

from jaxplan import patterns, planner
from jaxplan.kernels import objective

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)


def test_path_objective_equals_the_metrics_J_on_a_mapped_zigzag():
    """On a zigzag mapped onto the semi-ellipsoid, J_d and J_a of ``kernels.objective.path_objective``
    (per segment, weighted by its steps and angles) equal the ``J_d``/``J_a`` that ``map_path`` reports,
    and a step objective is zero exactly at the target chord on a straight run."""
    cloud = canon.semi_ellipsoid()
    path = planner.map_path(cloud, patterns.zigzag(1.5, 8.0, 6.0), stp=0.6)
    sums, counts = np.zeros(2), np.zeros(2)
    for k in np.unique(path.segment):
        m = path.segment == k
        src, pts = path.source[m], path.points[m]
        assert np.all(np.diff(src) == 1) and len(pts) >= 3
        cos_t = np.cos(np.pi - np.abs(path.turns[src[1:-1]]))
        jd, ja = objective.path_objective(np.asarray(pts, np.float32), path.steps[src[:-1]], cos_t)
        n = np.array([len(pts) - 1, len(pts) - 2])
        sums += n * np.array([float(jd), float(ja)])
        counts += n
    jd, ja = sums / counts
    assert path.metrics["J_d"] > 0 and path.metrics["J_a"] > 0
    assert abs(jd - path.metrics["J_d"]) < 1e-5 + 1e-3 * path.metrics["J_d"]
    assert abs(ja - path.metrics["J_a"]) < 1e-5 + 1e-3 * path.metrics["J_a"]
    x = np.array([2.0, 0.0, 0.0])
    cur, prev = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    assert float(objective.step_objective(x, cur, prev, 1.0, -1.0, True)) < 1e-6
    assert abs(float(objective.step_objective(1.5 * x, cur, prev, 1.0, -1.0, True)) - 1.0) < 1e-5
