"""The closed loop (issue 33): the robust registration shared by ``jaxplan compare`` and ``jaxplan replan``,
``jaxplan simulate`` and ``jaxplan replan`` against truth (a known rigid motion, a known clog)."""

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

from layers_shapes import bowl, rigid  # noqa: E402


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
    from jaxplan.cli.main import main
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


def test_nearly_flat_ring_against_itself_holds():
    """The bowl in a nearly flat sheet (sagging 0.5 mm over its 16 mm half width: the old check refused it, an
    older ICP slid it ~85 mm) registered against itself on its healthy ring: the identity comes back (within
    1e-9 mm and degrees), fitness 1, the fit's slide along its least pinned direction reported and ~0."""
    from jaxplan.layers.compare import compare, motion

    c = bowl(radius=5.0, half=16.0, density=6.0)
    P = c.points.copy()
    P[:, 2] += 0.002 * (P[:, 0] ** 2 + 0.6 * P[:, 1] ** 2)
    d = PointCloud(P, fields=dict(c.fields))
    r = compare(d, d, healthy_field="label")
    trans, ang = motion(r["T"])
    assert trans < 1e-9 and ang < 1e-9, (trans, ang)
    last = r["registration"]["stages"][-1]
    assert last["fitness"] == 1.0 and last["slide_mm"] < 1e-6, last


def test_another_surface_is_refused():
    """A different surface (the bowl's plane against the murine back) is refused, naming fitness and RMSE."""
    from jaxplan.layers.compare import register

    ref, _ = murine_back(density=2.0, noise=0.0, seed=3)
    other = bowl(radius=5.0, half=16.0, density=2.0)
    with pytest.raises(JaxplanError, match="fitness .* RMSE"):
        register(PointCloud(other.points + ref.points.mean(axis=0)), ref, ref.fields["label"] == 0)


# ----------------------------------------------------------------------------- a two-layer plan, made by hand
H = W = 1.0


def _zigzag(skin, bed_uv_h, radius, layer, stroke0):
    """A perimeter loop 0.4 W inside the wall of radius ``radius`` and a zigzag inside it, at frame height
    ``bed_uv_h(uv)`` + (layer - 1) h, one stroke per pass, along u on odd layers and v on even ones."""
    P, S = [], []
    th = np.linspace(0.0, 2 * np.pi, 80)  # the perimeter loop W/2 inside the wall
    uv = (radius - 0.4 * W) * np.c_[np.cos(th), np.sin(th)]
    P.append(skin.to_world(np.c_[uv, bed_uv_h(uv) + (layer - 1) * H]))
    S.append(np.full(len(uv), stroke0))
    radius = radius - W
    vs = np.arange(-radius + W / 2, radius - W / 2 + 1e-9, W)
    for j, v in enumerate(vs):
        half = math.sqrt(max(radius**2 - v**2, 0.0)) - W / 2
        if half <= 0:
            continue
        u = np.linspace(-half, half, max(2, int(2 * half / 0.5) + 1))
        u = u if j % 2 == 0 else u[::-1]
        uv = np.c_[u, np.full(len(u), v)] if layer % 2 else np.c_[np.full(len(u), v), u]
        P.append(skin.to_world(np.c_[uv, bed_uv_h(uv) + (layer - 1) * H]))
        S.append(np.full(len(u), stroke0 + len(S)))
    return np.concatenate(P), np.concatenate(S)


