"""``jaxplan compare`` (open3d ICP) and the optional material column of the tool-path record."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jaxplan.cloud import PointCloud
from jaxplan.errors import JaxplanError
from jaxplan.murine import murine_back


def _rigid(deg, axis, t):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(deg)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    T[:3, 3] = t
    return T


def test_registration_recovers_a_known_motion(tmp_path):
    """The reference moved by a known rigid motion plus 0.02 mm noise registers back within 0.05 mm and 0.05
    degrees, and the deviation left is the noise."""
    from jaxplan.cli import main
    from jaxplan.io import save_cloud

    ref, _ = murine_back(density=2.0, noise=0.0, seed=3)
    T = _rigid(2.0, [0.3, -0.2, 1.0], [1.2, -0.8, 0.6])
    rng = np.random.default_rng(5)
    sigma = 0.02
    P = ref.points @ T[:3, :3].T + T[:3, 3]
    Nn = ref.normals @ T[:3, :3].T
    after = PointCloud(P + Nn * rng.normal(0, sigma, (len(P), 1)))
    save_cloud(tmp_path / "ref.ply", ref)
    save_cloud(tmp_path / "after.ply", after)
    assert main(["compare", str(tmp_path / "after.ply"), str(tmp_path / "ref.ply"), "--out", str(tmp_path / "o")]) == 0
    out = json.loads((tmp_path / "o" / "compare.json").read_text())
    E = np.asarray(out["transform_after_to_reference"]) @ T  # identity when registered exactly
    ang = math.degrees(math.acos(min(1.0, (np.trace(E[:3, :3]) - 1) / 2)))
    # the worst displacement over the scan (150 mm across) of the residual motion
    disp = np.linalg.norm(ref.points @ E[:3, :3].T + E[:3, 3] - ref.points, axis=1).max()
    assert ang < 0.05 and np.linalg.norm(E[:3, 3]) < 0.05 and disp < 0.05, (ang, disp)
    s = out["deviation"]["all"]
    assert abs(s["rms"] - sigma) < 0.25 * sigma  # the deviation is the noise
    assert abs(s["signed_mean"]) < 0.2 * sigma
    for k in (1, 2, 3, 4):  # per wound through the reference's label field
        assert f"wound_{k}" in out["deviation"]
    assert (tmp_path / "o" / "compare.png").stat().st_size > 10000
    rows = (tmp_path / "o" / "deviations.csv").read_text().splitlines()
    assert rows[0] == "x,y,z,deviation" and len(rows) == len(P) + 1


def test_registration_healthy_only_and_bad_field():
    from jaxplan.layers.compare import compare

    ref, _ = murine_back(density=1.5, noise=0.0, seed=1)
    T = _rigid(1.0, [0, 0, 1], [0.5, 0.0, 0.0])
    after = PointCloud(ref.points @ T[:3, :3].T + T[:3, 3])
    res = compare(after, ref, healthy_field="label")
    E = res["T"] @ T
    assert np.linalg.norm(E[:3, 3]) < 0.05
    with pytest.raises(JaxplanError, match="field"):
        compare(after, ref, healthy_field="nope")


def test_toolpath_material_column_roundtrip(tmp_path):
    from jaxplan.toolpath import COLUMNS, make_toolpath, read_toolpath, toolpath_csv, write_toolpath, write_toolpath_ply

    P = np.c_[np.arange(6.0), np.zeros(6), np.zeros(6)]
    N = np.tile([0, 0, 1.0], (6, 1))
    plain = make_toolpath(P, N, stroke=[0, 0, 0, 1, 1, 1], layer=[1, 1, 1, 2, 2, 2])
    assert toolpath_csv(plain).splitlines()[0] == ",".join(COLUMNS)  # files without materials unchanged
    assert "material" not in plain.header()["columns"]
    tp = make_toolpath(P, N, stroke=[0, 0, 0, 1, 1, 1], layer=[1, 1, 1, 2, 2, 2], material=[0, 0, 0, 1, 1, 1])
    write_toolpath(tmp_path / "a.csv", tp)
    write_toolpath_ply(tmp_path / "a.ply", tp)
    for f in ("a.csv", "a.ply"):
        back = read_toolpath(tmp_path / f)
        assert back.material.tolist() == [0, 0, 0, 1, 1, 1] and back.layer.tolist() == [1, 1, 1, 2, 2, 2]
    assert read_toolpath(tmp_path / "a.csv").transformed(np.eye(4)).material is not None
