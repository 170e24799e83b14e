"""`jaxplan robot check | export | place` end to end (small paths)."""

import json
import math

import numpy as np
import pytest

from jaxplan.cli.main import main


def write_path(p, rows, header="x,y,z,nx,ny,nz,pass"):
    p.write_text(header + "\n" + "\n".join(",".join(f"{v:g}" for v in r) for r in rows) + "\n")
    return p


def cap_rows(R=70.0, half=8.0, line=4.0, step=2.0):
    rows = []
    for j, y in enumerate(np.arange(-half, half + 1e-9, line)):
        xs = np.arange(-half, half + 1e-9, step)
        for x in (xs[::-1] if j % 2 else xs):
            z = math.sqrt(R * R - x * x - y * y)
            rows.append([x + 30, y - 40, z - R + 12, x / R, y / R, z / R, j])
    return rows


@pytest.fixture
def path_csv(tmp_path):
    return write_path(tmp_path / "path.csv", cap_rows())


def test_check_reachable_json(path_csv, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["robot", "check", str(path_csv), "--json", str(out), "--cone-deg", "10",
                 "--figure", str(tmp_path / "f.png")]) == 0
    r = json.loads(out.read_text())
    for key in ("reachable_fraction", "unreachable", "max_position_error_mm", "max_nozzle_angle_deg",
                "min_joint_margin_deg"):
        assert key in r
    assert r["reachable_fraction"] == 1.0 and r["unreachable"] == []
    assert r["max_nozzle_angle_deg"] <= 10 and r["max_position_error_mm"] <= 0.1
    assert r["placement"]["source"].startswith("default")
    assert "default" in capsys.readouterr().out
    assert (tmp_path / "f.png").stat().st_size > 10000


def test_check_unreachable_exit_3(path_csv, tmp_path):
    pl = tmp_path / "far.json"
    pl.write_text(json.dumps({"matrix": [[1, 0, 0, 1500], [0, 1, 0, 0], [0, 0, 1, 200], [0, 0, 0, 1]]}))
    out = tmp_path / "r.json"
    assert main(["robot", "check", str(path_csv), "--placement", str(pl), "--json", str(out)]) == 3
    r = json.loads(out.read_text())
    assert r["reachable_fraction"] == 0.0
    assert {u["reason"] for u in r["unreachable"]} == {"out_of_reach"}
    assert len(r["unreachable"]) == r["n_waypoints"]


def test_export_formats(path_csv, tmp_path):
    d = tmp_path / "out"
    assert main(["robot", "export", str(path_csv), "--out-dir", str(d), "--speed", "4", "--spacing", "0.5"]) == 0
    poses = np.loadtxt(d / "poses.csv", delimiter=",", skiprows=1)
    assert (d / "poses.csv").read_text().startswith("t,x,y,z,qw,qx,qy,qz")
    np.testing.assert_allclose(np.linalg.norm(poses[:, 4:8], axis=1), 1, atol=1e-6)
    joints = np.loadtxt(d / "joints.csv", delimiter=",", comments="#", skiprows=2)
    assert joints.shape[1] == 1 + 7 + 1 and len(joints) == len(poses)
    np.testing.assert_allclose(joints[:, 0], poses[:, 0])
    rep = json.loads((d / "report.json").read_text())
    assert rep["continuity"]["jumps"] == []
    assert rep["print_time_s"] == pytest.approx(poses[-1, 0], abs=1e-3)
    pj = json.loads((d / "poses.json").read_text())
    assert len(pj["poses"]) == len(poses) and pj["speed_mm_s"] == 4
    g = (d / "path.gcode").read_text().splitlines()
    g1 = [ln for ln in g if ln.startswith("G1 ")]
    assert g1 and all(all(f" {a}" in ln for a in "XYZABCFE") for ln in g1)
    e = [float(ln.split(" E")[1]) for ln in g1]
    np.testing.assert_allclose(e, 0.5 * math.pi / 4 * 0.41 ** 2, rtol=0.02)  # volume per 0.5 mm segment
    assert "F240" in g1[0]  # 4 mm/s = 240 mm/min
    from jaxplan.cli.robot import OUT_DIR_FILES  # what jaxplan.argfiles protects: exactly the files written

    assert sorted(p.name for p in d.iterdir()) == sorted(OUT_DIR_FILES.values())


def test_export_refuses_unreachable_unless_allowed(tmp_path):
    rows = cap_rows() + [[1500, 0, 0, 0, 0, 1, 99], [1501, 0, 0, 0, 0, 1, 99]]
    p = write_path(tmp_path / "p.csv", rows)
    pl = tmp_path / "pl.txt"
    pl.write_text("1 0 0 600\n0 1 0 0\n0 0 1 200\n0 0 0 1\n")
    g = tmp_path / "a.gcode"
    assert main(["robot", "export", str(p), "--placement", str(pl), "--gcode", str(g)]) == 3
    assert not g.exists()
    assert main(["robot", "export", str(p), "--placement", str(pl), "--gcode", str(g), "--poses-csv",
                 str(tmp_path / "a.csv"), "--allow-unreachable"]) == 3
    assert "; SKIPPED waypoint" in g.read_text()
    flags = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)[:, -1]
    assert flags[-1] == 0 and flags[0] == 1


