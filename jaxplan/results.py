"""The typed metrics of the planners' results: one frozen dataclass per result kind (lengths in mm, areas in mm²,
volumes in mm³, angles in radians unless the name says degrees, times in s).

Each is also a read-only mapping of the metrics it holds (``m["coverage"]``, ``m.get("warnings")``, ``dict(m)``),
in the order they were set, so that a metric a planner does not report (``corner_angle_dev_rad`` of a path
without corners) is absent rather than None. :func:`metrics_json` is the one function that writes them to JSON.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from .errors import JaxplanError
from .toolpath import clean_json


@dataclass(frozen=True, eq=False)
class Metrics(Mapping):
    """Base of the metrics records: frozen, typed fields; a read-only mapping of the fields that are set."""

    #: names of the fields that are set, in order (the mapping's keys)
    present: tuple = field(default=(), repr=False)

    @classmethod
    def of(cls, values: Mapping | None = None, **more):
        """The record of ``values`` (and ``more``); a name that is no field of ``cls`` raises
        :class:`JaxplanError` (a misspelt metric is an error, not a new key)."""
        values = {**(values or {}), **more}
        names = {f.name for f in fields(cls)} - {"present"}
        bad = sorted(set(values) - names)
        if bad:
            raise JaxplanError(f"{cls.__name__} has no metric {', '.join(bad)}")
        return cls(present=tuple(values), **values)

    def replace(self, **changes):
        """A copy with ``changes`` (new names are appended to the keys)."""
        return type(self).of(dict(self), **changes)

    def __getitem__(self, key: str) -> Any:
        if key not in self.present:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self.present)

    def __len__(self) -> int:
        return len(self.present)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={self[k]!r}' for k in self.present)})"

    def as_dict(self) -> dict:
        """The metrics that are set, as a plain dict (values as stored)."""
        return {k: getattr(self, k) for k in self.present}


def metrics_json(m: Mapping) -> dict:
    """The JSON object of metrics ``m`` (a :class:`Metrics` or a dict): numpy scalars and arrays as Python
    numbers and lists, non-finite numbers as null (:func:`jaxplan.toolpath.clean_json`)."""
    return clean_json(dict(m))


@dataclass(frozen=True, eq=False)
class PathMetrics(Metrics):
    """Metrics of a mapped :class:`jaxplan.mapped.Path` (:func:`jaxplan.metrics.path_metrics`)."""

    n_waypoints: int | None = None
    n_segments: int | None = None
    stp: float | None = None  # mm
    method: str | None = None
    n_planar: int | None = None
    J_d: float | None = None  # mean relative step-length error
    max_step_error_rel: float | None = None
    J_a: float | None = None  # mean angle term of Eq. 4
    max_angle_dev_rad: float | None = None
    n_corners: int | None = None
    corner_angle_dev_rad: list | None = None
    max_corner_angle_dev_rad: float | None = None
    mean_corner_angle_deg: float | None = None
    min_corner_angle_deg: float | None = None
    J: float | None = None  # J_d + J_a (Eq. 4)
    pass_spacing_mean: float | None = None  # mm
    pass_spacing_min: float | None = None
    pass_spacing_max: float | None = None
    planar_pass_spacing: float | None = None
    surface_distance_mean: float | None = None  # mm
    surface_distance_max: float | None = None
    n_gaps: int | None = None
    time_s: float | None = None
    warnings: list | None = None


@dataclass(frozen=True, eq=False)
class WoundMetrics(Metrics):
    """Metrics of one wound's fill, a :class:`jaxplan.fill.result.WoundPlan` (:func:`jaxplan.fill.result.metrics_for`;
    the first group is the wound's :meth:`~jaxplan.fill.select.Wound.describe`)."""

    wound: int | None = None
    label: Any = None
    n_points: int | None = None
    area_mm2: float | None = None
    extent_mm: list | None = None
    principal_direction: list | None = None
    normal: list | None = None
    centroid: list | None = None
    density_per_mm2: float | None = None
    skipped: str | None = None
    coverage: float | None = None  # S_e / S_d
    covered_area_mm2: float | None = None
    gap_area_mm2: float | None = None
    gap_fraction: float | None = None
    overfill_area_mm2: float | None = None
    n_waypoints: int | None = None
    n_passes: int | None = None
    n_strokes: int | None = None
    line_space: float | None = None  # mm
    point_space: float | None = None
    indentation: float | None = None
    width: float | None = None
    pass_spacing: dict | None = None
    min_indent_margin_mm: float | None = None
    time_s: float | None = None
    timing: dict | None = None
    method: str | None = None
    projection: dict | None = None  # the projected baseline's metrics (``jaxplan wound --compare-projection``)
    warnings: list | None = None


@dataclass(frozen=True, eq=False)
class LayersMetrics(Metrics):
    """Metrics of one wound's multi-layer fill, a :class:`jaxplan.layers.plan.WoundLayers` (the first group is the
    wound's :meth:`~jaxplan.layers.depth.VolumeWound.describe`)."""

    wound: int | None = None
    label: Any = None
    found_by: str | None = None
    n_points: int | None = None
    area_mm2: float | None = None
    volume_mm3: float | None = None
    depth_max_mm: float | None = None
    depth_mean_mm: float | None = None
    skin_noise_mm: float | None = None
    skin_rim_rms_mm: float | None = None
    skin_rim_points: int | None = None
    skin_smoothing: float | None = None
    layer_height: float | None = None  # mm
    width: float | None = None
    n_layers: int | None = None
    skipped: str | None = None
    filled_fraction: float | None = None
    overfill_volume_mm3: float | None = None
    overfill_fraction: float | None = None
    top_deviation_mm: dict | None = None  # mean, std, max
    deposited_volume_mm3: float | None = None
    deposition: dict | None = None
    n_waypoints: int | None = None
    n_strokes: int | None = None
    max_above_skin_mm: float | None = None
    max_below_bed_mm: float | None = None
    touch_ups: dict | None = None
    n_under_overhang: int | None = None
    materials: list | None = None
    time_s: float | None = None
    layers: list | None = None

