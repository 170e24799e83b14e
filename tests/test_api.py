"""The planning entry points' one shape: ``f(data, config=None, **overrides)``, configs that check themselves when
built, frozen results, and a PointCloud that stays frozen (no cache written into it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jaxplan
from jaxplan import patterns, surfaces
from jaxplan.config import FillConfig, MapConfig, resolve
from jaxplan.errors import JaxplanError
from jaxplan.layers.config import LayersConfig
from jaxplan.tune import TuneConfig

import clouds as canon  # the canonical clouds the tests share (tests/clouds.py)


@pytest.fixture(scope="module")
def cap():
    """The sphere cap at 20 points/mm²: at stp 1.0 mm the compiled walks of tests/test_planner.py's and
    tests/test_walk.py's (16,384 point rows, 512 slots)."""
    return canon.sphere20()


@pytest.mark.parametrize("cls, name, value, allowed", [
    (FillConfig, "width", -0.5, "positive"),
    (FillConfig, "field_method", "magic", "sweep, heat"),
    (FillConfig, "step_min_rows", 0, ">= 1"),
    (FillConfig, "point_space", "soon", "'auto'"),
    (FillConfig, "perimeter", None, "True or False"),
    (MapConfig, "stp", 0.0, "positive"),
    (MapConfig, "max_slope", 120.0, "(0, 90]"),
    (MapConfig, "precision", "float16", "float32, float64"),
    (LayersConfig, "layer_height", float("nan"), "positive"),
    (LayersConfig, "touch_up_rounds", 1.5, "integer"),
    (TuneConfig, "iterations", 0, "[1, 10000]"),
])
def test_a_bad_value_raises_at_construction_naming_the_field(cls, name, value, allowed):
    with pytest.raises(JaxplanError) as err:
        cls(**{name: value})
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(name) and repr(value) in msg and allowed in msg, msg
    with pytest.raises(JaxplanError, match=name):  # replace builds a new config: checked too
        cls().replace(**{name: value})


def test_good_values_and_words_are_accepted():
    assert FillConfig(point_space="auto").point_space == "auto"
    assert FillConfig(point_space="1.2", line_space=None).point_space == "1.2"  # the CLI's string, as before
    assert MapConfig(max_slope=90.0, keep_out_radius=None).max_slope == 90.0
    with pytest.raises(JaxplanError, match="bracket"):
        TuneConfig(bracket=30)  # with 30 iterations: the bracket must leave evaluations to Adam


def test_resolve_one_rule():
    base = FillConfig(width=0.5)
    assert resolve(FillConfig, base, dict(point_space=1.0)) == base.replace(point_space=1.0)
    assert resolve(FillConfig, None, {}) == FillConfig()
    with pytest.raises(JaxplanError, match="no setting widht"):
        resolve(FillConfig, base, dict(widht=0.4))
    with pytest.raises(JaxplanError, match="must be a FillConfig"):
        resolve(FillConfig, MapConfig(), {})


def test_map_path_config_equals_keywords_to_the_bit(cap):
    uv = patterns.zigzag(2.0, 8.0, 8.0)
    # stp 1.0 mm: the compiled walk of the other tests on this cap (test_results_are_frozen_with_typed_metrics,
    # tests/test_planner.py's)
    by_config = jaxplan.map_path(cap, uv, MapConfig(stp=1.0))
    by_keyword = jaxplan.map_path(cap, uv, stp=1.0)
    assert len(by_config.points) > 20
    assert np.array_equal(by_config.points, by_keyword.points) and np.array_equal(by_config.normals,
                                                                                    by_keyword.normals)
    geo = jaxplan.map_path(cap, uv, MapConfig(stp=1.0, method="conformal"), method="geodesic")  # override wins
    assert geo.method == "geodesic"
    with pytest.raises(JaxplanError, match="no setting"):
        jaxplan.map_path(cap, uv, stpp=1.0)


