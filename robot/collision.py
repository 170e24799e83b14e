"""Clearance of the tool (needle, syringe, holder) from the scan: KD-tree distance queries.

The tool is a stack of cones / cylinders on the nozzle axis (TCP z, pointing out of the needle into the
tissue), each ``(name, from_mm, to_mm, r_from_mm, r_to_mm)``: it spans ``from..to`` mm behind the tip
(along -z) with its radius going linearly from ``r_from`` to ``r_to``. The default
(:data:`DEFAULT_TOOL`): a 22G needle (outer diameter 0.72 mm, 12.7 mm long), its Luer hub (a cone to
8 mm diameter), a 10 mL syringe barrel (16 mm diameter, 60 mm) and a holder (40 mm diameter up to the
flange, 120 mm behind the tip). A tool file is JSON ``{"parts": [[name, from, to, r_from, r_to], ...]}``.

Clearance of a part at a pose: the signed distance to the part's solid frustum (flat ends, the radial
depth inside) of the obstacle points nearest to points sampled on its axis (at most 1 mm apart, and a
quarter of its smallest radius; ``scipy.spatial.cKDTree``, 16 candidates per sample; a sphere of the
part's radius at each sample would round the barrel's end 8 mm down over the hub). Scan points within
``tip_exclude_mm`` of the needle tip are the bead's own surface and ignored. Negative clearance is a
collision. Millimetres.

:func:`jaxplan.robot.tilt.clearing_tilt` tilts the planned nozzle directions inside the cone where they would collide
(candidate tilts scored by these queries, chosen along each stroke by dynamic programming), before the IK.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError

#: name, from (mm behind the tip), to, radius at from, radius at to (mm).
DEFAULT_TOOL = (("needle", 0.0, 12.7, 0.36, 0.36), ("hub", 12.7, 20.0, 2.0, 4.0),
                ("barrel", 20.0, 80.0, 8.0, 8.0), ("holder", 80.0, 120.0, 20.0, 20.0))
#: Scan points this close to the tip (mm) are the bead's own.
TIP_EXCLUDE_MM = 1.0


def load_tool(path) -> tuple:
    """The tool parts of a tool file (module doc); one-line :class:`JaxplanError` when malformed."""
    p = Path(path)
    try:
        parts = json.loads(p.read_text())["parts"]
        out = tuple((str(n), float(a), float(b), float(ra), float(rb)) for n, a, b, ra, rb in parts)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise JaxplanError(f"tool file {p}: expected JSON {{\"parts\": [[name, from_mm, to_mm, r_from_mm, "
                           f"r_to_mm], ...]}} ({exc.__class__.__name__})") from None
    if not out or any(not (0 <= a < b) or ra < 0 or rb < 0 for _, a, b, ra, rb in out):
        raise JaxplanError(f"tool file {p}: every part needs 0 <= from < to and radii >= 0 (mm)")
    return out


def _samples(tool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis samples: distance behind the tip (mm), radius there (mm), part index."""
    zs, rs, ks = [], [], []
    for k, (_, a, b, ra, rb) in enumerate(tool):
        step = min(1.0, max(min(ra, rb), 0.05) / 4 if min(ra, rb) < 4 else 1.0)
        n = max(2, int(np.ceil((b - a) / step)) + 1)
        z = np.linspace(a, b, n)
        zs.append(z)
        rs.append(ra + (rb - ra) * (z - a) / (b - a))
        ks.append(np.full(n, k))
    return np.concatenate(zs), np.concatenate(rs), np.concatenate(ks)


@dataclass(frozen=True)
class Clearance:
    """Per pose: ``clearance_mm`` (smallest over the parts; +inf where no obstacle is near),
    ``part`` (index of the closest part), ``per_part`` ``(M, parts)`` mm, ``obstacle`` (``scan`` /
    ``bead``: what the closest part comes closest to)."""

    clearance_mm: np.ndarray
    part: np.ndarray
    per_part: np.ndarray
    names: tuple
    obstacle: np.ndarray | None = None

    def collisions(self, indices=None) -> list:
        """``[{index, link, clearance_mm, obstacle}]`` of the poses with negative clearance (``obstacle``:
        ``scan`` or ``bead``, what the part comes closest to)."""
        idx = np.flatnonzero(self.clearance_mm < 0)
        lab = np.arange(len(self.clearance_mm)) if indices is None else np.asarray(indices)
        ob = self.obstacle if self.obstacle is not None else np.full(len(self.clearance_mm), "scan")
        return [{"index": int(lab[i]), "link": self.names[int(self.part[i])],
                 "clearance_mm": round(float(self.clearance_mm[i]), 3), "obstacle": str(ob[i])} for i in idx]


