"""Simulated filament coverage of a wound region (paper Sections 2.6, 3.4). Lengths in mm, areas mm².

The wound's geometry (its tangent-plane raster, outline and signed distance)
is :class:`jaxplan.fill.region.WoundRegion`; this module measures a path on it.

:func:`coverage` sweeps a disc of diameter ``width`` (the filament) along each
stroke of the path *on the surface*: a fine raster (``width/6`` by default)
over the wound's plane is lifted to 3-D and a cell is covered when its lifted
(jittered) sample point is within ``width/2`` of the path (the polyline resampled at
``width/10``), measured in the path's tangent plane: the offset along the
path normal (the sag of a straight move between waypoints over a curved or
rough surface, up to ``reach``) is ignored, since the filament lands on the
surface under the nozzle. Each cell weighs its surface area element. Then

* ``S_d`` (``area_mm2``) = surface area of the wound;
* ``S_e`` = covered wound area, ``coverage = S_e/S_d``;
* ``S_h`` (``gap_area_mm2``) = ``S_d - S_e``;
* ``overfill_area_mm2`` = swept area outside the wound.

Each raster cell is sampled once, at a seeded random point inside it
(stratified sampling), so that thin slivers between passes are measured by
their area rather than aliased to whole rows of cells. The raster resolution
bounds the error of these areas to about ``cell x perimeter``; with the default
cell this is well under 1 % for wounds larger than a few filament widths.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .errors import JaxplanError
from .fill.region import MAX_CELLS, WoundRegion

#: Seed of the jittered coverage samples (one per raster cell).
JITTER_SEED = 0


def resample(polyline: np.ndarray, step: float) -> np.ndarray:
    """Points along a polyline (K, 3) at most ``step`` mm apart (vertices kept)."""
    p = np.asarray(polyline, dtype=np.float64)
    if len(p) < 2:
        return p
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    n = np.maximum(np.ceil(seg / step).astype(np.int64), 1)
    t = np.concatenate([np.arange(k) / k for k in n])
    a = np.repeat(p[:-1], n, axis=0)
    b = np.repeat(p[1:], n, axis=0)
    return np.r_[a + (b - a) * t[:, None], p[-1:]]


def _raster(region: WoundRegion, strokes, width: float, cell):
    """Cell centres ``(uu, vv)`` and pitch (mm) of the coverage raster: the region and the strokes, padded
    by a width, at ``cell`` (default ``width / 6``) but at most :data:`MAX_CELLS` cells."""
    ulo, uhi, vlo, vhi = region.uv_bounds()
    pad = width
    if strokes:
        puv = region.to_uv(np.concatenate(strokes))
        ulo, vlo = min(ulo, puv[:, 0].min()) - pad, min(vlo, puv[:, 1].min()) - pad
        uhi, vhi = max(uhi, puv[:, 0].max()) + pad, max(vhi, puv[:, 1].max()) + pad
    else:
        ulo, vlo, uhi, vhi = ulo - pad, vlo - pad, uhi + pad, vhi + pad
    ext_u, ext_v = uhi - ulo, vhi - vlo
    if cell is None:
        cell = width / 6.0
    cell = max(float(cell), math.sqrt(ext_u * ext_v / MAX_CELLS))
    uu = ulo + cell * (np.arange(int(math.ceil(ext_u / cell))) + 0.5)
    vv = vlo + cell * (np.arange(int(math.ceil(ext_v / cell))) + 0.5)
    return uu, vv, cell


class _Swept:
    """The strokes resampled at ``width / 10`` (mm), with the nearest vertex's normal at each sample."""

    def __init__(self, tree, samples, normals):
        self.tree, self.samples, self.normals = tree, samples, normals

    @classmethod
    def of(cls, pairs, width: float):
        samp, snrm = [], []
        for s, n in pairs:
            r = resample(s, width / 10.0)
            samp.append(r)
            # normals at the samples: nearest vertex
            _, k = cKDTree(s).query(r, k=1)
            snrm.append(n[k])
        samples = np.concatenate(samp)
        return cls(cKDTree(samples), samples, np.concatenate(snrm))

    def covers(self, p3: np.ndarray, reach: float, half: float) -> np.ndarray:
        """Whether each point is within ``half`` of a sample in the sample's tangent plane (mm)."""
        cov = np.zeros(len(p3), bool)
        d, j = self.tree.query(p3, k=1, distance_upper_bound=reach)
        idx = np.flatnonzero(np.isfinite(d))
        if len(idx):
            # tangent-plane distance to the nearest few samples
            dd, jj = self.tree.query(p3[idx], k=8, distance_upper_bound=reach)
            ok = np.isfinite(dd)
            jj = np.where(ok, jj, 0)
            rel = p3[idx, None, :] - self.samples[jj]
            nn = self.normals[jj]
            tan = rel - np.sum(rel * nn, axis=-1, keepdims=True) * nn
            dt = np.where(ok, np.linalg.norm(tan, axis=-1), np.inf).min(axis=1)
            cov[idx] = dt <= half
        return cov


