"""``jaxplan compare`` (open3d ICP) and the optional material column of the tool-path record."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from jaxplan.cloud import PointCloud  # noqa: E402
from jaxplan.errors import JaxplanError  # noqa: E402
from jaxplan.murine import murine_back  # noqa: E402

from layers_shapes import rigid  # noqa: E402


def test_registration_recovers_a_known_motion(tmp_path):
    """The reference moved by a known rigid motion plus 0.02 mm noise registers back within 0.05 mm and 0.05
    degrees, and the deviation left is the noise."""
    from jaxplan.cli.main import main
    from jaxplan.io import save_cloud

    ref, _ = murine_back(density=2.0, noise=0.0, seed=3)
    T = rigid(2.0, [0.3, -0.2, 1.0], [1.2, -0.8, 0.6])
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
    from jaxplan.cli.compare import COMPARE_CONTENTS  # what jaxplan.argfiles protects: exactly the files written

    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == sorted(COMPARE_CONTENTS)


def test_registration_healthy_only_and_bad_field():
    from jaxplan.layers.compare import compare

    ref, _ = murine_back(density=1.5, noise=0.0, seed=1)
    T = rigid(1.0, [0, 0, 1], [0.5, 0.0, 0.0])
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


def test_robot_export_multilayer_multimaterial_csv(tmp_path):
    """`jaxplan robot check|export` take a multi-layer, multi-material CSV: the layer change is a travel lifted
    by clearance + layer height (from the JSON sidecar), the material change a T1 with a purge."""
    pytest.importorskip("torch")
    from jaxplan.cli.main import main

    R, rows = 70.0, []
    stroke = 0
    for layer, lift in ((1, 0.0), (2, 1.0)):
        for j, y in enumerate(np.arange(-6.0, 6.0 + 1e-9, 3.0)):
            xs = np.arange(-6.0, 6.0 + 1e-9, 2.0)
            for x in (xs[::-1] if j % 2 else xs):
                z = math.sqrt(R * R - x * x - y * y)
                n = np.array([x, y, z]) / R
                p = np.array([x + 30, y - 40, z - R + 12]) + lift * n
                rows.append([*p, *n, layer, j, stroke, layer - 1])
        stroke += 1
    csv = tmp_path / "wound_1.csv"
    csv.write_text("x,y,z,nx,ny,nz,layer,pass,stroke,material\n"
                   + "\n".join(",".join(f"{v:.6g}" for v in r) for r in rows) + "\n")
    (tmp_path / "wound_1.json").write_text(json.dumps({"layer_height": 1.0}))
    assert main(["robot", "check", str(csv), "--json", str(tmp_path / "c.json")]) == 0
    g = tmp_path / "p.gcode"
    assert main(["robot", "export", str(csv), "--gcode", str(g), "--purge", "1.5", "--clearance", "5"]) == 0
    lines = g.read_text().splitlines()
    assert [ln.split()[0] for ln in lines if ln.startswith("T")] == ["T0", "T1"]
    assert sum("; purge 1.5 mm^3" in ln for ln in lines) == 1
    k = next(i for i, ln in enumerate(lines) if ln.startswith("; travel") and "(layer 1 -> 2)" in ln)
    assert lines[k + 1].startswith("G0") and lines[k + 2].startswith("; tool change")
    # lifted 5 + 1 mm: the lifted G0 is 6 mm back along the last layer-1 pose's nozzle axis (base frame z up)
    zs = [float(ln.split(" Z")[1].split()[0]) for ln in lines[k - 3:k] if ln.startswith("G1")]
    z_lift = float(lines[k + 1].split(" Z")[1].split()[0])
    assert z_lift - zs[-1] > 5.5
