"""The layer stack of a volumetric wound (paper Section 2.2.2, Fig. 4 b1-b4; lengths in mm).

Layer 1 is the wound bed; layer k+1 is the point cloud of layer k offset by the layer height ``h``
along its normals, keeping the points that still lie at least ``h/2`` below the rebuilt skin (a bead
laid shallower would stand more than ``h/2`` proud of the skin). Layer 1 reaches out to ``min_bead h``
below the skin: the beads of every layer's outline ring and of the last layer follow the remaining
depth (:func:`jaxplan.layers.deposit.bead_heights`), so the wall's shallow ring is filled too; a
wound shallower than ``h/2`` everywhere has nothing to fill. Every layer's normals are estimated afresh (open3d
KD-tree PCA, oriented away from the tissue), never reused from the scan. A point whose fresh normal
is nearly parallel to the skin (farther than ``wall_deg`` from the skin's normal: a steep wall, an
undercut) would be pushed sideways into the cavity and shrink the next layer's footprint below the
cavity's; it is offset along the wound's principal (depth) direction, the skin frame's ``n0``,
instead. The stack stops when no point is left at least ``h/2`` below the skin, so a cavity of depth
``D`` gets ``round(D / h)`` layers.

Each layer is planned by the single-layer fill (:func:`jaxplan.fill.plan.plan_wounds`) - all layers of
all wounds in one batched call - with the raster direction turned by 90 degrees between layers when
``alternate``. :func:`join_layers` chains the layers into one :class:`~jaxplan.toolpath.ToolPath`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..cloud import surface_density
from ..errors import JaxplanError


@dataclass(frozen=True, eq=False)
class LayerCloud:
    """The surface one layer is printed on (mm): ``points``, fresh unit ``normals``, per-point ``depth`` below
    the rebuilt skin, and ``n_principal`` points that were offset along the principal direction."""

    layer: int
    points: np.ndarray
    normals: np.ndarray
    depth: np.ndarray
    n_principal: int = 0
    variation: np.ndarray | None = None  # surface variation of each point's neighbourhood (crease: large)

    @property
    def bead_depth_mm(self) -> float:
        """Depth below the skin of the middle of this layer's beads (median surface depth - h/2 is
        computed by the caller; this is the median surface depth)."""
        return float(np.median(self.depth)) if len(self.depth) else 0.0


def fresh_normals(points: np.ndarray, n0: np.ndarray, radius: float, max_nn: int = 30,
                  side: np.ndarray | None = None, variation: bool = False):
    """Unit normals of ``points`` by open3d's KD-tree PCA (hybrid search, ``radius`` mm), oriented to the side of
    ``side`` (per point: the normals the points came from; a wall's normal keeps facing into the cavity) or
    else towards ``n0``."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=int(max_nn)))
    n = np.asarray(pc.normals).copy()
    ref = side if side is not None else np.broadcast_to(n0, n.shape)
    n[np.einsum("ij,ij->i", n, ref) < 0] *= -1.0
    bad = ~np.all(np.isfinite(n), axis=1) | (np.linalg.norm(n, axis=1) < 0.5)
    n[bad] = n0
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    if not variation:
        return n
    # surface variation lambda_min / sum(lambda) of each neighbourhood: ~0 on a smooth surface, up to 1/3 at
    # a crease (a wall meeting the bed), where the PCA normal is a blend of both faces
    pc.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=int(max_nn)))
    lam = np.linalg.eigvalsh(np.asarray(pc.covariances))
    var = lam[:, 0] / np.maximum(lam.sum(axis=1), 1e-18)
    return n, var