def test_plan_layers_and_tune_refuse_unknown_settings(cap):
    with pytest.raises(JaxplanError, match="no setting layer_hieght"):
        jaxplan.plan_layers(cap, layer_hieght=1.0)
    with pytest.raises(JaxplanError, match="no setting wieght"):
        jaxplan.tune_stp(cap, patterns.zigzag(2.0, 8.0, 8.0), wieght=1e-4)


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        MapConfig().stp = 1.0  # type: ignore[misc]


def test_results_are_frozen_with_typed_metrics(cap):
    from jaxplan.results import PathMetrics, WoundMetrics

    path = jaxplan.map_path(cap, patterns.zigzag(2.0, 8.0, 8.0), stp=1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        path.points = path.points[:2]  # type: ignore[misc]
    with pytest.raises(TypeError):
        path.metrics["J"] = 0.0  # type: ignore[index]
    assert isinstance(path.metrics, PathMetrics) and path.metrics["J"] == path.metrics.J
    assert path.metrics.J == pytest.approx(path.metrics.J_d + path.metrics.J_a, abs=1e-15)
    assert "corner_angle_dev_rad" in path.metrics or path.metrics.n_corners == 0
    later = path.with_metrics(time_s=12.5)
    assert later.metrics.time_s == 12.5 and path.metrics.time_s != 12.5  # a copy; the original unchanged
    assert np.array_equal(path.toolpath.points, path.points)
    with pytest.raises(JaxplanError, match="no metric coverag"):
        WoundMetrics.of(coverag=0.9)
    g = np.arange(-8.0, 8.0, 0.25) + 0.125
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    disc = jaxplan.PointCloud(np.c_[xy, np.zeros(len(xy))], fields={"label": (np.hypot(*xy.T) < 5.0).astype(int)})
    [plan] = jaxplan.plan_wound(disc, width=0.5, point_space=1.0, progress=False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.metrics = WoundMetrics()  # type: ignore[misc]
    assert isinstance(plan.metrics, WoundMetrics) and 0.9 < plan.metrics.coverage <= 1.0
    assert dict(plan.metrics)["n_waypoints"] == len(plan.points) == len(plan.toolpath)
    assert plan.with_metrics(warnings=["w"]).metrics["warnings"] == ["w"] and "warnings" not in plan.metrics


def test_the_cloud_stays_frozen_after_a_map_and_a_diff():
    """What a map and ``jaxplan.diff`` derive from a cloud (its query, centroid, indexes, footprint hull, diff
    surfaces) lives in its declared ``prepared`` record: after them the cloud's attributes are its fields and
    nothing else, and a second map reuses the record (the same index object)."""
    from jaxplan import diff
    from jaxplan.cloud import PointCloud
    from jaxplan.surface_index import as_index

    cloud = surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, seed=3)
    names = {f.name for f in dataclasses.fields(PointCloud)}
    prep = cloud.prepared
    uv = np.array([[-3.0, 0.0], [3.0, 0.0], [3.0, 14.0]])  # leaves the cap: a gap, so the footprint hull is built
    path = jaxplan.map_path(cloud, uv, stp=0.7)
    diff.prepare(cloud, 1.0)
    assert set(vars(cloud)) == names, sorted(set(vars(cloud)) - names)
    assert cloud.prepared is prep  # filled, not replaced
    assert path.gaps and prep.footprint_hull is not None and prep.query is not None and prep.diff_surfaces
    assert prep.origin is not None and np.allclose(prep.origin, cloud.points.mean(axis=0))
    assert as_index(cloud, 0.7) is as_index(cloud, 0.7) and len(prep.indexes) >= 1
    other = surfaces.sphere_cap(radius=10.0, max_polar_deg=70.0, density=20.0, seed=3)
    assert other.prepared is not prep and other.prepared.query is None  # per cloud object
    with pytest.raises(dataclasses.FrozenInstanceError):
        cloud.points = cloud.points[:10]  # type: ignore[misc]
