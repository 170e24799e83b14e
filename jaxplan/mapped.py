"""A mapped path (:class:`Path`) and its gaps and metrics, from the walk's waypoints (mm)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from . import metrics as _metrics
from .kernels import walk as walk_kernel
from .results import PathMetrics
from .surface_index import HIT_BLOCK, distance_to_surface
from .toolpath import ToolPath, from_mapping


@dataclass(frozen=True, eq=False)
class Path:
    """A mapped path: waypoints on the surface with normals and metrics.

    Attributes:
      points: ``(M, 3)`` waypoints, mm (only waypoints on the cloud).
      normals: ``(M, 3)`` unit surface normals (away from the tissue; the nozzle
        axis is ``-normals``).
      segment: ``(M,)`` segment id; it increments where the path was split
        because the planar path crossed a gap or edge of the cloud.
      source: ``(M,)`` index of each waypoint's planar waypoint in ``planar``.
      planar: ``(P, 2)`` the discretized planar path (mm).
      steps: ``(P - 1,)`` target chord length of each planar step (mm).
      turns: ``(P,)`` signed planar turn at each planar waypoint (rad).
      method: ``"conformal"``, ``"geodesic"`` or ``"projection"``.
      stp: the step the planar path was discretized at (mm).
      metrics: :class:`jaxplan.results.PathMetrics` (see :func:`jaxplan.metrics.path_metrics`).
      gaps: a list of one dict per place where the walk left the cloud: the run of planar
        waypoints that did not map (``planar_from`` .. ``planar_to``; empty where the
        walk resumed at once), ``resumed_at`` (planar index, or None), the last mapped point and the
        ``cause``: ``"edge"`` (the run leaves the convex hull of the cloud's xy
        footprint), ``"hole"`` (it stays inside it), ``"fit_failed"`` (the ROI
        held points but its quadric gave no finite step) or ``"constraint"`` (the AL solver
        found no step meeting the keep-out regions or the slope limit).
    """

    points: np.ndarray
    normals: np.ndarray
    segment: np.ndarray
    source: np.ndarray
    planar: np.ndarray
    steps: np.ndarray
    turns: np.ndarray
    method: str
    stp: float
    metrics: PathMetrics = field(default_factory=PathMetrics)
    gaps: list = field(default_factory=list)

    @property
    def n_segments(self) -> int:
        return int(len(np.unique(self.segment))) if len(self.segment) else 0

    @property
    def toolpath(self) -> ToolPath:
        """This path as a :class:`jaxplan.toolpath.ToolPath` (:func:`jaxplan.toolpath.from_mapping`)."""
        return from_mapping(self)

    def with_metrics(self, **changes) -> Path:
        """A copy whose metrics have ``changes`` (:meth:`jaxplan.results.Metrics.replace`)."""
        return dataclasses.replace(self, metrics=self.metrics.replace(**changes))


def distances(cloud, point_sets: list) -> list:
    """:func:`distance_to_surface` of each of ``point_sets`` (mm), all together (one neighbour search and device
    calls of ``HIT_BLOCK`` points for a whole batch of paths, not calls per path); ``None`` each without a cloud."""
    if cloud is None:
        return [None] * len(point_sets)
    cuts = np.cumsum([len(p) for p in point_sets])[:-1]
    return np.split(distance_to_surface(np.concatenate(point_sets).reshape(-1, 3), cloud, HIT_BLOCK), cuts)


def _footprint_hull(cloud):
    """Half-planes ``(E, 3)`` of the convex hull of the cloud's xy footprint (kept in its
    ``prepared`` record, :class:`jaxplan.cloud.PreparedCloud`)."""
    prep = cloud.prepared
    if prep.footprint_hull is None:
        from scipy.spatial import ConvexHull

        prep.footprint_hull = ConvexHull(cloud.points[:, :2]).equations
    return prep.footprint_hull


def gap_cause(cloud, planar_run: np.ndarray, last, step_cause: int, margin: float) -> str:
    """Why the walk left the cloud: ``fit_failed`` where the ROI held points but its quadric gave
    no finite step; ``edge`` where the unmapped planar run leaves the convex hull of the cloud's xy
    footprint or the walk stopped within ``margin`` mm of that hull's boundary (a walk may drift
    off its planar path); else ``hole``."""
    if step_cause == walk_kernel.FIT_FAILED:
        return "fit_failed"
    if step_cause == walk_kernel.CONSTRAINT:
        return "constraint"
    if cloud is None:
        return "edge"
    eq = _footprint_hull(cloud)
    signed = lambda xy: np.asarray(xy, np.float64).reshape(-1, 2) @ eq[:, :2].T + eq[:, 2]  # > 0: outside
    if np.any(signed(planar_run) > 0):
        return "edge"
    if last is not None and np.max(signed(np.asarray(last)[:2])) > -margin:
        return "edge"
    return "hole"


def finish(cloud, planar, steps, turns, pts, nrm, seg, src, method, stp, cause) -> Path:
    """A :class:`Path` with its gaps: every run of unmapped planar waypoints, and every failed
    step, also where the walk resumed at the very waypoint it failed to reach (an empty run); its metrics
    come after, for all paths of a batch together (:func:`with_metrics`)."""
    gaps = []
    mapped = np.zeros(len(planar), bool)
    mapped[src] = True
    starts = set(np.flatnonzero(cause != 0).tolist())  # failed steps (the walk's own record)
    starts |= {i for i in range(len(planar)) if not mapped[i] and (i == 0 or mapped[i - 1])}
    for i in sorted(starts):
        j = i
        while j < len(planar) and not mapped[j]:
            j += 1
        before = np.flatnonzero(src < i)
        last = pts[before[-1]].tolist() if len(before) else None
        run = planar[i:j] if j > i else planar[i:i + 1]
        gaps.append({"planar_from": int(i), "planar_to": int(j - 1), "last_point": last,
                     "planar_uv": planar[i].tolist(), "resumed_at": int(j) if j < len(planar) else None,
                     "cause": gap_cause(cloud, run, last, int(cause[i]), 2.0 * stp)})
    path = Path(points=pts, normals=nrm, segment=np.asarray(seg, np.int64), source=np.asarray(src, np.int64),
                planar=planar, steps=steps, turns=turns, method=method, stp=float(stp), gaps=gaps)
    return path


def with_metrics(paths: list, dists: list) -> list:
    """``paths`` (from :func:`finish`) with their metrics, ``dists`` their points' distances to the surface
    (:func:`distances`); all paths' pass spacings in one array program (:func:`jaxplan.metrics.paths_metrics`)."""
    found = _metrics.paths_metrics(paths, dists)
    return [dataclasses.replace(p, metrics=PathMetrics.of(m)) for p, m in zip(paths, found)]