@pytest.fixture(scope="module")
def hand_plan(tmp_path_factory):
    """A ``jaxplan fill``-shaped folder for :func:`curved_hole` (two layers of zigzags on the bed and one h above
    it, the fill's flow) and its :class:`~jaxplan.layers.loop.Plan`."""
    from jaxplan.io import save_cloud
    from jaxplan.layers.config import LayersConfig
    from jaxplan.layers.deposit import bead_heights, wound_grid
    from jaxplan.layers.loop import load_plan
    from jaxplan.layers.plan import skin_cloud, wounds_of
    from jaxplan.toolpath import make_toolpath, write_toolpath

    from layers_shapes import curved_hole

    d = tmp_path_factory.mktemp("hand")
    cloud = curved_hole(noise=0.01).with_normals()
    save_cloud(d / "scan.ply", cloud)
    cfg = LayersConfig(layer_height=H, width=W)
    (w,) = wounds_of(cloud, None, cfg, [])
    P1, S1 = _zigzag(w.skin, lambda uv: w.skin.height(uv) - 2.0, 4.0, 1, 0)
    P2, S2 = _zigzag(w.skin, lambda uv: w.skin.height(uv) - 2.0, 4.0, 2, int(S1.max()) + 1)
    P = np.r_[P1, P2]
    N = np.tile(w.skin.n0, (len(P), 1))
    tp = make_toolpath(P, N, np.zeros(len(P), int), np.r_[S1, S2], np.r_[np.ones(len(P1), int), np.full(len(P2), 2)])
    grid = wound_grid(cloud.points, w, W, W / 8)
    bead = bead_heights(tp, grid, w.skin, H, W)
    tp = make_toolpath(P, N, tp.pass_id, tp.stroke, tp.layer, bead_height=bead)
    out = d / "plan"
    out.mkdir()
    write_toolpath(out / "wound_1.csv", tp, json_sidecar=False)
    save_cloud(out / "skin.ply", skin_cloud(cloud, [w]))
    summary = dict(units="mm", n_wounds=1, n_planned=1, wounds=[dict(wound=1, n_layers=2, skipped=None)],
                   settings=cfg.as_dict(), scan=str(d / "scan.ply"), labels=None)
    (out / "summary.json").write_text(json.dumps(summary))
    return out, load_plan(out)


def test_hand_plan_predicts_a_filled_wound(hand_plan):
    from jaxplan.layers.loop import repair_figures

    _, plan = hand_plan
    pw = plan.wounds[1]
    assert pw.n_layers == 2
    fig = repair_figures(pw, pw.final)
    assert fig["filled_fraction"] > 0.96, fig


def test_simulate_without_errors_measures_the_plan(hand_plan):
    """No flow error, no motion: the re-plan's registration is the identity and the deposit measured after
    layer 1 is the plan's prediction (mean deviation under 0.02 mm, missing volume under 1 % of the cavity)."""
    from jaxplan.layers.loop import replan, simulate

    _, plan = hand_plan
    pw = plan.wounds[1]
    sim = simulate(plan, 1, seed=2)
    res = replan(sim.scan, plan, 1)
    assert res.registration["translation_mm"] < 0.01 and res.registration["rotation_deg"] < 0.01
    (wr,) = res.wounds
    d = wr.metrics["deposited"]
    vol = float((np.clip(pw.grid.skin - pw.grid.bed, 0, None) * pw.grid.inside).sum() * pw.grid.cell**2)
    assert d["mean"] < 0.02 and d["missing_volume_mm3"] < 0.01 * vol, d
    assert wr.metrics["remaining_layers"] == [2]


