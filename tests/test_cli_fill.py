"""``jaxplan fill --layers 1`` and its alias ``jaxplan wound``: one code path, one output (lengths in mm)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

import jaxplan.cli.fill as fill_cli
import jaxplan.cli.wound as wound_cli
from jaxplan.cli.args import config_from_args
from jaxplan.cli.main import COMMANDS, build_parser, main
from jaxplan.cloud import PointCloud
from jaxplan.config import FillConfig
from jaxplan.io import save_cloud
from jaxplan.layers.config import LayersConfig


def _disc(R=3.0, pitch=0.25, size=5.0, seed=0):
    """A flat labelled disc of radius R in a square of points (mm)."""
    rng = np.random.default_rng(seed)
    g = np.arange(-size, size, pitch) + pitch / 2
    X, Y = np.meshgrid(g, g)
    xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.5, 0.5, (X.size, 2)) * pitch
    return PointCloud(np.c_[xy, np.zeros(len(xy))], fields={"label": (np.hypot(*xy.T) < R).astype(int)})


def _parse(argv):
    return build_parser().parse_args(argv)


def _one_layer_call(monkeypatch, argv):
    """What ``argv`` hands to :func:`jaxplan.cli.wound.run_one_layer`: (FillConfig, cloud, other options)."""
    seen = []

    def record(args, cloud_path):
        seen.append((config_from_args(FillConfig, args), cloud_path, args.labels, args.direction,
                     args.compare_projection, args.no_figures, args.out))
        return 0

    monkeypatch.setattr(wound_cli, "run_one_layer", record)
    monkeypatch.setattr(fill_cli, "run_one_layer", record)
    assert main(argv) == 0
    assert len(seen) == 1
    return seen[0]


def test_the_alias_and_fill_layers_1_run_the_same_function():
    assert fill_cli.run_one_layer is wound_cli.run_one_layer
    assert _parse(["wound", "c.ply", "--out", "o"]).func is wound_cli.cmd_wound
    assert _parse(["fill", "c.ply", "--layers", "1", "--out", "o"]).func is fill_cli.cmd_fill
    # the alias says so in `jaxplan --help` and in its own help
    assert COMMANDS["wound"][1].startswith("alias of `fill --layers 1`")
    assert "Alias of `jaxplan fill CLOUD --layers 1`" in _subparser("wound").description


def _subparser(name):
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


@pytest.mark.parametrize("opts", [
    [],  # the defaults: --width is the one-layer fill's 0.18 mm, not the multi-layer fill's 1 mm
    ["--width", "1.0"],  # a width given equal to the multi-layer default is kept
    ["--width", "0.5", "--line-space", "0.4", "--point-space", "1.2", "--indentation", "0.3", "--no-perimeter",
     "--connect", "2.5", "--direction", "0,1,0", "--compare-projection", "--labels", "all", "--no-figures"],
])
def test_fill_layers_1_hands_the_alias_s_settings_over(monkeypatch, opts, tmp_path):
    out = str(tmp_path / "o")
    cloud = tmp_path / "c.ply"
    save_cloud(cloud, _disc())
    alias = _one_layer_call(monkeypatch, ["wound", str(cloud), *opts, "--out", out])
    new = _one_layer_call(monkeypatch, ["fill", str(cloud), "--layers", "1", *opts, "--out", out])
    assert new == alias
    if not opts:
        assert new[0] == FillConfig() and new[0].width == 0.18
    if opts[:2] == ["--width", "1.0"]:
        assert new[0].width == 1.0


def test_fill_layers_1_writes_the_alias_s_paths(tmp_path, capsys):
    """The same tool paths (CSV and PLY, byte for byte) and metrics but the timings, from either command line."""
    import json

    cloud = tmp_path / "disc.ply"
    save_cloud(cloud, _disc())
    opts = ["--width", "0.5", "--point-space", "1.0", "--no-figures"]
    assert main(["wound", str(cloud), *opts, "--out", str(tmp_path / "w")]) == 0
    assert main(["fill", str(cloud), "--layers", "1", *opts, "--out", str(tmp_path / "f")]) == 0
    names = sorted(p.name for p in (tmp_path / "w").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "f").iterdir())
    assert {"wound_1.csv", "wound_1.ply", "wound_1.json", "summary.json"} <= set(names)
    for name in ("wound_1.csv", "wound_1.ply"):
        assert (tmp_path / "w" / name).read_bytes() == (tmp_path / "f" / name).read_bytes(), name
    rows = (tmp_path / "f" / "wound_1.csv").read_text().splitlines()
    assert rows[0] == "x,y,z,nx,ny,nz,layer,pass,stroke" and len(rows) > 50

    def untimed(obj):
        if isinstance(obj, dict):
            return {k: untimed(v) for k, v in obj.items() if "tim" not in k}  # time_s, timing
        if isinstance(obj, list):
            return [untimed(v) for v in obj]
        return obj

    for name in ("wound_1.json", "summary.json"):
        a, b = (json.loads((tmp_path / d / name).read_text()) for d in ("w", "f"))
        assert untimed(a) == untimed(b), name
    assert json.loads((tmp_path / "f" / "wound_1.json").read_text())["coverage"] > 0.9


@pytest.mark.parametrize("argv, message", [
    (["--layers", "1", "--bead", "rigid"], "--bead belongs to the multi-layer fill"),
    (["--layers", "1", "--layer-height", "0.5"], "--layer-height belongs to the multi-layer fill"),
    (["--layers", "1", "--alternate"], "--alternate/--no-alternate belongs to the multi-layer fill"),
    (["--layers", "1", "--no-alternate"], "--alternate/--no-alternate belongs to the multi-layer fill"),
    (["--layers", "1", "--labels", "depth"], "--labels depth"),
    (["--point-space", "1.0"], "--point-space belongs to the one-layer fill"),
    (["--no-perimeter"], "--no-perimeter belongs to the one-layer fill"),
    (["--direction", "0,1,0"], "--direction belongs to the one-layer fill"),
    (["--compare-projection"], "--compare-projection belongs to the one-layer fill"),
    (["--layers", "2"], "invalid choice"),
])
def test_options_of_the_other_kind_of_fill_are_refused(tmp_path, capsys, argv, message):
    cloud = tmp_path / "c.ply"
    save_cloud(cloud, _disc())
    out = tmp_path / "o"
    try:
        code = main(["fill", str(cloud), *argv, "--out", str(out)])
    except SystemExit as exc:  # argparse's own errors (jaxplan.cli.main.ArgumentParser: one line, exit 2)
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxplan: error:") and message in err[0], err
    assert not out.exists()


def test_fill_without_layers_keeps_the_multi_layer_defaults():
    args = _parse(["fill", "scan.ply", "--out", "o"])
    assert args.layers == "all"
    assert config_from_args(LayersConfig, args) == LayersConfig()
    assert args.width == LayersConfig().width == 1.0
