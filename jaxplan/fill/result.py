"""Stage 6 of the wound fill: the result record of one wound and its metrics (mm, mm²)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .. import coverage as _cov
from ..metrics import pass_spacings
from ..results import WoundMetrics
from ..toolpath import ToolPath, from_wound_plan
from .params import ZigzagParams
from .select import Wound


@dataclass(frozen=True, eq=False)
class WoundPlan:
    """The fill path of one wound and its metrics (mm), frozen.

    ``points (M, 3)``, ``normals (M, 3)`` (unit, away from the tissue), ``pass_id``
    and ``stroke`` ``(M,)`` in path order; ``connector (M,)`` marks the turns
    between passes. ``metrics``: :class:`jaxplan.results.WoundMetrics` (see :func:`plan_wounds`).
    ``skipped`` is the reason when the wound could not be planned (no path).
    """

    wound: Wound
    params: ZigzagParams | None
    points: np.ndarray
    normals: np.ndarray
    pass_id: np.ndarray
    stroke: np.ndarray
    connector: np.ndarray
    metrics: WoundMetrics = field(default_factory=WoundMetrics)
    skipped: str | None = None
    #: the coverage simulation's raster (``grid_u``, ``grid_v``, ``grid_inside``, ``grid_covered``,
    #: ``grid_factor``, ``cell``; see :func:`jaxplan.coverage.coverage`), when metrics were computed
    coverage_map: dict | None = None

    @property
    def toolpath(self) -> ToolPath:
        """This wound's path as a :class:`jaxplan.toolpath.ToolPath` (:func:`jaxplan.toolpath.from_wound_plan`;
        a skipped wound raises :class:`JaxplanError`)."""
        return from_wound_plan(self)

    def with_metrics(self, **changes) -> WoundPlan:
        """A copy whose metrics have ``changes`` (:meth:`jaxplan.results.Metrics.replace`)."""
        return dataclasses.replace(self, metrics=self.metrics.replace(**changes))

    def passes(self) -> list[np.ndarray]:
        """The pass polylines (connectors excluded), in order across the wound."""
        out = []
        m = ~self.connector
        for k in np.unique(self.pass_id[m]):
            sel = m & (self.pass_id == k)
            out.append(self.points[sel])
        return out

    def pass_pieces(self) -> list[list[np.ndarray]]:
        """Per pass (in order across the wound), its pieces: runs of consecutive waypoints of the
        path (a pass cut by a hole or a notch of the outline has several)."""
        out = []
        m = ~self.connector
        for k in np.unique(self.pass_id[m]):
            idx = np.flatnonzero(m & (self.pass_id == k))
            cut = np.flatnonzero((np.diff(idx) != 1) | (np.diff(self.stroke[idx]) != 0)) + 1
            out.append([self.points[r] for r in np.split(idx, cut)])
        return out

    def strokes(self) -> list[np.ndarray]:
        """The continuously printed polylines (connectors included)."""
        return [self.points[self.stroke == s] for s in np.unique(self.stroke)]

    def stroke_normals(self) -> list[np.ndarray]:
        """Normals matching :meth:`strokes`."""
        return [self.normals[self.stroke == s] for s in np.unique(self.stroke)]


def spacings_for(plans: list) -> list:
    """The pass spacing of each of ``plans`` (:func:`metrics_for`'s ``spacing``), all wounds' pairs of passes in
    one array program (:func:`jaxplan.metrics.pass_spacings`; the same numbers as wound by wound)."""
    return pass_spacings([plan.pass_pieces() for plan in plans], ends=False)


def metrics_for(plan: WoundPlan, elapsed: float, cover: bool = True, spacing: dict | None = None,
                **more) -> WoundPlan:
    """``plan`` with its metrics (see :func:`jaxplan.fill.plan.plan_wounds`; ``more`` added) and, with ``cover``,
    its coverage map; ``elapsed`` is its time (s); ``spacing``: its :func:`spacings_for` if computed already."""
    w, p = plan.wound, plan.params
    assert p is not None  # a planned wound has its parameters
    d = w.describe()
    sdf = w.region.sdf_at(plan.points)
    cov = _cov.coverage(w.region, plan.strokes(), p.width, normals=plan.stroke_normals(), grid=True) if cover else {}
    coverage_map = None
    if cov:
        coverage_map = {k: cov.pop(k) for k in [k for k in cov if k.startswith("grid_")]}
        coverage_map["cell"] = cov["coverage_cell_mm"]
    pieces = plan.pass_pieces()
    # between adjacent passes, piece by piece (the jump between the pieces of a cut pass is no spacing)
    spacing = dict(spacing if spacing is not None else spacings_for([plan])[0])
    spacing.pop("per_pair_mean")
    d.update(
        area_mm2=cov.get("area_mm2", w.area_mm2),
        coverage=cov.get("coverage"),
        covered_area_mm2=cov.get("covered_area_mm2"),
        gap_area_mm2=cov.get("gap_area_mm2"),
        gap_fraction=cov.get("gap_fraction"),
        overfill_area_mm2=cov.get("overfill_area_mm2"),
        n_waypoints=int(len(plan.points)),
        n_passes=int(len(pieces)),
        n_strokes=int(len(np.unique(plan.stroke))),
        line_space=p.line_space,
        point_space=p.point_space,
        indentation=p.indentation,
        width=p.width,
        pass_spacing=spacing,
        min_indent_margin_mm=float(np.min(sdf) - p.indentation) if len(sdf) else None,
        time_s=float(elapsed),
        **more,
    )
    return dataclasses.replace(plan, metrics=WoundMetrics.of(finite(d)), coverage_map=coverage_map)


def finite(obj):
    """``obj`` with numpy scalars made Python numbers and non-finite floats None: the metric values kept in a
    result (the JSON files are written through :func:`jaxplan.results.metrics_json`)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
