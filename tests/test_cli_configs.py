"""One config style: the robot's command line generated from :class:`RobotConfig`'s fields like the planner's, and
the experiment kinds' planner settings checked against the configs' defaults (lengths in mm)."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from jaxplan.cli.args import flag_of, option_help
from jaxplan.cli.main import build_parser
from jaxplan.config import FillConfig
from jaxplan.experiments import schema
from jaxplan.robot.config import DEFAULT, RobotConfig

#: The robot's options as they were before issue 32 (flag -> field): the flags users type must not change.
ROBOT_FLAGS = {
    "--cone-deg": "cone_deg", "--tol-mm": "pos_tol_mm", "--jump-deg": "jump_bound_deg", "--smooth-mm": "smooth_mm",
    "--normal-smooth-mm": "normal_smooth_mm", "--speed": "speed_mm_s", "--travel-speed": "travel_speed_mm_s",
    "--spacing": "spacing_mm", "--standoff": "standoff_mm", "--corner-deg": "corner_deg",
    "--clearance": "travel_clearance_mm", "--filament-diameter": "filament_diameter_mm", "--flow": "flow",
    "--syringe-diameter": "syringe_diameter_mm", "--purge": "purge_mm3", "--joint-accel": "joint_accel_rad_s2",
    "--steps": "place_steps", "--margin-deg": "margin_deg",
    "--fixed-feed": "lower_feed",  # new in issue 34 (stop 38): one fixed printing speed, no lowered feed
    "--clear-cone-deg": "clear_cone_deg",  # issue 34 (stop 39): the tilt beyond the cone (on by default: stop 40)
    "--one-feed-per-stroke": "one_feed_per_stroke",  # new in issue 34 (stop 40): the pre-stop-40 feed rule
    "--posture-speed": "posture_speed_mm_s",  # new in issue 34 (stop 40): the posture change's TCP speed cap
}


def _robot_subparsers():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    robot = sub.choices["robot"]
    return next(a for a in robot._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_robot_options_come_from_robot_config_fields():
    fields = {f.name: f for f in dataclasses.fields(RobotConfig)}
    seen = {}
    for name, p in _robot_subparsers().items():
        for a in p._actions:
            if a.dest not in fields:
                continue
            f = fields[a.dest]
            assert f.metadata.get("cli"), (name, a.dest)  # declared with option(..., cli=...)
            assert a.option_strings == [flag_of(f)], (name, a.dest)
            assert a.default == f.default == getattr(DEFAULT, f.name), (name, a.dest)
            if isinstance(f.default, bool):  # a flag: the shared builder's help of the flag that turns it off/on
                assert a.help == (f.metadata.get("off") or f"not: {f.metadata['help']}" if f.default
                                  else f.metadata["help"]), (name, a.dest)
                assert a.default == f.default and a.const is (not f.default), (name, a.dest)  # the flag flips it
                seen[a.option_strings[0]] = a.dest
                continue
            assert a.help == option_help(f), (name, a.dest)  # the shared builder's help: help, unit, default
            if f.metadata["unit"]:
                assert f"({f.metadata['unit']}" in a.help
            seen[a.option_strings[0]] = a.dest
    assert seen == ROBOT_FLAGS  # every field has its option, under the flag it always had
    assert set(seen.values()) == set(fields)


def test_robot_config_is_declared_like_the_planner_s_configs():
    for f in dataclasses.fields(RobotConfig):
        assert set(f.metadata) == set(dataclasses.fields(FillConfig)[0].metadata), f.name
        assert f.metadata["help"] and "unit" in f.metadata
    cfg = RobotConfig().replace(speed_mm_s=2.0)
    assert (cfg.speed_mm_s, cfg.travel_speed) == (2.0, 2.0)  # public field names kept
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.speed_mm_s = 3.0


def test_robot_options_parse_into_the_config():
    from jaxplan.cli.robot import robot_config

    p = build_parser()
    cfg = robot_config(p.parse_args(["robot", "export", "p.csv", "--gcode", "g", "--speed", "2.5", "--tol-mm", "0.2",
                                     "--travel-speed", "9", "--joint-accel", "0.5"]))
    assert cfg == RobotConfig(speed_mm_s=2.5, pos_tol_mm=0.2, travel_speed_mm_s=9.0, joint_accel_rad_s2=0.5)
    assert robot_config(p.parse_args(["robot", "place", "p.csv", "--out", "o.json", "--steps", "7"])).place_steps == 7


def test_experiment_defaults_agree_with_the_configs():
    """Every planner setting of an experiment kind defaults to its config's default, except the deliberate ones
    (listed with their reason in one place, jaxplan/experiments/schema.py)."""
    assert schema.config_default_mismatches() == []
    for (kind, name), why in schema.DELIBERATE_DEFAULTS.items():
        assert name in schema.CONFIG_PARAMS[kind][1] and len(why) > 20
    from jaxplan.experiments.kinds import KINDS

    assert set(schema.CONFIG_PARAMS) == set(KINDS)  # every kind is checked


def test_the_check_finds_a_default_that_differs(monkeypatch):
    """With the wound kind's width no longer listed as deliberate, its 0.5 mm against FillConfig's 0.18 mm is found;
    a config default changed under the kinds is found too."""
    monkeypatch.delitem(schema.DELIBERATE_DEFAULTS, ("wound", "width"))
    found = schema.config_default_mismatches()
    assert found == ["wound.width: default 0.5, FillConfig.width 0.18 (differs)"]
    monkeypatch.setitem(schema.DELIBERATE_DEFAULTS, ("wound", "width"), "the reason")
    monkeypatch.setitem(schema.CONFIG_PARAMS, "layers", ("jaxplan.config:FillConfig", ("width",)))
    assert schema.config_default_mismatches() == ["layers.width: default 1.0, FillConfig.width 0.18 (differs)"]