def test_replan_makes_up_a_clog_on_a_moved_patient(hand_plan):
    """Layer 1 printed with a clog (flow 0.3 over a 3 mm disc), the patient moved by 1 mm and 2 degrees, noise
    0.01 mm: the motion is recovered within 0.05 mm over the healthy skin and 0.1 degree; the missing volume
    measured is the true one within 15 %; layer 2 re-planned and printed on the moved patient fills >= 97 %,
    as much as the plan printed without errors, and more than the original layer 2 printed there (open loop)."""
    from jaxplan.layers.compare import motion
    from jaxplan.layers.loop import layers_upto, print_layers, repair_figures, replan, simulate

    _, plan = hand_plan
    pw = plan.wounds[1]
    sim = simulate(plan, 1, clog=(0.5, 0.0, 1.5, 0.3), move=(0.8, -0.6, 0.0, 0.0, 0.0, 2.0), noise=0.01, seed=4)
    res = replan(sim.scan, plan, 1)
    E = np.linalg.inv(res.T) @ sim.T  # identity when the motion is recovered
    H_pts = plan.cloud.points[plan.healthy]
    disp = np.linalg.norm(H_pts @ E[:3, :3].T + E[:3, 3] - H_pts, axis=1).max()
    assert disp < 0.05 and motion(E)[1] < 0.1, (disp, motion(E))
    (wr,) = res.wounds
    g = pw.grid
    true_missing = float(np.clip(pw.predicted_after(1) - sim.tops[1], 0, None)[g.inside.ravel()].sum() * g.cell**2)
    assert true_missing > 3.0
    assert abs(wr.metrics["deposited"]["missing_volume_mm3"] - true_missing) < 0.15 * true_missing
    closed = print_layers(plan, sim.tops, {1: wr.toolpath}, sim.T)[1]
    opened = print_layers(plan, sim.tops, {1: layers_upto(pw.toolpath, 1, after=True)}, sim.T)[1]
    c, o, p = repair_figures(pw, closed), repair_figures(pw, opened), repair_figures(pw, pw.final)
    # as good as the plan itself printed without errors (whose max, 2 mm, is a wall cell of the vertical wall
    # no bead reaches), and far better than the open loop
    assert c["filled_fraction"] >= 0.97 and c["filled_fraction"] >= p["filled_fraction"] - 0.005, (c, p)
    assert c["max"] <= p["max"] + 0.01 and c["mean"] <= p["mean"] + 0.01, (c, p)
    assert o["filled_fraction"] < c["filled_fraction"] - 0.03 and o["mean"] > 2 * c["mean"], (o, c)
    # the re-planned layer keeps its number and the fill's columns
    assert set(wr.toolpath.layer.tolist()) == {2}


def test_simulate_is_deterministic(hand_plan):
    from jaxplan.layers.loop import simulate

    _, plan = hand_plan
    a = simulate(plan, 1, move=(1, 0, 0, 0, 0, 1), noise=0.02, density=2.0, seed=7).scan.points
    b = simulate(plan, 1, move=(1, 0, 0, 0, 0, 1), noise=0.02, density=2.0, seed=7).scan.points
    assert np.array_equal(a, b) and 0.4 < len(a) / len(plan.cloud.points) < 0.6


class Frame:
    """The identity frame of a flat bed (what the deposit model's ``to_frame`` needs), mm."""

    e1, e2, n0 = np.eye(3)

    def to_frame(self, p):
        return np.asarray(p, float)


def test_parabolic_bead_conserves_volume():
    """A straight parabolic bead lays W x t x L (within 2 %) with its peak 1.5 t on a flat bed."""
    from jaxplan.layers.deposit import Raster, lay_path
    from jaxplan.toolpath import make_toolpath

    cell = 0.05
    g0 = np.arange(-3, 13, cell) + cell / 2
    g1 = np.arange(-3, 3, cell) + cell / 2
    z = np.zeros((len(g0), len(g1)))
    grid = Raster(g0, g1, z, z + 5, np.ones_like(z, bool), np.array([g0[0], g1[0]]) - cell / 2, cell)
    P = np.c_[np.linspace(0, 10, 21), np.zeros(21), np.zeros(21)]
    tp = make_toolpath(P, np.tile([0, 0, 1.0], (21, 1)), stroke=np.zeros(21, int))
    t = np.r_[0.0, np.full(20, 0.6)]
    top = lay_path(grid, Frame(), tp, 1.0, t, parabolic=True).top.reshape(z.shape)
    assert abs(top.sum() * cell**2 - 1.0 * 0.6 * 10) < 0.02 * 6.0
    mid = top[np.argmin(np.abs(g0 - 5)), :]
    assert abs(mid.max() - 0.9) < 0.03
    assert mid[np.abs(g1) > 0.55].max() < 1e-9  # nothing beyond W/2 (and the half cell the footprint reaches)


