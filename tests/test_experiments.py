"""Scripted experiments (jaxplan.experiments): configs, grids, resumable rows, failures, Ctrl-C, Ray, reports."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from jaxplan import JaxplanError, experiments
from jaxplan.cli.main import main
from jaxplan.experiments import runner
from jaxplan.experiments.kinds import mapping

# a small grid that maps fast: projection onto a plane (no walk to compile)
SMALL = """
name = "small"
kind = "mapping"
surface = "plane"
density = 4.0
method = "projection"
pattern = ["zigzag", "spiral"]
seed = [0, 1]
report = "patterns"
batch = 2
"""


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def cfg_of(text, where="c.toml"):
    import tomllib

    return experiments.parse_config(tomllib.loads(textwrap.dedent(text)), where)


def strip(rows):
    """Rows without what differs between two runs of the same case (times, host)."""
    out = []
    for r in rows:
        m = runner.without_times(r["metrics"])
        out.append((r["case"], r["status"], json.dumps(r["params"], sort_keys=True), json.dumps(m, sort_keys=True)))
    return sorted(out)


# ------------------------------------------------------------------------------------ configs
@pytest.mark.parametrize("text, needle", [
    ('name = "x"\nkind = "nope"\n', "key 'kind': unknown kind 'nope'"),
    ('name = "x"\nkind = "mapping"\nsurfce = "cosine"\n', "unknown key 'surfce'"),
    ('name = "x"\nkind = "mapping"\nreps = [1, 2]\n', "key 'reps': a list where one value belongs"),
    ('name = "x"\nkind = "mapping"\ndensity = [[1.0, 2.0]]\n', "key 'density': a list inside the list"),
    ('name = "x"\nkind = "mapping"\nsurface = ["cosine", "moon"]\n', "key 'surface': unknown surface 'moon'"),
    ('name = "x"\nkind = "mapping"\ndensity = "dense"\n', "key 'density'"),
    ('name = "x"\nkind = "mapping"\nstp = -1.0\n', "key 'stp'"),
    ('name = "x"\nkind = "mapping"\ndensity = "5"\n', "key 'density'"),
    ('name = "x"\nkind = "wound"\nperimeter = "yes"\n', "key 'perimeter'"),
    ('name = "x"\nkind = "mapping"\nbatch = 0\n', "key 'batch'"),
    ('name = "x"\nkind = "mapping"\n[paper]\nworst = 3\n', "unknown key 'paper.worst'"),
    ('name = "x"\nkind = "mapping"\nsurface = "cosine"\n[[variant]]\nsurface = "plane"\n', "also set at the top"),
    ('name = "x"\nkind = "mapping"\n[[variant]]\ndensity = 0.0\n', "key 'variant[0].density'"),
    ('kind = "mapping"\n', "key 'name'"),
    ('name = "x"\nkind = "layers"\nlabels = "colour"\n', "key 'labels'"),
    ('name = "x"\nkind = "layers"\nlayer_height = 0.0\n', "key 'layer_height'"),
    ('name = "x"\nkind = "tune"\nsolver = "newton"\n', "key 'solver'"),
    ('name = "x"\nkind = "tune"\nsurface = "moon"\n', "key 'surface': unknown surface 'moon'"),
    ('name = "x"\nkind = "tune"\nsweep = [10, 20]\n', "key 'sweep'"),
    ('name = "x"\nkind = "wound"\nwound = 0\n', "key 'wound'"),
])
def test_bad_configs_are_one_line_errors_naming_the_key(tmp_path, capsys, text, needle):
    with pytest.raises(JaxplanError) as e:
        cfg_of(text)
    assert needle in str(e.value)
    # and on the command line: exit 2, one line, nothing written
    p = write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["experiment", "run", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxplan: error: ") and needle in err
    assert not out.exists()


def test_grid_is_the_product_of_lists_and_variants():
    cfg = cfg_of("""
        name = "g"
        kind = "mapping"
        pattern = ["zigzag", "spiral", "knot"]
        method = ["conformal", "projection"]
        [[variant]]
        surface = "cosine"
        density = 50.0
        [[variant]]
        surface = "plane"
    """)
    assert len(cfg.cases) == 2 * 3 * 2
    combos = {(c.params.surface, c.params.density, c.params.pattern, c.params.method) for c in cfg.cases}
    assert len(combos) == 12
    assert {(s, d) for s, d, _, _ in combos} == {("cosine", 50.0), ("plane", None)}
    assert sorted(cfg.swept()) == ["density", "method", "pattern", "surface"]


def test_case_hash_is_stable_and_includes_defaults():
    a = cfg_of('name = "a"\nkind = "mapping"\nsurface = "cosine"\n').cases[0]
    b = cfg_of('name = "b"\nkind = "mapping"\nsurface = "cosine"\nstp = "auto"\nnoise = 0.0\n').cases[0]
    c = cfg_of('name = "a"\nkind = "mapping"\nsurface = "cosine"\nnoise = 0.01\n').cases[0]
    assert a.hash == b.hash  # the same case, defaults written out or not (the config's name is no part of it)
    assert a.hash != c.hash
    assert a.hash == experiments.case_hash("mapping", a.as_dict()) and len(a.hash) == 16


def test_committed_configs_are_valid():
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parents[1] / "experiments" / "configs").glob("*.toml"))
    assert len(files) >= 9
    names = {experiments.load_config(f).name for f in files}
    assert len(names) == len(files)


# ------------------------------------------------------------------------------------ the runner
def test_rows_resume_and_the_table(tmp_path):
    cfg = cfg_of(SMALL)
    res = experiments.run_config(cfg, tmp_path, progress=False)
    assert (res["ran"], res["skipped"], res["errors"]) == (4, 0, 0)
    f = tmp_path / "small" / "results.jsonl"
    rows = [json.loads(x) for x in f.read_text().splitlines()]
    assert sorted(r["case"] for r in rows) == sorted(c.hash for c in cfg.cases)
    for r in rows:
        m = r["metrics"]
        assert r["status"] == "ok" and r["versions"]["jaxplan"] and r["seed"] == r["params"]["seed"]
        # a projection onto a flat plane keeps every planar step and angle
        assert m["J"] < 1e-6 and m["n_gaps"] == 0
        if r["params"]["pattern"] == "spiral":
            assert abs(m["worst_corner_deg"] - 90.0) < 1e-4
    before = f.read_bytes()
    again = experiments.run_config(cfg, tmp_path, progress=False)
    assert (again["ran"], again["skipped"]) == (0, 4) and f.read_bytes() == before
    table = (tmp_path / "small" / "table.md").read_text()
    assert "4 cases (4 done" in table and "| plane | spiral | projection |" in table
    assert (tmp_path / "small" / "fig7_patterns.png").stat().st_size > 1000
    # a write cut short by a crash leaves a partial last line: it is dropped and its case runs again
    lines = before.splitlines(keepends=True)
    f.write_bytes(b"".join(lines[:3]) + lines[3][:40])
    third = experiments.run_config(cfg, tmp_path, progress=False)
    assert (third["ran"], third["skipped"]) == (1, 3)
    assert strip([json.loads(x) for x in f.read_text().splitlines()]) == strip(rows)


def test_a_failing_case_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    cfg = cfg_of(SMALL)
    real = mapping.run

    def flaky(cases):
        if any(c.seed == 1 and c.pattern == "spiral" for c in cases):
            raise ValueError("this case fails")
        return real(cases)

    monkeypatch.setattr(mapping, "run", flaky)
    res = experiments.run_config(cfg, tmp_path, progress=False)
    assert (res["ran"], res["errors"]) == (4, 1)
    rows = [json.loads(x) for x in (tmp_path / "small" / "results.jsonl").read_text().splitlines()]
    bad = [r for r in rows if r["status"] == "error"]
    assert len(bad) == 1 and bad[0]["params"]["seed"] == 1 and bad[0]["params"]["pattern"] == "spiral"
    assert "ValueError: this case fails" in bad[0]["error"]
    assert "Failed cases" in (tmp_path / "small" / "table.md").read_text()
    # errors are kept on a rerun unless asked; --retry-errors reruns them
    monkeypatch.setattr(mapping, "run", real)
    assert experiments.run_config(cfg, tmp_path, progress=False)["ran"] == 0
    assert experiments.run_config(cfg, tmp_path, progress=False, retry_errors=True)["ran"] == 1
    assert "0 failed" in (tmp_path / "small" / "table.md").read_text()


def test_missing_scan_fails_only_its_case(tmp_path):
    cfg = cfg_of("""
        name = "scans"
        kind = "wound"
        [[variant]]
        scan = "no-such-scan.pcd"
        [[variant]]
        scan = "another-missing.pcd"
    """)
    res = experiments.run_config(cfg, tmp_path, progress=False)
    assert (res["ran"], res["errors"]) == (2, 2)
    rows = [json.loads(x) for x in (tmp_path / "scans" / "results.jsonl").read_text().splitlines()]
    assert all("scan not found" in r["error"] for r in rows)


def test_ctrl_c_leaves_only_complete_rows_and_the_run_resumes(tmp_path, monkeypatch):
    cfg = cfg_of(SMALL)
    real = mapping.run
    calls = []

    def interrupted(cases):
        calls.append(len(cases))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(cases)

    monkeypatch.setattr(mapping, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        experiments.run_config(cfg, tmp_path, progress=False)
    text = (tmp_path / "small" / "results.jsonl").read_text()
    assert text.endswith("\n") and len(text.splitlines()) == 2  # the first batch, whole
    monkeypatch.setattr(mapping, "run", real)
    res = experiments.run_config(cfg, tmp_path, progress=False)
    assert (res["ran"], res["skipped"]) == (2, 2)


def test_crossing_rule():
    # J rises 0 -> 1, time falls 1 -> 0 between stp 1 and 4: they cross half way in log stp, at 2
    assert mapping.crossing([1.0, 4.0], [0.0, 1.0], [1.0, 0.0]) == pytest.approx(2.0)
    # J = stp and time = 1 / stp, each scaled to [0, 1] on [a, b], cross at sqrt(a b)
    s = np.geomspace(0.1, 1.0, 41)
    assert mapping.crossing(s, s, 1 / s) == pytest.approx(np.sqrt(0.1), rel=1e-2)
    assert mapping.crossing(s[::-1], s[::-1], 1 / s[::-1]) == pytest.approx(np.sqrt(0.1), rel=1e-2)  # any order
    assert mapping.crossing([1.0, 2.0], [0.1, 0.1], [2.0, 1.0]) is None  # a flat J: no crossing


def test_list_command(capsys):
    assert main(["experiment", "list"]) == 0
    out = capsys.readouterr().out
    assert "mapping" in out and "table1-stp" in out and "fig7-mapping" in out


# ------------------------------------------------------------------------------------ Ray
def test_ray_rows_equal_the_serial_rows(tmp_path):
    pytest.importorskip("ray")
    cfg = cfg_of(SMALL)
    experiments.run_config(cfg, tmp_path / "serial", progress=False)
    backend = experiments.RayBackend(num_cpus=2)
    res = experiments.run_config(cfg, tmp_path / "ray", backend=backend, progress=False)
    assert (res["ran"], res["errors"]) == (4, 0)
    load = lambda d: [json.loads(x) for x in (d / "small" / "results.jsonl").read_text().splitlines()]  # noqa: E731
    assert strip(load(tmp_path / "ray")) == strip(load(tmp_path / "serial"))


def test_tune_kind_row_meets_the_sweep_criterion_and_reports_eq5(tmp_path):
    """The ``tune`` kind: a small zigzag on the semi-ellipsoid; the tuned F is within 1 % of its own 40-value
    sweep's best in at most 30 evaluations, the tuned stp lies in the bounds, and the table shows Eq. 5's stp."""
    cfg = cfg_of("""
    name = "t"
    kind = "tune"
    surface = "semi-ellipsoid"
    length = 4.5
    width = 4.5
    iterations = 20
    """)
    res = experiments.run_config(cfg, tmp_path, progress=False)
    assert (res["ran"], res["errors"]) == (1, 0)
    (row,) = [json.loads(x) for x in (tmp_path / "t" / "results.jsonl").read_text().splitlines()]
    m = row["metrics"]
    assert m["evaluations"] <= 20 and len(m["sweep"]) == 40
    lo, hi = m["bounds_mm"]
    assert lo <= m["stp"] <= hi and abs(lo - m["eq5_stp"] / 2) < 1e-9 and abs(hi - 2 * m["eq5_stp"]) < 1e-9
    assert m["above_sweep_best_pct"] < 1.0
    assert m["objective"] >= m["J"] > 0
    table = (tmp_path / "t" / "table.md").read_text()
    assert f"{m['eq5_stp']:.3f}" in table and (tmp_path / "t" / "tune_F.png").stat().st_size > 1000


def test_variant_keys_keep_their_order_in_every_process():
    """The report's "swept" line lists a config's variant keys in the order they first appear (a set's order
    changed with each process's string hashing, so regenerated tables differed in that line)."""
    import subprocess
    import sys

    code = ("from jaxplan.experiments.schema import parse_config; c = parse_config({'name': 'x', 'kind': 'mapping', "
            "'variant': [{'surface': 'cosine', 'pattern': 'knot'}, {'surface': 'origami', 'method': 'geodesic', "
            "'pattern': 'zigzag'}]}, 'x.toml'); print(' '.join(c.swept()))")
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**__import__("os").environ, "PYTHONHASHSEED": str(seed)}).stdout.strip()
            for seed in (1, 2, 3, 4)}
    assert outs == {"surface pattern method"}, outs