def _nearest(tree, pts: np.ndarray, Q: np.ndarray, tips=None, tip_exclude_mm: float = 0.0, limit=None,
             offset: int = 0, bound: float = np.inf, k0: int = 16, metric=None) -> np.ndarray:
    """Distance (mm) from each row of ``Q`` to the nearest point of ``tree`` (over ``pts``) that counts:
    not within ``tip_exclude_mm`` of that row's ``tips`` (when given) and, with ``limit``, of index
    ``offset + j < limit`` of that row; ``inf`` where none lies within ``bound``. More neighbours are asked
    for where all of those returned are left out. With ``metric(rows, X)`` (rows of ``Q``, their candidate
    points ``X`` (R, k, 3)) the result is the least ``metric`` over the candidates instead of the distance."""
    best = np.full(len(Q), np.inf)
    if not len(Q) or not len(pts):
        return best
    todo = np.arange(len(Q))
    kq = k0
    while len(todo):
        k_eff = min(kq, len(pts))
        d, j = tree.query(Q[todo], k=k_eff, distance_upper_bound=bound)
        d, j = d.reshape(len(todo), k_eff), j.reshape(len(todo), k_eff)
        valid = j < len(pts)
        ok = valid.copy()
        jj = np.where(valid, j, 0)
        if tips is not None and tip_exclude_mm > 0:
            ok &= np.linalg.norm(pts[jj] - tips[todo][:, None, :], axis=2) >= tip_exclude_mm
        if limit is not None:
            ok &= (offset + jj) < limit[todo][:, None]
        if metric is not None:
            d = np.where(valid, metric(todo, pts[jj]), np.inf)
        best[todo] = np.where(ok, d, np.inf).min(axis=1)
        again = ~np.isfinite(best[todo]) & valid.all(axis=1) & (k_eff < len(pts))
        todo = todo[again]
        kq *= 4
    return best


#: Scan and bead points farther than these beyond a part's radius are not looked for (the clearance
#: counts as ``inf`` there: clear), mm.
SCAN_CAP_MM = 25.0
BEAD_CAP_MM = 2.0
#: Gap (mm) the deposit coordinate jumps by at a stroke change (a stroke's beads are all behind the next's).
_STROKE_GAP_MM = 1e4


#: The bead models of ``jaxplan fill`` (``--bead``, :mod:`jaxplan.layers.config`): its default first.
BEAD_MODELS = ("levelled", "parabolic", "rigid")


def bead_model(path) -> str:
    """The bead model the path was planned for: its sidecar JSON's ``deposition.bead_model`` (``jaxplan fill``
    writes the ink's model there; also read at the meta's top level or under ``metrics``), else the fill's
    default, ``levelled``."""
    meta = path.meta or {}
    for m in (meta, meta.get("metrics") or {}):
        v = (m.get("deposition") or {}).get("bead_model") if isinstance(m.get("deposition"), dict) else None
        v = v or m.get("bead_model")
        if v in BEAD_MODELS:
            return str(v)
    return BEAD_MODELS[0]


def bead_section(width_mm: float, height_mm: float, spacing_mm: float, model: str = "parabolic") -> np.ndarray:
    """``(K, 2)`` points ``(lateral x, height y)`` (mm) on a bead's cross-section (its area ``W h``), at most
    ``spacing_mm`` apart along its outline, its ends on the surface (``y = 0``).

    ``parabolic``: the parabola ``y = 1.5 h (1 - 4 x^2 / W^2)`` for ``|x| <= W/2`` (the sides are steep:
    ``|dy/dx| = 6 h / W`` at the edges); ``levelled`` (settled level under the nozzle) and ``rigid`` (constant
    thickness): the rectangle ``|x| <= W/2``, ``0 <= y <= h``, its top and its two sides."""
    W, h = float(width_mm), float(height_mm)
    if model != "parabolic":
        x = np.array([-W / 2, -W / 2, W / 2, W / 2])
        y = np.array([0.0, h, h, 0.0])
    else:
        x = np.linspace(-W / 2, W / 2, 257)
        y = 1.5 * h * (1.0 - 4.0 * x * x / (W * W))
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(x), np.diff(y)))]
    a = np.linspace(0.0, arc[-1], int(np.ceil(arc[-1] / spacing_mm)) + 1)
    xs = np.interp(a, arc, x)
    if model != "parabolic":
        return np.c_[xs, np.interp(a, arc, y)]
    return np.c_[xs, 1.5 * h * np.clip(1.0 - 4.0 * xs * xs / (W * W), 0.0, None)]