def offset_layer(prev: LayerCloud, skin, h: float, config, radius: float) -> LayerCloud:
    """Layer ``prev.layer + 1``: ``prev`` offset by ``h`` (module doc), kept ``h/2`` or more below the skin."""
    n0 = skin.n0
    steep = np.abs(prev.normals @ n0) < math.cos(math.radians(config.wall_deg))
    # the cavity does not widen upwards (no overhangs): a point that its normal would push outwards, away
    # from the wound's centre (a corner's blended normal), would leave the cavity's footprint; it too is
    # offset along the principal direction
    fp = skin.to_frame(prev.points)[:, :2]
    out = fp - fp.mean(axis=0)
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
    tang = prev.normals - np.outer(prev.normals @ n0, n0)
    outward = h * np.einsum("ij,ij->i", np.c_[tang @ skin.e1, tang @ skin.e2], out) > 0.1 * h
    steep |= outward
    if prev.variation is not None:  # a crease: its normal is a blend of the faces meeting there
        steep |= prev.variation > config.crease_variation
    direction = np.where(steep[:, None], n0[None, :], prev.normals)
    q = prev.points + h * direction
    d = skin.depth(q)
    keep = d >= 0.5 * h - 1e-9
    q, d, steep, _side = q[keep], d[keep], steep[keep], direction[keep]
    if len(q) == 0:
        return LayerCloud(prev.layer + 1, q, q.copy(), d, 0)
    if len(q) < 3:
        return LayerCloud(prev.layer + 1, q, np.tile(n0, (len(q), 1)), d, int(steep.sum()))
    nrm, var = fresh_normals(q, n0, radius, variation=True)
    return LayerCloud(prev.layer + 1, q, nrm, d, int(steep.sum()), var)


def layer_clouds(points: np.ndarray, wound, config, support: np.ndarray | None = None,
                 max_layers: int = 200, normals: np.ndarray | None = None) -> list[LayerCloud]:
    """Every layer surface of ``wound`` (a :class:`~jaxplan.layers.depth.VolumeWound` of the scan ``points``).

    ``support``: scan points around the wound, used only to estimate layer 1's normals without the
    boundary bias of a patch's edge. (``normals``, the scan's, are not used: every layer's normals are
    estimated afresh and oriented away from the tissue, along the skin's normal.)
    """
    h = float(config.layer_height)
    skin = wound.skin
    P = points[wound.idx]
    pitch = 1.0 / math.sqrt(surface_density(P, k=min(16, len(P))))
    radius = config.normal_radius_pitches * pitch
    base = P if support is None else np.r_[P, support]
    nrm, var = fresh_normals(base, skin.n0, radius, variation=True)
    nrm, var = nrm[: len(P)], var[: len(P)]
    d = skin.depth(P)
    if not (d >= 0.5 * h - 1e-9).any():
        return []  # shallower than h/2 everywhere: nothing to fill
    # layer 1 reaches out to where the bed lies min_bead * h below the skin: its outer ring's beads are thinner
    # than h (bead_heights), so the wall's shallow ring is filled too
    keep = d >= min(float(config.min_bead), 0.5) * h - 1e-9
    layers = [LayerCloud(1, P[keep], nrm[keep], d[keep], 0, var[keep])]
    while len(layers) < max_layers:
        nxt = offset_layer(layers[-1], skin, h, config, radius)
        if len(nxt.points) < 3:
            break
        layers.append(nxt)
    return layers


