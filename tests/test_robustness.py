"""Issue 12: every bad input and bad destination gets one clean error before any work; outputs as a set.

One test (or one parametrized family) per class of bad input:

1. truncated / mismatched PLY and PCD files are refused, naming the file and the line;
2. every kind of bad destination (a folder, a read-only folder, a file as folder, a missing folder, a
   wrong extension) and every unreadable input, for every command: one line, exit 2, nothing written;
3. argparse errors and other unhandled input errors: the one ``jaxplan: error:`` line;
4. Ctrl-C (SIGINT to a subprocess) during planning and during writing: exit 130, no output set or the
   previous complete one;
5. output files get the process umask;
6. misleading messages: a cloud in metres, a direction along the normal, a sparse cloud's long step.

Lengths in mm.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxplan._atomic import check_destination, output_set, write_text
from jaxplan.cli.main import main
from jaxplan.cloud import PointCloud
from jaxplan.errors import JaxplanError
from jaxplan.io import load_cloud, save_cloud

PLY_HEAD = ("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n")
PCD_HEAD = ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {w}\nHEIGHT 1\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")


def _rows(n, seed=0):
    g = np.random.default_rng(seed)
    xy = g.uniform(-5, 5, (n, 2))
    return np.c_[xy, 0.05 * (xy**2).sum(1)]


def _text_rows(pts):
    return "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in pts)


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("jaxplan: error: "), err
    assert "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------ 1. strict readers
def _bad_files(tmp: Path):
    pts = _rows(50)
    cases = {}
    (tmp / "trunc.ply").write_text(PLY_HEAD.format(n=5000) + _text_rows(pts))
    cases["trunc.ply"] = r"trunc\.ply:58: truncated: the header declares 5000 vertex"  # 7 header lines + 50 rows
    (tmp / "header_only.ply").write_text(PLY_HEAD.format(n=100))
    cases["header_only.ply"] = r"header_only\.ply:8: truncated"
    (tmp / "extra.ply").write_text(PLY_HEAD.format(n=40) + _text_rows(pts))
    cases["extra.ply"] = r"extra\.ply:48: 10 data line\(s\) after the 40"
    short = _text_rows(pts).splitlines()
    short[9] = " ".join(short[9].split()[:2])
    (tmp / "short_row.ply").write_text(PLY_HEAD.format(n=50) + "\n".join(short) + "\n")
    cases["short_row.ply"] = r"short_row\.ply:17: early end-of-line in vertex 9, property 'z'"
    save_cloud(tmp / "bin.ply", PointCloud(pts))
    data = (tmp / "bin.ply").read_bytes()
    (tmp / "bin_trunc.ply").write_bytes(data[:-30])
    cases["bin_trunc.ply"] = (r"bin_trunc\.ply: truncated: the header declares 50 vertex element\(s\) "
                              r"but the data end after 48")  # 24-byte rows
    (tmp / "trunc.pcd").write_text(PCD_HEAD.format(w=1000, n=1000) + _text_rows(pts[:10]))
    cases["trunc.pcd"] = r"trunc\.pcd:21: POINTS 1000 in the header but the file holds 10 data row"
    rows = _text_rows(pts[:10]).splitlines()
    rows[4] += " 7.0"
    (tmp / "wide_row.pcd").write_text(PCD_HEAD.format(w=10, n=10) + "\n".join(rows) + "\n")
    cases["wide_row.pcd"] = r"wide_row\.pcd:15: expected 3 values \(x y z\), got 4"
    (tmp / "wh.pcd").write_text(PCD_HEAD.format(w=7, n=10) + _text_rows(pts[:10]))
    cases["wh.pcd"] = r"wh\.pcd:9: POINTS 10 is not WIDTH x HEIGHT \(7 x 1\)"
    save_cloud(tmp / "bin.pcd", PointCloud(pts))
    data = (tmp / "bin.pcd").read_bytes()
    (tmp / "bin_trunc.pcd").write_bytes(data[: len(data) - 100])
    cases["bin_trunc.pcd"] = (r"bin_trunc\.pcd: truncated PCD: POINTS 50 needs 1200 data bytes, "
                              r"the file holds 1100 \(45 complete")
    (tmp / "bin_extra.pcd").write_bytes(data + b"\x01" * 24)
    cases["bin_extra.pcd"] = r"bin_extra\.pcd: 24 byte\(s\) after the 50 points"
    return cases


def test_truncated_or_mismatched_ply_and_pcd_are_refused_naming_file_and_line(tmp_path):
    cases = _bad_files(tmp_path)
    for name, pattern in cases.items():
        with pytest.raises(JaxplanError, match=pattern):
            load_cloud(tmp_path / name)
    # the strict readers still read good files exactly (ASCII PLY, ASCII PCD, binary PLY and PCD)
    pts = _rows(50)
    (tmp_path / "good.ply").write_text(PLY_HEAD.format(n=50) + _text_rows(pts))
    (tmp_path / "good.pcd").write_text(PCD_HEAD.format(w=50, n=50) + _text_rows(pts))
    for name in ("good.ply", "good.pcd", "bin.ply", "bin.pcd"):
        c = load_cloud(tmp_path / name)
        assert c.n == 50
        np.testing.assert_allclose(c.points, pts, atol=6e-5)


def test_real_scans_pass_the_strict_pcd_check(real_scan_path, tmp_path):
    path = Path(real_scan_path("arm-phantom-2-wounds.pcd"))
    raw = path.read_bytes()
    assert b"POINTS 18689" in raw[:2000]
    assert load_cloud(path).n == 18689  # the header's POINTS, all there
    (tmp_path / "cut.pcd").write_bytes(raw[: len(raw) - 12])  # the real scan, 12 bytes short
    with pytest.raises(JaxplanError, match=r"cut\.pcd: truncated PCD: POINTS 18689 .* \(18688 complete"):
        load_cloud(tmp_path / "cut.pcd")


def test_truncated_ply_on_the_command_line_writes_nothing(tmp_path, capsys):
    _bad_files(tmp_path)
    before = _listing(tmp_path)
    assert main(["map", str(tmp_path / "trunc.ply"), "--pattern", "zigzag", "--out", str(tmp_path / "o.csv")]) == 2
    assert "trunc.ply:58" in _one_error_line(capsys.readouterr().err)
    assert _listing(tmp_path) == before


# ------------------------------------------------------------------ 2. destinations and inputs
def _path_csv(p: Path) -> Path:
    rows = []
    R = 70.0
    for j, y in enumerate(np.arange(-8.0, 8.0 + 1e-9, 4.0)):
        xs = np.arange(-8.0, 8.0 + 1e-9, 2.0)
        for x in (xs[::-1] if j % 2 else xs):
            z = np.sqrt(R * R - x * x - y * y)
            rows.append([x + 30, y - 40, z - R + 12, x / R, y / R, z / R, j])
    p.write_text("x,y,z,nx,ny,nz,pass\n" + "\n".join(",".join(f"{v:g}" for v in r) for r in rows) + "\n")
    return p


@pytest.fixture
def workdir(tmp_path):
    """A folder with a cloud, a path, a file, a folder and a read-only location."""
    save_cloud(tmp_path / "cloud.ply", PointCloud(_rows(400)))
    _path_csv(tmp_path / "path.csv")
    (tmp_path / "afile").write_text("x\n")
    for name in ("adir", "adir.csv", "adir.json", "adir.png", "adir.ply"):
        (tmp_path / name).mkdir()
    (tmp_path / "bad").mkdir()
    _bad_files(tmp_path / "bad")
    (tmp_path / "binary.bin").write_bytes(bytes(range(256)) * 4)
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    if os.geteuid() == 0:  # root writes into a 0555 folder: use a folder no one can create files in
        ro = Path("/proc")
    yield tmp_path, ro
    os.chmod(tmp_path / "ro", 0o755)


def _commands(d: Path, ro: Path):
    """(command line, the destination kind it breaks) for every command and every kind of bad destination."""
    cloud, path = str(d / "cloud.ply"), str(d / "path.csv")
    m = ["map", cloud, "--pattern", "zigzag", "--stp", "1.5"]
    ok = str(d / "ok.csv")
    cases = {
        "map --out folder": m + ["--out", str(d / "adir.csv")],
        "map --out read-only": m + ["--out", str(ro / "o.csv")],
        "map --out under a file": m + ["--out", str(d / "afile" / "o.csv")],
        "map --out missing folder": m + ["--out", str(d / "nodir" / "o.csv")],
        "map --out extension": m + ["--out", str(d / "o.txt")],
        "map OUT.json folder": m + ["--out", str(d / "adir.csv").replace("adir.csv", "adir") + ".csv"],
        "map --plot folder": m + ["--out", ok, "--plot", str(d / "adir.png")],
        "map --plot extension": m + ["--out", ok, "--plot", str(d / "o.jpg")],
        "map --plot read-only": m + ["--out", ok, "--plot", str(ro / "o.png")],
        "wound --out file": ["wound", cloud, "--out", str(d / "afile")],
        "wound --out read-only": ["wound", cloud, "--out", str(ro / "w")],
        "wound --out under a file": ["wound", cloud, "--out", str(d / "afile" / "w")],
        "surface --out folder": ["surface", "plane", "--out", str(d / "adir.ply")],
        "surface --out read-only": ["surface", "plane", "--out", str(ro / "s.ply")],
        "surface --out extension": ["surface", "plane", "--out", str(d / "s.png")],
        "demo --out file": ["demo", "--out", str(d / "afile")],
        "check --json folder": ["robot", "check", path, "--json", str(d / "adir")],
        "check --json read-only": ["robot", "check", path, "--json", str(ro / "c.json")],
        "check --figure extension": ["robot", "check", path, "--json", str(d / "c.json"), "--figure", str(d / "c.gif")],
        "check --figure under a file": ["robot", "check", path, "--json", str(d / "c.json"),
                                        "--figure", str(d / "afile" / "sub" / "c.png")],
        "surface --out under a file": ["surface", "plane", "--out", str(d / "afile" / "s.ply")],
        "export --out-dir file": ["robot", "export", path, "--out-dir", str(d / "afile")],
        "export --out-dir read-only": ["robot", "export", path, "--out-dir", str(ro / "e")],
        "export --gcode folder": ["robot", "export", path, "--out-dir", str(d / "e"), "--gcode", str(d / "adir")],
        "export --figure extension": ["robot", "export", path, "--out-dir", str(d / "e"), "--figure", str(d / "a.jpg")],
        "place --out folder": ["robot", "place", path, "--out", str(d / "adir"), "--steps", "1"],
        "place --out read-only": ["robot", "place", path, "--out", str(ro / "p.json"), "--steps", "1"],
        "place --figure extension": ["robot", "place", path, "--out", str(d / "p.json"), "--figure",
                                     str(d / "p.xyz"), "--steps", "1"],
        "place --out overwrites its input": ["robot", "place", path, "--out", path, "--steps", "1"],
        # unreadable inputs, found before any output is written
        "check --cloud missing": ["robot", "check", path, "--json", str(d / "c.json"), "--cloud", str(d / "no.ply")],
        "check --cloud truncated": ["robot", "check", path, "--json", str(d / "c.json"), "--figure",
                                    str(d / "c.png"), "--cloud", str(d / "bad" / "trunc.ply")],
        "export --cloud truncated": ["robot", "export", path, "--out-dir", str(d / "e"),
                                     "--cloud", str(d / "bad" / "trunc.pcd")],
        "place --tcp binary": ["robot", "place", path, "--out", str(d / "p.json"), "--tcp", str(d / "binary.bin")],
        "export --placement binary": ["robot", "export", path, "--out-dir", str(d / "e"),
                                      "--placement", str(d / "binary.bin")],
        "check --tcp folder": ["robot", "check", path, "--json", str(d / "c.json"), "--tcp", str(d / "adir")],
        "check --worst -1": ["robot", "check", path, "--json", str(d / "c.json"), "--worst", "-1"],
        "wound truncated cloud": ["wound", str(d / "bad" / "bin_trunc.pcd"), "--out", str(d / "w")],
    }
    return cases


CASES = sorted(_commands(Path("/x"), Path("/ro")))


@pytest.mark.parametrize("case", CASES)
def test_bad_destination_or_input_one_line_before_any_work_nothing_written(workdir, case, capsys):
    d, ro = workdir
    argv = _commands(d, ro)[case]
    before = _listing(d)
    t0 = time.perf_counter()
    rc = main(argv)
    elapsed = time.perf_counter() - t0
    assert rc == 2, case
    _one_error_line(capsys.readouterr().err)
    assert _listing(d) == before, case  # not one file, not a partial folder
    assert elapsed < 30.0  # refused up front, not after planning


def test_output_set_moves_all_or_nothing(tmp_path):
    dest = tmp_path / "set"
    with output_set(dest) as out:
        write_text(out / "a.txt", "1\n")
        write_text(out / "b.txt", "2\n")
    assert _listing(tmp_path) == ["set", "set/a.txt", "set/b.txt"]
    # a failure half-way keeps the previous complete set and leaves no partial folder
    with pytest.raises(RuntimeError):
        with output_set(dest) as out:
            write_text(out / "a.txt", "new\n")
            raise RuntimeError("failed while writing b")
    assert (dest / "a.txt").read_text() == "1\n" and _listing(tmp_path) == ["set", "set/a.txt", "set/b.txt"]
    # files in several folders, one of them created only when all are complete
    f1, f2 = tmp_path / "x.csv", tmp_path / "new" / "y.json"
    with pytest.raises(RuntimeError):
        with output_set([f1, f2]) as out:
            write_text(out[f1], "x\n")
            raise RuntimeError
    assert not f1.exists() and not (tmp_path / "new").exists()
    with output_set([f1, f2]) as out:
        write_text(out[f1], "x\n")
        write_text(out[f2], "y\n")
    assert f1.read_text() == "x\n" and f2.read_text() == "y\n"
    with pytest.raises(JaxplanError, match="is a folder"):
        check_destination(tmp_path / "new", "file")


# ------------------------------------------------------------------ 3. argparse and unhandled input errors
@pytest.mark.parametrize("argv", [
    [], ["frobnicate"], ["map"], ["map", "c.ply", "--pattern", "zigzag"],
    ["map", "c.ply", "--pattern", "zigzag", "--out", "o.csv", "--method", "bogus"],
    ["wound", "c.ply", "--out", "w", "--width", "abc"], ["robot"], ["robot", "check", "p.csv", "--worst", "x"],
    ["surface", "plane", "--out", "s.ply", "--seed", "1.5"],
])
def test_argparse_errors_are_one_line_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "usage:" not in line and "--help" in line


# ------------------------------------------------------------------ 4. interrupts (a real SIGINT)
def _sparse_cloud(path: Path) -> Path:
    """A 40 x 30 mm patch at 0.15 points/mm²: sparse enough to force a long automatic step."""
    g = np.random.default_rng(2)
    xy = g.uniform([-20, -15], [20, 15], (180, 2))
    np.savetxt(path, np.c_[xy, 0.01 * (xy**2).sum(1)], delimiter=",", header="x,y,z", comments="")
    return path


def _wound_cmd(cloud, out, width="2"):
    return [sys.executable, "-m", "jaxplan", "wound", str(cloud), "--width", width, "--out", str(out)]


def _digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def sparse_run(tmp_path_factory):
    """One complete ``jaxplan wound`` run on the sparse patch (its outputs and its stderr)."""
    d = tmp_path_factory.mktemp("sparse")
    cloud = _sparse_cloud(d / "sparse.csv")
    r = subprocess.run(_wound_cmd(cloud, d / "out"), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return d, cloud, r.stderr


def test_wound_writes_only_the_files_its_out_folder_declares(sparse_run):
    """jaxplan.cli.args refuses an input that ``wound --out`` would overwrite by these names: they must cover
    every file the command writes."""
    from jaxplan.cli.args import _matches
    from jaxplan.cli.wound import OUT_CONTENTS

    d, _, _ = sparse_run
    names = sorted(p.name for p in (d / "out").iterdir())
    assert "summary.json" in names and "wound_1.csv" in names
    assert all(_matches(n, OUT_CONTENTS) for n in names), names


def test_interrupt_during_planning_exits_130_and_writes_nothing(tmp_path):
    cloud = _sparse_cloud(tmp_path / "sparse.csv")
    # 0.6 mm passes: several seconds of planning even with every kernel in the compile cache
    proc = subprocess.Popen(_wound_cmd(cloud, tmp_path / "out", width="0.6"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # wait until the command is loading jaxlib (``jaxplan.cli.main`` installs its Ctrl-C handler first, then
    # imports JAX with Ctrl-C deferred: an interrupt inside jaxlib's native set-up once crashed the process with
    # SIGSEGV), then give it a second to get into the reading and planning, rather than a fixed time from the
    # start, which a loaded machine outlasts while still importing
    maps = Path(f"/proc/{proc.pid}/maps")
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline:
        try:
            if "jaxlib" in maps.read_text():
                break
        except OSError:
            pass
        time.sleep(0.02)
    time.sleep(1.0)
    assert proc.poll() is None and not any(tmp_path.glob(".*partial*"))
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "jaxplan: interrupted" in err and "Traceback" not in err
    assert time.perf_counter() - t0 < 60.0
    assert _listing(tmp_path) == ["sparse.csv"]


def test_interrupt_during_writing_keeps_the_previous_complete_set(sparse_run, tmp_path):
    d, cloud, _ = sparse_run
    out = tmp_path / "out"
    out.mkdir()
    for p in (d / "out").iterdir():
        (out / p.name).write_bytes(p.read_bytes())
    previous = _digest(out)
    assert {"summary.json", "wound_1.csv", "wound_1.json", "wound_1.png"} <= set(previous)
    proc = subprocess.Popen(_wound_cmd(cloud, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = False
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline:
        if any(tmp_path.glob(".out.partial-*")):  # the output set is being written
            seen = True
            time.sleep(0.02)
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.002)
    _, err = proc.communicate(timeout=120)
    assert seen, "the command finished before its writing phase was seen"
    assert proc.returncode == 130, err
    assert "Exception ignored" not in err and "Traceback" not in err
    assert _digest(out) == previous  # the previous complete set, untouched
    assert not any(tmp_path.glob(".*partial*"))


# ------------------------------------------------------------------ 5. file modes
def test_outputs_get_the_process_umask(tmp_path, capsys):
    old = os.umask(0o027)
    try:
        assert main(["surface", "plane", "--density", "2", "--out", str(tmp_path / "s.ply")]) == 0
        with output_set(tmp_path / "set") as out:
            write_text(out / "a.txt", "a\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "s.ply").stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "set" / "a.txt").stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "set").stat().st_mode) == 0o750
    os.umask(0o002)
    try:
        write_text(tmp_path / "b.txt", "b\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "b.txt").stat().st_mode) == 0o664


# ------------------------------------------------------------------ 6. messages that say what is wrong
def test_cloud_in_metres_direction_along_the_normal_and_sparse_cloud_are_explained(tmp_path, capsys, sparse_run):
    flat = _rows(2000)
    flat[:, 2] = 0.0
    np.savetxt(tmp_path / "metres.csv", flat * 0.001, delimiter=",", header="x,y,z", comments="")
    np.savetxt(tmp_path / "flat.csv", flat, delimiter=",", header="x,y,z", comments="")
    for argv in (["map", str(tmp_path / "metres.csv"), "--pattern", "zigzag", "--out", str(tmp_path / "m.csv")],
                 ["wound", str(tmp_path / "metres.csv"), "--out", str(tmp_path / "w")]):
        assert main(argv) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert "millimetres" in line and "metres?" in line and "spans only 0.00999 x 0.00999 x 0 mm" in line
    assert main(["wound", str(tmp_path / "flat.csv"), "--labels", "all", "--direction", "0,0,1",
                 "--out", str(tmp_path / "w")]) == 2
    assert "parallel to the wound's mean normal" in _one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flat.csv", "metres.csv"]
    # the sparse patch: the long automatic step and the broken-up fill are reported, on stderr and in the JSON
    d, _, err = sparse_run
    m = json.loads((d / "out" / "wound_1.json").read_text())
    assert m["n_strokes"] > 2 and m["point_space"] > 1.6 * m["line_space"]
    assert len(m["warnings"]) == 1 and "sparse" in m["warnings"][0]
    assert "jaxplan: warning: wound 1: the cloud is sparse" in err and f"{m['n_strokes']} strokes" in err


def test_an_interrupt_a_library_turned_into_its_own_error_exits_130(monkeypatch, tmp_path, capsys):
    """Ctrl-C while open3d's extension is first imported surfaces as "ImportError: initialization failed":
    still the one line "jaxplan: interrupted" and exit code 130, no traceback; without the interrupt the
    same error is not hidden."""
    import jaxplan.cli.main as cli
    from jaxplan import aot, interrupts

    def broken(interrupt):
        def f():
            if interrupt:
                interrupts._state["interrupted"] = True
            raise ImportError("initialization failed")
        return f

    argv = ["map", str(tmp_path / "c.ply"), "--pattern", "zigzag", "--out", str(tmp_path / "p.csv")]
    try:
        monkeypatch.setattr(aot, "enable_compile_cache", broken(True))
        assert cli.main(argv) == 130
        assert capsys.readouterr().err.strip() == "jaxplan: interrupted"
        interrupts._state["interrupted"] = False
        monkeypatch.setattr(aot, "enable_compile_cache", broken(False))
        with pytest.raises(ImportError):
            cli.main(argv)
    finally:
        interrupts._state["interrupted"] = False
