"""jaxplan.tune.tune_stp and jaxplan tune: the tuned stp against a dense sweep, and bad input."""

import json
import math

import numpy as np
import pytest

from jaxplan import diff, patterns, planner, tune
from jaxplan.cli.main import main
from jaxplan.errors import JaxplanError

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)

PATTERN = patterns.zigzag(1.5, 6.0, 6.0)
CASES = {
    "semi-ellipsoid": (canon.semi_ellipsoid, PATTERN),
    "cosine": (canon.cosine, PATTERN),
    "origami": (canon.origami, patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0))),
}


@pytest.fixture(scope="module")
def prepared():
    clouds = {n: make() for n, (make, _) in CASES.items()}
    eq5 = {n: planner.auto_stp(planner.SurfaceQuery.of(c).density) for n, c in clouds.items()}
    surfs = dict(zip(CASES, diff.same_shapes([diff.prepare(clouds[n], 2.0 * eq5[n]) for n in CASES])))
    slots = max(diff.slots_for(CASES[n][1], 0.5 * eq5[n]) for n in CASES)
    return clouds, surfs, slots


@pytest.mark.parametrize("name", list(CASES))
def test_tuned_stp_is_within_one_percent_of_a_dense_sweep(prepared, name):
    clouds, surfs, slots = prepared
    uv = CASES[name][1]
    res = tune.tune_stp(clouds[name], uv, surface=surfs[name], max_steps=slots)
    assert res.iterations <= 30
    lo, hi = res.bounds
    sweep = tune.sweep_objective(surfs[name], uv, np.geomspace(lo, hi, 40), res.weight, max_steps=slots)
    best = min(r["objective"] for r in sweep)
    assert res.objective <= 1.01 * best, (name, res.stp, res.objective, best)
    assert lo <= res.stp <= hi
    # F really trades J against the step count: the sweep's ends are worse than the tuned point
    assert sweep[0]["objective"] > res.objective and sweep[-1]["objective"] > res.objective
    assert res.n_steps == pytest.approx(res.planar_length / res.stp, rel=1e-4)
    # the bracket's vmapped values count as evaluations: history holds every one of them
    assert len(res.history) == res.iterations
    assert min(h["objective"] for h in res.history) == res.objective


def test_two_basins_beat_refining_the_brackets_best_alone(prepared, monkeypatch):
    """On the origami the bracket's lowest value is the lower bound, but the lowest basin lies near 1.35 mm:
    refining only the bracket's best stays 1.9 % above the dense sweep's best, refining its two lowest
    local minima reaches it (the test above)."""
    clouds, surfs, slots = prepared
    uv = CASES["origami"][1]
    both = tune.tune_stp(clouds["origami"], uv, surface=surfs["origami"], max_steps=slots)
    monkeypatch.setattr(tune, "BASINS", 1)
    one = tune.tune_stp(clouds["origami"], uv, surface=surfs["origami"], max_steps=slots)
    assert both.iterations == one.iterations == 30
    assert both.objective < 0.995 * one.objective, (both.stp, both.objective, one.stp, one.objective)


def test_default_weight_puts_the_optimum_near_eq5_on_the_semi_ellipsoid(prepared):
    clouds, surfs, slots = prepared
    res = tune.tune_stp(clouds["semi-ellipsoid"], PATTERN, surface=surfs["semi-ellipsoid"], max_steps=slots)
    assert 0.7 < res.stp / res.eq5_stp < 1.3


@pytest.mark.parametrize("changes, match", [
    (dict(weight=0.0), "weight"),
    (dict(weight=-1e-3), "weight"),
    (dict(min_stp=-1.0), "min_stp"),
    (dict(max_stp=0.0), "max_stp"),
    (dict(min_stp=2.0, max_stp=1.0), "below"),
    (dict(max_stp=50.0), "shorter"),
    (dict(bracket=30), "bracket"),
    (dict(bracket=2), "bracket"),
])
def test_bad_settings_are_one_clear_error(changes, match):
    cloud = canon.semi_ellipsoid(5.0)
    with pytest.raises(JaxplanError, match=match):
        tune.tune_stp(cloud, patterns.zigzag(1.5, 6.0, 6.0), **changes)


def test_a_failed_evaluation_is_written_as_json(tmp_path):
    """An evaluation whose walk left the cloud (F infinite; ``jaxplan tune semi-ellipsoid --pattern zigzag``'s
    bracket has one at its largest stp) is written with ``"failed": true`` and nulls: before, writing the
    result's JSON raised a traceback (JSON has no infinity) after the tuning had finished."""
    from jaxplan._atomic import write_json

    history = [{"stp": 0.5, "objective": 0.02, "J": 0.01}, {"stp": 2.0, "objective": math.inf, "J": math.nan},
               {"stp": 1.0, "objective": math.inf, "J": 0.03}]
    res = tune.TuneResult(stp=0.5, objective=0.02, J=0.01, n_steps=12.0, iterations=3, weight=1e-3,
                          planar_length=6.0, bounds=(0.4, 2.0), eq5_stp=1.0, history=history)
    write_json(tmp_path / "t.json", res.as_dict())
    back = json.loads((tmp_path / "t.json").read_text())["history"]
    assert back[0] == history[0]
    assert back[1] == {"stp": 2.0, "objective": None, "J": None, "failed": True}
    assert back[2] == {"stp": 1.0, "objective": None, "J": 0.03, "failed": True}
    assert res.history[1]["objective"] == math.inf  # the result itself keeps F infinite (its best ignores it)


def test_cli_bad_weight_is_one_line(tmp_path, capsys):
    out = tmp_path / "tune.json"
    rc = main(["tune", "semi-ellipsoid", "--pattern", "zigzag", "--weight", "-1", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and err[0].startswith("jaxplan: error:") and "weight" in err[0]
    assert not out.exists()


def test_cli_pattern_shorter_than_one_step_is_one_line(tmp_path, capsys):
    pattern = tmp_path / "short.csv"
    pattern.write_text("u,v\n0,0\n0.5,0\n")  # 0.5 mm, below the upper bound (twice Eq. 5's 1.41 mm)
    out = tmp_path / "tune.json"
    rc = main(["tune", "semi-ellipsoid", "--pattern", str(pattern), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and err[0].startswith("jaxplan: error:") and "shorter" in err[0]
    assert not out.exists()


def test_a_missing_al_solver_is_one_clear_error(monkeypatch):
    """``solver="al"`` in a build without kernels/al.py: tune_stp says so (``diff.check_solver``, no walk run
    for it) before it prepares or walks anything."""
    import sys

    from jaxplan import kernels

    monkeypatch.delattr(kernels, "al", raising=False)
    for name in {f"{kernels.__name__}.al", "jaxplan.kernels.al"}:
        monkeypatch.setitem(sys.modules, name, None)  # the import of kernels.al fails
    with pytest.raises(JaxplanError, match="solver 'al' .* is not available in this build"):
        tune.tune_stp(canon.semi_ellipsoid(5.0), patterns.zigzag(1.5, 6.0, 6.0), solver="al")
    with pytest.raises(JaxplanError, match="is not available in this build"):
        diff.mapping_objective(canon.semi_ellipsoid(5.0), PATTERN, 1.0, solver="al")