def print_surface(lc: LayerCloud, skin, tan_max: float = 4.0, noise: float = 0.0, crease_tol: float | None = None,
                  crease_variation: float = 0.03, wall_deg: float | None = None) -> np.ndarray:
    """Indices of the points of ``lc`` a bead can be laid on: all but those standing above a lower point
    close by in the skin frame (steeper than ``tan_max``, 76 degrees: a vertical wall or an overhang over
    the bed), and, with ``crease_tol`` (mm), the points of a crease (surface variation above
    ``crease_variation``) standing more than ``crease_tol`` above a neighbour within a pitch, and with
    ``wall_deg`` the points whose normal is farther than that from the skin's (a wall). The fill's height
    map is single-valued over the frame; a wall's points would lift the passes along it."""
    from scipy.spatial import cKDTree

    if len(lc.points) < 3:
        return np.arange(len(lc.points))
    f = skin.to_frame(lc.points)
    pitch = 1.0 / math.sqrt(surface_density(lc.points, k=min(16, len(lc.points))))
    pairs = cKDTree(f[:, :2]).query_pairs(pitch, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(len(lc.points))
    a, b = pairs[:, 0], pairs[:, 1]
    dist = np.linalg.norm(f[a, :2] - f[b, :2], axis=1)
    dh = f[a, 2] - f[b, 2]
    lim = tan_max * dist + 3.0 * noise + 1e-6
    if lc.variation is not None and crease_tol is not None:
        # on a crease (a wall meeting the bed: surface variation above crease_variation) a point standing more
        # than crease_tol above a neighbour within a pitch is the wall's foot, not the bed: the passes would
        # ride up the crease on it (cylindrical hole: waypoints up to 0.7 h above the bed)
        crease = lc.variation > crease_variation
        ca, cb = crease[a], crease[b]
        lim = np.where(ca & (dh > 0), np.minimum(lim, crease_tol + 3.0 * noise), lim)
        lim = np.where(cb & (dh < 0), np.minimum(lim, crease_tol + 3.0 * noise), lim)
    drop = np.zeros(len(f), bool)
    drop[a[dh > lim]] = True
    drop[b[-dh > lim]] = True
    if wall_deg is not None:  # a wall steeper than wall_deg (its normal nearly parallel to the skin) is no print surface
        drop |= np.abs(lc.normals @ skin.n0) < math.cos(math.radians(wall_deg))
    return np.flatnonzero(~drop)


def under_overhang(points: np.ndarray, skin, scan: np.ndarray, radius: float, margin: float,
                   tan_max: float = 4.0, centre: np.ndarray | None = None) -> np.ndarray:
    """Per point of ``points``: whether a scan point (``scan``, world mm) stands over it as an overhang does
    (an undercut's lip): within ``radius`` of it in the skin frame, higher by more than ``tan_max`` times
    their distance there (steeper than 76 degrees), and either nearer to the wound's ``centre`` (frame ``uv``;
    default the mean of ``points``) by more than ``margin`` mm or straight above it (within ``margin``: the
    skin over an undercut wall). A nozzle coming down the skin normal cannot reach such a point
    (its lift would meet the lip); a vertical or outward-sloping wall stands *outside* its foot and shadows
    nothing."""
    from scipy.spatial import cKDTree

    out = np.zeros(len(points), bool)
    if len(points) == 0 or len(scan) == 0:
        return out
    f, g = skin.to_frame(points), skin.to_frame(scan)
    c = f[:, :2].mean(axis=0) if centre is None else np.asarray(centre, float)
    rp, rg = np.linalg.norm(f[:, :2] - c, axis=1), np.linalg.norm(g[:, :2] - c, axis=1)
    tree = cKDTree(g[:, :2])
    for i, js in enumerate(tree.query_ball_point(f[:, :2], r=radius)):
        if js:
            js = np.asarray(js)
            d = np.linalg.norm(g[js, :2] - f[i, :2], axis=1)
            over = (rg[js] < rp[i] - margin) | (d < margin)  # nearer the centre, or straight above
            out[i] = bool(np.any((g[js, 2] - f[i, 2] > tan_max * d + 1e-9) & over))
    return out


def surface_area(points: np.ndarray, skin, max_edge: float | None = None) -> float:
    """Surface area (mm²) of a layer cloud: its Delaunay triangulation over the skin frame, triangles with an
    edge longer than ``max_edge`` mm (default 3 sampling pitches: across the outline) left out, 3-D triangle
    areas summed, plus a band of half a pitch along the triangulation's outline (the points stop half a
    pitch short of the surface's edge, as a scan's do; cf. :class:`jaxplan.fill.region.WoundRegion`)."""
    from scipy.spatial import Delaunay

    if len(points) < 3:
        return 0.0
    pitch = 1.0 / math.sqrt(surface_density(points, k=min(16, len(points))))
    if max_edge is None:
        max_edge = 3.0 * pitch
    uv = skin.to_frame(points)[:, :2]
    tri = Delaunay(uv).simplices
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    e = np.maximum.reduce([np.linalg.norm(uv[tri[:, 0]] - uv[tri[:, 1]], axis=1),
                           np.linalg.norm(uv[tri[:, 1]] - uv[tri[:, 2]], axis=1),
                           np.linalg.norm(uv[tri[:, 2]] - uv[tri[:, 0]], axis=1)])
    ok = e <= max_edge
    area = float(0.5 * np.linalg.norm(np.cross(b[ok] - a[ok], c[ok] - a[ok]), axis=1).sum())
    t = np.sort(tri[ok], axis=1)
    edges = np.r_[t[:, [0, 1]], t[:, [1, 2]], t[:, [0, 2]]]
    uniq, cnt = np.unique(edges, axis=0, return_counts=True)
    border = uniq[cnt == 1]
    length = float(np.linalg.norm(points[border[:, 0]] - points[border[:, 1]], axis=1).sum())
    return area + 0.5 * pitch * length


def raster_direction(e1: np.ndarray, n0: np.ndarray, layer: int, alternate: bool) -> np.ndarray:
    """Layer ``layer``'s pass direction: ``e1``, turned 90 degrees about ``n0`` on even layers if ``alternate``."""
    if alternate and layer % 2 == 0:
        return np.cross(n0, e1)
    return e1


def _reverse(plan_arrays):
    P, N, pas, st = plan_arrays
    return P[::-1], N[::-1], pas[::-1], st[::-1]


def join_layers(parts_by_layer: list[list[tuple]], materials: list[int] | None = None, meta: dict | None = None):
    """One :class:`ToolPath` from each layer's parts ``(points, normals, pass, stroke)`` (in print order).

    Layers are printed in order; each layer's parts one after the other, each part printed forwards or
    backwards, whichever starts nearer to where the nozzle is (the end of the previous part: the end of
    layer k goes to the nearest start of layer k+1). Strokes are renumbered 0.. along the whole path (a
    new layer or part always starts a new stroke, i.e. a travel move); passes are numbered per layer
    (-1 stays the perimeter).
    """
    from ..toolpath import make_toolpath

    Ps, Ns, Ls, As, Ss, Ms = [], [], [], [], [], []
    here = None
    stroke0 = 0
    for k, parts in enumerate(parts_by_layer):
        todo = list(range(len(parts)))
        pass0 = 0
        while todo:
            best = None
            for i in todo:
                P = parts[i][0]
                for rev in (False, True):
                    start = P[-1] if rev else P[0]
                    dist = 0.0 if here is None else float(np.linalg.norm(start - here))
                    if best is None or dist < best[0] - 1e-12:
                        best = (dist, i, rev)
            _, i, rev = best
            todo.remove(i)
            P, N, pas, st = _reverse(parts[i]) if rev else parts[i]
            # strokes renumbered in order of appearance
            change = np.r_[True, st[1:] != st[:-1]]
            sid = np.cumsum(change) - 1 + stroke0
            stroke0 = int(sid[-1]) + 1
            pmax = int(pas.max()) + 1 if (pas >= 0).any() else 0
            Ps.append(P), Ns.append(N), Ls.append(np.full(len(P), k + 1)), Ss.append(sid)
            As.append(np.where(pas >= 0, pas + pass0, -1))
            pass0 += pmax
            Ms.append(np.full(len(P), materials[k] if materials else 0))
            here = P[-1]
    if not Ps:
        raise JaxplanError("no layer has a path")
    tp = make_toolpath(np.concatenate(Ps), np.concatenate(Ns), np.concatenate(As), np.concatenate(Ss),
                       np.concatenate(Ls), meta=meta, material=np.concatenate(Ms) if materials else None)
    return tp
