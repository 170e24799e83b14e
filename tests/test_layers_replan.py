"""The closed loop (issue 33): the robust registration shared by ``jaxplan compare`` and ``jaxplan replan``,
``jaxplan simulate`` and ``jaxplan replan`` against truth (a known rigid motion, a known clog)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from layers_shapes import bowl  # noqa: E402

from jaxplan.cloud import PointCloud  # noqa: E402
from jaxplan.errors import JaxplanError  # noqa: E402
from jaxplan.murine import murine_back  # noqa: E402


def rigid(deg, axis, t):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(deg)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    T[:3, 3] = t
    return T


def test_registration_over_healthy_skin_recovers_a_large_motion():
    """Wound 1 partly filled (raised 2.5 mm), the scan moved by 3 mm and 5 degrees plus 0.02 mm noise: the
    motion comes back within 0.05 mm and 0.1 degree, measured as the worst displacement over the healthy skin."""
    from jaxplan.layers.compare import motion, register

    ref, _ = murine_back(density=2.0, noise=0.02, seed=3)
    lab = ref.fields["label"]
    P = ref.points.copy()
    P[lab == 1, 2] += 2.5
    T = rigid(5.0, [0.3, -0.2, 1.0], [2.0, -1.5, 1.5])
    assert abs(np.linalg.norm(T[:3, 3]) - 2.92) < 0.01
    A = P @ T[:3, :3].T + T[:3, 3] + np.random.default_rng(1).normal(0, 0.02, P.shape)
    reg = register(PointCloud(A), ref, lab == 0)
    E = reg.T @ T
    H = ref.points[lab == 0]
    disp = np.linalg.norm(H @ E[:3, :3].T + E[:3, 3] - H, axis=1).max()
    trans, ang = motion(E)
    assert disp < 0.05 and ang < 0.1, (disp, ang)
    assert reg.fitness > 0.9 and reg.rmse < 0.05


def test_small_reference_keeps_enough_points():
    """A 16 mm curved patch at 4 points/mm² (the old coarsest stage kept ~15 points) registers: its coarsest
    stage keeps hundreds of points and the motion comes back."""
    from jaxplan.layers.compare import motion, register

    g = np.arange(-8, 8, 0.5) + 0.25
    X, Y = np.meshgrid(g, g)
    x, y = X.ravel(), Y.ravel()
    S = PointCloud(np.c_[x, y, 0.02 * x**2 + 0.01 * y**2 + 0.003 * x * y**2])
    T = rigid(1.0, [1, 0, 1], [0.2, 0.1, 0.0])
    reg = register(PointCloud(S.points @ T[:3, :3].T + T[:3, 3]), S)
    assert reg.stages[0]["n_points"] >= 300
    trans, ang = motion(reg.T @ T)
    assert trans < 0.01 and ang < 0.05


def test_flat_ring_is_refused_not_slid(tmp_path, capsys):
    """A bowl in a flat plane against itself, registered on its healthy ring: point-to-plane cannot pin the
    in-plane motion; the registration says so in one line naming fitness and RMSE (the CLI exits 2), instead
    of sliding."""
    from jaxplan.cli import main
    from jaxplan.io import save_cloud
    from jaxplan.layers.compare import compare

    c = bowl(radius=5.0, half=16.0, density=6.0)
    with pytest.raises(JaxplanError, match=r"ambiguous \(ICP fitness 1\.00, RMSE 0\.0"):
        compare(c, c, healthy_field="label")
    save_cloud(tmp_path / "b.ply", c)
    assert main(["compare", str(tmp_path / "b.ply"), str(tmp_path / "b.ply"), "--healthy", "label",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxplan: error:") and "fitness" in err[0]
    assert not (tmp_path / "o").exists()


def test_another_surface_is_refused():
    """A different surface (the bowl's plane against the murine back) is refused, naming fitness and RMSE."""
    from jaxplan.layers.compare import register

    ref, _ = murine_back(density=2.0, noise=0.0, seed=3)
    other = bowl(radius=5.0, half=16.0, density=2.0)
    with pytest.raises(JaxplanError, match="fitness .* RMSE"):
        register(PointCloud(other.points + ref.points.mean(axis=0)), ref, ref.fields["label"] == 0)
