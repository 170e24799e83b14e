"""Stage 4 of the wound fill: the passes, one per seed, on the level sets of the distance field (mm).

From every seed a *pass* is walked on both sides along ``~e1`` with steps of
``point_space`` of the planner's step kernel (:func:`march`). Passes walked
straight (geodesics) converge and cross on bowl-shaped wounds, so each step's
turn steers its pass towards its own level set of the distance field
(:class:`jaxplan.fill.field.Fields`; the regular dot k takes the level
``k * line_space`` exactly, so adjacent passes are ``line_space`` apart on the
surface). All live passes of all wounds advance together, one vmapped kernel
call per column. The walk tracks its level only to a few hundredths of a mm
and its chords cut inside curved level sets, which opens slivers between
passes, so every walked waypoint, plus :attr:`FillConfig.densify` points per
chord, is then moved across the pass onto its level set (:func:`densify`).

Every pass is then carried on from both ends along its level set over the
wound's height map until it leaves the wound's extent (:func:`extend_all`:
a wound-only cloud ends at its outline, a walk dies in a hole, and a pass
must resume beyond a hole or across a notch of the outline), its hairpin folds
are dropped (:func:`drop_hairpins`), and pieces of a pass's level set inside
the wound that neither the walk nor the extension reached become pieces of
that pass (:func:`orphan_pieces`). :func:`complete` does these three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..config import FillConfig
from ..coverage import resample
from .batch import Slot, step_batch
from .field import Fields, to_level
from .geom import runs, subdivide
from .seeds import SeedSet


@dataclass(frozen=True, eq=False)
class PassSet:
    """The passes of one wound (slot coordinates, mm), in seed order across the wound.

    ``polylines[i]`` is the pass of seed i (its backward half reversed, then its
    forward half); ``levels[i]`` is its ``(field row, level)``. After
    :func:`complete`, ``orphans`` lists the extra pieces ``(pass index, points)``.
    """

    slot: Slot
    polylines: tuple
    levels: tuple
    orphans: tuple = ()


class _Rows(NamedTuple):
    """The state of all pass halves of a march (one row each)."""

    P: np.ndarray  # (R, 3) current waypoint
    N: np.ndarray  # (R, 3) its normal
    D: np.ndarray  # (R, 3) heading
    jid: np.ndarray  # (R,) field row
    lev: np.ndarray  # (R,) level of the field the row follows
    ncol: np.ndarray  # (R,) most steps
    stp: np.ndarray  # (R,) step (point_space)
    lsp: np.ndarray  # (R,) line_space


def _rows(seedsets: list[SeedSet], fields: Fields) -> tuple[_Rows, list]:
    """One row per pass half (forward, then backward, per wound), and each wound's first row."""
    P, N, Dd, jid, lev, ncol, stp, lsp, first = [], [], [], [], [], [], [], [], []
    r = 0
    for ss in seedsets:
        j, s, n = ss.slot, ss.points, len(ss.points)
        reg, p = j.wound.region, j.params
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        u_seed = j.uv(s)[:, 0]
        nf = np.ceil(4.0 * (uhi - u_seed + p.line_space) / p.point_space).astype(int) + 2
        nb = np.ceil(4.0 * (u_seed - ulo + p.line_space) / p.point_space).astype(int) + 2
        ji = fields.row_of(j)
        lv = fields(np.full(n, ji), s)
        # the dot array's regular seeds sit at arc-length multiples of line_space: their passes take the
        # exact level k * line_space of the distance field (adjacent levels exactly line_space apart);
        # the extra seed on the outline keeps its own level
        ids = np.asarray(ss.ids, dtype=np.float64)
        whole = np.abs(ids - np.round(ids)) < 1e-9
        lv = np.where(whole, ids * p.line_space, lv)
        first.append(r)
        for forward, cnt in ((True, nf), (False, nb)):
            P.append(s)
            N.append(ss.normals)
            Dd.append(ss.dirs * (1.0 if forward else -1.0))
            jid.append(np.full(n, ji))
            lev.append(lv)
            ncol.append(cnt)
            stp.append(np.full(n, p.point_space))
            lsp.append(np.full(n, p.line_space))
            r += n
    cat = np.concatenate
    return _Rows(cat(P), cat(N), cat(Dd), cat(jid), cat(lev), cat(ncol), cat(stp), cat(lsp)), first


