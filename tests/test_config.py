"""The settings: one frozen config per job, and a command line generated from it (lengths in mm)."""

import argparse
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from jaxplan.cli.args import add_config_args, config_from_args
from jaxplan.config import FillConfig, MapConfig
from jaxplan.errors import JaxplanError

ROOT = Path(__file__).resolve().parents[1]


def _parser(cls):
    p = argparse.ArgumentParser()
    add_config_args(p, cls)
    return p


@pytest.mark.parametrize("cls", [FillConfig, MapConfig])
def test_cli_defaults_are_the_config_defaults(cls):
    """Every command-line option of a config field parses, with no arguments, to that field's default,
    and the parsed options give back the default config."""
    args = _parser(cls).parse_args([])
    cli = [f for f in dataclasses.fields(cls) if f.metadata.get("cli")]
    assert cli
    for f in cli:
        assert getattr(args, f.name) == f.default, f.name
    assert config_from_args(cls, args) == cls()


def test_the_wound_and_map_commands_take_their_options_from_the_configs():
    """``jaxplan wound`` / ``jaxplan map`` have one option per cli field, with its default in the help."""
    from jaxplan.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, cls in (("wound", FillConfig), ("map", MapConfig)):
        acts = {a.dest: a for a in sub.choices[name]._actions}
        for f in dataclasses.fields(cls):
            if not f.metadata.get("cli"):
                continue
            assert f.name in acts, (name, f.name)
            assert acts[f.name].default == f.default
            if f.default is not None and not isinstance(f.default, bool):
                assert f"default {f.default}" in acts[f.name].help


def test_options_change_the_config_and_bad_names_are_refused():
    args = _parser(FillConfig).parse_args(["--width", "0.5", "--line-space", "0.4", "--no-perimeter",
                                           "--point-space", "1.2"])
    cfg = config_from_args(FillConfig, args)
    assert (cfg.width, cfg.line_space, cfg.perimeter, cfg.point_space) == (0.5, 0.4, False, "1.2")
    assert cfg.step_min_rows == FillConfig().step_min_rows
    with pytest.raises(JaxplanError, match="no setting"):
        FillConfig().replace(widht=0.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        FillConfig().width = 1.0
    assert np.isclose(FillConfig(max_turn_deg=60.0).max_turn_cos, 0.5)


def test_every_fill_setting_is_read_by_the_fill():
    """No dead setting: every FillConfig field is read somewhere in jaxplan/ (as ``.name``)."""
    src = "\n".join(p.read_text() for p in (ROOT / "jaxplan").rglob("*.py") if p.name != "config.py")
    for f in dataclasses.fields(FillConfig):
        assert re.search(rf"\.{f.name}\b", src), f.name


def test_no_module_constant_is_assigned_from_outside():
    """Benchmarks, experiments and tests pass configs: none assigns a module global of the planner."""
    pat = re.compile(r"^\s*\w+\.[A-Z][A-Z_]+\s*=[^=]", re.M)
    for folder in ("benchmarks", "experiments", "tests"):
        for p in (ROOT / folder).rglob("*.py"):
            assert not pat.search(p.read_text()), p