def test_parabolic_bead_holds_under_the_last_bit_of_its_coordinates():
    """Touch-up strokes run on raster cell centres (axis-aligned, 0.25 mm waypoints) and may be one segment long:
    a cell centre equidistant from two segments of a stroke is shared between them (``deposit.BLEND``: the rise is
    continuous), so the path moved by 1e-12 mm (as a re-plan's path is, into the scan's frame and back) lays the
    same beads (within 1e-9 mm; a flipped tie changed a column by up to the crest 1.5 t); a one-segment stroke
    gets its round caps at both ends (the bead reaches past them, symmetric about its middle), and
    :func:`profiles` (every segment at once) is the per-segment profile."""
    from jaxplan.layers.deposit import (
        SWEPT,
        BeadStack,
        Raster,
        bead_frame,
        lay_path,
        profiles,
        segment_footprints,
        stroke_neighbours,
    )
    from jaxplan.toolpath import make_toolpath

    cell = 0.125
    g = np.arange(-3, 9, cell) + cell / 2
    z = np.zeros((len(g), len(g)))
    grid = Raster(g, g, z, z + 5, np.ones_like(z, bool), np.array([g[0], g[0]]) - cell / 2, cell)
    x = g[(g > 0) & (g < 5)][::2]  # cell centres every 0.25 mm
    one = np.array([g[40], g[42]])  # a one-segment stroke, 0.25 mm long
    P = np.r_[np.c_[x, np.full(len(x), g[30]), 0 * x], np.c_[np.full(len(x), g[60]), x, 0 * x],
              np.c_[one, np.full(2, g[70]), np.zeros(2)]]
    stroke = np.r_[np.zeros(len(x), int), np.ones(len(x), int), np.full(2, 2)]
    N = np.tile([0, 0, 1.0], (len(P), 1))
    tp = make_toolpath(P, N, stroke=stroke)
    t = np.where(tp.printed, 0.4, 0.0)
    rng = np.random.default_rng(0)
    moved = make_toolpath(P + rng.uniform(-1e-12, 1e-12, P.shape), N, stroke=stroke)
    a = lay_path(grid, Frame(), tp, 1.0, t, parabolic=True).top
    b = lay_path(grid, Frame(), moved, 1.0, t, parabolic=True).top
    assert np.abs(a - b).max() < 1e-9, np.abs(a - b).max()
    feet = segment_footprints(grid, Frame(), 1.0, tp)
    st = BeadStack(grid, Frame(), 1.0)
    f, _ = bead_frame(st, tp)
    for i, w in enumerate(profiles(grid, Frame(), 1.0, tp, feet)):
        if w is not None:
            ref = st.profile(feet[i], f[i - 1], f[i], N[i], *stroke_neighbours(f, tp.printed, i, SWEPT), swept=SWEPT)
            assert np.allclose(w, ref, atol=1e-12)
    # the one-segment stroke alone: caps at both ends, symmetric about its middle
    lone = make_toolpath(P[-2:], N[-2:], stroke=np.zeros(2, int))
    top = lay_path(grid, Frame(), lone, 1.0, np.r_[0.0, 0.4], parabolic=True).top.reshape(z.shape)
    row = top[:, 70]
    i0, i1 = 40, 42
    assert row[i0 - 2] > 0.05 and row[i1 + 2] > 0.05, row[i0 - 3:i1 + 4]
    assert np.allclose(row[i0 - 3:i1 + 4], row[i0 - 3:i1 + 4][::-1], atol=1e-12)
    assert abs(top.sum() * cell**2 - 0.4 * 0.25) < 1e-9


# ----------------------------------------------------------------------------- the commands
@pytest.mark.parametrize("heading_deg, bound", [(30.0, 1.15), (90.0, 1.55)])
def test_parabolic_bead_is_swept_round_a_turn(heading_deg, bound, monkeypatch):
    """A parabolic bead along a stroke that turns by 30 and 90 degrees (0.25 mm waypoints): each cell is raised
    by its nearest segment only, so the inside of the turn is not laid twice: its top stays within ``bound``
    times the straight bead's crest 1.5 t (what remains at 90 degrees is the material a turn's inside gets
    from both legs), where the segments' own strips stacked it to about twice the crest; the volume is
    W x t x L within 2 %."""
    from jaxplan.layers import deposit
    from jaxplan.layers.deposit import Raster, lay_path
    from jaxplan.toolpath import make_toolpath

    cell = 0.05
    g = np.arange(-4, 12, cell) + cell / 2
    z = np.zeros((len(g), len(g)))
    grid = Raster(g, g, z, z + 5, np.ones_like(z, bool), np.array([g[0], g[0]]) - cell / 2, cell)
    a = math.radians(heading_deg)
    leg = np.linspace(0, 5, 21)
    P = np.r_[np.c_[leg, 0 * leg], np.c_[5 + leg[1:] * math.cos(a), leg[1:] * math.sin(a)]]
    P = np.c_[P, np.zeros(len(P))]
    tp = make_toolpath(P, np.tile([0, 0, 1.0], (len(P), 1)), stroke=np.zeros(len(P), int))
    t = np.r_[0.0, np.full(len(P) - 1, 0.6)]
    top = lay_path(grid, Frame(), tp, 1.0, t, parabolic=True).top
    assert abs(top.sum() * cell**2 - 0.6 * 10.0) < 0.02 * 6.0
    assert top.max() < bound * 0.9, top.max()
    monkeypatch.setattr(deposit, "SWEPT", False)  # the segments' own strips: the turn's inside laid twice
    assert lay_path(grid, Frame(), tp, 1.0, t, parabolic=True).top.max() > 1.9 * 0.9