class Beads:
    """The beads a multi-layer path deposits, as obstacles: points on their outer surface, mm, one frame
    with the path, in deposit order.

    ``path`` is the *print surface* (layer k+1's points are layer k's offset by h; the nozzle tip rides
    above it at the export's stand-off, :func:`standoff_mm`). Each printed segment ``i - 1 -> i`` with
    ``bead_height[i] = b > 0`` lays a bead of width ``W`` and mean thickness ``b`` on the surface under it,
    with the cross-section of the bead model the path was planned for (``model``, :func:`bead_model`; the
    fill's deposition models, :mod:`jaxplan.layers.deposit`): the parabola ``1.5 b (1 - 4 x^2 / W^2)`` over
    ``|x| <= W/2`` (``parabolic``), or the rectangle ``W x b`` (``levelled``, ``rigid``); area ``W b``, the
    material the G-code extrudes; its points at most :data:`SPACING_MM` apart along the outline and along
    the segment (:func:`bead_section`).
    Every point has its *deposit coordinate* ``g`` (printed arc length up to it, a stroke change adding a
    large gap); a pose at waypoint ``i`` (coordinate ``G_i``) sees the beads deposited before its own: ``g
    <= G_i - own_mm``, ``own_mm = max(W, tip exclusion)`` (the bead it is laying now, which the needle
    stands in: the needle tip may touch only its own bead).
    Queries (:meth:`nearest`): KD-trees over the aligned dyadic blocks of the deposit order, so a prefix is
    a few trees."""

    SPACING_MM = 0.25
    SUB_BLOCK = 256

    def __init__(self, path, width_mm: float, tip_exclude_mm: float = TIP_EXCLUDE_MM, sub_block: int = SUB_BLOCK,
                 model: str = "parabolic"):
        P, N = path.points, path.normals
        bead = np.zeros(len(P)) if path.bead_height is None else np.asarray(path.bead_height, np.float64)
        L = path.segment_lengths()
        printed = path.printed
        G = np.cumsum(np.where(printed, L, np.where(np.arange(len(P)) > 0, _STROKE_GAP_MM, 0.0)))
        self.width_mm = float(width_mm)
        self.model = str(model)
        self.sub_block = int(sub_block)  # the smallest block of the KD-tree decomposition, points
        self.own_mm = max(float(width_mm), float(tip_exclude_mm))
        self.G = G
        ds = self.SPACING_MM
        W = float(width_mm)
        pts, gs = [], []
        for i in np.flatnonzero(printed & (bead > 0)):
            a, b = P[i - 1], P[i]
            seg = b - a
            ln = float(np.linalg.norm(seg))
            if ln < 1e-9:
                continue
            t = seg / ln
            n = N[i - 1] + N[i]
            e = np.cross(n, t)
            if np.linalg.norm(e) < 1e-9:
                continue
            e /= np.linalg.norm(e)
            n = np.cross(t, e)
            cs = bead_section(W, float(bead[i]), ds, self.model)  # (lateral, height) of the cross-section
            u = np.arange(1, int(np.ceil(ln / ds)) + 1) / np.ceil(ln / ds)
            X = (a[None, None] + (u * ln)[:, None, None] * t + cs[None, :, 0, None] * e + cs[None, :, 1, None] * n)
            pts.append(X.reshape(-1, 3))
            gs.append(np.repeat(G[i - 1] + u * ln, len(cs)))
        self.points = np.concatenate(pts) if pts else np.zeros((0, 3))
        self.g = np.concatenate(gs) if gs else np.zeros(0)
        self._trees = {}

    def __len__(self) -> int:
        return len(self.points)

    def _tree(self, lo: int, hi: int):
        from scipy.spatial import cKDTree

        key = (lo, hi)
        if key not in self._trees:
            self._trees[key] = cKDTree(self.points[lo:hi])
        return self._trees[key]

    def top_under(self, P: np.ndarray, N: np.ndarray, deposit_mm: np.ndarray, radius_mm: float,
                  reach_mm: float = 6.0) -> np.ndarray:
        """``(M,)`` the height (mm, along the unit normals ``N``) above the surface points ``P`` of the highest
        bead point deposited before ``deposit_mm`` minus the own bead (:meth:`nearest`'s rule) within
        ``radius_mm`` of the line ``P + t N`` (``0 < t <= reach_mm``): what already lies under a needle of that
        radius standing on ``P``; ``-inf`` where nothing does."""
        out = np.full(len(P), -np.inf)
        if not len(self) or not len(P):
            return out
        tree = self._tree(0, len(self))
        C = P + 0.5 * reach_mm * N
        lists = tree.query_ball_point(C, math.hypot(radius_mm, 0.5 * reach_mm))
        cnt = np.fromiter((len(v) for v in lists), np.int64, len(lists))
        if not cnt.sum():
            return out
        row = np.repeat(np.arange(len(P)), cnt)
        j = np.concatenate([np.asarray(v, np.int64) for v in lists if len(v)])
        d = self.points[j] - P[row]
        t = np.einsum("ij,ij->i", d, N[row])
        lat2 = np.einsum("ij,ij->i", d, d) - t * t
        ok = (lat2 <= radius_mm * radius_mm) & (t > 0) & (t <= reach_mm)
        ok &= self.g[j] <= np.asarray(deposit_mm, np.float64)[row] - self.own_mm
        np.maximum.at(out, row[ok], t[ok])
        return out

    def nearest(self, Q: np.ndarray, deposit_mm: np.ndarray, tips=None, tip_exclude_mm: float = 0.0,
                bound: float = np.inf, metric=None) -> np.ndarray:
        """Distance (mm) from each row of ``Q`` to the nearest bead deposited before ``deposit_mm`` minus
        the own bead (class doc), points within ``tip_exclude_mm`` of ``tips`` left out; ``inf`` beyond
        ``bound`` or when none. A row's deposited prefix ``[0, cut)`` of the deposit order is searched as
        its dyadic blocks (one KD-tree per aligned block of ``2^l`` points, ``l >= log2 sub_block``, built
        when first needed: at most ``log2(n / sub_block) + 1`` queries per row) and the last partial block
        with the points from ``cut`` on left out. ``metric``: as :func:`_nearest`'s (rows of ``Q``)."""
        out = np.full(len(Q), np.inf)
        n = len(self)
        if not n or not len(Q):
            return out
        cut = np.searchsorted(self.g, np.asarray(deposit_mm, np.float64) - self.own_mm, side="right").astype(np.int64)
        l0 = int(round(math.log2(self.sub_block)))
        jobs = []  # (rows, lo, hi, limited)
        for lev in range(l0, max(l0, int(n).bit_length()) + 1):
            has = np.flatnonzero((cut >> lev) & 1)
            if not len(has):
                continue
            base = (cut[has] >> (lev + 1)) << (lev + 1)
            for b in np.unique(base):
                jobs.append((has[base == b], int(b), int(b) + (1 << lev), False))
        base = (cut >> l0) << l0
        part = np.flatnonzero(cut > base)
        for b in np.unique(base[part]):
            jobs.append((part[base[part] == b], int(b), min(int(b) + (1 << l0), n), True))
        for rows, lo, hi, limited in jobs:
            tr = self._tree(lo, hi)
            d = _nearest(tr, self.points[lo:hi], Q[rows], None if tips is None else tips[rows], tip_exclude_mm,
                         limit=cut[rows] if limited else None, offset=lo, bound=bound,
                         metric=None if metric is None else (lambda r, X, rows=rows: metric(rows[r], X)))
            out[rows] = np.minimum(out[rows], d)
        return out