def _turn(rows: _Rows, fields: Fields, act):
    """The planar turn (rad) that steers each active row towards its level set, and its sign."""
    p, d, n, stp = rows.P[act], rows.D[act], rows.N[act], rows.stp[act]
    e = rows.lev[act] - fields(rows.jid[act], p + stp[:, None] * d)
    left = np.cross(n, d)
    sgn = np.sign(left[:, 1])
    sgn[sgn == 0] = 1.0
    return sgn * np.arcsin(np.clip(e / stp, -0.6, 0.6)), sgn


def _step(index, rows: _Rows, fields: Fields, act, prev, has_prev, cfg: FillConfig):
    """One column of the march for the active rows: ``(x, nx, ok)``."""
    p, d, n, stp = rows.P[act], rows.D[act], rows.N[act], rows.stp[act]
    turn, sgn = _turn(rows, fields, act)
    x, nx, ok = step_batch(index, p, d, n, prev[act], has_prev[act], turn, stp, cfg)
    # Newton corrections of the turn: land on the level set
    for _ in range(cfg.level_corrections):
        e = rows.lev[act] - fields(rows.jid[act], x)
        turn = turn + sgn * np.arcsin(np.clip(e / stp, -0.5, 0.5))
        x2, nx2, ok2 = step_batch(index, p, d, n, prev[act], has_prev[act], turn, stp, cfg)
        x = np.where(ok2[:, None], x2, x)
        nx = np.where(ok2[:, None], nx2, nx)
        ok = ok | ok2
    return x, nx, ok


def _walk(index, rows: _Rows, fields: Fields, cfg: FillConfig) -> list[np.ndarray]:
    """March all rows column by column; the walked waypoints of each row."""
    P, N, Dd = rows.P.copy(), rows.N.copy(), rows.D.copy()
    rows = rows._replace(P=P, N=N, D=Dd)  # advanced in place below
    R = len(P)
    prev = P.copy()
    has_prev = np.zeros(R, bool)
    alive = np.ones(R, bool)
    out = [[P[i].copy()] for i in range(R)]
    d0 = Dd[:, :2] / np.maximum(np.linalg.norm(Dd[:, :2], axis=1, keepdims=True), 1e-12)
    for col in range(int(rows.ncol.max())):
        act_mask = alive & (col < rows.ncol)
        if not act_mask.any():
            break
        act = np.flatnonzero(act_mask)  # live rows only (padded to a few bucket sizes in step_batch)
        x, nx, ok = _step(index, rows, fields, act, prev, has_prev, cfg)
        # a pass that turns far from its start heading follows a level set bent by a defect of the scan
        # (a spike, a hole's rim) and would come back along itself: it ends there (and is extended)
        step_uv = x[:, :2] - P[act, :2]
        cos_h = np.sum(step_uv * d0[act], axis=1) / np.maximum(np.linalg.norm(step_uv, axis=1), 1e-12)
        ok = ok & (cos_h >= cfg.max_turn_cos)
        good = act[ok]
        alive[act[~ok]] = False
        newd = x[ok] - P[good]
        newd -= np.sum(newd * nx[ok], axis=1, keepdims=True) * nx[ok]
        newd /= np.maximum(np.linalg.norm(newd, axis=1, keepdims=True), 1e-12)
        prev[good] = P[good]
        has_prev[good] = True
        P[good], N[good], Dd[good] = x[ok], nx[ok], newd
        for i, q in zip(good, x[ok]):
            out[i].append(q)
        # a pass well outside its wound is done (it would only wander)
        far = np.zeros(R, bool)
        far[good] = fields.sdf(rows.jid[good], x[ok]) < -(2.0 * rows.stp[good] + rows.lsp[good])
        alive &= ~far
    return [np.asarray(o) for o in out]


def march(index, seedsets: list[SeedSet], fields: Fields) -> list[PassSet]:
    """March all pass halves of all wounds column by column with the planner's step kernel.

    Each step is the planner's conformal step of length ``point_space``; its
    turn steers the pass back onto its level set of the signed geodesic
    distance field, so that adjacent passes stay ``line_space`` apart on the
    surface. All rows of all wounds advance in one vmapped kernel call per
    column; the waypoints are then put on their level sets (:func:`densify`).
    """
    cfg = seedsets[0].slot.config
    rows, first = _rows(seedsets, fields)
    walked = densify(fields, _walk(index, rows, fields, cfg), rows.jid, rows.lev, cfg.densify)
    out = []
    for ss, r in zip(seedsets, first):
        n = len(ss.points)
        polys = tuple(np.r_[walked[r + n + i][::-1], walked[r + i][1:]] for i in range(n))
        levels = tuple((int(rows.jid[r + n + i]), float(rows.lev[r + n + i])) for i in range(n))
        out.append(PassSet(ss.slot, polys, levels))
    return out


