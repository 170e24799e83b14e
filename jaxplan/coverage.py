"""Wound regions on a point cloud and simulated filament coverage (paper Sections 2.6, 3.4).

All lengths are millimetres, areas mm².

The wound region: tangent-plane raster
---------------------------------------
A wound is a patch of a point cloud. :class:`WoundRegion` parameterizes it
over its tangent plane: origin at the centroid, ``n0`` the mean normal (the
side away from the tissue), ``e1`` the principal direction (PCA of the points
projected on the plane, or a given direction) and ``e2 = n0 x e1``. Points map
to ``(u, v, h)``. On a raster of cell ``cell`` over ``(u, v)``:

* *inside*: the morphological closing of the point footprints (cells within
  ``1.5 s`` of a wound point, eroded back by ``1.5 s - s/2``), where ``s`` is
  the sampling pitch ``1/sqrt(density)``. The ``s/2`` margin puts the outline
  half a pitch beyond the outermost points, i.e. between the wound's and the
  healthy skin's points, so that the raster area matches ``N s²``. Gaps
  narrower than ~3 s are closed; larger holes in the scan stay holes;
* *height* ``h(u, v)`` (for lifting the plane back onto the surface): linear
  interpolation of the wound points and of the surface points around it,
  nearest-neighbour outside their hull, on a coarse raster (pitch ``s/2``)
  interpolated bilinearly;
* *area factor* ``1/|n . n0|`` from the nearest point's normal, so that
  ``sum(inside * factor) * cell²`` is the *surface* area, not the projected one;
* *signed distance* ``sdf``: positive inside. Near the outline (a band of a
  few filament widths) it is the 3-D distance from the lifted cell to the
  lifted outline, so that indentations and coverage are measured on the
  surface even on inclined skin; deeper inside it is the planar distance.

Coverage simulation
-------------------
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
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .cloud import surface_density
from .errors import JaxplanError

#: Closing radius of the point footprints, in sampling pitches.
CLOSE_PITCHES = 2.0
#: Largest raster (cells) a region or a coverage evaluation may use.
MAX_CELLS = 6_000_000
#: Seed of the jittered coverage samples (one per raster cell).
JITTER_SEED = 0


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not n > 1e-12:
        raise JaxplanError("direction vector has zero length")
    return v / n


def frame_of(points: np.ndarray, normals: np.ndarray | None, direction=None, up=(0.0, 0.0, 1.0)):
    """``(origin, e1, e2, n0)`` of a wound patch (see the module doc)."""
    o = points.mean(axis=0)
    if normals is not None:
        n0 = normals.mean(axis=0)
        if np.linalg.norm(n0) < 1e-6:
            n0 = np.asarray(up, dtype=np.float64)
    else:
        x = points - o
        w, vec = np.linalg.eigh(x.T @ x)
        n0 = vec[:, 0]
        if n0 @ np.asarray(up) < 0:
            n0 = -n0
    n0 = _unit(n0)
    if direction is not None:
        d = _unit(direction)
        d = d - (d @ n0) * n0
        if np.linalg.norm(d) < 1e-6:
            raise JaxplanError("the fixed direction is parallel to the wound's mean normal")
        e1 = _unit(d)
    else:
        x = points - o
        x = x - np.outer(x @ n0, n0)
        w, vec = np.linalg.eigh(x.T @ x)
        e1 = vec[:, -1]
        # a deterministic sign: the component of largest magnitude positive
        if e1[np.argmax(np.abs(e1))] < 0:
            e1 = -e1
        e1 = _unit(e1 - (e1 @ n0) * n0)
    e2 = np.cross(n0, e1)
    return o, e1, _unit(e2), n0


@dataclass(eq=False)
class WoundRegion:
    """A wound's tangent-plane raster (mm): see the module doc.

    Attributes: ``origin, e1, e2, n0`` (frame), ``cell`` (raster pitch),
    ``u0, v0`` (centre of cell [0, 0]), ``inside (nu, nv)``, ``sdf (nu, nv)``,
    ``pitch`` (sampling pitch s of the wound points), ``outline`` (list of
    ``(K, 2)`` uv polylines), ``outline3d`` ``(K, 3)`` lifted outline samples.
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    n0: np.ndarray
    cell: float
    u0: float
    v0: float
    inside: np.ndarray
    sdf: np.ndarray
    pitch: float
    coarse: float
    cu0: float
    cv0: float
    height: np.ndarray
    factor: np.ndarray
    outline: list = field(default_factory=list)
    outline3d: np.ndarray | None = None

    # ------------------------------------------------------------ construction
    @classmethod
    def build(
        cls,
        points: np.ndarray,
        normals: np.ndarray | None = None,
        support: np.ndarray | None = None,
        support_normals: np.ndarray | None = None,
        direction=None,
        cell: float | None = None,
        band: float = 1.0,
        pitch: float | None = None,
        up=(0.0, 0.0, 1.0),
        margin: float | None = None,
    ) -> "WoundRegion":
        """Build the region of the wound ``points`` (mm).

        Args:
          points, normals: the wound's points and (optional) normals.
          support, support_normals: surface points around the wound (healthy
            skin), used only for lifting outside the outline; default none.
          direction: fixed principal direction (3-vector), else PCA.
          cell: raster pitch, mm (default ``min(s/3, 0.05)``, at least what keeps
            the raster under :data:`MAX_CELLS`).
          band: width (mm) of the band along the outline where ``sdf`` is the 3-D
            distance.
          pitch: sampling pitch of the points (default ``1/sqrt(density)``).
        """
        points = np.asarray(points, dtype=np.float64)
        if len(points) < 6:
            raise JaxplanError(f"wound has only {len(points)} points; at least 6 are needed")
        o, e1, e2, n0 = frame_of(points, normals, direction, up)
        if pitch is None:
            pitch = 1.0 / math.sqrt(surface_density(points, k=min(16, len(points))))
        s = float(pitch)
        rel = points - o
        uv = np.c_[rel @ e1, rel @ e2]
        hh = rel @ n0
        lo = uv.min(axis=0)
        hi = uv.max(axis=0)
        if margin is None:
            margin = max(3.0 * s, band + 2.0 * s, 1.0)
        lo = lo - margin
        hi = hi + margin
        ext = hi - lo
        if cell is None:
            cell = min(s / 3.0, 0.05)
        cell = max(float(cell), math.sqrt(ext[0] * ext[1] / MAX_CELLS))
        nu = int(math.ceil(ext[0] / cell)) + 1
        nv = int(math.ceil(ext[1] / cell)) + 1
        u0, v0 = lo[0], lo[1]
        # --- inside: closing of the point footprints
        ij = np.floor((uv - [u0, v0]) / cell + 0.5).astype(np.int64)
        occ = np.zeros((nu, nv), bool)
        occ[ij[:, 0], ij[:, 1]] = True
        d_occ = ndimage.distance_transform_edt(~occ) * cell
        r_close = CLOSE_PITCHES * s
        fat = d_occ <= r_close
        d_in = ndimage.distance_transform_edt(fat) * cell
        inside = d_in > (r_close - 0.5 * s)
        if not inside.any():
            raise JaxplanError("wound region is empty after rasterization")
        e_in = ndimage.distance_transform_edt(inside) * cell - 0.5 * cell
        e_out = ndimage.distance_transform_edt(~inside) * cell - 0.5 * cell
        sdf = np.where(inside, e_in, -e_out)
        # --- height and area factor on a coarse raster
        coarse = max(cell, s / 2.0)
        cnu = int(math.ceil(ext[0] / coarse)) + 1
        cnv = int(math.ceil(ext[1] / coarse)) + 1
        cu = u0 + coarse * np.arange(cnu)
        cv = v0 + coarse * np.arange(cnv)
        CU, CV = np.meshgrid(cu, cv, indexing="ij")
        q = np.c_[CU.ravel(), CV.ravel()]
        all_uv, all_h, all_n = uv, hh, normals
        if support is not None and len(support):
            srel = np.asarray(support, dtype=np.float64) - o
            suv = np.c_[srel @ e1, srel @ e2]
            keep = np.all((suv >= lo - coarse) & (suv <= hi + coarse), axis=1)
            # only the sheet the wound lies on (not a far side folding over)
            sh = srel @ n0
            keep &= np.abs(sh - np.median(hh)) < max(4.0 * (np.ptp(hh) + margin), 10.0)
            all_uv = np.r_[uv, suv[keep]]
            all_h = np.r_[hh, sh[keep]]
            if normals is not None and support_normals is not None:
                all_n = np.r_[normals, np.asarray(support_normals)[keep]]
            elif normals is not None:
                all_n = None
        tree2 = cKDTree(all_uv)
        _, nn = tree2.query(q, k=1)
        height = _interp_height(all_uv, all_h, q, nn).reshape(cnu, cnv)
        if all_n is not None:
            f = 1.0 / np.clip(np.abs(all_n[nn] @ n0), 0.2, 1.0)
        else:
            gu, gv = np.gradient(height, coarse)
            f = np.sqrt(1.0 + gu**2 + gv**2).ravel()
        factor = f.reshape(cnu, cnv)
        reg = cls(
            origin=o, e1=e1, e2=e2, n0=n0, cell=cell, u0=u0, v0=v0, inside=inside, sdf=sdf,
            pitch=s, coarse=coarse, cu0=u0, cv0=v0, height=height, factor=factor,
        )
        reg._finish_outline(band)
        return reg

    def _finish_outline(self, band: float):
        import contourpy

        nu, nv = self.sdf.shape
        uu = self.u0 + self.cell * np.arange(nu)
        vv = self.v0 + self.cell * np.arange(nv)
        gen = contourpy.contour_generator(uu, vv, self.sdf.T, line_type="Separate")
        lines = [np.asarray(l) for l in gen.lines(0.0) if len(l) >= 3]
        self.outline = lines
        samples = []
        for line in lines:
            seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
            t = np.r_[0.0, np.cumsum(seg)]
            n = max(int(math.ceil(t[-1] / (0.5 * self.cell))), 2)
            ts = np.linspace(0.0, t[-1], n)
            samples.append(np.c_[np.interp(ts, t, line[:, 0]), np.interp(ts, t, line[:, 1])])
        if not samples:
            raise JaxplanError("wound region has no outline")
        s2 = np.concatenate(samples)
        self.outline3d = self.lift(s2)
        tree = cKDTree(self.outline3d)
        near = np.abs(self.sdf) < band
        iu, iv = np.nonzero(near)
        uvq = np.c_[self.u0 + iu * self.cell, self.v0 + iv * self.cell]
        d3, _ = tree.query(self.lift(uvq), k=1)
        sdf = self.sdf.copy()
        sdf[iu, iv] = np.sign(self.sdf[iu, iv]) * np.maximum(d3, np.abs(self.sdf[iu, iv]))
        self.sdf = sdf
        self._outline_tree = tree

    # ---------------------------------------------------------------- mapping
    def to_uv(self, points: np.ndarray) -> np.ndarray:
        """``(M, 2)`` tangent-plane coordinates of 3-D points."""
        rel = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.origin
        return np.c_[rel @ self.e1, rel @ self.e2]

    def height_at(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        c = np.stack([(uv[:, 0] - self.cu0) / self.coarse, (uv[:, 1] - self.cv0) / self.coarse])
        return ndimage.map_coordinates(self.height, c, order=1, mode="nearest")

    def factor_at(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        c = np.stack([(uv[:, 0] - self.cu0) / self.coarse, (uv[:, 1] - self.cv0) / self.coarse])
        return ndimage.map_coordinates(self.factor, c, order=1, mode="nearest")

    def lift(self, uv: np.ndarray) -> np.ndarray:
        """3-D surface points over tangent-plane coordinates ``uv`` (M, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        h = self.height_at(uv)
        return self.origin + uv[:, :1] * self.e1 + uv[:, 1:] * self.e2 + h[:, None] * self.n0

    def normal_uv(self, uv: np.ndarray) -> np.ndarray:
        """Unit normals ``(M, 3)`` of the height-map surface at ``uv``, in the frame ``(e1, e2, n0)``
        (``+z`` = ``n0``), by central differences over one coarse raster pitch."""
        e = self.coarse
        hu = (self.height_at(uv + [e, 0.0]) - self.height_at(uv - [e, 0.0])) / (2 * e)
        hv = (self.height_at(uv + [0.0, e]) - self.height_at(uv - [0.0, e])) / (2 * e)
        n = np.c_[-hu, -hv, np.ones(len(uv))]
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def sdf_uv(self, uv: np.ndarray) -> np.ndarray:
        """Signed distance (mm, > 0 inside) at tangent-plane coordinates."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        c = np.stack([(uv[:, 0] - self.u0) / self.cell, (uv[:, 1] - self.v0) / self.cell])
        return ndimage.map_coordinates(self.sdf, c, order=1, mode="nearest", cval=-1e3)

    def sdf_at(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (mm, > 0 inside the wound) of 3-D points near the surface."""
        return self.sdf_uv(self.to_uv(points))

    def sdf_grad_uv(self, uv: np.ndarray) -> np.ndarray:
        h = 0.5 * self.cell
        gu = (self.sdf_uv(uv + [h, 0]) - self.sdf_uv(uv - [h, 0])) / (2 * h)
        gv = (self.sdf_uv(uv + [0, h]) - self.sdf_uv(uv - [0, h])) / (2 * h)
        return np.c_[gu, gv]

    def area(self) -> float:
        """Surface area (mm²) of the wound (raster sum of area elements)."""
        nu, nv = self.inside.shape
        iu, iv = np.nonzero(self.inside)
        uv = np.c_[self.u0 + iu * self.cell, self.v0 + iv * self.cell]
        return float(np.sum(self.factor_at(uv)) * self.cell**2)

    def _cell_bounds(self) -> tuple[int, int, int, int]:
        """First and last raster row and column of the inside cells (computed once: ``inside`` is fixed)."""
        if getattr(self, "_bounds", None) is None:
            rows, cols = np.flatnonzero(self.inside.any(axis=1)), np.flatnonzero(self.inside.any(axis=0))
            self._bounds = (int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1]))
        return self._bounds

    def extent(self) -> tuple[float, float]:
        """Length along e1 and width along e2 (mm) of the inside raster (planar)."""
        i0, i1, j0, j1 = self._cell_bounds()
        return float((i1 - i0 + 1) * self.cell), float((j1 - j0 + 1) * self.cell)

    def uv_bounds(self):
        """``(u_min, u_max, v_min, v_max)`` (mm) of the inside cells' centres."""
        i0, i1, j0, j1 = self._cell_bounds()
        return (self.u0 + i0 * self.cell, self.u0 + i1 * self.cell, self.v0 + j0 * self.cell, self.v0 + j1 * self.cell)


def _interp_height(uv, h, q, nn):
    """Linear interpolation of heights at ``q`` with nearest fill (scipy Delaunay)."""
    from scipy.interpolate import LinearNDInterpolator

    try:
        out = LinearNDInterpolator(uv, h)(q)
    except Exception:  # degenerate triangulation (collinear points)
        out = np.full(len(q), np.nan)
    bad = ~np.isfinite(out)
    out[bad] = h[nn[bad]]
    return out


# ------------------------------------------------------------------ coverage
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
    if isinstance(strokes, np.ndarray):
        strokes = [strokes]
        normals = None if normals is None else [normals]
    if normals is None:
        normals = [np.broadcast_to(region.n0, np.shape(s)) for s in strokes]
    pairs = [(np.asarray(s, dtype=np.float64).reshape(-1, 3), np.asarray(n, dtype=np.float64).reshape(-1, 3))
             for s, n in zip(strokes, normals) if len(s)]
    strokes = [s for s, _ in pairs]
    reach = width / 2.0 + 0.5 if reach is None else float(reach)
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
    tree = None
    if strokes:
        samp, snrm = [], []
        for s, n in pairs:
            r = resample(s, width / 10.0)
            samp.append(r)
            # normals at the samples: nearest vertex
            _, k = cKDTree(s).query(r, k=1)
            snrm.append(n[k])
        samples = np.concatenate(samp)
        snormals = np.concatenate(snrm)
        tree = cKDTree(samples)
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
        cov = np.zeros(len(uv), bool)
        if tree is not None:
            p3 = region.lift(uv)
            d, j = tree.query(p3, k=1, distance_upper_bound=reach)
            hit = np.isfinite(d)
            idx = np.flatnonzero(hit)
            if len(idx):
                # tangent-plane distance to the nearest few samples
                dd, jj = tree.query(p3[idx], k=8, distance_upper_bound=reach)
                ok = np.isfinite(dd)
                jj = np.where(ok, jj, 0)
                rel = p3[idx, None, :] - samples[jj]
                nn = snormals[jj]
                tan = rel - np.sum(rel * nn, axis=-1, keepdims=True) * nn
                dt = np.where(ok, np.linalg.norm(tan, axis=-1), np.inf).min(axis=1)
                cov[idx] = dt <= half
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


def pass_spacing(passes: list, trim: float = 0.0) -> dict:
    """Spacing (mm) between adjacent passes, measured in 3-D along the surface.

    ``passes`` lists the passes in order across the wound; each is a ``(K, 3)``
    polyline or a list of them (the pieces of a pass cut by a hole or a notch
    of the outline). For each waypoint of pass i, the distance to pass i+1
    (each piece resampled finely); distances whose nearest point is an end of
    a piece are left out (they measure the ends, not the spacing), and so is
    the jump between two pieces.

    Returns dict ``mean, std, min, max, cv`` (``cv = std/mean``) and ``n``.
    """

    def pieces(p):
        if isinstance(p, np.ndarray) and p.ndim == 2:
            p = [p]
        return [np.asarray(q, dtype=np.float64).reshape(-1, 3) for q in p if len(q)]

    ds = []
    for a, b in zip(passes[:-1], passes[1:]):
        pa, pb = pieces(a), [q for q in pieces(b) if len(q) >= 2]
        if not pa or not pb:
            continue
        a = np.concatenate(pa)
        fine, inner = [], []
        for q in pb:
            seg = np.linalg.norm(np.diff(q, axis=0), axis=1).mean()
            f = resample(q, max(seg / 50.0, 1e-4))
            fine.append(f)
            inner.append(np.r_[False, np.ones(len(f) - 2, bool), False])
        d, j = cKDTree(np.concatenate(fine)).query(a, k=1)
        ds.append(d[np.concatenate(inner)[j]])
    d = np.concatenate(ds) if ds else np.zeros(0)
    if len(d) == 0:
        return dict(mean=float("nan"), std=float("nan"), min=float("nan"), max=float("nan"), cv=float("nan"), n=0)
    return dict(
        mean=float(d.mean()), std=float(d.std()), min=float(d.min()), max=float(d.max()),
        cv=float(d.std() / d.mean()), n=int(len(d)),
    )