def test_scale_report_sentences_come_from_its_rows():
    """The scale table's sentence on Ray against serial states the ratios of its own rows (issue 32: the committed
    table once said 1.54x and 0.37x above a table showing 0.09x and 1.38x)."""
    from types import SimpleNamespace

    from jaxplan.experiments.kinds import scale

    def row(workers, n, wps, backend=None):
        m = {"wounds_per_s": wps, "time_s": n / wps, "cpus": 2}
        if backend:
            m["backend"] = backend
        return {"params": {"workers": workers, "n_wounds": n}, "metrics": m}

    config = SimpleNamespace(paper=SimpleNamespace(why=""))
    md, _ = scale.report(config, [row(1, 4, 4.0), row(1, 12, 5.0), row(2, 4, 1.0, "actors"), row(2, 12, 7.5, "actors")])
    sentence = next(line for line in md.splitlines() if line.startswith("In these rows"))
    assert "0.25x at 4 wounds" in sentence and "1.50x at 12 wounds" in sentence and "2 actors" in sentence
    assert "tasks" not in sentence
    old, _ = scale.report(config, [row(1, 4, 4.0), row(2, 4, 2.0)])  # rows timed before the actors: no backend
    assert "Ray, 2 tasks" in old and "0.50x at 4 wounds" in old and "before the workers became actors" in old