def complete(ps: PassSet, fields: Fields, clip: float, extended: list) -> PassSet:
    """The passes ``extended`` along their levels (the pass set's polylines from :func:`extend_all`, all wounds
    at once), without hairpins, and with the orphan pieces deeper than ``clip`` (mm) inside the outline."""
    j = ps.slot
    polys = [drop_hairpins(q, j.config.hairpin_deg) for q in extended]
    orphans = orphan_pieces(j, fields, polys, list(ps.levels), clip)
    return PassSet(j, tuple(polys), ps.levels, tuple(orphans))


def densify(fields, rows, jid, lev, k):
    """Put each pass half on its own level set, with ``k`` points inserted per chord (canonical, mm).

    The walk tracks its level set only to a few hundredths of a millimetre
    (one Newton correction of the turn per step), and a chord between two
    waypoints on a curved level set cuts inside it by its sag ``L^2 kappa / 8``;
    adjacent passes err at different places, so their spacing varies and
    slivers open between them. Every walked waypoint (the seed included) and
    ``k`` points per chord are therefore moved across the pass onto its level
    set (:func:`jaxplan.fill.field.to_level`), following the height map's change of height (not
    the chord's sag), so that the final snap along the normal barely moves them.
    """
    lens = np.array([len(r) for r in rows])
    if not (lens >= 2).any():
        return rows
    a = np.concatenate([r[:-1] for r in rows if len(r) >= 2])
    b = np.concatenate([r[1:] for r in rows if len(r) >= 2])
    rid = np.concatenate([np.full(n - 1, i) for i, n in enumerate(lens) if n >= 2])
    t = np.arange(0, k + 2) / (k + 1)  # both ends and k interior points of every chord
    m = (a[:, None, :] + (b - a)[:, None, :] * t[None, :, None]).reshape(-1, 3)
    jj, target = np.repeat(jid[rid], k + 2), np.repeat(lev[rid], k + 2)
    tt = np.tile(t, len(a))
    ha = fields.height(jj, np.repeat(a, k + 2, axis=0))
    hb = fields.height(jj, np.repeat(b, k + 2, axis=0))
    m2 = to_level(fields, jj, m, target)
    m2[:, 2] += fields.height(jj, m2) - (ha + (hb - ha) * tt)
    m2 = m2.reshape(-1, k + 2, 3)
    out, c = [], 0
    for r in rows:
        n = len(r)
        if n < 2:
            out.append(r)
            continue
        ins = m2[c:c + n - 1]
        c += n - 1
        q = np.empty((n + (n - 1) * k, 3))
        for i in range(k + 1):
            q[i:-1:k + 1] = ins[:, i]
        q[-1] = ins[-1, -1]
        out.append(q)
    return out


def extend_all(pass_sets, fields) -> list:
    """Carry every pass on from both ends along its level set over the height map (mm).

    A pass's walk ends at the edge of the cloud (a wound-only scan ends at its
    outline), in a hole of the scan, at a defect the quadric cannot fit, or
    where its level set bends back (:attr:`FillConfig.max_turn_deg`). From its last two
    waypoints each end goes on in steps of its wound's ``point_space`` along the pass's level set
    (Newton on the field; a step that would turn more than the same limit
    from the end's heading goes straight), lifted onto the wound's height
    map, until it leaves the wound's extent. Clipping to the indented outline
    then keeps what lies inside: the pass resumes beyond a hole, and across a
    notch of the outline in the lobe on the other side, instead of leaving
    a strip of the wound unfilled.

    The ends of the passes of every wound of a batch advance together (one array of pass ends, one lookup
    of the fields per round for all wounds), each at its wound's ``point_space`` for its wound's number of
    rounds; an end's steps depend on that end alone, so each wound's passes are the ones it gets alone, bit
    for bit.

    Args:
      pass_sets: the :class:`PassSet` of each wound (pass polylines in canonical coordinates; ``levels``:
        ``(field row, level)`` per pass, or None).
      fields: the :class:`Fields` of the march.
    Returns:
      one list of extended polylines per pass set.
    """
    items = [(ps.slot, list(ps.polylines), list(ps.levels), ps.slot.params.point_space) for ps in pass_sets]
    out = [list(polys) for _, polys, _, _ in items]
    ends = _pass_ends(items)
    if ends is None:
        return out
    who = ends.pop("who")
    took, at = _march_ends(fields, **ends)
    if not len(took):
        return out
    order = np.argsort(took, kind="stable")  # each end's steps in the order it took them
    ext = np.split(at[order], np.cumsum(np.bincount(took, minlength=len(who)))[:-1])
    by_wound = {}
    for (w, i, forward), e in zip(who, ext):
        if len(e):
            by_wound.setdefault(w, []).append((i, forward, e))
    for w, mine in by_wound.items():
        job = items[w][0]
        # lifted onto the height map in one lookup per wound (each point its own height)
        lifted = np.split(job.on_height_map(np.concatenate([e for _, _, e in mine])),
                          np.cumsum([len(e) for _, _, e in mine])[:-1])
        for (i, forward, _), e3 in zip(mine, lifted):
            out[w][i] = np.r_[out[w][i], e3] if forward else np.r_[e3[::-1], out[w][i]]
    return out


