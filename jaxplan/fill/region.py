"""The wound region: a wound's tangent-plane raster over a point cloud (lengths in mm, areas mm²).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..cloud import surface_density
from ..errors import JaxplanError

#: Closing radius of the point footprints, in sampling pitches.
CLOSE_PITCHES = 2.0
#: Largest raster (cells) a region or a coverage evaluation may use.
MAX_CELLS = 6_000_000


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
    ) -> WoundRegion:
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
        inside, sdf = _inside_raster(uv, s, u0, v0, cell, nu, nv)
        coarse, height, factor = _height_raster(uv, hh, normals, support, support_normals, (o, e1, e2, n0),
                                                (lo, hi), margin, cell, s)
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
        return self.lift_at(uv, self.height_at(uv))

    def lift_at(self, uv: np.ndarray, h: np.ndarray) -> np.ndarray:
        """3-D points ``(M, 3)`` at tangent-plane coordinates ``uv (M, 2)`` and heights ``h (M,)`` along ``n0``
        (:meth:`lift` with the heights already looked up, e.g. for many wounds at once,
        :func:`jaxplan.fill.rasters.height_stack`)."""
        return self.origin + uv[:, :1] * self.e1 + uv[:, 1:] * self.e2 + h[:, None] * self.n0

    def normal_uv(self, uv: np.ndarray) -> np.ndarray:
        """Unit normals ``(M, 3)`` of the height-map surface at ``uv``, in the frame ``(e1, e2, n0)``
        (``+z`` = ``n0``), by central differences over one coarse raster pitch."""
        hu, hv = central(self.height_at, uv, self.coarse)
        n = np.c_[-hu, -hv, np.ones(len(hu))]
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
        return np.column_stack(central(self.sdf_uv, uv, 0.5 * self.cell))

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


def central(fn, uv, h):
    """``(df/du, df/dv)`` of a raster lookup ``fn`` at ``uv (M, 2)`` by central differences over ``h`` mm (one
    step, or ``(M,)``: each point's own), its four lookups in one call (each value is its own point's: the same
    numbers as four calls)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), (len(uv),))[:, None]
    z = np.zeros_like(h)
    up, um, vp, vm = np.split(fn(np.concatenate([uv + np.c_[h, z], uv - np.c_[h, z], uv + np.c_[z, h],
                                                 uv - np.c_[z, h]])), 4)
    return (up - um) / (2 * h[:, 0]), (vp - vm) / (2 * h[:, 0])


def _inside_raster(uv, s, u0, v0, cell, nu, nv):
    """``(inside, sdf)`` rasters (mm): the closing of the point footprints and its planar signed distance."""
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
    return inside, sdf


def _height_raster(uv, hh, normals, support, support_normals, frame, box, margin, cell, s):
    """``(coarse, height, factor)``: the coarse raster's pitch, height map and area factor (mm)."""
    o, e1, e2, n0 = frame
    lo, hi = box
    ext = hi - lo
    u0, v0 = lo[0], lo[1]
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
    return coarse, height, factor


def _interp_height(uv, h, q, nn):
    """Linear interpolation of heights at ``q`` with nearest fill (scipy Delaunay)."""
    from .._interp import linear

    try:
        return linear(uv, h, q, nearest=nn)
    except Exception:  # degenerate triangulation (collinear points): nearest everywhere
        return np.asarray(h, dtype=np.float64)[nn]


# ------------------------------------------------------------------ coverage