def test_simulate_and_replan_commands(hand_plan, tmp_path, capsys):
    """``jaxplan simulate`` then ``jaxplan replan``: the scan and its truth, the re-planned CSV in the scan's
    frame with the fill's columns and layers from K + 1 (read back by the fill's reader), the JSON's blocks,
    the figure and the moved skin."""
    from jaxplan.cli.main import main
    from jaxplan.io import load_cloud
    from jaxplan.toolpath import COLUMNS, read_toolpath

    plan_dir, plan = hand_plan
    scan = tmp_path / "after1.ply"
    assert main(["simulate", str(plan_dir), "--layers", "1-1", "--clog=0.5,0,1.5,0.3", "--move", "0.8,-0.6,0,0,0,2",
                 "--noise", "0.01", "--seed", "4", "--out", str(scan)]) == 0
    truth = json.loads(scan.with_suffix(".json").read_text())
    T = np.asarray(truth["matrix"])
    assert main(["replan", str(scan), str(plan_dir), "--after-layer", "1", "--out", str(tmp_path / "rp")]) == 0
    out = json.loads((tmp_path / "rp" / "wound_1.json").read_text())
    M = np.asarray(out["registration"]["matrix"])
    assert np.abs(M - T)[:3, 3].max() < 0.05 and np.abs(M - T)[:3, :3].max() < 2e-3
    for key in ("rmse_mm", "fitness", "translation_mm", "rotation_deg"):
        assert key in out["registration"]
    assert set(out["deposited"]) >= {"mean", "max", "missing_volume_mm3", "excess_volume_mm3"}
    assert out["remaining_layers"] == [2] and out["time_s"] > 0
    assert set(out["predicted_final_deviation_mm"]) == {"replanned", "as_planned"}
    csv = tmp_path / "rp" / "wound_1.csv"
    assert csv.read_text().splitlines()[0] == ",".join(list(COLUMNS) + ["bead_height"])
    tp = read_toolpath(csv)
    assert set(tp.layer.tolist()) == {2} and tp.stroke[0] == 0
    # in the scan's frame: the re-planned path moved back by the truth lies over the plan's layer 2
    back = tp.transformed(np.linalg.inv(T)).points
    planned = plan.wounds[1].toolpath.points[plan.wounds[1].toolpath.layer == 2]
    assert np.abs(back[:, :2].mean(axis=0) - planned[:, :2].mean(axis=0)).max() < 0.3
    skin = load_cloud(tmp_path / "rp" / "skin.ply")
    assert np.allclose(skin.points, plan.skin.points @ M[:3, :3].T + M[:3, 3], atol=1e-5)
    assert (tmp_path / "rp" / "wound_1.png").stat().st_size > 10000
    # the robot's export takes the re-planned CSV as it is: G-code per layer, E = W x bead_height x length; the
    # needle clears the deposited beads (the tip at the top of the bead it lays: no collision override)
    assert main(["robot", "export", str(csv), "--gcode", str(tmp_path / "rest.gcode"), "--allow-unreachable",
                 "--allow-jumps", "--spacing", "1", "--out-dir", str(tmp_path / "robot")]) == 0
    g = (tmp_path / "rest.gcode").read_text()
    assert "layer 2" in g and "W x bead_height" in g
    # as it is: the program extrudes the CSV's bead volume (W x bead_height x length) and prints its strokes and
    # layers only
    import re

    per = float(re.search(r"; E = ([0-9.eE+-]+) mm\^3 of bioink per mm\^3 of bead", g).group(1))
    e = sum(float(tok[1:]) for line in g.splitlines() if line.startswith("G1 ")
            for tok in line.split(";")[0].split() if tok.startswith("E"))
    # the bead width from the re-plan's wound_1.json (without it the exporter took the 0.41 mm filament: 41 %);
    # within 5 %: resampled at 1 mm, each new segment takes the bead of the old segment nearest its middle
    assert f"(W = {W:g} mm," in g
    assert e == pytest.approx(per * tp.bead_volume_mm3(W), rel=0.05), (e, per, tp.bead_volume_mm3(W))
    assert len(re.findall(r"^; stroke \d+ \(layer 2,", g, flags=re.M)) == tp.n_strokes
    assert not re.search(r"^; stroke \d+ \(layer [^2]", g, flags=re.M)