def _pass_ends(items) -> dict | None:
    """Both ends of every pass of :func:`extend_all`'s wounds as arrays (one row per end; mm, canonical): where
    it is, its heading, its level ``(field row, level)``, its wound's bounds, step, offset, turn limit and number
    of rounds, and ``who``: ``(wound, pass, forward)`` per end. None when no pass has an end to carry on."""
    U, Dv, jj, tt, who = [], [], [], [], []
    lo, hi, stps, off, cos, rounds = [], [], [], [], [], []
    for w, (job, polys, levels, stp) in enumerate(items):
        ulo, uhi, vlo, vhi = job.wound.region.uv_bounds()
        n_rounds = int(math.ceil(1.5 * ((uhi - ulo) + (vhi - vlo)) / stp)) + 2
        for i, (poly, lv) in enumerate(zip(polys, levels)):
            if len(poly) < 2 or lv is None:
                continue
            for forward in (True, False):
                end, prev = (poly[-1], poly[-2]) if forward else (poly[0], poly[1])
                d = (end - prev)[:2]
                nd = np.linalg.norm(d)
                if nd < 1e-9:
                    continue
                U.append(job.uv(end))
                Dv.append(d / nd)
                jj.append(lv[0])
                tt.append(lv[1])
                who.append((w, i, forward))
                lo.append([ulo - stp, vlo - stp])
                hi.append([uhi + stp, vhi + stp])
                stps.append(stp)
                off.append(job.offset)
                cos.append(job.config.max_turn_cos)
                rounds.append(n_rounds)
    if not U:
        return None
    return dict(U=np.asarray(U), Dv=np.asarray(Dv), jj=np.asarray(jj), tt=np.asarray(tt), lo=np.asarray(lo),
                hi=np.asarray(hi), stps=np.asarray(stps), off=np.asarray(off, dtype=np.float64),
                cos=np.asarray(cos), rounds=np.asarray(rounds), who=who)


def _march_ends(fields, U, Dv, jj, tt, lo, hi, stps, off, cos, rounds):
    """Step every pass end of :func:`_pass_ends` along its level set until it leaves its wound's bounds or its
    wound's rounds are done (mm). Returns ``(end, where)``: the end of each step taken and the (u, v) it took it
    to, round by round (empty arrays when none stepped)."""
    D0 = Dv.copy()
    alive = np.all((U >= lo) & (U <= hi), axis=1)
    took, at = [], []  # per round: the ends that stepped, and where to
    for it in range(int(rounds.max())):
        a = np.flatnonzero(alive & (it < rounds))  # (each wound's own number of rounds)
        if not len(a):
            break
        nxt = U[a] + Dv[a] * stps[a, None]
        # the slot points of the steps' (u, v) at height 0 (Slot.place_uv), moved onto their levels, back to (u, v)
        start = np.c_[nxt[..., :2] + off[a, :2], np.zeros(len(a)) + off[a, 2]]
        lvp = to_level(fields, jj[a], start, tt[a], iters=1)[..., :2] - off[a, :2]
        st = lvp - U[a]
        bent = np.sum(st * D0[a], axis=1) < cos[a] * np.linalg.norm(st, axis=1)
        nxt = np.where(bent[:, None], nxt, lvp)
        step = nxt - U[a]
        ln = np.linalg.norm(step, axis=1)
        ok = ln > 1e-9
        Dv[a[ok]] = step[ok] / ln[ok, None]
        U[a] = nxt
        took.append(a[ok])
        at.append(nxt[ok])
        alive[a] = ok & np.all((nxt >= lo[a]) & (nxt <= hi[a]), axis=1)
    if not took:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    return np.concatenate(took), np.concatenate(at)


