"""The one tool-path record: CSV/PLY round trips, NaN refused, legacy CSVs, and the G-code hand-off
(every move inside a stroke extrudes, exactly strokes - 1 travel moves, E = section x length x flow)."""

import json
import math

import numpy as np
import pytest

from jaxplan.errors import JaxplanError
from jaxplan.toolpath import from_mapping, make_toolpath, read_toolpath, write_toolpath, write_toolpath_ply


def two_strokes():
    """A turn-connected zigzag (stroke 0: passes 0, 1 with the turn carrying pass 0) and a
    separate stroke 1 (pass 2) 5 mm away, on the plane z = 0, normals +z."""
    P = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0.5, 0], [1, 0.5, 0], [0, 0.5, 0], [0, 5.5, 0], [2, 5.5, 0]]
    return make_toolpath(P, np.tile([0, 0, 2.0], (8, 1)), [0, 0, 0, 1, 1, 1, 2, 2], [0, 0, 0, 0, 0, 0, 1, 1])


def test_record_fields_and_printed_rule():
    tp = two_strokes()
    np.testing.assert_allclose(np.linalg.norm(tp.normals, axis=1), 1.0)  # normalised
    assert tp.printed.tolist() == [False, True, True, True, True, True, False, True]
    assert tp.n_strokes == 2 and [len(s) for s in tp.strokes()] == [6, 2]
    assert tp.printed_length_mm() == pytest.approx(2 + 0.5 + 2 + 2)  # the 5 mm gap is travel
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [10, 0, 0]
    moved = tp.transformed(T)
    np.testing.assert_allclose(moved.points[1], [10, 1, 0])
    assert moved.stroke.tolist() == tp.stroke.tolist() and moved.pass_id.tolist() == tp.pass_id.tolist()


def test_csv_round_trip_and_sidecar(tmp_path):
    tp = two_strokes().with_meta(metrics={"coverage": 0.97, "bad": float("nan")}, source="test")
    f = tmp_path / "p.csv"
    write_toolpath(f, tp)
    assert f.read_text().splitlines()[0] == "x,y,z,nx,ny,nz,layer,pass,stroke"
    back = read_toolpath(f)
    np.testing.assert_allclose(back.points, tp.points, atol=1e-6)
    for k in ("layer", "pass_id", "stroke"):
        assert getattr(back, k).tolist() == getattr(tp, k).tolist()
    side = json.loads(f.with_suffix(".json").read_text())
    assert side["coverage"] == 0.97 and side["bad"] is None
    assert side["toolpath"]["n_strokes"] == 2 and side["toolpath"]["n_travel_moves"] == 1
    assert back.meta["metrics"]["coverage"] == 0.97


def test_ply_round_trip_edges_only_on_printed_segments(tmp_path):
    from plyfile import PlyData

    tp = two_strokes()
    f = tmp_path / "p.ply"
    write_toolpath_ply(f, tp)
    ply = PlyData.read(str(f))
    assert not ply.text and ply.byte_order == "<"
    v, e = ply["vertex"].data, ply["edge"].data
    assert len(v) == 8 and {"nx", "layer", "pass", "stroke"} <= set(v.dtype.names)
    edges = sorted(zip(e["vertex1"].tolist(), e["vertex2"].tolist()))
    assert edges == [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (6, 7)]  # none across the 5 mm travel
    import open3d as o3d  # a third reader of the same file: the points with normals, the edges as lines

    pc, ls = o3d.io.read_point_cloud(str(f)), o3d.io.read_line_set(str(f))
    assert len(pc.points) == 8 and pc.has_normals() and len(ls.lines) == 6
    back = read_toolpath(f)
    np.testing.assert_allclose(back.points, tp.points)
    assert back.stroke.tolist() == tp.stroke.tolist() and back.pass_id.tolist() == tp.pass_id.tolist()


