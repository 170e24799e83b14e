"""The scipy per-step reference (benchmarks/reference.py) agrees with the JAX conformal walk."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import jaxplan  # noqa: E402
from jaxplan import patterns, surfaces  # noqa: E402
from jaxplan.kernels import quadric as qd  # noqa: E402

import reference  # noqa: E402

#: The pattern both tests map at Eq. (5)'s step (1.41 mm at 20 points/mm²): its 5 mm passes take steps of 1.25 mm,
#: so the walk packs its ROI into the slots of tests/test_walk.py's walk at that step (its compiled walk; the
#: 4.5 mm passes' 1.125 mm steps packed fewer and compiled one for these two tests alone).
PATTERN = (1.5, 5.0, 5.0)


def _pair(cloud, uv):
    ref = reference.reference_map(cloud, uv, "auto")
    jax_path = jaxplan.map_path(cloud, uv, method="conformal")
    return ref, jax_path


def test_plane_waypoints_agree():
    cloud = surfaces.plane(size=20.0, tilt_deg=25.0, density=20.0)
    uv = patterns.zigzag(*PATTERN)
    ref, path = _pair(cloud, uv)
    assert ref["stopped"] is None
    assert len(ref["points"]) == len(path.points) == len(ref["planar"])
    assert np.max(np.linalg.norm(ref["points"] - path.points, axis=1)) < 1e-3
    assert np.all(ref["constraint"] < 1e-8)
    # normals: the plane's
    n = np.array([0.0, -np.sin(np.radians(25.0)), np.cos(np.radians(25.0))])
    assert np.allclose(ref["normals"], n, atol=1e-3)
    m = reference.as_path(ref, cloud).metrics
    assert m["J"] < 1e-5 and path.metrics["J"] < 1e-5


def test_sphere_objective_agrees():
    cloud = surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0)
    uv = patterns.zigzag(*PATTERN)
    ref, path = _pair(cloud, uv)
    assert ref["stopped"] is None and len(ref["points"]) == len(path.points)
    j_ref = reference.as_path(ref, cloud).metrics["J"]
    j_jax = path.metrics["J"]
    assert j_ref > 0
    assert abs(j_jax - j_ref) <= 0.01 * j_ref
    # same geometry: waypoints on the sphere and close to the JAX ones
    assert np.allclose(np.linalg.norm(ref["points"], axis=1), 10.0, atol=0.02)
    assert np.max(np.linalg.norm(ref["points"] - path.points, axis=1)) < 0.05


def test_quadric_mirror_matches_kernels():
    cloud = surfaces.sphere_cap(radius=10.0, density=20.0)
    idx = jaxplan.SurfaceIndex.build(cloud, 1.4)
    roi = reference._roi_fit(idx.grid, idx.cap, np.array([0.0, 0.0, 10.0 - idx.origin[2]], np.float32),
                             np.array([1.0, 0.0, 0.0], np.float32), np.array([0.0, 0.0, 1.0], np.float32),
                             np.float32(0.3), np.float32(1.4))
    q = reference.Quad(roi.quad)
    for x, y in [(0.3, 0.1), (1.0, -0.2)]:
        assert q.height(x, y) == pytest.approx(float(qd.height(roi.quad, x, y)), abs=1e-5)
        assert np.allclose(q.normal(x, y), np.asarray(qd.normal(roi.quad, np.float32(x), np.float32(y))), atol=1e-5)
