"""Stage 3 of the wound fill: the pass seeds (the initial dot array), slot coordinates in mm.

1. ``P_init`` is the middle of the widest cross-section orthogonal to ``e1``
   of the indented region (:func:`starts`);
2. the *initial dot array*: from ``P_init`` the planner's step kernel walks
   along ``+e2`` and ``-e2`` on the surface (:func:`dot_arrays`). Its steps are
   ``line_space / ceil(line_space / point_space)`` when ``line_space >=
   point_space`` (line_space reached in sub-steps, never one big step), else
   ``point_space``;
3. the dots (pass seeds) sit at arc-length multiples of ``line_space`` along
   it (interpolated and snapped), plus one where it crosses the indented
   outline when the last regular dot stops more than ``line_space / 4`` short
   of it (so the edge strip is filled). Levels of the distance field beyond
   the dot array's reach that still cross the wound elsewhere (a bulge, a
   lobe) get a seed of their own at their deepest point
   (:func:`seed_sets`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import planner
from .batch import Slot, walk_straight
from .field import Fields, to_level
from .geom import arc_points
from .region import WoundRegion


@dataclass(frozen=True, eq=False)
class Start:
    """A wound's initial point ``p_init`` (slot coordinates; ``v`` its wound-frame v, mm) and its dot
    array's step ``sub`` (mm)."""

    slot: Slot
    p_init: np.ndarray
    v: float
    sub: float


@dataclass(frozen=True, eq=False)
class DotArray:
    """The dot array of a wound: its walk from ``P_init`` along ``+e2`` and along ``-e2`` (mm)."""

    start: Start
    up: np.ndarray
    down: np.ndarray


@dataclass(frozen=True, eq=False)
class SeedSet:
    """The pass seeds of a wound (slot coordinates, mm), in order across it (along ``+e2``).

    ``ids[i]`` is seed i's level index: its pass follows the level ``ids[i] * line_space``
    of the distance field when ``ids[i]`` is whole (the outline seed keeps its own level).
    ``points, normals (n, 3)`` are on the surface; ``dirs (n, 3)`` point along ``+e1``.
    """

    slot: Slot
    ids: tuple
    points: np.ndarray
    normals: np.ndarray
    dirs: np.ndarray


def _widest(region: WoundRegion, ind: float):
    """(u, v) of the middle of the widest cross-section orthogonal to e1 of the indented region."""
    m = region.sdf >= ind
    if not m.any():
        return None
    cols = np.flatnonzero(m.any(axis=1))
    centre = np.mean(cols)
    # longest run of inside cells in each column: run length ending at each cell, then its maximum
    idx = np.arange(m.shape[1])
    last_out = np.maximum.accumulate(np.where(m, -1, idx[None, :]), axis=1)
    run = np.where(m, idx[None, :] - last_out, 0)[cols]
    longest = run.max(axis=1)
    end = np.argmax(run, axis=1)  # the first of the longest runs
    # the widest column; of equally wide ones the nearest the middle (then the first)
    k = np.lexsort((cols, np.abs(cols - centre), -longest))[0]
    i, n = cols[k], longest[k]
    jmid = end[k] - (n - 1) / 2.0
    return region.u0 + i * region.cell, region.v0 + jmid * region.cell, n * region.cell


def _outline_seed(job, poly, q, tang, ks):
    """Add a seed where the dot array crosses the indented outline, if the last
    regular seed inside stops short of it by more than a quarter line_space."""
    p = job.params
    if len(q) == 0 or len(poly) < 2:
        return q, tang, ks
    ins = job.sdf(q) >= p.indentation
    if not ins[0]:
        return q, tang, ks
    m = int(np.argmin(ins)) if not ins.all() else len(ins)
    # fine samples of the dot array beyond the last inside seed
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    s0 = ks[m - 1] * p.line_space
    s1 = min(s0 + p.line_space, s[-1])
    if s1 - s0 < 0.25 * p.line_space:
        return q, tang, ks
    ts = np.linspace(s0, s1, 33)
    j = np.clip(np.searchsorted(s, ts, side="right") - 1, 0, len(poly) - 2)
    a = (ts - s[j]) / np.maximum(seg[j], 1e-12)
    pts = poly[j] + (poly[j + 1] - poly[j]) * a[:, None]
    f = job.sdf(pts) >= p.indentation + 0.25 * p.config.inside_tol * p.width
    if f.all():
        if s1 < s[-1]:
            return q, tang, ks
        last = len(ts) - 1  # the walk ended (cloud edge) inside: seed at its end
    else:
        last = int(np.argmin(f)) - 1
    if last < 0 or ts[last] - s0 < 0.25 * p.line_space:
        return q, tang, ks
    tn = poly[j[last] + 1] - poly[j[last]]
    tn /= max(np.linalg.norm(tn), 1e-12)
    kk = ts[last] / p.line_space
    q = np.insert(q, m, pts[last], axis=0)
    tang = np.insert(tang, m, tn, axis=0)
    ks = np.insert(ks, m, kk)
    return q, tang, ks