def test_nan_refused_on_write_and_read(tmp_path):
    tp = two_strokes()
    object.__setattr__(tp, "points", tp.points.copy())
    tp.points[3, 1] = np.nan
    f = tmp_path / "n.csv"
    with pytest.raises(JaxplanError, match="waypoint 3 has NaN"):
        write_toolpath(f, tp)
    assert not f.exists() and not f.with_suffix(".json").exists()
    f.write_text("x,y,z,nx,ny,nz,pass,stroke\n0,0,0,0,0,1,0,0\n1,0,nan,0,0,1,0,0\n")
    with pytest.raises(JaxplanError, match=r"n\.csv line 3: NaN"):
        read_toolpath(f)
    with pytest.raises(JaxplanError, match="NaN"):
        make_toolpath([[0, 0, np.inf]], [[0, 0, 1]])


def test_legacy_csvs_read(tmp_path):
    m = tmp_path / "map.csv"  # mapping CSV with a gap: pass 1 resumes after it -> a new stroke
    m.write_text("x,y,z,nx,ny,nz,pass\n0,0,0,0,0,1,0\n1,0,0,0,0,1,0\n5,0,0,0,0,1,1\n6,0,0,0,0,1,1\n")
    tp = read_toolpath(m)
    assert tp.stroke.tolist() == [0, 0, 1, 1] and tp.layer.tolist() == [0] * 4 and tp.n_strokes == 2
    one = tmp_path / "one.csv"  # no pass column: one stroke
    one.write_text("x,y,z,nx,ny,nz\n0,0,0,0,0,1\n1,0,0,0,0,1\n")
    assert read_toolpath(one).n_strokes == 1
    w = tmp_path / "w.csv"  # the old wound CSV: pass changes inside a stroke stay printed
    w.write_text("x,y,z,nx,ny,nz,pass,stroke\n0,0,0,0,0,1,-1,0\n1,0,0,0,0,1,0,1\n2,0,0,0,0,1,1,1\n")
    tp = read_toolpath(w)
    assert tp.printed.tolist() == [False, False, True] and tp.pass_id.tolist() == [-1, 0, 1]
    bad = tmp_path / "b.csv"
    bad.write_text("x,y,z,nx,ny,nz,pass\n0,0,0,0,0,1,0.5\n")
    with pytest.raises(JaxplanError, match="integers"):
        read_toolpath(bad)


def test_mapping_path_converts_segments_to_strokes():
    from jaxplan import patterns, planner, surfaces

    cloud = surfaces.sphere_cap(radius=10.0, max_polar_deg=60.0, density=20.0, seed=1)
    path = planner.map_path(cloud, patterns.zigzag(2.0, 30.0, 30.0), stp=0.8, on_gap="split")
    tp = from_mapping(path)
    assert tp.n_strokes == path.n_segments > 1
    assert np.array_equal(tp.stroke, path.segment) and len(tp) == len(path.points)


# ------------------------------------------------------------------------------------- G-code
def _gcode_moves(text):
    """[(kind, xyz, E or None)] of the G0/G1 lines, and the number of '; travel' blocks."""
    moves, travel = [], 0
    for ln in text.splitlines():
        if ln.startswith("; travel"):
            travel += 1
        if ln.startswith(("G0 ", "G1 ")):
            w = {t[0]: float(t[1:]) for t in ln.split()[1:]}
            moves.append((ln[:2], np.array([w["X"], w["Y"], w["Z"]]), w.get("E")))
    return moves, travel


def _frames(directions):
    """Rotation matrices whose z axis is each direction."""
    R = []
    for z in directions:
        x = np.cross([0.0, 1.0, 0.0], z)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0, 0])
        R.append(np.c_[x, np.cross(z, x), z])
    return np.array(R)