def orphan_pieces(job, fields, polys, levels, clip):
    """Pieces of the passes' level sets inside the wound that no pass reached (canonical, mm).

    A level set of the distance field can have several pieces inside the
    wound: where a cliff or a spike bends it back, the walk ends (a turn of
    more than 75°) and so does the pass's extension, and the level goes on
    beyond as another piece of the same contour, or as another contour.
    Each level's contours (marching squares on the field raster, contourpy)
    are compared with that level's passes (``polys`` after extension): a run
    of contour points deeper than ``clip`` inside the outline and more than
    ``line_space / 2`` from every pass of the level, at least two filament
    widths long, becomes a new piece of that pass, resampled at
    ``point_space`` on the height map.

    Returns:
      list of ``(row index of the level's pass, points (K, 3))``, oriented along ``+e1``.
    """
    import contourpy

    reg, p = job.wound.region, job.params
    fi = fields.row_of(job)
    nu, nv, h = fields.nu[fi], fields.nv[fi], fields.h[fi]
    if nu < 2 or nv < 2:
        return []
    cu, cv = fields.axes(job)
    gen = contourpy.contour_generator(cu, cv, fields.atlas[fi, :nu, :nv].T, line_type="Separate")
    rows_at = {}
    for i, lv in enumerate(levels):
        if lv is not None:
            rows_at.setdefault(round(lv[1], 9), []).append(i)
    if not rows_at:
        return []
    # one lookup for all levels: points carry their level as a third coordinate, far apart per level
    sep = 1e3 / p.line_space
    pts = [(job.uv(polys[i]), t) for t, rows in rows_at.items() for i in rows if len(polys[i])]
    served = subdivide([q for q, _ in pts], [t * sep for _, t in pts], h)
    lines, owner = [], []  # marching-squares vertices are at most a raster diagonal apart
    for t, rows in rows_at.items():
        for line in gen.lines(t):
            if len(line) >= 2:
                lines.append(np.asarray(line, dtype=np.float64))
                owner.append((t, rows[0]))
    if not lines:
        return []
    uv = np.concatenate(lines)
    tt = np.concatenate([np.full(len(q), t) for q, (t, _) in zip(lines, owner)])
    orphan = reg.sdf_uv(uv) >= clip
    if len(served) and orphan.any():
        orphan[orphan] = cKDTree(served).query(np.c_[uv[orphan], tt[orphan] * sep])[0] > 0.5 * p.line_space
    out = []
    start = 0
    for q, (_t, row) in zip(lines, owner):
        m = orphan[start:start + len(q)]
        start += len(q)
        for a, b in runs(m) if m.any() else []:
            r = q[a:b]
            if len(r) < 2 or np.linalg.norm(np.diff(r, axis=0), axis=1).sum() < 2.0 * p.width:
                continue
            r = resample(np.c_[r, np.zeros(len(r))], p.point_space)[:, :2]
            if r[-1, 0] < r[0, 0]:
                r = r[::-1]
            out.append((row, job.on_height_map(r)))
    return out


def drop_hairpins(poly: np.ndarray, hairpin_deg: float = FillConfig.hairpin_deg) -> np.ndarray:
    """Drop the waypoints of a pass polyline (canonical, mm) where it doubles back on itself.

    A level set with a sharp notch (the distance field's kink behind a cliff) can leave a pass
    that runs past the notch and back (a fold, seen from above as a spike of up to 0.3 mm on the
    arm scan); a pass turns gently everywhere else (its level set is smooth on the scale of a
    step), so a turn sharper than ``hairpin_deg`` (:attr:`FillConfig.hairpin_deg`) is such a fold.
    """
    lim = math.cos(math.radians(180.0 - hairpin_deg))
    for _ in range(16):
        if len(poly) < 3:
            return poly
        d = np.diff(poly[:, :2], axis=0)
        n = np.linalg.norm(d, axis=1)
        c = np.sum(d[:-1] * d[1:], axis=1) / np.maximum(n[:-1] * n[1:], 1e-18)
        bad = c < -lim
        if not bad.any():
            return poly
        bad[1:] &= ~bad[:-1]  # of two neighbouring hairpin points, drop the first only this round
        poly = np.delete(poly, 1 + np.flatnonzero(bad), axis=0)
    return poly