def _refused(capsys, argv, out):
    from jaxplan.cli.main import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxplan: error:"), err
    assert not Path(out).exists()
    return err[0]


def test_replan_bad_input(hand_plan, tmp_path, capsys):
    """One-line errors, exit 2, nothing written: K outside the plan's layers, a folder that is not a fill
    output, a scan in metres, a scan of another patient, a scan of too little healthy skin."""
    from jaxplan.io import save_cloud
    from jaxplan.layers.loop import simulate

    from layers_shapes import bowl

    plan_dir, plan = hand_plan
    sim = simulate(plan, 1, seed=1)
    scan = tmp_path / "s.ply"
    save_cloud(scan, sim.scan)
    out = tmp_path / "o"
    for k in ("0", "2", "7"):
        assert "outside the plan's layers" in _refused(
            capsys, ["replan", str(scan), str(plan_dir), "--after-layer", k, "--out", str(out)], out)
    (tmp_path / "notplan").mkdir()
    assert "not a jaxplan fill output" in _refused(
        capsys, ["replan", str(scan), str(tmp_path / "notplan"), "--after-layer", "1", "--out", str(out)], out)
    save_cloud(tmp_path / "m.ply", PointCloud(sim.scan.points / 1000.0))
    assert "metres" in _refused(
        capsys, ["replan", str(tmp_path / "m.ply"), str(plan_dir), "--after-layer", "1", "--out", str(out)], out)
    save_cloud(tmp_path / "other.ply", bowl(radius=4.0, half=14.0, density=4.0))
    assert "fitness" in _refused(
        capsys, ["replan", str(tmp_path / "other.ply"), str(plan_dir), "--after-layer", "1", "--out", str(out)], out)
    P = sim.scan.points
    save_cloud(tmp_path / "crop.ply", PointCloud(P[np.hypot(P[:, 0], P[:, 1]) < 5.0]))
    msg = _refused(capsys, ["replan", str(tmp_path / "crop.ply"), str(plan_dir), "--after-layer", "1",
                            "--out", str(out)], out)
    assert "too little healthy skin" in msg and "fitness" in msg and "RMSE" in msg
    assert "--wound 5" in _refused(capsys, ["replan", str(scan), str(plan_dir), "--after-layer", "1", "--wound",
                                            "5", "--out", str(out)], out)
    assert "outside the plan's layers" in _refused(
        capsys, ["simulate", str(plan_dir), "--layers", "1-3", "--out", str(tmp_path / "x.ply")], tmp_path / "x.ply")


