"""Issue 31: the commands added since issue 12 keep the README's contract (lengths in mm).

1. **Nothing overwritten**: no output onto an input, for every command, checked in one place
   (:mod:`jaxplan.cli.args`): ``fill DIR/skin.ply --out DIR`` and ``compare`` over its input are refused,
   and a walk over every subcommand of the parser finds every string argument declared and every
   declared (input, output) pair refused as a collision, so a new command is covered by declaring it;
2. **Nothing hung**: ``experiment run --ray ADDRESS`` with nothing listening fails in seconds with one line
   naming the address; ``--num-cpus 0`` and an ``--out`` whose config folder is a file are refused before
   any case runs;
3. **G-code tools**: a tool change wherever the material changes, inside a stroke too; negative and
   non-integer material (and layer) numbers refused on reading, with the file and the line;
4. **Messages**: the keep-out CSV, the tool-path CSV and ``robot --cloud`` CSV name the bad line;
   ``compare`` names the cloud that is too small; every warning is one ``jaxplan: warning:`` line;
   "nothing to fill" said once.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from jaxplan.cli.main import build_parser, main
from jaxplan.cloud import PointCloud
from jaxplan.errors import JaxplanError
from jaxplan.io import save_cloud

try:
    from jaxplan.cli import args as argfiles
except ImportError:  # the code before issue 31: the walk below fails instead of being skipped
    argfiles = None


def _listing(folder: Path) -> dict:
    """Every file under ``folder`` with its bytes (what must not change on a refusal)."""
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None for p in sorted(folder.rglob("*"))}


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("jaxplan: error: "), err
    return lines[0]


def _cloud(path: Path, n=400, seed=0) -> Path:
    g = np.random.default_rng(seed)
    xy = g.uniform(-5, 5, (n, 2))
    save_cloud(path, PointCloud(np.c_[xy, 0.05 * (xy ** 2).sum(1)]))
    return path


# ------------------------------------------------------------------ 1. nothing overwritten
def test_fill_scan_inside_its_out_folder_is_refused_before_reading(tmp_path, capsys):
    d = tmp_path / "out"
    d.mkdir()
    scan = _cloud(d / "skin.ply")
    before = _listing(tmp_path)
    assert main(["fill", str(scan), "--out", str(d)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "SCAN" in line and "skin.ply" in line and "overwrite" in line
    assert _listing(tmp_path) == before  # the scan byte for byte, nothing added


@pytest.mark.parametrize("which", ["after", "reference"])
def test_compare_out_folder_holding_its_input_is_refused(tmp_path, capsys, which):
    d = tmp_path / "out"
    d.mkdir()
    inside = _cloud(d / "deviations.csv")  # a CSV cloud is a valid scan; compare writes deviations.csv
    other = _cloud(tmp_path / "ref.ply")  # the same surface: it registers, the old code wrote over the input
    argv = ["compare", str(inside), str(other)] if which == "after" else ["compare", str(other), str(inside)]
    before = _listing(tmp_path)
    assert main(argv + ["--out", str(d)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert which.upper() in line and "deviations.csv" in line and "overwrite" in line
    assert _listing(tmp_path) == before


def test_replan_out_onto_its_plan_folder_is_refused(tmp_path, capsys):
    """replan --out PLAN_DIR would replace the plan's wound_k.csv and skin.ply that it reads."""
    plan = tmp_path / "plan"
    plan.mkdir()
    (plan / "summary.json").write_text("{}\n")
    (plan / "wound_1.csv").write_text("x,y,z,nx,ny,nz,layer,pass,stroke\n")
    scan = _cloud(tmp_path / "scan.ply")
    before = _listing(tmp_path)
    assert main(["replan", str(scan), str(plan), "--after-layer", "1", "--out", str(plan)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "PLAN_DIR" in line and "--out" in line
    assert _listing(tmp_path) == before


def test_simulate_out_onto_its_preop_scan_is_refused(tmp_path, capsys):
    plan = tmp_path / "plan"
    plan.mkdir()
    (plan / "summary.json").write_text("{}\n")
    scan = _cloud(tmp_path / "scan.ply")
    before = _listing(tmp_path)
    assert main(["simulate", str(plan), "--layers", "1-1", "--preop", str(scan), "--out", str(scan)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "--preop" in line and "--out" in line
    assert _listing(tmp_path) == before


def _leaves():
    parser = build_parser()
    return parser, argfiles.leaf_parsers(parser)


def test_every_string_argument_of_every_command_is_declared():
    """A new command (or option) that takes a string says whether it is an input, an output or no file."""
    assert argfiles is not None, "jaxplan.cli.args is missing"
    parser, leaves = _leaves()
    words = {" ".join(w) for w, _ in leaves}
    assert {"map", "fill", "compare", "tune", "wound", "robot export", "experiment run"} <= words
    missing = [f"jaxplan {' '.join(w)} {argfiles.label(a)}" for w, p in leaves for a in p._actions
               if argfiles.needs_declaration(a) and argfiles.role_of(a) is None]
    assert not missing, "declare these with jaxplan.cli.args (input_path/output_file/output_dir/not_a_file): " \
                        + ", ".join(missing)


def _pairs():
    """(command words, what collides with what) for every input/output and output/output pair of every command."""
    if argfiles is None:
        return [("argfiles missing", None, None, None)]
    _, leaves = _leaves()
    out = []
    for words, p in leaves:
        acts = [a for a in p._actions if argfiles.role_of(a) is not None]
        ins = [a for a in acts if argfiles.role_of(a).role == "input"]
        outs = [a for a in acts if argfiles.role_of(a).role == "output"]
        files = [a for a in outs if argfiles.role_of(a).kind == "file"]
        for o in outs:
            for i in ins:
                out.append((" ".join(words), "input", argfiles.label(i), argfiles.label(o)))
                if argfiles.role_of(o).also:
                    out.append((" ".join(words), "input-also", argfiles.label(i), argfiles.label(o)))
            for f in files:
                if f is not o and (argfiles.role_of(o).kind == "dir" or files.index(f) < files.index(o)):
                    out.append((" ".join(words), "output", argfiles.label(f), argfiles.label(o)))
    return out


def _argv(p: argparse.ArgumentParser, words: str, d: Path, values: dict) -> list[str]:
    """A command line of ``p``: ``values`` (label -> value) and a filler for every other required argument."""
    argv = words.split()
    for a in p._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        name = argfiles.label(a)
        if name in values:
            v = values[name]
        elif a.required or not a.option_strings:
            role = argfiles.role_of(a)
            if role is not None and role.role == "input":
                v = d / f"in_{a.dest}.txt"
                v.write_text("placeholder\n")
            elif role is not None and role.role == "output":
                v = d / f"out_{a.dest}"
            else:
                v = _filler(a)
        else:
            continue
        argv += ([str(v)] if not a.option_strings else [a.option_strings[0], str(v)])
    return argv


def _filler(a: argparse.Action) -> str:
    """A value that a required non-file argument accepts: a name (surface NAME), a number or a range 1-K."""
    for v in ("plane", "1", "1-1", "1,1"):
        try:
            if a.type is None or a.type(v) is not None:
                if a.choices is None or v in a.choices:
                    return v
        except (TypeError, ValueError, argparse.ArgumentTypeError):
            continue
    return "plane"


def _materialise(pattern: str) -> str:
    return "/".join(part.replace("*", "1").replace("?", "x") for part in pattern.split("/"))


@pytest.mark.parametrize("case", _pairs(), ids=lambda c: " ".join(str(x) for x in c))
def test_every_command_refuses_an_output_onto_an_input_or_another_output(tmp_path, monkeypatch, capsys, case):
    """Generated from the parser: an input given as (or inside) an output, or two outputs on one file."""
    assert argfiles is not None, "jaxplan.cli.args is missing"
    words, kind, first, second = case
    monkeypatch.chdir(tmp_path)
    parser, leaves = _leaves()
    p = dict((" ".join(w), q) for w, q in leaves)[words]
    act = {argfiles.label(a): a for a in p._actions}
    role = argfiles.role_of(act[second])
    target = tmp_path / "target.csv"
    if role.kind == "dir":
        folder = tmp_path / "outdir"
        folder.mkdir()
        values = {second: folder, first: tmp_path / "placeholder.csv"}
        args = parser.parse_args(_argv(p, words, tmp_path, values))
        contents = argfiles.contents_of(role, args)
        if not contents:
            pytest.skip("the folder receives nothing with these options")
        target = folder / _materialise(contents[0])
        target.parent.mkdir(parents=True, exist_ok=True)
        values = {second: folder, first: target}
    elif kind == "input-also":
        values = {second: tmp_path / "out.csv", first: next(iter(role.also(tmp_path / "out.csv")))}
        target = values[first]
    else:
        values = {second: target, first: target}
    if kind != "output":
        Path(values[first]).write_text("an input that must survive\n")
    argv = _argv(p, words, tmp_path, values)
    before = _listing(tmp_path)
    t0 = time.perf_counter()
    rc = main(argv)
    assert rc == 2
    line = _one_error_line(capsys.readouterr().err)
    assert ("overwrite" in line) if kind != "output" else ("same file" in line), line
    assert _listing(tmp_path) == before
    assert time.perf_counter() - t0 < 10.0  # refused before any work


def test_folder_contents_declaration_matches_the_files_written(tmp_path):
    """The declared contents of ``robot export --out-dir`` follow the options that name their own files."""
    assert argfiles is not None, "jaxplan.cli.args is missing"
    from jaxplan.cli.robot import OUT_DIR_FILES

    parser = build_parser()
    args = parser.parse_args(["robot", "export", "p.csv", "--out-dir", "d", "--gcode", "g.gcode"])
    role = argfiles.role_of(next(a for q in argfiles.chosen_parsers(parser, args) for a in q._actions
                                 if argfiles.label(a) == "--out-dir"))
    assert set(argfiles.contents_of(role, args)) == set(OUT_DIR_FILES.values()) - {"path.gcode"}


# ------------------------------------------------------------------ 2. experiments: nothing hung
SMALL = """
name = "small"
kind = "mapping"
surface = "plane"
density = 4.0
method = "projection"
pattern = ["zigzag"]
seed = [0]
report = "patterns"
"""


def _config(tmp_path: Path) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(textwrap.dedent(SMALL))
    return p


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ray_address_with_nothing_listening_fails_in_seconds_with_one_line(tmp_path):
    cfg, out = _config(tmp_path), tmp_path / "res"
    addr = f"127.0.0.1:{_free_port()}"
    cmd = [sys.executable, "-m", "jaxplan", "experiment", "run", str(cfg), "--out", str(out), "--quiet", "--ray", addr]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"--ray {addr} with nothing listening did not answer in 60 s")
    assert time.perf_counter() - t0 < 30.0
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)  # and no line of Ray's own
    assert addr in line and "nothing answers" in line
    assert not out.exists()


def test_ray_log_lines_go_to_a_file_not_the_users_stderr(tmp_path, capfd):
    from jaxplan.experiments.runner import _stderr_into

    log = tmp_path / "ray.log"
    with _stderr_into(str(log)):
        os.write(2, b"[2026 W 1 1] rpc_client.h:153: Failed to connect to GCS\n")
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "after\n"
    assert "rpc_client" in log.read_text()


@pytest.mark.parametrize("extra", [["--num-cpus", "0"], ["--num-cpus", "-2"], ["--ray", "--num-cpus", "0"]])
def test_num_cpus_below_one_is_refused_before_anything_runs(tmp_path, capsys, extra):
    cfg, out = _config(tmp_path), tmp_path / "res"
    assert main(["experiment", "run", str(cfg), "--out", str(out), "--quiet", *extra]) == 2
    assert "--num-cpus" in _one_error_line(capsys.readouterr().err)
    assert not out.exists()


def test_experiment_out_whose_config_folder_is_a_file_is_refused_before_any_case(tmp_path, capsys):
    cfg, out = _config(tmp_path), tmp_path / "res"
    out.mkdir()
    (out / "small").write_text("not a folder\n")
    before = _listing(tmp_path)
    t0 = time.perf_counter()
    assert main(["experiment", "run", str(cfg), "--out", str(out), "--quiet"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "--out" in line and "small" in line and "is a file" in line
    assert _listing(tmp_path) == before
    assert time.perf_counter() - t0 < 10.0


# ------------------------------------------------------------------ 3. G-code tools
def _stroke_path(material, n=11, strokes=1):
    """``strokes`` straight strokes of ``n`` waypoints 1 mm apart (mm), with a per-waypoint ``material``."""
    from jaxplan.toolpath import make_toolpath

    P = np.array([[x, 4.0 * s, 0.0] for s in range(strokes) for x in range(n)], float)
    st = np.repeat(np.arange(strokes), n)
    return make_toolpath(P, np.tile([0, 0, 1.0], (len(P), 1)), st, st, None, material=np.asarray(material))


def _gcode(tp):
    from jaxplan.robot.export import gcode_text

    R = np.tile(np.eye(3), (len(tp), 1, 1))
    return gcode_text(tp, R, np.ones(len(tp), bool), 5.0, 20.0, 0.41, 1.0, None, clearance_mm=2.0,
                      purge_mm3=2.0).splitlines()


def test_tool_change_inside_a_stroke_after_resampling():
    from jaxplan.robot.trajectory import resample_uniform

    mat = [0] * 6 + [1] * 5  # the segment into waypoint 6 (x = 6 mm) and after: material 1
    tp = resample_uniform(_stroke_path(mat), 0.5)
    assert tp.material is not None and set(tp.material) == {0, 1}
    first1 = int(np.flatnonzero(tp.material == 1)[0])
    # the change stays where it was: the segment from x = 5 to x = 6 mm (kept whole) is the first of material 1
    assert tp.points[first1 - 1, 0] == pytest.approx(5.0) and tp.points[first1, 0] == pytest.approx(6.0)
    g = _gcode(tp)
    tools = [ln.split()[0] for ln in g if ln.startswith("T")]
    assert tools == ["T0", "T1"]
    k = next(i for i, ln in enumerate(g) if ln == "T1")
    prints = [ln for ln in g if ln.startswith("G1 X")]
    after = [ln for ln in g[k:] if ln.startswith("G1 X")]
    # every printed segment is one G1 with E, those of material 1 after T1, none lost to the tool change
    assert len(prints) == int(tp.printed.sum()) and len(after) == int((tp.printed & (tp.material == 1)).sum())
    # the nozzle comes back down onto the waypoint it left (x = 5 mm) before printing on
    down = next(ln for ln in g[k:] if ln.startswith("G0"))
    assert " X5 " in down and " Z0 " in down
    assert not any(ln.startswith("; travel") for ln in g)  # one stroke: still no travel block


def test_tool_change_at_every_material_change_across_strokes_and_inside():
    mat = [0] * 5 + [1] * 6 + [1] * 11 + [2] * 3 + [0] * 8  # 3 strokes of 11: inside, across (1 -> 1), inside
    tp = _stroke_path(mat, strokes=3)
    g = _gcode(tp)
    tools = [ln.split()[0] for ln in g if ln.startswith("T")]
    changes = int(np.sum(np.diff(tp.material) != 0))
    assert tools == ["T0", "T1", "T2", "T0"] and len(tools) == 1 + changes
    assert sum(ln.startswith("; travel") for ln in g) == 2  # strokes - 1


def _path_csv(path: Path, rows_tail: list[str]) -> Path:
    head = "x,y,z,nx,ny,nz,layer,pass,stroke,material\n"
    path.write_text(head + "".join(f"{i},0,0,0,0,1,{t}\n" for i, t in enumerate(rows_tail)))
    return path


@pytest.mark.parametrize("tail, needle", [
    ("0,0,0,-1", "line 4: the material column must hold tool numbers >= 0, got -1"),
    ("0,0,0,1.5", "line 4: the material column must hold integers"),
    ("0.5,0,0,1", "line 4: the layer column must hold integers, got 0.5"),
    ("0,0,2.25,1", "line 4: the stroke column must hold integers"),
])
def test_bad_material_or_layer_numbers_are_refused_on_reading_with_the_line(tmp_path, capsys, tail, needle):
    from jaxplan.toolpath import read_toolpath

    f = _path_csv(tmp_path / "p.csv", ["0,0,0,0", "0,0,0,0", tail, "0,0,0,1"])
    with pytest.raises(JaxplanError) as e:
        read_toolpath(f)
    assert str(f) in str(e.value) and needle in str(e.value)
    assert main(["robot", "check", str(f), "--json", str(tmp_path / "r.json")]) == 2  # the command: one line
    assert needle in _one_error_line(capsys.readouterr().err) and not (tmp_path / "r.json").exists()


def test_negative_material_in_a_ply_path_is_refused_with_the_vertex(tmp_path):
    from jaxplan.toolpath import read_toolpath, write_toolpath_ply

    tp = _stroke_path([0, 0, 1, 1, 1], n=5)
    object.__setattr__(tp, "material", np.array([0, 0, 1, -3, 1]))  # as another program might write it
    write_toolpath_ply(tmp_path / "p.ply", tp)
    with pytest.raises(JaxplanError, match=r"p\.ply vertex 3: the material column must hold tool numbers >= 0"):
        read_toolpath(tmp_path / "p.ply")


# ------------------------------------------------------------------ 4. messages
@pytest.mark.parametrize("text, needle", [
    ("x,y,z\n1,2,3\n4,5,6\n7,abc,9\n", "k.csv:4: 'abc' is not a finite number"),
    ("1,2,3\n\n4,5\n", "k.csv:3: every row must be x,y,z or x,y,z,id"),
    ("x,y,z,id\n0,0,1,1\n1,0,1,1.5\n", "k.csv:3: the 4th column (polyline id) must be an integer"),
    ("1,2,3,4,5\n", "k.csv:1: every row must be x,y,z or x,y,z,id"),
])
def test_keep_out_csv_errors_name_the_file_and_line(tmp_path, text, needle):
    from jaxplan import constraints

    f = tmp_path / "k.csv"
    f.write_text(text)
    with pytest.raises(JaxplanError) as e:
        constraints.read_keep_out(f)
    assert needle in str(e.value)


def test_robot_cloud_csv_error_names_the_line(tmp_path):
    from jaxplan.cli.robot import _read_cloud

    f = tmp_path / "c.csv"
    f.write_text("x,y,z\n1,2,3\n\n4,x,6\n")
    with pytest.raises(JaxplanError, match=r"c\.csv:4: x,y,z .* must be finite numbers"):
        _read_cloud(str(f))
    f.write_text("x,y,z\n1,2,3\n4,5,6\n")
    np.testing.assert_array_equal(_read_cloud(str(f)), [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize("n, which", [(3, "after"), (3, "reference"), (8, "after"), (8, "reference")])
def test_compare_with_a_tiny_cloud_names_that_file(tmp_path, capsys, n, which):
    g = np.random.default_rng(0)
    tiny = tmp_path / "tiny.csv"
    np.savetxt(tiny, np.c_[g.uniform(0, 5, (n, 2)), np.zeros(n)], delimiter=",", header="x,y,z", comments="")
    big = _cloud(tmp_path / "big.ply")
    argv = ["compare", str(tiny), str(big)] if which == "after" else ["compare", str(big), str(tiny)]
    assert main(argv + ["--out", str(tmp_path / "o")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "tiny.csv" in line and "big.ply" not in line and f"{n} point" in line
    assert not (tmp_path / "o").exists()


def test_a_library_warning_during_a_command_is_one_prefixed_line(monkeypatch, capsys):
    import warnings

    import jaxplan.cli.surface as surface_cli

    def func(args):
        warnings.warn("something odd\n  about the surface", UserWarning)  # noqa: B028 (the warning as a user sees it)
        return 0

    monkeypatch.setattr(surface_cli, "func", func)
    assert main(["surface", "plane", "--out", "never-written.ply"]) == 0
    assert capsys.readouterr().err == "jaxplan: warning: something odd about the surface\n"
    assert warnings.showwarning.__module__ != "jaxplan.cli.main"  # put back after the command


def test_robot_export_joint_speed_warning_has_the_prefix(tmp_path, capsys):
    f = tmp_path / "p.csv"
    R = 70.0
    rows = []
    for x in np.arange(-8.0, 8.0 + 1e-9, 2.0):
        z = np.sqrt(R * R - x * x)
        rows.append(f"{x + 30:g},-40,{z - R + 12:g},{x / R:g},0,{z / R:g},0")
    f.write_text("x,y,z,nx,ny,nz,pass\n" + "\n".join(rows) + "\n")
    # a move faster than a joint's limit is refused (issue 34); exported anyway with --allow-jumps, it is warned of
    # (--fixed-feed: every stroke at the requested speed; by default the G-code's feed is lowered to what the joints
    # keep, and nothing is too fast)
    assert main(["robot", "export", str(f), "--gcode", str(tmp_path / "p.gcode"), "--speed", "2000",
                 "--fixed-feed", "--allow-jumps"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "faster than its limit" in ln]
    assert len(err) == 1 and err[0].startswith("jaxplan: warning: ")


def test_nothing_to_fill_is_said_once():
    sys.path.insert(0, str(Path(__file__).parent))
    from jaxplan import plan_layers

    from layers_shapes import cylinder_hole

    with pytest.raises(JaxplanError) as e:
        plan_layers(cylinder_hole(radius=5.0, depth=0.4), layer_height=1.0)
    assert str(e.value).count("nothing to fill") == 1 and "mm deep" in str(e.value)