def assert_gcode_follows_strokes(text, tp, filament_d, flow, clearance, R):
    """Every segment of a stroke is one G1 with E = pi/4 d^2 x length x flow (1e-6 relative);
    exactly strokes - 1 travel blocks of three G0 (lift, across, descend); no E outside strokes; a travel
    block lifted ``clearance`` back along each waypoint's nozzle axis (``-R[:, :, 2]``, the TCP's z into the
    tissue)."""
    moves, travel = _gcode_moves(text)
    U = -np.asarray(R)[:, :, 2]
    U = U / np.linalg.norm(U, axis=1, keepdims=True)
    assert travel == tp.n_strokes - 1
    g1 = [m for m in moves if m[0] == "G1"]
    assert len(g1) == int(tp.printed.sum())
    seg = tp.segment_lengths()[tp.printed]
    E = np.array([m[2] for m in g1])
    np.testing.assert_allclose(E, math.pi / 4 * filament_d ** 2 * seg * flow, rtol=1e-6)
    assert all(m[2] is None for m in moves if m[0] == "G0")  # no extrusion between strokes
    # walk the program: waypoint i is reached by a G1 iff its segment is printed
    k = 0
    for i in range(len(tp)):
        if tp.printed[i]:
            assert moves[k][0] == "G1"
            np.testing.assert_allclose(moves[k][1], tp.points[i], atol=1e-4)
            k += 1
        else:  # approach (2 G0) at the start, else a travel block: lift, across, descend
            n = 2 if i == 0 else 3
            kinds = [m[0] for m in moves[k:k + n]]
            assert kinds == ["G0"] * n
            if i > 0:
                np.testing.assert_allclose(moves[k][1], tp.points[i - 1] + clearance * U[i - 1], atol=1e-4)
                np.testing.assert_allclose(moves[k + 1][1], tp.points[i] + clearance * U[i], atol=1e-4)
            np.testing.assert_allclose(moves[k + n - 1][1], tp.points[i], atol=1e-4)
            k += n
    assert [m[0] for m in moves[k:]] == ["G0"]  # the retract


def test_gcode_on_a_small_path_strokes_not_passes():
    from jaxplan.robot.export import gcode_text

    tp = two_strokes()
    R = _frames(-tp.normals)
    text = gcode_text(tp, R, np.ones(len(tp), bool), 5.0, 20.0, 0.41, 1.2, None, clearance_mm=3.0)
    assert_gcode_follows_strokes(text, tp, 0.41, 1.2, 3.0, R)
    assert "F300" in text and "F1200" in text  # 5 mm/s printing, 20 mm/s travel


def test_real_scan_wound_to_gcode(real_scan_path):
    """Plan a wound of the arm phantom, resample it as the export does, write the G-code."""
    from jaxplan.fill import plan_wounds, select_wounds
    from jaxplan.io import load_cloud
    from jaxplan.robot.config import DEFAULT
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.orientation import nozzle_directions
    from jaxplan.robot.trajectory import resample_uniform
    from jaxplan.toolpath import from_wound_plan

    wounds, _ = select_wounds(load_cloud(real_scan_path("arm-phantom-2-wounds.pcd")))
    [plan] = plan_wounds(wounds[:1], width=0.5, progress=False)  # the first wound only: what plan_wound gives
    tp = from_wound_plan(plan)
    # the hand-off defect: pass changes inside strokes (turns) must be printed, not travelled
    inside = np.flatnonzero(np.diff(tp.pass_id) != 0) + 1
    assert tp.printed[inside].sum() > 10 and tp.n_strokes >= 3
    rs = resample_uniform(tp, DEFAULT.spacing_mm)
    assert rs.n_strokes == tp.n_strokes
    seg = rs.segment_lengths()[rs.printed]
    assert seg.min() > 1e-3 and seg.max() < 1.5 * DEFAULT.spacing_mm  # no repeated waypoint, no long chord
    # pass ends kept: the waypoints on both sides of every pass change are still there
    for i in np.r_[inside, inside - 1]:
        assert np.min(np.linalg.norm(rs.points - tp.points[i], axis=1)) < 1e-9
    R = _frames(nozzle_directions(rs, DEFAULT.cone_deg))
    text = gcode_text(rs, R, np.ones(len(rs), bool), DEFAULT.speed_mm_s, DEFAULT.travel_speed,
                      DEFAULT.filament_diameter_mm, 1.3, None, clearance_mm=DEFAULT.travel_clearance_mm)
    assert_gcode_follows_strokes(text, rs, DEFAULT.filament_diameter_mm, 1.3, DEFAULT.travel_clearance_mm, R)
    # the old defect: extruding across the 4-5 mm jumps between strokes; none now
    moves, _ = _gcode_moves(text)
    prev = None
    for kind, xyz, _e in moves:
        if kind == "G1":
            assert np.linalg.norm(xyz - prev) < 1.5 * DEFAULT.spacing_mm
        prev = xyz