def _passes(spacing, n=7, length=10.0):
    from jaxplan.toolpath import make_toolpath

    P, S = [], []
    for j in range(n):
        x = np.linspace(0, length, 21)
        P.append(np.c_[x, np.full(21, (j - n // 2) * spacing), np.zeros(21)])
        S.append(np.full(21, j))
    P = np.concatenate(P)
    return make_toolpath(P, np.tile([0, 0, 1.0], (len(P), 1)), stroke=np.concatenate(S))


def test_flat_top_step_over_for_parabolic_beads():
    """Parabolic beads 2W/3 apart (the planner's step-over for that ink) leave a nearly flat top: the analytic
    sum of the parabolas ripples between 8/9 and 10/9 of the peak (2/9 of the mean, which is t W / spacing);
    W apart they leave grooves down to the bed (analytic ripple 1.5). The config picks the step-over only for
    parabolic beads and only without --line-space."""
    from jaxplan.layers.config import LayersConfig
    from jaxplan.layers.deposit import Raster, lay_path

    cell, t = 0.02, 0.5
    g0 = np.arange(-2, 12, cell) + cell / 2
    g1 = np.arange(-6, 6, cell) + cell / 2
    z = np.zeros((len(g0), len(g1)))
    grid = Raster(g0, g1, z, z + 5, np.ones_like(z, bool), np.array([g0[0], g1[0]]) - cell / 2, cell)
    ripple = {}
    for d in (2.0 / 3.0, 1.0):
        tp = _passes(d)
        bead = np.where(tp.printed, t, 0.0)
        top = lay_path(grid, Frame(), tp, 1.0, bead, parabolic=True).top.reshape(z.shape)
        mid = top[np.argmin(np.abs(g0 - 5.0)), np.abs(g1) <= d]  # across the middle passes
        ripple[d] = (mid.max() - mid.min()) / mid.mean()
        assert abs(mid.mean() - t / d) < 0.05 * t / d
    assert abs(ripple[2.0 / 3.0] - 2.0 / 9.0) < 0.03 and ripple[1.0] > 1.3, ripple
    assert LayersConfig().step_over is None
    assert abs(LayersConfig(bead="parabolic").step_over - 2.0 / 3.0) < 1e-12
    assert LayersConfig(bead="parabolic", line_space=0.9).step_over == 0.9
    with pytest.raises(JaxplanError, match="--bead"):
        LayersConfig(bead="runny").check()


def test_replan_is_deterministic(hand_plan):
    """The same scan re-planned twice: the same transform and tool path, bit for bit (open3d's ICP runs on one
    thread: its threaded sums differed in the 14th digit)."""
    from jaxplan.layers.loop import replan, simulate
    from jaxplan.toolpath import toolpath_csv

    _, plan = hand_plan
    sim = simulate(plan, 1, clog=(0.5, 0.0, 1.5, 0.3), move=(0.8, -0.6, 0.0, 0.0, 0.0, 2.0), noise=0.01, seed=4)
    a, b = replan(sim.scan, plan, 1), replan(sim.scan, plan, 1)
    assert np.array_equal(a.T, b.T)
    assert toolpath_csv(a.wounds[0].toolpath) == toolpath_csv(b.wounds[0].toolpath)
    assert a.wounds[0].metrics["deposited"] == b.wounds[0].metrics["deposited"]


def test_closed_loop_on_the_forearm():
    """The loop on a curved arm-like model (:func:`jaxplan.murine.forearm`, h = W = 1 mm, planned by the fill):
    layers 1-2 printed with a clog (flow 0.3 over a 4 mm disc at wound 1's centre) on a patient then moved by
    1 mm and a 2-degree roll, scanned with 0.02 mm noise, re-planned after layer 2 and the rest printed on the
    moved patient: the motion recovered within 0.05 mm over the healthy skin (a tapered cylinder pins it), and
    wound 1's final top against the rebuilt skin filled >= 97 % with max deviation <= 1 mm, where the open loop
    (the original layers 3-4 printed where they were planned) is measured worse in both."""
    from jaxplan.layers.compare import motion
    from jaxplan.layers.loop import layers_upto, plan_from_result, print_layers, repair_figures, replan, simulate
    from jaxplan.layers.plan import plan_layers
    from jaxplan.murine import forearm

    cloud, info = forearm(density=3.0, noise=0.02)
    plan = plan_from_result(cloud, plan_layers(cloud, progress=False))
    pw = plan.wounds[1]
    assert pw.n_layers == info["wounds"][0]["layers_1mm"] == 4
    sim = simulate(plan, 2, clog=(-12.0, 5.0, 2.0, 0.3), move=(0.6, -0.8, 0.0, 2.0, 0.0, 0.0), noise=0.02, seed=0)
    assert abs(motion(sim.T)[1] - 2.0) < 1e-9
    res = replan(sim.scan, plan, 2)
    E = np.linalg.inv(res.T) @ sim.T
    H_pts = plan.cloud.points[plan.healthy]
    disp = np.linalg.norm(H_pts @ E[:3, :3].T + E[:3, 3] - H_pts, axis=1).max()
    assert disp < 0.05 and motion(E)[1] < 0.1, (disp, motion(E))
    wr = next(w for w in res.wounds if w.index == 1)
    assert wr.metrics["remaining_layers"] == [3, 4] and wr.metrics["deposited"]["missing_volume_mm3"] > 10.0
    closed = print_layers(plan, sim.tops, {1: wr.toolpath}, sim.T)[1]
    opened = print_layers(plan, sim.tops, {1: layers_upto(pw.toolpath, 2, after=True)}, sim.T)[1]
    c, o = repair_figures(pw, closed), repair_figures(pw, opened)
    assert c["filled_fraction"] >= 0.97 and c["max"] <= 1.0, c
    assert o["filled_fraction"] < c["filled_fraction"] - 0.02 and o["max"] > c["max"] + 0.5, (o, c)


#: a box (x0, x1, y0, y1, mm) around murine wound 1 (5 layers at h = 1 mm) with healthy skin all round it
WOUND_1 = (-68.0, -8.0, -16.0, 32.0)


def test_parabolic_closed_loop_on_murine_wound_1():
    """The issue's loop for a parabolic ink on murine wound 1 (the hardest case: its clog's sharp rim under a
    parabolic bead), planned by the fill for that bead: layers 1-2 printed with a clog (flow 0.3 over a 4 mm disc
    at the wound's centre) on a patient then moved by 1 mm and 2 degrees, scanned with 0.02 mm noise at 3
    points/mm², re-planned after layer 2 and the rest printed on the moved patient, all in parabolic beads. The
    deposit measured (the printed beads' flows fitted to the scan) is within 0.5 mm of the true one in every cell
    (a linear interpolation of the scan was 0.77 mm off at the clog's rim), and the final top against the rebuilt
    skin is filled >= 97 % with max deviation <= 1 mm (before: 98.9 %, 1.19 mm), where the open loop is far worse."""
    from jaxplan.layers.loop import layers_upto, plan_from_result, print_layers, repair_figures, replan, simulate
    from jaxplan.layers.plan import plan_layers

    cloud, _ = murine_back(density=3.0, noise=0.02)
    P = cloud.points
    x0, x1, y0, y1 = WOUND_1
    m = (P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)
    crop = PointCloud(P[m], fields={"label": cloud.fields["label"][m]})
    plan = plan_from_result(crop, plan_layers(crop, bead="parabolic", progress=False))
    (pw,) = plan.wounds.values()
    assert pw.index == 1 and pw.n_layers == 5
    kw = dict(bead="parabolic", clog=(-38.0, 8.0, 2.0, 0.3), move=(0.6, -0.8, 0.0, 0.0, 0.0, 2.0), noise=0.02)
    sim = simulate(plan, 2, seed=0, **kw)
    res = replan(sim.scan, plan, 2)
    (wr,) = res.wounds
    inside = pw.grid.inside.ravel()
    assert np.abs(wr.measured - sim.tops[1])[inside].max() < 0.5
    closed = print_layers(plan, sim.tops, {1: wr.toolpath}, sim.T, "parabolic")[1]
    opened = print_layers(plan, sim.tops, {1: layers_upto(pw.toolpath, 2, after=True)}, sim.T, "parabolic")[1]
    c, o = repair_figures(pw, closed), repair_figures(pw, opened)
    assert c["filled_fraction"] >= 0.97 and c["max"] <= 1.0, c
    assert o["filled_fraction"] < c["filled_fraction"] - 0.03 and o["max"] > c["max"] + 1.0, (o, c)