def _obstacle_distance(tree, pts, Q, owner, tips, tip_exclude_mm, beads, deposit_mm, radius, group, metric=None):
    """Nearest scan and bead distances of query points ``Q`` owned by poses ``owner`` (mm); the scan is
    looked for up to :data:`SCAN_CAP_MM`, the beads up to :data:`BEAD_CAP_MM` beyond the largest ``radius``
    of each ``group`` (a part; ``inf`` beyond). ``metric(rows of Q, candidate points)``: what is measured
    to the candidates instead of the distance (:func:`_frustum_metric`)."""
    ds = np.full(len(Q), np.inf)
    if tree is not None:  # bounded: a KD-tree over a surface answers far queries slowly, and far is clear
        for g in np.unique(group):
            rows = np.flatnonzero(group == g)
            ds[rows] = _nearest(tree, pts, Q[rows], None if tips is None else tips[owner[rows]], tip_exclude_mm,
                                bound=float(radius[rows].max()) + SCAN_CAP_MM, metric=_sub(metric, rows))
    db = np.full(len(Q), np.inf)
    if beads is None or not len(beads) or deposit_mm is None:
        return ds, db
    lo, hi = beads.points.min(axis=0), beads.points.max(axis=0)
    dep = np.asarray(deposit_mm)[owner]
    for g in np.unique(group):
        rows = np.flatnonzero(group == g)
        bound = float(radius[rows].max()) + BEAD_CAP_MM
        near = np.all((Q[rows] >= lo - bound) & (Q[rows] <= hi + bound), axis=1)  # only where a bead may be
        rows = rows[near]
        if len(rows):
            db[rows] = beads.nearest(Q[rows], dep[rows], None if tips is None else tips[owner[rows]],
                                     tip_exclude_mm, bound=bound, metric=_sub(metric, rows))
    return ds, db


