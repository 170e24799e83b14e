"""Stage 2b of the wound fill: the signed geodesic distance field behind the passes (mm).

For a wound with tangent-plane height map ``h(u, v)`` the field ``D(u, v)`` is
the signed geodesic distance on the surface from the start line through
``P_init`` along ``e1``. Its level sets, spaced ``line_space``, are the passes:
parallel curves on the surface, equidistant and never crossing. It is solved
on the wound's height map by fast sweeping (:mod:`jaxplan.kernels.eikonal`,
all wounds in one call) or by the heat method (potpourri3d), per
:attr:`FillConfig.field_method`. On the same height maps the swept field is
faster and differs from the heat method's by micrometres, except behind a
cliff, where the heat method rounds the distance's kink (``benchmarks/bench_field.py``;
the figures: BENCHMARKS.md, *Latest results*, issue 32).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..config import FillConfig
from ..kernels.eikonal import surface_distance
from .region import WoundRegion


def _heat_distance(height: np.ndarray, pitch: float, row: int) -> np.ndarray:
    """Heat-method distance (potpourri3d) from raster column ``row`` on the lifted height map."""
    import potpourri3d as pp3d

    nu, nv = height.shape
    uu, vv = np.meshgrid(np.arange(nu) * pitch, np.arange(nv) * pitch, indexing="ij")
    verts = np.c_[uu.ravel(), vv.ravel(), height.ravel()]
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return pp3d.MeshHeatMethodDistanceSolver(verts, faces).compute_distance_multisource(idx[:, row].tolist()).reshape(nu, nv)


def raster_side(n: int, config: FillConfig | None = None) -> int:
    """The nodes a side of ``n`` nodes is padded to in a call of the sweeping solver: ``config.field_pad`` times a
    power of two (the padding is inactive, so no distance changes; few sides, few compiled shapes)."""
    pad = (config if config is not None else FillConfig()).field_pad
    return pad << max(0, -(-int(n) // pad) - 1).bit_length()


def _swept_distances(heights, pitches, rows, cfg: FillConfig) -> list[np.ndarray]:
    """Sweeping-solver distances from raster column ``rows[k]`` on each height map, batched."""
    out = []
    NU, NV = (raster_side(max(h.shape[i] for h in heights), cfg) for i in (0, 1))
    # rasters per call: a power of two (so that every full call has the same compiled shape)
    per = 1 << max(0, (cfg.field_nodes_per_call // (NU * NV)).bit_length() - 1)
    for c0 in range(0, len(heights), per):
        hs = heights[c0:c0 + per]
        # a power of two, and every call the same when there are several: one compiled shape
        nb = per if len(heights) > per else 1 << (len(hs) - 1).bit_length()
        X = np.zeros((nb, NU, NV, 3), np.float32)
        S = np.zeros((nb, NU, NV), bool)
        A = np.zeros((nb, NU, NV), bool)
        for b, (h, p, r) in enumerate(zip(hs, pitches[c0:c0 + per], rows[c0:c0 + per])):
            nu, nv = h.shape
            X[b, :nu, :nv, 0] = (np.arange(nu) * p)[:, None]
            X[b, :nu, :nv, 1] = (np.arange(nv) * p)[None, :]
            X[b, :nu, :nv, 2] = h
            S[b, :nu, r] = True
            A[b, :nu, :nv] = True
        T = np.asarray(surface_distance(X, S, A)[0], dtype=np.float64)
        out += [T[b, :h.shape[0], :h.shape[1]] for b, h in enumerate(hs)]
    return out


def signed_geodesic_fields(heights, pitches, rows, method=None, config: FillConfig | None = None) -> list[np.ndarray]:
    """Signed geodesic distances (mm) on the surfaces ``z = heights[k](u, v)`` from the grid lines ``v = rows[k]``.

    Each height map is a ``pitches[k]``-spaced raster over a wound's tangent
    plane; the distance along the lifted surface from all nodes of column
    ``rows[k]`` is computed by fast sweeping (all wounds at once) or the heat
    method (``method``, default ``config.field_method``), and is negative on the
    side of smaller ``v``. A distance field has ``|grad D| = 1`` on the
    surface, so its level sets are parallel curves: spaced ``line_space``
    apart, they are equidistant passes everywhere (no crowding on the walls of
    a bowl). With a single raster column or row the field is the plain planar
    offset.
    """
    cfg = config if config is not None else FillConfig()
    method = method or cfg.field_method
    if method not in ("sweep", "heat"):
        raise ValueError(f"unknown field method {method!r}")
    out = [None] * len(heights)
    solve = []
    for k, (h, p, r) in enumerate(zip(heights, pitches, rows)):
        nu, nv = h.shape
        if nv < 2 or nu < 2:
            out[k] = (np.arange(nv, dtype=float)[None, :] - r) * p * np.ones((nu, 1))
        elif method == "heat":
            out[k] = _heat_distance(h, p, r)
        else:
            solve.append(k)
    if solve:
        for k, d in zip(solve, _swept_distances([heights[k] for k in solve], [pitches[k] for k in solve],
                                                [rows[k] for k in solve], cfg)):
            out[k] = d
    for k, r in enumerate(rows):
        d = out[k]
        if d.shape[0] < 2 or d.shape[1] < 2:
            continue
        # the heat method leaves the sources themselves off zero (here by up to a raster pitch, varying
        # along the source line; the swept field has them at 0 exactly); the sign flip below would
        # double that into a jump across the line
        d = d - d[:, r:r + 1]
        out[k] = np.where(np.arange(d.shape[1])[None, :] < r, -d, d)
    return out


def signed_geodesic_field(height: np.ndarray, pitch: float, row: int, method=None,
                          config: FillConfig | None = None) -> np.ndarray:
    """:func:`signed_geodesic_fields` of one height map."""
    return signed_geodesic_fields([height], [pitch], [row], method, config)[0]


def field_height(region: WoundRegion, config: FillConfig | None = None) -> tuple[np.ndarray, float]:
    """The height map the distance field is solved on, and its pitch (mm): the wound's coarse height
    raster blurred by ``config.field_smooth_cells`` and taken every ``config.field_stride`` nodes."""
    cfg = config if config is not None else FillConfig()
    hs = ndimage.gaussian_filter(region.height, cfg.field_smooth_cells, mode="nearest")
    return hs[::cfg.field_stride, ::cfg.field_stride], region.coarse * cfg.field_stride


class Fields:
    """Signed geodesic distance fields of all jobs, stacked for one vectorized lookup.

    For a wound with tangent-plane height map ``h(u, v)``, the field ``D(u, v)``
    is the signed geodesic distance on the surface from the line through
    ``P_init`` along the principal direction (:func:`signed_geodesic_field`).
    Its level sets, spaced ``line_space``, are the passes: parallel curves on
    the surface, equidistant and never crossing. Row ``r`` of the stack is
    ``slots[r]``; :meth:`row_of` finds a slot's row.

    Args:
      slots: the :class:`jaxplan.fill.batch.Slot` of each wound.
      p_inits: each wound's initial point ``P_init`` (slot coordinates, mm).
    """

    def __init__(self, slots, p_inits, config: FillConfig | None = None):
        cfg = config if config is not None else FillConfig()
        mats, self.meta = [], []
        self.jobs = list(slots)
        self._row = {j.k: r for r, j in enumerate(self.jobs)}
        heights, pitches, rows, fracs = [], [], [], []
        for j, p_init in zip(self.jobs, p_inits):
            reg = j.wound.region
            hs, pitch = field_height(reg, cfg)
            va = (j.uv(p_init)[1] - reg.cv0) / pitch
            ia = int(np.clip(np.floor(va), 0, max(hs.shape[1] - 2, 0)))
            heights.append(hs)
            pitches.append(pitch)
            rows.append(ia)
            fracs.append(float(np.clip(va - ia, 0.0, 1.0)))
            u0, v0 = j.xy(np.array([reg.cu0, reg.cv0]))
            self.meta.append((u0, v0, pitch, hs.shape))
        fields = signed_geodesic_fields(heights, pitches, rows, config=cfg)
        if cfg.field_method == "sweep" and cfg.field_round_cells > 0:
            fields = [ndimage.gaussian_filter(c, cfg.field_round_cells, mode="nearest") for c in fields]
        for c, ia, fa in zip(fields, rows, fracs):
            if c.shape[1] > 1:
                ca = c[:, ia] * (1 - fa) + c[:, ia + 1] * fa
            else:
                ca = c[:, 0]
            mats.append(c - ca[:, None])
        nu = max(m.shape[0] for m in mats)
        nv = max(m.shape[1] for m in mats)
        self.atlas = np.stack([np.pad(m, ((0, nu - m.shape[0]), (0, nv - m.shape[1])), mode="edge") for m in mats])
        self.u0 = np.array([m[0] for m in self.meta])
        self.v0 = np.array([m[1] for m in self.meta])
        self.h = np.array([m[2] for m in self.meta])
        self.nu = np.array([m[3][0] for m in self.meta])
        self.nv = np.array([m[3][1] for m in self.meta])

    def row_of(self, slot) -> int:
        """The stack row of ``slot``'s field."""
        return self._row[slot.k]

    def axes(self, slot) -> tuple[np.ndarray, np.ndarray]:
        """The ``u`` and ``v`` of the nodes of ``slot``'s field raster, in the wound's own frame (mm)."""
        fi = self.row_of(slot)
        u0, v0 = slot.uv(np.array([self.u0[fi], self.v0[fi]]))
        return u0 + self.h[fi] * np.arange(self.nu[fi]), v0 + self.h[fi] * np.arange(self.nv[fi])

    def _per_job(self, jid, pts, fn):
        """``fn(region, uv)`` of each point's own wound, at canonical points."""
        out = np.empty(len(pts))
        for k in np.unique(jid):
            m = jid == k
            j = self.jobs[k]
            out[m] = fn(j.wound.region, j.uv(pts[m]))
        return out

    def sdf(self, jid, pts):
        """Signed distance (mm) to each row's own wound outline (canonical points)."""
        return self._per_job(jid, pts, lambda reg, uv: reg.sdf_uv(uv))

    def height(self, jid, pts):
        """Height-map height (along each wound's n0, mm) under canonical points."""
        return self._per_job(jid, pts, lambda reg, uv: reg.height_at(uv))

    def __call__(self, jid, pts):
        """The field (mm) of each row's own wound at canonical points."""
        cu = np.clip((pts[:, 0] - self.u0[jid]) / self.h[jid], 0, self.nu[jid] - 1)
        cv = np.clip((pts[:, 1] - self.v0[jid]) / self.h[jid], 0, self.nv[jid] - 1)
        return ndimage.map_coordinates(self.atlas, np.stack([jid.astype(np.float64), cu, cv]), order=1, mode="nearest")


def to_level(fields, jid, pts, target, iters=3):
    """Move canonical points across their level set onto ``target`` (Newton on the field, mm).

    The move is in the wound's tangent plane (u, v); the height is left to the caller.
    """
    m = pts.copy()
    h = fields.h[jid]
    du = np.c_[h, 0 * h, 0 * h]
    dv = np.c_[0 * h, h, 0 * h]
    for _ in range(iters):
        f = fields(jid, m)
        gu = (fields(jid, m + du) - fields(jid, m - du)) / (2 * h)
        gv = (fields(jid, m + dv) - fields(jid, m - dv)) / (2 * h)
        e = (target - f) / np.maximum(gu * gu + gv * gv, 1e-6)
        m[:, 0] += e * gu
        m[:, 1] += e * gv
    return m