def _stroke_pairs(region: WoundRegion, strokes, normals) -> list:
    """``[(points (K, 3), normals (K, 3)), ...]`` of the non-empty strokes (one array is one stroke); the
    normals default to the wound's mean normal."""
    if isinstance(strokes, np.ndarray):
        strokes = [strokes]
        normals = None if normals is None else [normals]
    if normals is None:
        normals = [np.broadcast_to(region.n0, np.shape(s)) for s in strokes]
    return [(np.asarray(s, dtype=np.float64).reshape(-1, 3), np.asarray(n, dtype=np.float64).reshape(-1, 3))
            for s, n in zip(strokes, normals) if len(s)]


def coverage(region: WoundRegion, strokes, width: float, cell: float | None = None, normals=None,
             reach: float | None = None, grid: bool = False) -> dict:
    """Simulated coverage of ``region`` by filament swept along ``strokes`` (mm).

    A raster cell (lifted onto the surface) is covered when a point of the
    path lies within ``width / 2`` of it *in the tangent plane of the path*
    (the component along the path's normal is ignored up to ``reach``, default
    ``width / 2 + 0.5`` mm): the filament lands on the surface under the
    nozzle even where the straight move between two waypoints runs slightly
    above or below it.

    Args:
      region: the wound's :class:`WoundRegion`.
      strokes: list of ``(K, 3)`` polylines printed continuously (travel between
        strokes is not swept), or one ``(K, 3)`` array.
      width: filament width, mm (the swept disc's diameter).
      cell: raster pitch (default ``width / 6``).
      normals: optional list of ``(K, 3)`` unit normals matching ``strokes``
        (default the wound's mean normal).
      grid: also return the raster: ``grid_u (nu,)``, ``grid_v (nv,)`` cell
        centres (mm, in the region's ``(u, v)`` plane), ``grid_inside`` and
        ``grid_covered`` ``(nu, nv)`` booleans (at each cell's jittered
        sample) and ``grid_factor`` (its area element).
    Returns:
      dict: ``area_mm2`` (S_d), ``covered_area_mm2`` (S_e), ``coverage``
      (S_e/S_d), ``gap_area_mm2`` (S_h), ``gap_fraction``,
      ``overfill_area_mm2``, ``swept_area_mm2``, ``coverage_cell_mm``.
    """
    width = float(width)
    if not width > 0:
        raise JaxplanError(f"filament width must be positive, got {width}")
    pairs = _stroke_pairs(region, strokes, normals)
    strokes = [s for s, _ in pairs]
    reach = width / 2.0 + 0.5 if reach is None else float(reach)
    uu, vv, cell = _raster(region, strokes, width, cell)
    swept = _Swept.of(pairs, width) if strokes else None
    s_d = s_e = over = 0.0
    keep = [] if grid else None
    rows = max(1, int(300_000 // max(len(vv), 1)))
    half = width / 2.0
    # Stratified (jittered) sampling: one sample per cell at a random offset
    # within it. A fixed centre grid aliases with passes that run parallel to
    # its rows: a hairline gap of a few microns between two passes spaced a
    # hair over ``width`` reads as a whole row of cells (``cell`` wide) or as
    # nothing, depending on where the rows fall. With one jittered sample per
    # cell, a sliver of width g is counted in a fraction g / cell of its cells:
    # an unbiased estimate of its area. Seeded, so it is deterministic.
    rng = np.random.default_rng(JITTER_SEED)
    for k in range(0, len(uu), rows):
        U, V = np.meshgrid(uu[k : k + rows], vv, indexing="ij")
        uv = np.c_[U.ravel(), V.ravel()] + (rng.random((U.size, 2)) - 0.5) * cell
        f = region.factor_at(uv)
        ins = region.sdf_uv(uv) > 0
        cov = swept.covers(region.lift(uv), reach, half) if swept is not None else np.zeros(len(uv), bool)
        s_d += float(f[ins].sum())
        s_e += float(f[ins & cov].sum())
        over += float(f[~ins & cov].sum())
        if keep is not None:
            keep.append((ins.reshape(U.shape), cov.reshape(U.shape), f.reshape(U.shape)))
    a = cell * cell
    s_d, s_e, over = s_d * a, s_e * a, over * a
    if s_d <= 0:
        raise JaxplanError("wound has zero area")
    out = dict(
        area_mm2=s_d,
        covered_area_mm2=s_e,
        coverage=s_e / s_d,
        gap_area_mm2=s_d - s_e,
        gap_fraction=(s_d - s_e) / s_d,
        overfill_area_mm2=over,
        swept_area_mm2=s_e + over,
        coverage_cell_mm=cell,
    )
    if keep is not None:
        out.update(grid_u=uu, grid_v=vv, grid_inside=np.concatenate([k[0] for k in keep]),
                   grid_covered=np.concatenate([k[1] for k in keep]),
                   grid_factor=np.concatenate([k[2] for k in keep]))
    return out