def test_export_api_takes_a_toolpath_without_a_file():
    """jaxplan.robot.export_toolpath on a ToolPath object: IK-checked, G-code follows the strokes."""
    from jaxplan.robot import RobotConfig, export_toolpath

    R0 = 70.0
    P, N, S, A = [], [], [], []
    for j, y in enumerate([-4.0, 0.0, 4.0]):
        xs = np.arange(-6.0, 6.01, 2.0)
        for x in (xs[::-1] if j % 2 else xs):
            z = math.sqrt(R0 * R0 - x * x - y * y)
            P.append([x, y, z - R0])
            N.append([x / R0, y / R0, z / R0])
            A.append(j)
            S.append(0 if j < 2 else 1)  # passes 0 and 1 one stroke (the turn printed), pass 2 another
    tp = make_toolpath(P, N, A, S)
    cfg = RobotConfig(spacing_mm=0.7, travel_clearance_mm=4.0, flow=0.9)
    ex = export_toolpath(tp, cfg)
    assert ex.check.all_reachable and len(ex.continuity.jumps) == 0
    assert ex.path.n_strokes == 2
    assert_gcode_follows_strokes(ex.gcode(), ex.path, cfg.filament_diameter_mm, 0.9, 4.0, ex.rotations)
    # the nozzle reached inside its cone, not on the normal: a lift along the normal would land elsewhere
    axis = -ex.rotations[:, :, 2]
    assert np.degrees(np.arccos(np.clip(np.sum(axis * ex.path.normals, axis=1), -1, 1))).max() > 1.0
    # the corner between pass 0 and the turn is kept by the resampling
    for corner in tp.points[[6, 7]]:
        assert np.min(np.linalg.norm(ex.path.transformed(np.linalg.inv(ex.setup.placement.matrix)).points
                                     - corner, axis=1)) < 1e-6
    # print time: strokes at the speed, the travel (lift back along the nozzle's axis, across, descend) at the
    # travel speed
    d = ex.path.segment_lengths()
    i = ex.path.stroke_starts[1]
    across = np.linalg.norm((ex.path.points[i] + 4 * axis[i]) - (ex.path.points[i - 1] + 4 * axis[i - 1]))
    assert ex.t[-1] == pytest.approx(d[ex.path.printed].sum() / cfg.speed_mm_s + (8 + across) / cfg.travel_speed)


def test_robot_cli_defaults_come_from_the_config():
    import dataclasses

    from jaxplan.cli.main import build_parser
    from jaxplan.robot.config import DEFAULT, RobotConfig

    parser = build_parser()
    args = parser.parse_args(["robot", "export", "p.csv", "--gcode", "g"])
    for f in dataclasses.fields(RobotConfig):
        if hasattr(args, f.name):
            assert getattr(args, f.name) == getattr(DEFAULT, f.name), f.name
    seen = {f.name for f in dataclasses.fields(RobotConfig) if hasattr(args, f.name)}
    place = parser.parse_args(["robot", "place", "p.csv", "--out", "o.json"])
    seen |= {f.name for f in dataclasses.fields(RobotConfig) if hasattr(place, f.name)}
    assert seen == {f.name for f in dataclasses.fields(RobotConfig)}  # every field has its option
