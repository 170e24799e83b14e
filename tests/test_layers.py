"""Volumetric wounds (issue 13) against analytic truth: the rebuilt skin, wounds found by depth, the layer
stack on a cylindrical hole and a hemispherical bowl, the murine-back model end to end (CLI outputs)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from jaxplan.errors import JaxplanError  # noqa: E402
from jaxplan.layers.config import LayersConfig, material_of, parse_materials  # noqa: E402
from jaxplan.layers.depth import find_wounds, labelled_wounds  # noqa: E402
from jaxplan.layers.stack import layer_clouds, surface_area  # noqa: E402
from jaxplan.murine import WOUNDS, murine_back, skin_z  # noqa: E402
from jaxplan.murine import wall_profile as _wall  # noqa: E402

from layers_shapes import bowl, cylinder_hole  # noqa: E402

H = 1.0
#: largest predicted deviation from the rebuilt skin per murine wound (mm): the issue's target, 1 mm, on every
#: wound. Without touch-ups (jaxplan/layers/touchup.py) wound 1 missed it by 0.1 mm in one spot, a 1 mm slot on its
#: wall where the single-layer fill of layer 1 leaves a pass out and no layer above covers it (1.10 mm).
MAX_DEVIATION = {1: 1.0, 2: 1.0, 3: 1.0, 4: 1.0}


def truth_volume(w, cell=0.05):
    """Analytic-numeric cavity volume (mm³) of a murine wound: its depression integrated over the plane."""
    r = max(w.a, w.b) * 1.3
    g = np.arange(-r, r, cell) + cell / 2
    X, Y = np.meshgrid(g + w.cx, g + w.cy)
    return float(np.sum(w.depth * _wall(w.rho(X, Y))) * cell * cell)


# ----------------------------------------------------------------------------- settings
def test_materials_spec():
    bands = parse_materials("dermis:0.6,epidermis:0")
    assert bands == [("dermis", 0.6), ("epidermis", 0.0)]
    assert material_of(2.0, bands) == 0 and material_of(0.5, bands) == 1 and material_of(0.6, bands) == 1
    for bad in ("dermis", "dermis:x,epidermis:0", "epidermis:0,dermis:0.6", "dermis:0.6", "a:1,a:0", ""):
        with pytest.raises(JaxplanError):
            parse_materials(bad)


@pytest.mark.parametrize("change", [dict(layer_height=0.0), dict(layer_height=-1.0), dict(width=float("nan")),
                                    dict(min_depth=0.0), dict(materials="dermis:0.6")])
def test_bad_settings(change):
    with pytest.raises(JaxplanError):
        LayersConfig(**change).check()


# ----------------------------------------------------------------------------- skin and depth
def test_skin_rebuild_truth():
    """The issue's target at the default density (6 points/mm²) and 0.02 mm noise: RMS <= 0.1 mm and max <=
    0.3 mm over each wound (measured 0.012-0.019 mm RMS, 0.031-0.044 mm max)."""
    cloud, info = murine_back(density=6.0, noise=0.02)
    ws = labelled_wounds(cloud, None, LayersConfig())
    assert [w.label for w in ws] == [1, 2, 3, 4]
    for w in ws:
        uv = w.skin.to_frame(cloud.points[w.idx])[:, :2]
        s = w.skin.surface(uv)
        n = w.skin.normals(uv)
        err = (s[:, 2] - skin_z(s[:, 0], s[:, 1])) * n[:, 2]  # vertical gap -> distance along the normal
        assert math.sqrt(np.mean(err**2)) <= 0.1 and np.abs(err).max() <= 0.3, w.label
        assert 0.01 < w.skin.noise < 0.04  # the noise estimated from the rim (0.02 true)
        assert abs(w.volume_mm3 - truth_volume(WOUNDS[w.label - 1])) <= 0.05 * truth_volume(WOUNDS[w.label - 1])


def test_wounds_found_by_depth():
    """Labels hidden: every wound found, IoU >= 0.9 with the true labels, volume within 5 %; the model's
    clipped corners and steep flanks (deep against the first surface, at the scan's edge) are left out."""
    cloud, info = murine_back(density=3.0, noise=0.02)
    lab = cloud.fields["label"]
    ignored = []
    ws = find_wounds(cloud.points, LayersConfig(), ignored=ignored)
    assert len(ws) == 4
    assert all("edge" in d["reason"] for d in ignored)
    seen = set()
    for w in ws:
        m = np.zeros(len(lab), bool)
        m[w.idx] = True
        k = int(np.bincount(lab[m]).argmax())
        seen.add(k)
        iou = (m & (lab == k)).sum() / (m | (lab == k)).sum()
        assert iou >= 0.9, (k, iou)
        tv = truth_volume(WOUNDS[k - 1])
        assert abs(w.volume_mm3 - tv) <= 0.05 * tv, (k, w.volume_mm3, tv)
        assert abs(w.depth_max_mm - WOUNDS[k - 1].depth) <= 0.1
    assert seen == {1, 2, 3, 4}


# ----------------------------------------------------------------------------- the layer stack
def test_bowl_layer_areas():
    """Hemispherical bowl of radius 5 mm, h = 1: layer k is the sphere of radius r = 5 - (k-1) h cut c below the
    skin (c = h/2; layer 1, whose outline beads follow the remaining depth: c = min_bead h), whose area is
    2 pi r (r - c); each layer's area within 3 % (measured 0.2-2.6 %)."""
    R = 5.0
    cl = bowl(radius=R)
    w = labelled_wounds(cl, None, LayersConfig())[0]
    lcs = layer_clouds(cl.points, w, LayersConfig(), support=cl.points[w.skin.rim_index])
    assert len(lcs) == 5  # round(5 / 1)
    for lc in lcs:
        r = R - (lc.layer - 1) * H
        c = LayersConfig().min_bead * H if lc.layer == 1 else H / 2
        truth = 2 * math.pi * r * (r - c)
        assert abs(surface_area(lc.points, w.skin) - truth) <= 0.03 * truth, lc.layer
        # the points lie on the offset sphere (normal offsets of a sphere are concentric spheres)
        assert np.abs(np.linalg.norm(lc.points, axis=1) - r).max() < 0.1


def test_cylinder_wall_offsets_along_the_principal_direction():
    """A vertical wall's fresh normals are parallel to the skin: its points move up (the principal direction),
    so each layer keeps the hole's full cross-section; along their normals they would move inwards by h."""
    cl = cylinder_hole(radius=6.0, depth=3 * H)
    cfg = LayersConfig()
    w = labelled_wounds(cl, None, cfg)[0]
    lcs = layer_clouds(cl.points, w, cfg, support=cl.points[w.skin.rim_index])
    assert len(lcs) == 3
    for lc in lcs[1:]:
        assert lc.n_principal > 0
        r = np.hypot(lc.points[:, 0], lc.points[:, 1])
        assert r.max() > 6.0 - 0.1  # the wall stays where it is
    off = layer_clouds(cl.points, w, cfg.replace(wall_deg=90.0, crease_variation=1.0),
                       support=cl.points[w.skin.rim_index])
    r2 = np.hypot(off[1].points[:, 0], off[1].points[:, 1])
    low = off[1].points[:, 2] < -1.0  # without the branch the wall points float inside the hole
    assert np.any((r2 > 4.8) & (r2 < 5.3) & low & (np.abs(off[1].points[:, 2] + 2.0) > 0.3))


@pytest.fixture(scope="module")
def cylinder_plan():
    from jaxplan import plan_layers

    return plan_layers(cylinder_hole(radius=6.0, depth=3 * H), layer_height=H, width=1.0, progress=False)


def test_cylinder_hole_three_layers(cylinder_plan):
    """Depth 3h: exactly 3 layers at bed, bed + h, bed + 2h, each covering the cross-section. Of the waypoints more
    than 0.5 mm from the wall at least 97 % lie within 0.05 h of their layer's height (the rest within 0.1 h:
    measured 97.9-98.9 % over runs, the worst 0.066 h); within 0.5 mm of the wall (the perimeter loop's
    band, where the print surface ends at the crease) at most 12 % of a layer's waypoints ride higher, by at most
    0.55 h (layer 1, the scan's own crease) and 0.15 h above it (measured: 91-96 % of all waypoints within 0.05 h,
    worst 0.51 h, 0.12 h, 0.09 h; before crease points and wall points left the print surface: 60 %, up to 0.7 h)."""
    wl = cylinder_plan.wounds[0]
    tp = wl.toolpath
    assert wl.metrics["n_layers"] == 3 and sorted(set(tp.layer.tolist())) == [1, 2, 3]
    g = np.arange(-6, 6, 0.1) + 0.05
    X, Y = np.meshgrid(g, g)
    disc = np.c_[X.ravel(), Y.ravel()][np.hypot(X.ravel(), Y.ravel()) < 6.0 - 0.05]
    from scipy.spatial import cKDTree

    from jaxplan.layers.deposit import bead_samples

    for k in (1, 2, 3):
        z = tp.points[tp.layer == k, 2]
        r = np.hypot(tp.points[tp.layer == k, 0], tp.points[tp.layer == k, 1])
        err = np.abs(z - (-3.0 + (k - 1) * H))
        inner = err[r < 6.0 - 0.5]
        assert np.mean(inner <= 0.05 * H) >= 0.97 and inner.max() <= 0.1 * H, (k, inner.max())
        assert np.mean(err <= 0.05 * H) >= 0.88
        assert err.max() <= (0.55 if k == 1 else 0.15) * H
        sel = tp.layer == k
        sub = type(tp)(tp.points[sel], tp.normals[sel], tp.layer[sel], tp.pass_id[sel], tp.stroke[sel])
        s = bead_samples(sub, 1.0, 0.0, 0.05)
        d, _ = cKDTree(s[:, :2]).query(disc, k=1)
        assert np.mean(d <= 0.5 + 0.05) >= 0.95, k  # beads of width W cover the cross-section
        assert wl.metrics["layers"][k - 1]["coverage"] >= 0.95
    # never above the rebuilt skin by more than h/2, never below the bed
    assert wl.metrics["max_above_skin_mm"] <= H / 2 and wl.metrics["max_below_bed_mm"] <= 0.05
    # layer k ends where layer k+1 starts nearest: a travel (new stroke) at every layer change
    change = np.flatnonzero(np.diff(tp.layer) != 0) + 1
    assert np.all(~tp.printed[change])


# ----------------------------------------------------------------------------- murine back, end to end
@pytest.fixture(scope="module")
def murine_out(tmp_path_factory):
    from jaxplan.cli.main import main
    from jaxplan.io import save_cloud

    d = tmp_path_factory.mktemp("fill")
    cloud, info = murine_back(density=3.0, noise=0.02)
    save_cloud(d / "murine.ply", cloud)
    assert main(["fill", str(d / "murine.ply"), "--materials", "dermis:0.6,epidermis:0", "--out", str(d / "out")]) == 0
    return d / "out"


def test_murine_fill_outputs(murine_out):
    from jaxplan.io import load_cloud
    from jaxplan.toolpath import read_toolpath

    summary = json.loads((murine_out / "summary.json").read_text())
    assert summary["n_planned"] == 4
    skin = load_cloud(murine_out / "skin.ply")
    assert skin.normals is not None and len(skin.points) > 1000
    layers = {}
    for k in range(1, 5):
        m = json.loads((murine_out / f"wound_{k}.json").read_text())
        for key in ("n_layers", "layer_height", "depth_max_mm", "volume_mm3", "filled_fraction",
                    "overfill_volume_mm3", "top_deviation_mm", "time_s", "layers"):
            assert key in m, key
        assert (murine_out / f"wound_{k}.png").stat().st_size > 10000
        lab = m["label"]
        layers[lab] = m["n_layers"]
        tv = truth_volume(WOUNDS[lab - 1])
        assert abs(m["volume_mm3"] - tv) <= 0.05 * tv
        assert len(m["layers"]) == m["n_layers"]
        for row in m["layers"]:
            assert row["coverage"] > 0.75 and row["n_waypoints"] > 0 and row["area_mm2"] > 0
        tp = read_toolpath(murine_out / f"wound_{k}.csv")
        assert tp.layer.min() == 1 and np.all(np.diff(tp.layer) >= 0)  # the bed first, layers in order
        assert tp.material is not None and set(np.unique(tp.material)) <= {0, 1}
        assert m["max_above_skin_mm"] <= 0.5 and m["max_below_bed_mm"] <= 0.2
        header = (murine_out / f"wound_{k}.csv").read_text().splitlines()[0]
        assert header == "x,y,z,nx,ny,nz,layer,pass,stroke,material,bead_height"
        assert tp.bead_height is not None and np.all(tp.bead_height[~tp.printed] == 0)
        # the multi-layer PLY: open3d reads the waypoints and one line per printed segment (no travel line)
        import open3d as o3d
        from plyfile import PlyData

        ls = o3d.io.read_line_set(str(murine_out / f"wound_{k}.ply"))
        assert len(ls.points) == len(tp) and len(ls.lines) == int(tp.printed.sum())
        np.testing.assert_allclose(np.asarray(ls.points), tp.points, atol=1e-6)  # the CSV holds 1 nm
        lines = np.asarray(ls.lines)
        assert np.all(lines[:, 1] == lines[:, 0] + 1) and np.all(tp.printed[lines[:, 1]])
        v = PlyData.read(str(murine_out / f"wound_{k}.ply"))["vertex"]
        assert np.array_equal(np.asarray(v["layer"]), tp.layer)
        np.testing.assert_allclose(np.asarray(v["bead_height"]), tp.bead_height, atol=1e-6)
    # the paper's Fig. 12: wound 1 five layers at 1 mm, wound 3 one (depths 5, 3, 0.8, 2 mm)
    assert layers == {1: 5, 2: 3, 3: 1, 4: 2}
    m1 = json.loads((murine_out / "wound_1.json").read_text())
    mats = [row["material"] for row in m1["layers"]]
    assert mats == ["dermis"] * 4 + ["epidermis"]  # bead centres 4.5 .. 0.5 mm below the skin


def test_murine_predicted_repair_targets(murine_out):
    """The issue's targets at h = W = 1 mm on every wound: filled >= 97 % of the cavity, overfill <= 3 %, the
    repaired surface within 0.25 mm of the rebuilt skin on average and 1 mm at most (levelled beads; module doc of
    jaxplan.layers.deposit), and the material conserved: the beads' volume (what the G-code extrudes) is what
    fills the cavity plus the overfill. Rigid beads (each conforming at its own thickness) are reported alongside
    and are worse (measured: filled 85-92 %, mean 0.14-0.46 mm)."""
    for k in range(1, 5):
        m = json.loads((murine_out / f"wound_{k}.json").read_text())
        dep, t = m["deposition"], m["top_deviation_mm"]
        assert m["filled_fraction"] >= 0.97, (k, m["filled_fraction"])
        assert m["overfill_volume_mm3"] <= 0.03 * m["volume_mm3"], (k, m["overfill_fraction"])
        assert t["mean"] <= 0.25 and t["max"] <= MAX_DEVIATION[m["label"]], (k, t)
        assert dep["raised_volume_mm3"] == pytest.approx(dep["deposited_volume_mm3"], rel=0.02)
        assert dep["filled_volume_mm3"] + dep["overfill_volume_mm3"] <= 1.02 * dep["deposited_volume_mm3"]
        assert dep["deposited_volume_mm3"] <= 1.03 * m["volume_mm3"]
        rb = dep["rigid_beads"]
        assert rb["top_deviation_mm"]["mean"] > t["mean"] and rb["filled_fraction"] < m["filled_fraction"]
        # every layer's beads: h under the next layer, the remaining depth (up to max_bead h) elsewhere
        for row in m["layers"]:
            assert 0.0 <= row["bead_height_mm"]["min"] and row["bead_height_mm"]["max"] <= 2.0 + 1e-9


def test_murine_multilayer_csv_through_robot_check_and_export(murine_out, tmp_path):
    """jaxplan robot check|export take the multi-layer, multi-material CSV: every layer change is a travel move
    lifted clear of the layer, tool changes where the material changes, E = W x bead height x length."""
    from jaxplan.cli.main import main
    from jaxplan.toolpath import make_toolpath, read_toolpath, write_toolpath

    full = read_toolpath(murine_out / "wound_4.csv")  # two layers, two materials
    # the 80 waypoints either side of the layer change (the robot's IK over all 600 is what takes the time)
    i = int(np.flatnonzero(np.diff(full.layer) != 0)[0]) + 1
    sl = slice(max(0, i - 80), i + 80)
    tp = make_toolpath(full.points[sl], full.normals[sl], full.pass_id[sl], full.stroke[sl], full.layer[sl],
                       meta=full.meta, material=full.material[sl], bead_height=full.bead_height[sl] *
                       (full.stroke[sl] == np.r_[-1, full.stroke[sl][:-1]]))
    csv = tmp_path / "wound_4_change.csv"
    write_toolpath(csv, tp)
    assert sorted(set(tp.layer.tolist())) == [1, 2]
    assert main(["robot", "check", str(csv), "--json", str(tmp_path / "check.json")]) in (0, 3)
    rep = json.loads((tmp_path / "check.json").read_text())
    assert rep["n_waypoints"] == len(tp)
    # the G-code's structure is checked here; the needle clears the deposited beads (no collision override: the
    # tip rides at the top of the bead it lays, tests/test_robot_collision.py)
    assert main(["robot", "export", str(csv), "--gcode", str(tmp_path / "p.gcode"), "--allow-unreachable",
                 "--allow-jumps", "--spacing", "1"]) == 0
    g = (tmp_path / "p.gcode").read_text().splitlines()
    assert any("(layer 1 -> 2)" in ln for ln in g)
    n_mat = len(np.unique(tp.material))
    assert sum(ln.startswith("T") for ln in g) == n_mat  # one tool per material, changed once
    assert any("W x bead_height" in ln for ln in g)


def test_murine_gcode_tool_changes(murine_out):
    """The multi-layer, multi-material CSV through the robot's G-code writer: one T per material change, a
    purge after it, every layer change a travel lifted by clearance + h."""
    from jaxplan.robot.export import gcode_text
    from jaxplan.toolpath import read_toolpath

    tp = read_toolpath(murine_out / "wound_1.csv")
    # a nozzle 8 deg off each normal (the TCP z into the tissue): its axis is not the normal, so a lift along
    # the normal would land 6 mm x sin 8 deg = 0.84 mm from the lift along the axis
    n = tp.normals / np.linalg.norm(tp.normals, axis=1, keepdims=True)
    e = np.cross(n, [0.0, 1.0, 0.0])
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    z = -(np.cos(np.radians(8.0)) * n + np.sin(np.radians(8.0)) * e)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    R = np.stack([x, np.cross(z, x), z], axis=2)  # columns: the TCP's x, y, z in the base frame
    g = gcode_text(tp, R, np.ones(len(tp), bool), 5.0, 10.0, 0.41, 1.0, None, clearance_mm=5.0, purge_mm3=3.0)
    lines = g.splitlines()
    tools = [ln for ln in lines if ln.startswith("T")]
    changes = int(np.sum(np.diff(tp.material) != 0))
    assert changes == 1 and len(tools) == 1 + changes and tools[0].startswith("T0") and tools[1] == "T1"
    assert sum("; purge 3 mm^3" in ln for ln in lines) == changes
    n_travel = sum(ln.startswith("; travel") for ln in lines)
    assert n_travel == tp.n_strokes - 1
    # the extruded material is the beads' volume (flow 1, mm^3 of bioink), plus the purges
    total = float(lines[-2].split("=")[1].split()[0])
    w = json.loads((murine_out / "wound_1.json").read_text())["width"]
    assert total == pytest.approx(tp.bead_volume_mm3(w) + 3.0 * changes, rel=1e-4)
    # a layer change's lift: clearance + layer height (from the JSON sidecar) back along the nozzle's axis
    i = int(np.flatnonzero(np.diff(tp.layer) != 0)[0])
    k = next(j for j, ln in enumerate(lines) if "(layer 1 -> 2)" in ln)
    xyz = np.array([float(lines[k + 1].split(f" {c}")[1].split()[0]) for c in "XYZ"])
    assert np.linalg.norm(xyz - (tp.points[i] - 6.0 * R[i, :, 2])) < 1e-3
    assert np.linalg.norm(xyz - (tp.points[i] + 6.0 * n[i])) > 0.5  # not along the normal


# ----------------------------------------------------------------------------- bad input
def test_wound_only_cloud_needs_a_rim():
    from jaxplan import plan_layers
    from jaxplan.cloud import PointCloud

    cl = cylinder_hole()
    lab = cl.fields["label"]
    wound_only = PointCloud(cl.points[lab == 1], normals=cl.normals[lab == 1])
    with pytest.raises(JaxplanError, match="rim"):
        plan_layers(wound_only, labels="all")


def test_wound_at_the_scan_edge():
    cl = cylinder_hole(radius=6.0, half=20.0)
    keep = cl.points[:, 0] < 3.0  # cut the scan through the hole: no rim on its +x side
    from jaxplan.cloud import PointCloud

    cut = PointCloud(cl.points[keep], normals=cl.normals[keep], fields={"label": cl.fields["label"][keep]})
    with pytest.raises(JaxplanError, match="edge"):
        labelled_wounds(cut, None, LayersConfig())


def test_shallow_wound_nothing_to_fill():
    """Shallower than h/2: documented as 'nothing to fill' (no layer could be laid without standing more than
    h/2 proud of the skin)."""
    from jaxplan import plan_layers

    cl = cylinder_hole(radius=5.0, depth=0.4)
    with pytest.raises(JaxplanError, match="nothing to fill"):
        plan_layers(cl, layer_height=1.0)


def test_cli_bad_layer_height(tmp_path, capsys):
    from jaxplan.cli.main import main

    assert main(["fill", "nope.ply", "--layer-height", "0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxplan: error:") and "layer-height" in err[0]
    assert not (tmp_path / "o").exists()


def test_real_scans_need_a_rim(real_scan_path, tmp_path, capsys):
    """The real scans are wound-only clouds (no skin around them): one error line that says a rim is needed
    (as the whole cloud, ``--labels all``) or that no wound with a rim was found (by depth); nothing written."""
    from jaxplan.cli.main import main

    path = real_scan_path("arm-phantom-2-wounds.pcd")
    assert main(["fill", path, "--labels", "all", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rim" in err[0] and not (tmp_path / "o").exists()


def test_rim_too_small_or_too_noisy():
    """A wound with almost no healthy skin around it, or whose rim is noisier than a third of --min-depth: one
    error that says why (the skin cannot be rebuilt)."""
    from jaxplan.cloud import PointCloud

    cl = cylinder_hole(radius=6.0, half=20.0)
    r = np.hypot(cl.points[:, 0], cl.points[:, 1])
    keep = (cl.fields["label"] == 1) | (r < 6.05)  # a rim of a few points
    small = PointCloud(cl.points[keep], normals=cl.normals[keep], fields={"label": cl.fields["label"][keep]})
    with pytest.raises(JaxplanError, match="healthy point"):
        labelled_wounds(small, None, LayersConfig())
    noisy = cylinder_hole(radius=6.0, noise=0.25)
    with pytest.raises(JaxplanError, match="too noisy"):
        labelled_wounds(noisy, None, LayersConfig())


def test_layer_height_deeper_than_the_wound():
    """Documented: h deeper than the wound (but the wound deeper than h/2) plans one layer whose beads follow the
    remaining depth up to the skin; never a waypoint above the skin by more than h/2 or below the bed. (A hole of
    radius 5 mm: the field raster of the flat disc's fill in tests/test_wound.py, no compile of its own.)"""
    from jaxplan import plan_layers

    cl = cylinder_hole(radius=5.0, depth=1.5, half=9.0)
    res = plan_layers(cl, layer_height=2.5, width=1.0, progress=False)
    wl = res.wounds[0]
    m = wl.metrics
    assert m["n_layers"] == 1 and m["max_above_skin_mm"] <= 1.25 and m["max_below_bed_mm"] <= 0.05
    tp = wl.toolpath
    inner = tp.printed & (tp.pass_id >= 0) & (np.hypot(tp.points[:, 0], tp.points[:, 1]) < 2.0)
    assert np.median(tp.bead_height[inner]) == pytest.approx(1.5, abs=0.05)  # the hole's depth, not h
    assert m["filled_fraction"] >= 0.9 and m["top_deviation_mm"]["mean"] <= 0.25


def test_overhanging_wall():
    """An undercut (a hole of radius 3 mm at the skin, 5 mm at its bed): documented behaviour, no error. A nozzle
    coming down the skin normal cannot reach under the lip, so each layer's print surface leaves out the points
    a scan point overhangs (higher, steeper than 76 degrees, nearer the centre, within W/2: stack.under_overhang):
    the bed under the lip is reported (``n_under_overhang``) and left unfilled, every waypoint and its lift along
    the normal is clear of the lip, never a waypoint below the bed nor above the skin by > h/2."""
    from scipy.spatial import cKDTree

    from jaxplan import plan_layers
    from jaxplan.cloud import PointCloud

    rng = np.random.default_rng(1)
    g = np.arange(-9, 9, 0.4) + 0.2
    X, Y = np.meshgrid(g, g)
    x, y = X.ravel() + rng.uniform(-0.2, 0.2, X.size), Y.ravel() + rng.uniform(-0.2, 0.2, X.size)
    r = np.hypot(x, y)
    plane = np.c_[x, y, np.zeros(len(x))][r > 3.0]
    bed = np.c_[x, y, np.full(len(x), -2.0)][r < 5.0]
    n_w = 1200
    th, z = rng.uniform(0, 2 * np.pi, n_w), rng.uniform(-2.0, 0.0, n_w)
    rw = 3.0 + (-z / 2.0) * 2.0  # the wall leans outwards going down
    wall = np.c_[rw * np.cos(th), rw * np.sin(th), z]
    P = np.r_[plane, bed, wall]
    lab = np.r_[np.zeros(len(plane), int), np.ones(len(bed) + n_w, int)]
    res = plan_layers(PointCloud(P, fields={"label": lab}), layer_height=1.0, width=1.0, progress=False)
    m = res.wounds[0].metrics
    assert m["n_layers"] == 2 and m["n_under_overhang"] > 100
    assert m["max_above_skin_mm"] <= 0.5 and m["max_below_bed_mm"] <= 0.05
    frustum = math.pi * 2.0 / 3.0 * (3.0**2 + 3.0 * 5.0 + 5.0**2)
    assert math.pi * 3.0**2 * 2.0 < m["volume_mm3"] < frustum
    tp = res.wounds[0].toolpath
    rt = np.hypot(tp.points[:, 0], tp.points[:, 1])
    assert rt.max() < 3.0 + 0.25  # nothing under the lip (it was planned out to 4.6 mm before)
    # the lift of every waypoint (along its normal, the skin's here) meets no scan point overhanging it
    assert np.all(tp.normals[:, 2] > 0.95)
    tree = cKDTree(P[:, :2])
    for p, near in zip(tp.points, tree.query_ball_point(tp.points[:, :2], r=0.5)):
        q = P[near]
        d = np.linalg.norm(q[:, :2] - p[:2], axis=1)
        inward = (np.hypot(q[:, 0], q[:, 1]) < np.hypot(p[0], p[1]) - 0.05) | (d < 0.05)
        over = (q[:, 2] - p[2] > 4.0 * d + 1e-9) & inward
        assert not over.any(), p
    # what lies under the lip is left unfilled, and said so: the filled fraction is the reachable part
    assert 0.5 < m["filled_fraction"] < 0.97


def _pass_direction(tp, k):
    """The principal direction (xy) of layer k's printed pass chords (the perimeter left out)."""
    seg = np.flatnonzero(tp.printed & (tp.layer == k) & (tp.pass_id >= 0) & (np.r_[-1, tp.pass_id[:-1]] == tp.pass_id))
    d = tp.points[seg, :2] - tp.points[seg - 1, :2]
    _, vec = np.linalg.eigh(d.T @ d)
    return vec[:, -1]


def test_alternate_rotates_the_raster_between_layers(cylinder_plan, small_plan):
    """--alternate (default): the passes of layer 2 run at 90 degrees to layer 1's and layer 3's parallel to layer
    1's; --no-alternate: all parallel. Measured from the printed pass chords' principal direction."""
    tp = cylinder_plan.wounds[0].toolpath
    d1, d2, d3 = (_pass_direction(tp, k) for k in (1, 2, 3))
    assert math.degrees(math.acos(min(1.0, abs(float(d1 @ d2))))) > 80.0
    assert math.degrees(math.acos(min(1.0, abs(float(d1 @ d3))))) < 10.0
    wl = small_plan.wounds[0]
    assert wl.metrics["n_layers"] == 2
    e1, e2 = (_pass_direction(wl.toolpath, k) for k in (1, 2))
    assert math.degrees(math.acos(min(1.0, abs(float(e1 @ e2))))) < 10.0


# ----------------------------------------------------------------------------- determinism
#: the small case planned here and, bit for bit, in another process (the --no-alternate cylinder)
SMALL = "cylinder_hole(radius=3.0, depth=2.0, half=8.0)"
SMALL_KW = dict(layer_height=1.0, width=1.0, alternate=False, progress=False)


def _digest(res) -> str:
    import hashlib

    m = hashlib.sha256()
    for wl in res.wounds:
        tp = wl.toolpath
        for a in (tp.points, tp.normals, tp.layer, tp.pass_id, tp.stroke, tp.bead_height):
            m.update(np.ascontiguousarray(a).tobytes())
        m.update(json.dumps(wl.metrics["top_deviation_mm"], sort_keys=True).encode())
        for lc in wl.clouds:
            m.update(np.ascontiguousarray(lc.points).tobytes() + np.ascontiguousarray(lc.normals).tobytes())
    return m.hexdigest()


@pytest.fixture(scope="module")
def small_plan():
    from jaxplan import plan_layers

    return plan_layers(eval(SMALL), **SMALL_KW)


def test_same_plan_in_another_process(small_plan):
    """Same inputs, same outputs, bit for bit: the small cylinder planned in a second Python process with one
    OpenMP thread (open3d's normals) gives the same waypoints, normals, bead heights, layer clouds and deviation
    figures as this process (the previous round saw a 1 % difference between two runs on the cylinder: not
    reproduced with one code version; hashes were also equal with ``taskset -c 0`` and a cold compile cache,
    BENCHMARKS.md)."""
    import os
    import subprocess

    code = f"""
import sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
import numpy as np, json
from layers_shapes import cylinder_hole
from jaxplan import plan_layers
import test_layers
print("DIGEST", test_layers._digest(plan_layers({SMALL}, **test_layers.SMALL_KW)))
"""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    other = [ln.split()[1] for ln in out.stdout.splitlines() if ln.startswith("DIGEST")]
    assert other == [_digest(small_plan)]