def _sub(metric, rows):
    """``metric`` on the rows ``rows`` of its query array (None stays None)."""
    return None if metric is None else (lambda r, X: metric(rows[r], X))


def _frustum_metric(tips, axes, a, b, ra, rb):
    """The signed distance (mm) from candidate points to the solid cone frustum of each query row: the part
    spanning ``a..b`` mm behind the tip ``tips`` along ``-axes`` with radius ``ra..rb`` (flat ends); negative
    inside (the radial depth). As :func:`_nearest`'s ``metric``."""
    slope = (rb - ra) / np.maximum(b - a, 1e-12)
    cosa = 1.0 / np.sqrt(1.0 + slope * slope)

    def metric(rows, X):
        w = X - tips[rows][:, None, :]
        ax = axes[rows][:, None, :]
        t = np.einsum("rkj,rkj->rk", w, ax)
        z = -t  # behind the tip
        rho = np.linalg.norm(w - t[..., None] * ax, axis=2)
        A, B, RA, RB = (v[rows][:, None] for v in (a, b, ra, rb))
        r = RA + (RB - RA) * (np.clip(z, A, B) - A) / np.maximum(B - A, 1e-12)
        side = (rho - r) * cosa[rows][:, None]
        below, above = A - z, z - B
        end = np.where(below > 0, below, above)
        r_end = np.where(below > 0, RA, RB)
        cap = np.where(rho <= r_end, end, np.hypot(end, rho - r_end))
        return np.where((z >= A) & (z <= B), side, cap)
    return metric


def tool_clearance(cloud_points, tips: np.ndarray, axes: np.ndarray, tool=DEFAULT_TOOL,
                   tip_exclude_mm: float = TIP_EXCLUDE_MM, tree=None, beads: Beads | None = None,
                   deposit_mm=None) -> Clearance:
    """Clearance of ``tool`` from ``cloud_points`` (mm; None: no scan) and, with ``beads`` and the poses'
    ``deposit_mm`` (:class:`Beads`), from the beads deposited before each pose, at poses with needle tips
    ``tips`` (M, 3) and nozzle axes ``axes`` (M, 3, unit, pointing into the tissue), all in one frame
    (module doc). ``obstacle`` says per pose whether the scan or a bead is the closest."""
    from scipy.spatial import cKDTree

    pts = None if cloud_points is None else np.asarray(cloud_points, np.float64)
    if tree is None and pts is not None and len(pts):
        tree = cKDTree(pts)
    z, r, k = _samples(tool)
    tips = np.asarray(tips, np.float64)
    axes = np.asarray(axes, np.float64)
    S = tips[:, None, :] - z[None, :, None] * axes[:, None, :]  # (M, S, 3): behind the tip, along -axis
    Q = S.reshape(-1, 3)
    owner = np.repeat(np.arange(len(tips)), len(z))
    rr = np.tile(r, len(tips))
    kk = np.tile(k, len(tips))
    par = np.asarray([t[1:] for t in tool], np.float64)[kk]  # from, to, r_from, r_to per query row
    metric = _frustum_metric(np.repeat(tips, len(z), axis=0), np.repeat(axes, len(z), axis=0), *par.T)
    ds, db = _obstacle_distance(tree, pts, Q, owner, tips, tip_exclude_mm, beads, deposit_mm, rr, kk, metric)
    return _per_part(np.minimum(ds, db), db < ds, len(tips), len(z), k, tuple(t[0] for t in tool))