def _level_seeds(job, fields, ids, clip):
    """Seeds for the levels of the distance field the dot array does not reach (canonical, mm).

    The dot array crosses the wound at its widest cross-section only; where
    the wound reaches farther across the passes elsewhere (a bulge, a lobe,
    an outline slanting away), the levels beyond the dot array's last dot
    still cross the wound and need passes of their own. For each such level
    ``k * line_space`` (``k`` = the outermost seed of ``ids`` plus or minus a
    whole number: adjacent passes stay ``line_space`` apart) that has raster cells
    deeper than ``clip`` inside the outline, the deepest of them, moved onto
    the level, seeds a pass.

    Returns:
      list of ``(k, point (3,), tangent (3,))`` like the dot array's seeds
      (the tangent points up the field, ``~ +e2``).
    """
    reg, p = job.wound.region, job.params
    ls = p.line_space
    fi = fields.row_of(job)
    nu, nv = fields.nu[fi], fields.nv[fi]
    D = fields.atlas[fi, :nu, :nv]
    cu, cv = fields.axes(job)
    U, V = np.meshgrid(cu, cv, indexing="ij")
    sd = reg.sdf_uv(np.c_[U.ravel(), V.ravel()]).reshape(nu, nv)
    deep = sd >= clip + 0.25 * p.config.inside_tol * p.width
    if not deep.any() or not ids:
        return []
    have = np.asarray(ids, dtype=np.float64) * ls
    # the levels go on from the outermost seeds in steps of line_space (the outermost seed may be the
    # edge dot, at a fraction of a step): adjacent passes stay line_space apart wherever the outline
    # reaches farther than at the dot array
    hi, lo = max(ids), min(ids)
    n_hi = int(math.floor(D[deep].max() / ls - hi + 1e-9))
    n_lo = int(math.floor(lo - D[deep].min() / ls + 1e-9))
    out = []
    for k in [hi + n for n in range(1, n_hi + 1)] + [lo - n for n in range(1, n_lo + 1)]:
        if np.min(np.abs(have - k * ls)) < 0.5 * ls:
            continue
        near = deep & (np.abs(D - k * ls) <= fields.h[fi])
        if not near.any():
            continue
        i, m = np.unravel_index(np.argmax(np.where(near, sd, -np.inf)), sd.shape)
        q = job.place_uv(np.array([[cu[i], cv[m]]]), np.zeros(1))
        q = to_level(fields, np.array([fi]), q, np.array([k * ls]))
        uv = job.uv(q)
        if reg.sdf_uv(uv)[0] < clip:
            continue
        h = fields.h[fi]
        g = np.array([fields(np.array([fi]), q + [[h, 0, 0]])[0] - fields(np.array([fi]), q - [[h, 0, 0]])[0],
                      fields(np.array([fi]), q + [[0, h, 0]])[0] - fields(np.array([fi]), q - [[0, h, 0]])[0], 0.0])
        if np.linalg.norm(g) < 1e-9:
            continue
        pt = np.array([q[0, 0], q[0, 1], job.height(q)[0]])
        out.append((float(k), pt, g / np.linalg.norm(g)))
    return out


