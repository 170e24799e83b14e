"""Wounds found by their depth below the rebuilt skin, and their volume (mm, mm², mm³).

:func:`find_wounds` works on a scan without labels or colours:

1. a robust first surface: a smoothed thin-plate RBF over a coarse subsample of the whole scan
   (``grid_mm``), refitted a few times without the points lying more than ``min_depth`` below it,
   so that deep points stop pulling it down;
2. the points deeper than ``min_depth`` below it, split into connected parts (``min_points`` or
   more), are the wound cores;
3. per core: the skin rebuilt from its rim (:func:`jaxplan.layers.skin.rebuild_skin`) and the wound
   grown outward from the core over the points whose neighbours' median depth exceeds
   ``grow_sigmas`` noise levels of that median (the wall near the outline is shallower than
   ``min_depth``); twice, the rim taken outside the grown wound.

:func:`measure` gives a wound's area, volume, maximum and mean depth on a raster of the skin frame:
a cell is the wound's when its nearest scan point is; the bed there is the linear interpolation of
the scan, the skin the rebuilt one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from .._interp import linear
from ..cloud import surface_density
from ..errors import JaxplanError
from .skin import SkinPatch, estimate_noise, rebuild_skin
from .skin import plane_frame as _plane_frame


@dataclass(frozen=True, eq=False)
class VolumeWound:
    """One wound of a volumetric fill: its points, its rebuilt skin and its measures (mm, mm², mm³).

    ``index``: 1-based; ``label``: the label value it came from (None when found by depth);
    ``idx``: indices of its points in the scan; ``skin``: :class:`SkinPatch`; ``area_mm2`` (projected on
    the skin frame), ``volume_mm3``, ``depth_max_mm``, ``depth_mean_mm`` (over the area).
    """

    index: int
    label: int | None
    idx: np.ndarray
    skin: SkinPatch
    area_mm2: float
    volume_mm3: float
    depth_max_mm: float
    depth_mean_mm: float
    found_by: str

    def describe(self) -> dict:
        return dict(wound=self.index, label=self.label, found_by=self.found_by, n_points=int(len(self.idx)),
                    area_mm2=self.area_mm2, volume_mm3=self.volume_mm3, depth_max_mm=self.depth_max_mm,
                    depth_mean_mm=self.depth_mean_mm, skin_noise_mm=self.skin.noise,
                    skin_rim_rms_mm=self.skin.rim_rms, skin_rim_points=self.skin.n_rim,
                    skin_smoothing=self.skin.smoothing)


def wound_raster(points: np.ndarray, idx: np.ndarray, skin: SkinPatch, cell: float, margin: float,
                 pad: float = 0.0):
    """A raster of cell centres (mm, skin frame) over wound ``idx`` of the scan ``points``.

    The raster spans the wound's extent in the skin frame widened by ``margin`` mm; ``pad`` mm
    more is gathered around the wound. Returns ``((gu, gv) the raster axes, q (G, 2) cell centres, f (F, 3) the nearby
    scan points in the skin frame, inside (G,) True where a cell's nearest point is a wound
    point, nn (G,) that point's row of f)``.
    """
    wound = np.zeros(len(points), bool)
    wound[idx] = True
    f_w = skin.to_frame(points[idx])
    lo, hi = f_w[:, :2].min(axis=0) - margin, f_w[:, :2].max(axis=0) + margin
    box = np.ptp(points[idx], axis=0).max() + 5.0 + pad
    near = np.flatnonzero(np.all(np.abs(points - points[idx].mean(axis=0)) <= box, axis=1))
    f = skin.to_frame(points[near])
    sel = np.all((f[:, :2] >= lo - 3) & (f[:, :2] <= hi + 3), axis=1)
    f, owner = f[sel], wound[near[sel]]
    gu = np.arange(lo[0], hi[0], cell) + cell / 2
    gv = np.arange(lo[1], hi[1], cell) + cell / 2
    U, V = np.meshgrid(gu, gv, indexing="ij")
    q = np.c_[U.ravel(), V.ravel()]
    _, nn = cKDTree(f[:, :2]).query(q, k=1)
    return (gu, gv), q, f, owner[nn], nn


def measure(points: np.ndarray, idx: np.ndarray, skin: SkinPatch, cell: float) -> dict:
    """Area (mm², projected on the skin frame), volume (mm³), max and mean depth (mm) of a wound."""
    _, q, f, inside, nn = wound_raster(points, idx, skin, cell, margin=cell)
    q = q[inside]
    bed = linear(f[:, :2], f[:, 2], q, nearest=nn[inside])  # LinearNDInterpolator's, nearest outside the hull
    dep = np.clip(skin.height(q) - bed, 0.0, None)
    area = float(len(q) * cell * cell)
    return dict(area_mm2=area, volume_mm3=float(dep.sum() * cell * cell),
                depth_max_mm=float(dep.max()) if len(dep) else 0.0,
                depth_mean_mm=float(dep.mean()) if len(dep) else 0.0)


def _components(points, radius, min_points):
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    a = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(a, directed=False)
    parts = [np.flatnonzero(lab == c) for c in range(lab.max() + 1)]
    return [p for p in parts if len(p) >= min_points]


def first_surface(points: np.ndarray, config, up, iterations: int = 16):
    """``(frame, depth)``: the robust first surface's frame and every point's depth below it (mm)."""
    o, e1, e2, n0 = _plane_frame(points, points, np.asarray(up, float))
    f = np.c_[(points - o) @ e1, (points - o) @ e2, (points - o) @ n0]
    g = config.grid_mm
    key = np.floor(f[:, :2] / g).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)  # one point per grid cell (deterministic)
    sub = f[np.sort(first)]
    keep = np.ones(len(sub), bool)
    noise = config.noise if config.noise is not None else estimate_noise(f[:: max(1, len(f) // 4000)])
    # stiff to supple: each fit leaves out the points lying deeper than min_depth/2 below the previous one
    for j in range(iterations):
        stiff = 10.0 ** max(4.0 - 0.5 * j, 0.0)
        rbf = RBFInterpolator(sub[keep, :2], sub[keep, 2], kernel="thin_plate_spline",
                              smoothing=float(keep.sum()) * max(noise, 1e-3) ** 2 * stiff)
        r = sub[:, 2] - rbf(sub[:, :2])
        new = r > -0.5 * config.min_depth
        if stiff == 1.0 and np.array_equal(new, keep):
            break
        keep = new
    h = np.empty(len(f))
    for a in range(0, len(f), 20000):
        h[a:a + 20000] = rbf(f[a:a + 20000, :2])
    return (o, e1, e2, n0), h - f[:, 2], noise


def _grow(points, core, depth, healthy_ok, noise, config, pitch, k=16):
    """The wound grown from ``core`` (bool) over connected points whose neighbours' median depth is
    deeper than ``grow_sigmas`` noise levels of the median."""
    tree = cKDTree(points)
    cand = np.flatnonzero(np.isfinite(depth))
    _, nb = tree.query(points[cand], k=k)
    d_nb = np.where(np.isfinite(depth[nb]), depth[nb], 0.0)
    med = np.median(d_nb, axis=1)
    thr = config.grow_sigmas * 1.2533 * noise / math.sqrt(k)
    ok = np.zeros(len(points), bool)
    ok[cand] = med > thr
    ok &= healthy_ok
    ok |= core
    # connected to the core
    sub = np.flatnonzero(ok)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    pairs = cKDTree(points[sub]).query_pairs(2.5 * pitch, output_type="ndarray")
    a = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(sub), len(sub)))
    _, lab = connected_components(a, directed=False)
    keep_lab = np.unique(lab[core[sub]])
    out = np.zeros(len(points), bool)
    out[sub[np.isin(lab, keep_lab)]] = True
    return out


def find_wounds(points: np.ndarray, config, up=(0.0, 0.0, 1.0), min_points: int = 30,
                ignored: list | None = None) -> list[VolumeWound]:
    """The wounds of an unlabelled scan, found by their depth (see the module doc); largest first.

    A deep part whose skin cannot be rebuilt (it touches the scan's edge, its rim is too small or too
    noisy: a crease or the scan's border rather than a wound) is left out and described in ``ignored``
    (a list, appended to); an error is raised only when no wound remains."""
    points = np.asarray(points, float)
    dens = surface_density(points)
    pitch = 1.0 / math.sqrt(dens)
    _, d0, noise = first_surface(points, config, up)
    deep = np.flatnonzero(d0 > config.min_depth)
    if len(deep) == 0:
        raise JaxplanError(f"no wound found: no point lies more than --min-depth {config.min_depth:g} mm below "
                           "the scan's smooth surface")
    cores = [deep[c] for c in _components(points[deep], 2.5 * pitch, min_points)]
    if not cores:
        raise JaxplanError(f"no wound found: the points deeper than {config.min_depth:g} mm form no part of "
                           f"{min_points} points or more")
    masks = []
    any_deep = np.zeros(len(points), bool)
    any_deep[deep] = True
    for core_idx in cores:
        core = np.zeros(len(points), bool)
        core[core_idx] = True
        mask = core.copy()
        for _it in range(6):  # until the grown wound stops changing
            excl = any_deep | mask
            for m in masks:
                excl |= m
            try:
                skin = rebuild_skin(points, np.flatnonzero(mask), ~excl, config, up=up,
                                    name="a deep part of the scan", gap=2.0)
            except JaxplanError as exc:
                if ignored is not None:
                    ignored.append(dict(n_points=int(core.sum()), centroid=points[core].mean(axis=0).tolist(),
                                        reason=str(exc)))
                mask = None
                break
            local = np.zeros(len(points), bool)
            near = np.flatnonzero(np.all(np.abs(points - points[mask].mean(axis=0)) <=
                                         np.ptp(points[mask], axis=0).max() + config.rim_width, axis=1))
            local[near] = True
            depth = np.full(len(points), np.nan)
            depth[near] = skin.depth(points[near])
            other = np.zeros(len(points), bool)
            for m in masks:
                other |= m
            new = _grow(points, core & ~other, depth, local & ~other, skin.noise, config, pitch)
            if np.array_equal(new, mask):
                break
            mask = new
        if mask is not None:
            masks.append(mask)
    if not masks:
        raise JaxplanError("no wound found: " + "; ".join(sorted({d["reason"] for d in ignored or []})))
    out = []
    order = np.argsort([-m.sum() for m in masks], kind="stable")
    taken = np.zeros(len(points), bool)
    for m in masks:
        taken |= m
    for i in order:
        idx = np.flatnonzero(masks[i])
        skin = rebuild_skin(points, idx, ~taken, config, up=up, name=f"wound {len(out) + 1}")
        cell = config.cell or config.width / 4.0
        meas = measure(points, idx, skin, max(cell, pitch / 4))
        out.append(VolumeWound(len(out) + 1, None, idx, skin, found_by="depth", **meas))
    return out


def labelled_wounds(cloud, labels, config, min_points: int = 30) -> list[VolumeWound]:
    """The wounds picked by ``labels`` (as ``jaxplan wound``'s ``--labels``: a field, values, a colour rule),
    each with its skin rebuilt from the healthy points around it."""
    from ..fill.select import label_groups as _label_groups
    from ..fill.select import proximity_components as comps

    points = cloud.points
    groups, wound_only = _label_groups(cloud, labels)
    if wound_only:
        raise JaxplanError("rebuilding the skin needs healthy skin around each wound (a rim); this selection "
                           "makes every point wound (a wound-only cloud): use jaxplan wound for a single-layer "
                           "fill, or give a whole scan")
    any_wound = np.zeros(len(points), bool)
    for _, idx in groups:
        any_wound[idx] = True
    dens = surface_density(points)
    pitch = 1.0 / math.sqrt(dens)
    out = []
    for lab, idx in groups:
        comp = comps(points[idx], 2.5 * pitch)
        for c in range(comp.max() + 1):
            sel = idx[comp == c]
            if len(sel) < min_points:
                continue
            name = f"wound {len(out) + 1}" + (f" (label {lab})" if lab is not None else "")
            skin = rebuild_skin(points, sel, ~any_wound, config, up=cloud.up, name=name)
            cell = config.cell or config.width / 4.0
            meas = measure(points, sel, skin, max(cell, pitch / 4))
            out.append(VolumeWound(len(out) + 1, lab, sel, skin, found_by="labels", **meas))
    if not out:
        raise JaxplanError(f"no wound of {min_points} points or more in the selection")
    return out