def _per_part(c, bead_closer, M, S, k, names) -> Clearance:
    c = c.reshape(M, S)
    bc = bead_closer.reshape(M, S)
    per = np.full((M, len(names)), np.inf)
    per_b = np.zeros((M, len(names)), bool)
    for p in range(len(names)):
        cp = np.flatnonzero(k == p)
        j = np.argmin(c[:, cp], axis=1)
        per[:, p] = c[np.arange(M), cp[j]]
        per_b[:, p] = bc[np.arange(M), cp[j]]
    part = np.argmin(per, axis=1) if len(names) else np.zeros(M, np.int64)
    rows = np.arange(M)
    cl = per[rows, part] if len(names) else np.full(M, np.inf)
    ob = np.where(per_b[rows, part], "bead", "scan") if len(names) else np.full(M, "scan")
    return Clearance(cl, part, per, names, ob)


def link_clearance(cloud_points, arm, q, tree=None, beads: Beads | None = None, deposit_mm=None) -> Clearance:
    """Clearance (mm) of ``arm``'s link capsules (:mod:`jaxplan.robot.links`) at joint angles ``q`` (M, dof)
    from the scan ``cloud_points`` (base frame, mm; None: none) and the beads deposited before each pose:
    per link, the smallest over its axis samples of the nearest obstacle distance minus its radius
    (:func:`~jaxplan.robot.links.capsule_samples`)."""
    from scipy.spatial import cKDTree

    from .links import capsule_samples, capsules_at, link_capsules

    caps = link_capsules(arm)
    q = np.atleast_2d(q)
    M = len(q)
    if not len(caps):
        return Clearance(np.full(M, np.inf), np.zeros(M, np.int64), np.zeros((M, 0)), (), np.full(M, "scan"))
    pts = None if cloud_points is None else np.asarray(cloud_points, np.float64)
    if tree is None and pts is not None and len(pts):
        tree = cKDTree(pts)
    a, b = capsules_at(arm, q, caps)
    f = capsule_samples(caps)  # (C, S)
    C, S = f.shape
    Q = (a[:, :, None, :] + f[None, :, :, None] * (b - a)[:, :, None, :]).reshape(-1, 3)
    owner = np.repeat(np.arange(M), C * S)
    rr = np.tile(np.repeat(caps.radius, S), M)
    k = np.repeat(np.arange(C), S)
    ds, db = _obstacle_distance(tree, pts, Q, owner, None, 0.0, beads, deposit_mm, rr, np.tile(k, M))
    names = tuple(dict.fromkeys(caps.link))  # one entry per link (a link may carry several capsules)
    cl = _per_part(np.minimum(ds, db) - rr, db < ds, M, C * S, k, tuple(f"{n}#{c}" for c, n in enumerate(caps.link)))
    if len(names) == C:
        return Clearance(cl.clearance_mm, cl.part, cl.per_part, caps.link, cl.obstacle)
    per = np.stack([cl.per_part[:, [c for c in range(C) if caps.link[c] == n]].min(axis=1) for n in names], axis=1)
    part = np.argmin(per, axis=1)
    return Clearance(per[np.arange(M), part], part, per, names, cl.obstacle)


def samples_clearances(arm, cloud_points, tree, tool, beads: Beads | None, q, tips, R, deposit_mm=None) -> np.ndarray:
    """The clearance (n,) mm of each sample: the least of the tool's (:func:`tool_clearance`, the tip's own
    :data:`TIP_EXCLUDE_MM` left out) and the arm's links' (:func:`link_clearance`), at joints ``q`` (n, dof) rad
    with TCP positions ``tips`` (n, 3) mm and orientations ``R`` (n, 3, 3); ``deposit_mm`` (n,) the beads'
    deposit height (None: no beads)."""
    tc = tool_clearance(cloud_points, tips, R[:, :, 2], tool, TIP_EXCLUDE_MM, tree, beads, deposit_mm)
    lc = link_clearance(cloud_points, arm, q, tree, beads, deposit_mm)
    return np.minimum(tc.clearance_mm, lc.clearance_mm)