def test_place_cli(tmp_path):
    p = write_path(tmp_path / "p.csv", cap_rows(half=6, line=6, step=3))
    pl = tmp_path / "pl.txt"
    pl.write_text("1 0 0 860\n0 1 0 0\n0 0 1 150\n0 0 0 1\n")  # partly beyond reach (after the centroid shift)
    out = tmp_path / "placed.json"
    rc = main(["robot", "place", str(p), "--placement", str(pl), "--out", str(out), "--steps", "80"])
    assert rc == 0
    assert main(["robot", "check", str(p), "--placement", str(out)]) == 0


@pytest.mark.parametrize("case,needle", [
    ("urdf", "malformed URDF"),
    ("ee", "does not exist"),
    ("tcp", "not rigid"),
    ("normal", "zero-length normal"),
    ("base", "inside the robot base"),
])
def test_bad_input_one_line_errors(case, needle, path_csv, tmp_path, capsys):
    args = ["robot", "check", str(path_csv)]
    if case == "urdf":
        (tmp_path / "b.urdf").write_text("<robot><joint name='j'")
        args += ["--urdf", str(tmp_path / "b.urdf")]
    elif case == "ee":
        args += ["--ee-link", "nozzle_link"]
    elif case == "tcp":
        (tmp_path / "t.txt").write_text("1 0 0 0\n0 2 0 0\n0 0 1 120\n0 0 0 1\n")
        args += ["--tcp", str(tmp_path / "t.txt")]
    elif case == "normal":
        args[2] = str(write_path(tmp_path / "z.csv", [[0, 0, 0, 0, 0, 1], [1, 0, 0, 0, 0, 0]], "x,y,z,nx,ny,nz"))
    elif case == "base":
        (tmp_path / "pl.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 100\n0 0 0 1\n")
        args += ["--placement", str(tmp_path / "pl.txt")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxplan: error: ") and needle in err[0]


def test_help_for_each_subcommand(capsys):
    for sub in ("check", "export", "place"):
        with pytest.raises(SystemExit) as e:
            main(["robot", sub, "--help"])
        assert e.value.code == 0
        assert "--urdf" in capsys.readouterr().out


def test_several_paths_one_placement_one_program(tmp_path):
    """`robot export A B --placement auto`: one placement, one program printing A then B with a travel
    move between them; `robot place A B` writes the placement that reaches both."""
    a = write_path(tmp_path / "a.csv", cap_rows(half=4, line=4, step=2))
    rows_b = [[r[0] + 12, r[1], r[2]] + r[3:] for r in cap_rows(half=4, line=4, step=2)]
    b = write_path(tmp_path / "b.csv", rows_b)
    d = tmp_path / "out"
    assert main(["robot", "export", str(a), str(b), "--placement", "auto", "--out-dir", str(d)]) == 0
    rep = json.loads((d / "report.json").read_text())
    assert rep["n_reachable"] == rep["n_waypoints"] and rep["continuity"]["jumps"] == []
    g = (d / "path.gcode").read_text()
    n_a = len(np.unique([r[6] for r in cap_rows(half=4, line=4, step=2)]))
    assert g.count("; travel ") == 2 * n_a - 1  # every stroke of A and of B, one travel move between each
    poses = np.loadtxt(d / "poses.csv", delimiter=",", skiprows=1)
    # A's waypoints come first: the placement is rigid, so B's lie 12 mm from A's (x shifted in scan coordinates)
    first_b = np.flatnonzero(poses[:, 10] >= n_a)[0]
    assert np.linalg.norm(poses[first_b, 1:4] - poses[0, 1:4]) > 5
    out = tmp_path / "pl.json"
    assert main(["robot", "place", str(a), str(b), "--out", str(out)]) == 0
    assert main(["robot", "check", str(a), str(b), "--placement", str(out)]) == 0


def test_place_names_the_binding_constraint(tmp_path, capsys):
    p = write_path(tmp_path / "p.csv", cap_rows(half=4, line=4, step=2))
    pl = tmp_path / "pl.txt"
    pl.write_text("1 0 0 2400\n0 1 0 0\n0 0 1 150\n0 0 0 1\n")  # far beyond the reach
    assert main(["robot", "place", str(p), "--placement", str(pl), "--out", str(tmp_path / "o.json"),
                 "--steps", "3"]) == 3
    err = capsys.readouterr().err
    assert "binding constraint:" in err and "out_of_reach" in err
    g = tmp_path / "x.gcode"
    assert main(["robot", "export", str(p), "--placement", str(pl), "--gcode", str(g)]) == 3
    assert "--placement auto" in capsys.readouterr().err and not g.exists()


@pytest.mark.parametrize("wall_x,rc", [(3.0, 3), (12.0, 0)])
def test_export_checks_the_tool_against_the_scan(tmp_path, capsys, wall_x, rc):
    """A raised rim 3 mm beside a straight stroke hits the syringe barrel (radius 8 mm) even with the nozzle
    tilted to the edge of the 10 deg cone (``--clear-cone-deg 0``: the tilt kept inside it; at the default the
    tilt beyond the cone clears it, test_robot_collision.py): refused, the link named; 12 mm away it clears and
    report.json gives the closest approach and no collision."""
    g = np.arange(-15, 15 + 1e-9, 0.5)
    X, Y = np.meshgrid(g, g)
    Yw, Zw = np.meshgrid(g, np.arange(0.5, 40 + 1e-9, 0.5))
    cloud = np.r_[np.c_[X.ravel(), Y.ravel(), 0 * X.ravel()], np.c_[np.full(Yw.size, wall_x), Yw.ravel(), Zw.ravel()]]
    c = tmp_path / "scan.csv"
    np.savetxt(c, cloud, delimiter=",", header="x,y,z", comments="")
    p = write_path(tmp_path / "p.csv", [[0, y, 0, 0, 0, 1, 0] for y in np.arange(-5, 5.01, 1.0)])
    d = tmp_path / "out"
    assert main(["robot", "export", str(p), "--cloud", str(c), "--clear-cone-deg", "0", "--out-dir", str(d)]) == rc
    if rc:
        err = capsys.readouterr().err
        assert "the tool hits the scan" in err and "barrel" in err and not d.exists()
    else:
        rep = json.loads((d / "report.json").read_text())
        assert rep["collisions"] == []
        assert 0 < rep["min_clearance_mm"] < 1.0  # the needle just beyond its own bead (tip exclusion 1 mm)


def overhang_scene(tmp_path):
    """A floor, a raised rim at x = 12 mm (30 mm high) and an overhanging shelf on top of it whose lip
    reaches x = 4.5 mm, along y <= -3 mm; a straight stroke along y at x = 0 passes under the lip for
    y <= 3 mm (within the barrel's 8 mm radius of the lip) and is clear beyond (mm)."""
    g = np.arange(-15, 15 + 1e-9, 0.5)
    X, Y = np.meshgrid(g, g)
    Yw, Zw = np.meshgrid(np.arange(-15, -3 + 1e-9, 0.5), np.arange(0.5, 30 + 1e-9, 0.5))
    Xs, Ys = np.meshgrid(np.arange(4.5, 12 + 1e-9, 0.5), np.arange(-15, -3 + 1e-9, 0.5))
    cloud = np.r_[np.c_[X.ravel(), Y.ravel(), 0 * X.ravel()], np.c_[np.full(Yw.size, 12.0), Yw.ravel(), Zw.ravel()],
                  np.c_[Xs.ravel(), Ys.ravel(), np.full(Xs.size, 30.0)]]
    c = tmp_path / "scan.csv"
    np.savetxt(c, cloud, delimiter=",", header="x,y,z", comments="")
    p = write_path(tmp_path / "p.csv", [[0, y, 0, 0, 0, 1, 0] for y in np.arange(-10, 10.01, 1.0)])
    return p, c


def test_clearing_tilt_clears_an_overhang(tmp_path, capsys):
    """Under the overhang the nozzle along the normal hits the syringe barrel: with --no-clear-tilt that is
    refused as a collision (barrel, negative clearance); by default the nozzle tilts inside the cone where it
    must, ramps back to the normal beyond the lip, every pose clears, the joints do not jump, and it exports."""
    import re

    p, c = overhang_scene(tmp_path)
    d0 = tmp_path / "off"
    assert main(["robot", "export", str(p), "--cloud", str(c), "--out-dir", str(d0), "--no-clear-tilt"]) == 3
    err = capsys.readouterr().err
    m = re.search(r"the tool hits the scan at (\d+) pose\(s\) \(first: waypoint #\d+, (\w+), clearance (-[\d.]+) mm",
                  err)
    assert m and int(m.group(1)) >= 14 and m.group(2) == "barrel" and float(m.group(3)) < -2.0
    assert not d0.exists()
    d = tmp_path / "on"
    assert main(["robot", "export", str(p), "--cloud", str(c), "--out-dir", str(d)]) == 0
    rep = json.loads((d / "report.json").read_text())
    assert rep["collisions"] == [] and rep["min_clearance_mm"] > 0 and rep["joint_jumps"] == []
    ct = rep["clear_tilt"]
    assert ct["n_colliding_planned"] == 14 and ct["n_uncleared"] == 0 and ct["n_tilted"] >= 14
    assert ct["min_clearance_mm"] > 0 and 0 < ct["max_tilt_deg"] <= 0.9 * 10 + 1e-6
    assert rep["max_nozzle_angle_deg"] <= rep["cone_deg"] + 1e-6
    poses = np.loadtxt(d / "poses.csv", delimiter=",", skiprows=1)
    w, x, y, z = poses[:, 4:8].T  # the nozzle (TCP z axis) from the quaternion; the floor's normal is base +z
    nz = np.c_[2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]
    ang = np.degrees(np.arccos(np.clip(-nz[:, 2], -1, 1)))
    assert (ang[:14] > 5.0).all() and (ang <= 10.0 + 1e-6).all()  # tilted under the lip, inside the cone
    assert (ang[-4:] < 0.1).all()  # beyond the lip and its ramp: along the normal as planned
