"""``jaxplan map`` / ``jaxplan demo`` end to end, and their one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import jaxplan
from jaxplan import surfaces
from jaxplan.cli.main import main


@pytest.fixture(scope="module")
def sphere_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("clouds") / "sphere.ply"
    jaxplan.save_cloud(path, surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=40.0, seed=2))
    return path


def test_map_writes_csv_json_and_plot(sphere_file, tmp_path):
    out = tmp_path / "z.csv"
    rc = main(["map", str(sphere_file), "--pattern", "zigzag", "--spacing", "2", "--length", "8", "--width", "8",
               "--stp", "0.7", "--out", str(out), "--plot", str(tmp_path / "z.png")])
    assert rc == 0
    header = out.read_text().splitlines()[0]
    assert header == "x,y,z,nx,ny,nz,layer,pass,stroke"  # the one tool-path CSV (jaxplan.toolpath)
    data = np.loadtxt(out, delimiter=",", skiprows=1)[:, :6]
    assert np.all(np.isfinite(data))
    r = np.linalg.norm(data[:, :3], axis=1)
    assert np.max(np.abs(r - 10.0)) < 5e-3  # on the sphere
    assert np.allclose(np.linalg.norm(data[:, 3:], axis=1), 1.0, atol=1e-5)
    m = json.loads(out.with_suffix(".json").read_text())
    for key in ("J_d", "J_a", "J", "max_angle_dev_rad", "n_waypoints", "stp", "time_s"):
        assert key in m
    assert m["n_waypoints"] == len(data) and m["stp"] == 0.7
    assert m["max_corner_angle_dev_rad"] < 0.01
    assert (tmp_path / "z.png").stat().st_size > 10_000


def test_map_projection_and_csv_pattern(sphere_file, tmp_path):
    poly = tmp_path / "poly.csv"
    poly.write_text("u,v\n-3,-3\n3,-3\n3,3\n")
    out = tmp_path / "p.csv"
    assert main(["map", str(sphere_file), "--pattern", str(poly), "--stp", "0.5", "--method", "projection",
                 "--out", str(out)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    # projection keeps the planar xy exactly
    assert np.allclose(data[0, :2], [-3, -3], atol=1e-4) and np.allclose(data[-1, :2], [3, 3], atol=1e-4)


def _write(name, text):
    def make(d):
        (d / name).write_text(text)
        return d / name

    return make


def _run(args, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jaxplan", *args], capture_output=True, text=True, cwd=tmp_path,
                          env={"JAXPLAN_CACHE_DIR": "off", "PATH": "/usr/bin:/bin"})
    return proc


@pytest.mark.parametrize(
    "make_input, extra, message",
    [
        (lambda d: d / "missing.ply", [], "not found"),
        (_write("bad.ply", "this is not a ply file"), [], "ply"),
        (_write("one.csv", "x,y,z\n1,2,3\n"), [], "only 1"),
        (_write("nan.csv", "0,0,0\n1,0,0\nnan,1,0\n0,1,0\n1,1,0\n2,2,0\n"), [], "NaN"),
        (lambda d: "sphere", ["--stp", "-1"], "positive"),
        (lambda d: "sphere", ["--stp", "0.001"], "too sparse"),
        (lambda d: "sphere", ["--center", "500,500"], "outside the cloud"),
    ],
)
def test_bad_input_is_one_line_exit_2_no_output(make_input, extra, message, tmp_path):
    src = make_input(tmp_path)
    out = tmp_path / "out.csv"
    proc = _run(["map", str(src), "--pattern", "knot", "--size", "6", *extra, "--out", str(out)], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("jaxplan: error:"), proc.stderr
    assert message.lower() in lines[0].lower()
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_help_on_every_command(tmp_path):
    for cmd in ([], ["map"], ["surface"], ["demo"]):
        proc = _run([*cmd, "--help"], tmp_path)
        assert proc.returncode == 0 and "usage" in proc.stdout.lower()