def samples_clearance(arm, cloud_points, tree, tool, beads: Beads | None, q, tips, R, deposit_mm=None) -> float:
    """The least clearance (mm) over the samples (:func:`samples_clearances`)."""
    return float(samples_clearances(arm, cloud_points, tree, tool, beads, q, tips, R, deposit_mm).min(initial=np.inf))


def bead_width_mm(path, filament_diameter_mm: float) -> float:
    """The path's bead width W (mm): its meta's ``bead_width`` or metrics' ``width``, else the filament's
    diameter (as the G-code's extrusion)."""
    meta = path.meta or {}
    return float(meta.get("bead_width") or (meta.get("metrics") or {}).get("width") or filament_diameter_mm)


def tip_standoff(surface, normals, beads: Beads | None, base_mm: float, radius_mm: float) -> np.ndarray:
    """``(M,)`` the nozzle tip's stand-off (mm along ``normals``) above each waypoint of the print ``surface``:
    ``base_mm`` (:func:`standoff_mm`), or where an earlier bead already lies under the needle (radius
    ``radius_mm``; a closed ring's end over its start, a pass laid over the ring) higher than that, the top of
    the bead laid there on top of it (:meth:`Beads.top_under` plus the waypoint's own bead thickness): the
    tip rides at the top of the bead it lays."""
    s = np.full(len(surface), float(base_mm))
    if beads is None or not len(beads):
        return s
    top = beads.top_under(surface.points, normals, beads.G, radius_mm)
    b = np.asarray(surface.bead_height, np.float64)
    own = np.where(surface.printed, b, np.r_[b[1:], 0.0])  # a stroke's first waypoint: the bead it starts
    return np.maximum(s, np.where(np.isfinite(top), top + own, -np.inf))


def standoff_mm(path, given_mm: float | None = None) -> float:
    """The nozzle tip's stand-off above the print surface (mm, along the normal): ``given_mm`` when given;
    else, for a multi-layer path (a ``bead_height`` column), the tip rides at the top of the bead it lays:
    the path's layer height (its meta's or metrics' ``layer_height``, the JSON sidecar of ``jaxplan fill``),
    else the median of its positive bead heights; 0 for a path without beads (the tip on the surface)."""
    if given_mm is not None:
        return float(given_mm)
    if path.bead_height is None:
        return 0.0
    meta = path.meta or {}
    h = meta.get("layer_height") or (meta.get("metrics") or {}).get("layer_height")
    if h:
        return float(h)
    b = np.asarray(path.bead_height, np.float64)
    return float(np.median(b[b > 0])) if (b > 0).any() else 0.0


def waypoint_clearance(arm, path, q, R, reachable, cloud_base=None, tool=DEFAULT_TOOL, beads: Beads | None = None,
                       tip_exclude_mm: float = TIP_EXCLUDE_MM) -> tuple:
    """:func:`export_clearance`'s part at the waypoints, to check several travels of one path against:
    ``(cloud, its k-d tree or None, the reachable waypoints, tool clearance, link clearance)``."""
    from scipy.spatial import cKDTree

    cloud = None if cloud_base is None else np.asarray(cloud_base, np.float64)
    tree = cKDTree(cloud) if cloud is not None and len(cloud) else None
    idx = np.flatnonzero(reachable)
    G = None if beads is None else beads.G[idx]
    tc = tool_clearance(cloud, path.points[idx], R[idx, :, 2], tool, tip_exclude_mm, tree, beads, G)
    return cloud, tree, idx, tc, link_clearance(cloud, arm, q[idx], tree, beads, G)