def starts(slots) -> tuple[list[Start], dict]:
    """Each wound's ``P_init`` and dot-array step; ``(starts, {slot.k: reason skipped})``."""
    out, skipped = [], {}
    for j in slots:
        reg, p = j.wound.region, j.params
        wid = _widest(reg, p.indentation)
        if wid is None:
            skipped[j.k] = (f"wound {j.wound.index} is smaller than the filament: no interior farther than "
                            f"the indentation {p.indentation:g} mm from its outline")
            continue
        u, v, chord = wid
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        if p.line_space > (vhi - vlo):
            skipped[j.k] = (f"line_space {p.line_space:g} mm is larger than wound {j.wound.index} "
                            f"({vhi - vlo:.3g} mm wide across its principal direction)")
            continue
        h = reg.height_at(np.array([[u, v]]))[0]
        if p.line_space >= p.point_space:
            sub = p.line_space / math.ceil(p.line_space / p.point_space - 1e-9)
        else:
            sub = p.point_space
        out.append(Start(j, j.place(np.array([u, v, h])), v, sub))
    return out, skipped


def dot_arrays(index, starts_: list[Start]) -> tuple[list[DotArray], dict]:
    """Walk every wound's dot array, all in one batched walk; ``(dot arrays, {slot.k: reason})``."""
    if not starts_:
        return [], {}
    pts, dirs, counts, steps = [], [], [], []
    for s in starts_:
        reg, p = s.slot.wound.region, s.slot.params
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        for sgn, reach in ((1.0, vhi - s.v), (-1.0, s.v - vlo)):
            pts.append(s.p_init)
            dirs.append([0.0, sgn, 0.0])
            counts.append(int(math.ceil(1.6 * (reach + p.line_space) / s.sub)) + 2)
            steps.append(s.sub)
    sp, sn, sok = planner.snap(index, np.asarray(pts))
    cfg = starts_[0].slot.config
    rows = walk_straight(index, sp, np.asarray(dirs, dtype=np.float64), sn, np.array(counts), np.array(steps), cfg)
    out, skipped = [], {}
    for i, s in enumerate(starts_):
        if not (sok[2 * i] and sok[2 * i + 1]):
            skipped[s.slot.k] = f"wound {s.slot.wound.index}: its initial point is not on the surface"
            continue
        out.append(DotArray(s, rows[2 * i], rows[2 * i + 1]))
    return out, skipped


def _dot_seeds(dots: DotArray) -> list:
    """``(k, point, tangent)`` of the dot array's seeds (tangent along ``+e2``)."""
    j = dots.start.slot
    rows = []
    for sgn, poly in ((1.0, dots.up), (-1.0, dots.down)):
        q, tang, ks = arc_points(poly, np.ones(len(poly), bool), j.params.line_space, 0 if sgn > 0 else 1)
        q, tang, ks = _outline_seed(j, poly, q, tang, ks.astype(np.float64))
        for qq, tt, kk in zip(q, tang, ks):
            rows.append((float(sgn * kk), qq, tt * sgn))
    return rows


def seed_sets(index, dots: list[DotArray], fields: Fields) -> tuple[list[SeedSet], dict]:
    """The seeds of every wound (dot array, outline seed, level seeds), snapped in one call."""
    kept, skipped = [], {}
    for d in dots:
        j = d.start.slot
        reg, p = j.wound.region, j.params
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        rows = _dot_seeds(d)
        clip = p.indentation + (p.config.pass_inset * p.width if p.perimeter else 0.0)
        rows += _level_seeds(j, fields, [r[0] for r in rows], clip)
        rows.sort(key=lambda r: r[0])
        # keep seeds within the wound's reach across e2
        rows = [r for r in rows if vlo - p.line_space <= j.uv(r[1])[1] <= vhi + p.line_space]
        if not rows:
            skipped[j.k] = f"wound {j.wound.index}: the initial dot array could not be walked"
            continue
        kept.append((j, rows))
    if not kept:
        return [], skipped
    sp, sn, _ = planner.snap(index, np.concatenate([np.asarray([r[1] for r in rows]) for _, rows in kept]))
    tan = np.concatenate([np.asarray([r[2] for r in rows]) for _, rows in kept])
    dirs = np.cross(tan, sn)  # tangent x normal points along +e1 for a dot array along +e2
    flip = dirs[:, 0] < 0
    dirs[flip] *= -1
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    out, k0 = [], 0
    for j, rows in kept:
        n = len(rows)
        out.append(SeedSet(j, tuple(r[0] for r in rows), sp[k0:k0 + n], sn[k0:k0 + n], dirs[k0:k0 + n]))
        k0 += n
    return out, skipped