def export_clearance(arm, path, q, R, reachable, cloud_base=None, tool=DEFAULT_TOOL, beads: Beads | None = None,
                     travel=None, tip_exclude_mm: float = TIP_EXCLUDE_MM, waypoints: tuple | None = None) -> dict:
    """Clearance of the tool and the arm's links at every reachable waypoint of ``path`` (base frame, the
    export's; joints ``q``, TCP orientations ``R``) and at every sample of the travel moves (``travel``:
    :class:`~jaxplan.robot.travel.Travel`), from the scan ``cloud_base`` (base frame, mm; None: none) and the
    deposited ``beads``. Returns ``{min_clearance_mm, closest, collisions, clearance: {tool_mm, links_mm,
    travel_mm}, links, n_checked_poses}``; ``collisions`` lists per colliding waypoint its closest part or link
    (``lifted``: false) and per travel move and part the worst sample (``lifted``: true, ``move``). ``waypoints``:
    :func:`waypoint_clearance` of the same path, obstacles and tool, computed once (else here)."""
    from .links import link_capsules

    if waypoints is None:
        waypoints = waypoint_clearance(arm, path, q, R, reachable, cloud_base, tool, beads, tip_exclude_mm)
    cloud, tree, idx, tc, lc = waypoints
    out_cols = []
    best = np.minimum(tc.clearance_mm, lc.clearance_mm)
    for i_loc in np.flatnonzero(best < 0):  # the worst of tool and links per colliding waypoint
        c = tc if tc.clearance_mm[i_loc] <= lc.clearance_mm[i_loc] else lc
        out_cols.append({"index": int(idx[i_loc]), "link": c.names[int(c.part[i_loc])],
                         "clearance_mm": round(float(c.clearance_mm[i_loc]), 3),
                         "obstacle": str(c.obstacle[i_loc]), "lifted": False})
    tr_min = np.inf
    closest = None
    if len(idx):
        j = int(np.argmin(best))
        c = tc if tc.clearance_mm[j] <= lc.clearance_mm[j] else lc
        if np.isfinite(best[j]):
            closest = {"index": int(idx[j]), "link": c.names[int(c.part[j])], "obstacle": str(c.obstacle[j]),
                       "clearance_mm": round(float(best[j]), 3), "lifted": False}
    if travel is not None and len(travel.points):
        tt = tool_clearance(cloud, travel.points, travel.rotations[:, :, 2], tool, tip_exclude_mm, tree, beads,
                            travel.deposit_mm if beads is not None else None)
        tl = link_clearance(cloud, arm, travel.q, tree, beads, travel.deposit_mm if beads is not None else None)
        tb = np.minimum(tt.clearance_mm, tl.clearance_mm)
        if np.isfinite(tb).any():
            tr_min = float(tb.min())
        for m in np.unique(travel.move[tb < 0]):
            rows = np.flatnonzero((travel.move == m) & (tb < 0))
            k = rows[np.argmin(tb[rows])]
            c = tt if tt.clearance_mm[k] <= tl.clearance_mm[k] else tl
            mo = travel.moves[int(m)]
            out_cols.append({"index": int(mo["from"] if mo["from"] is not None else mo["to"]),
                             "link": c.names[int(c.part[k])], "clearance_mm": round(float(tb[k]), 3),
                             "obstacle": str(c.obstacle[k]), "lifted": True, "move": f"{mo['kind']} {int(m)}",
                             "n_samples": int(len(rows))})
        if np.isfinite(tb).any() and (closest is None or tb.min() < closest["clearance_mm"]):
            k = int(np.argmin(tb))
            c = tt if tt.clearance_mm[k] <= tl.clearance_mm[k] else tl
            mo = travel.moves[int(travel.move[k])]
            closest = {"index": int(mo["from"] if mo["from"] is not None else mo["to"]),
                       "link": c.names[int(c.part[k])], "obstacle": str(c.obstacle[k]),
                       "clearance_mm": round(float(tb[k]), 3), "lifted": True,
                       "move": f"{mo['kind']} {int(travel.move[k])}"}

    def fmin(v):
        v = np.asarray(v)[np.isfinite(v)]
        return round(float(v.min()), 3) if len(v) else None

    caps = link_capsules(arm)
    return {"min_clearance_mm": closest["clearance_mm"] if closest else None, "closest": closest,
            "collisions": out_cols,
            "clearance": {"tool_mm": fmin(tc.clearance_mm), "links_mm": fmin(lc.clearance_mm),
                          "travel_mm": round(tr_min, 3) if np.isfinite(tr_min) else None},
            "links": [{"link": n, "radius_mm": round(float(r), 2),
                       "length_mm": round(float(np.linalg.norm(b - a)), 2)}
                      for n, a, b, r in zip(caps.link, caps.a, caps.b, caps.radius)],
            "obstacles": {"scan_points": 0 if cloud is None else int(len(cloud)),
                          "bead_points": 0 if beads is None else int(len(beads)),
                          "bead_width_mm": None if beads is None else beads.width_mm,
                          "bead_model": None if beads is None else beads.model,
                          "own_bead_mm": None if beads is None else beads.own_mm},
            "n_checked_poses": int(len(idx) + (0 if travel is None else len(travel.points)))}
