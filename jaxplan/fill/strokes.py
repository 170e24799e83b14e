"""Stage 5 of the wound fill: the passes cut to the indented outline and joined into strokes (mm).

* every pass is cut to where the signed distance to the wound outline is at
  least ``indentation`` (:func:`clip_all`); the cut points are the exact
  intersections with the indented outline (bisection on the chord, then
  snapped onto the surface);
* passes are joined end to end into a continuous zigzag (:func:`link`): the
  connector between two pass ends is the chord on the surface, pushed inside
  the indented outline where it would leave it (:func:`connector`, so it
  follows the outline). Where the outline is perpendicular to the passes the
  turns are right angles. Where no connector fits (a pass split by a
  concavity or a hole) a new *stroke* starts (travel move, nozzle lifted);
* a *perimeter* loop along the indented outline (:func:`perimeter`, waypoints
  every :attr:`FillConfig.perimeter_step` widths, simplified where the outline
  is straight) is printed first; it fills the band between the outline and the
  pass ends. With it, the passes stop :attr:`FillConfig.pass_inset` widths
  deeper (:func:`pass_level`), and a stroke that would be a single pass piece
  shorter than :attr:`FillConfig.dab_widths` filament widths (a level set
  grazing the indented outline, inside the perimeter's swath) is not printed
  (:func:`drop_dabs`).

:func:`link` is the one linking rule: the naive projection baseline
(:mod:`jaxplan.fill.projection`) joins its lines with it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import contourpy
import numpy as np

from . import geom, rasters
from .batch import Slot
from .passes import PassSet
from .region import central


@dataclass(frozen=True, eq=False)
class StrokeSet:
    """The strokes of one wound, in print order (slot coordinates, mm).

    Each stroke is a list of ``(points (K, 3), pass index, is_connector)``; the
    first ``n_perimeter`` strokes are the perimeter loops (pass index -1).
    ``walk_points`` counts the pass waypoints after clipping.
    """

    slot: Slot
    strokes: tuple
    n_perimeter: int
    walk_points: int


def pass_level(params, has_perimeter: bool) -> float:
    """How deep inside the outline the passes stop (mm): the indentation, plus ``pass_inset`` widths
    with a perimeter loop (their end caps overlap it; deeper cuts leave slivers where the outline runs
    nearly parallel to the passes)."""
    return params.indentation + (params.config.pass_inset * params.width if has_perimeter else 0.0)


def _subsample(poly, n):
    """``poly (K, 3)`` with ``n`` samples per chord (its vertices at every n-th sample)."""
    if len(poly) == 1:
        return poly
    t = np.arange(n) / n
    a, b = poly[:-1], poly[1:]
    return np.r_[(a[:, None, :] + (b - a)[:, None, :] * t[None, :, None]).reshape(-1, 3), poly[-1:]]


def _slot_sdf(jobs, stack=None):
    """``sdf(ids, p)``: the signed distance (mm) of slot points ``p (Q, >=2)`` to the outline of wound
    ``jobs[ids[q]]`` (:meth:`jaxplan.fill.batch.Slot.sdf`, all wounds in one lookup)."""
    stack = rasters.sdf_stack([j.wound.region for j in jobs]) if stack is None else stack
    offsets = np.array([j.offset[:2] for j in jobs], dtype=np.float64).reshape(-1, 2)
    return lambda ids, p: stack.at(ids, np.asarray(p)[..., :2] - offsets[ids])


def clip_all(jobs, polys_list, levels, stps, stack=None) -> list:
    """Intervals of each pass polyline (canonical coords) inside sdf >= level, for many wounds at once
    (``jobs[i]``'s polylines ``polys_list[i]``, cut at ``levels[i]`` mm, steps ``stps[i]`` mm): per wound, per
    polyline, a list of ``(points (K, 3), from_walk (K,) bool)``; the cut points are the intersections with
    the level set (still to be snapped).

    Each wound's ``config.subdiv`` samples per chord, of all wounds, in one signed-distance lookup
    (:mod:`jaxplan.fill.rasters`, each sample in its own wound's raster), then every crossing of a
    level set is found by one vectorized bisection: each wound gets what it gets alone, bit for bit.
    ``stack``: the wounds' :func:`jaxplan.fill.rasters.sdf_stack`, if already built.
    """
    sdf = _slot_sdf(jobs, stack)
    subs = [[_subsample(poly, j.config.subdiv) for poly in polys] for j, polys in zip(jobs, polys_list)]
    flat = [x for sub in subs for x in sub]
    if not flat:
        return [[] for _ in jobs]
    lens = [len(x) for x in flat]
    ids = np.repeat(np.arange(len(jobs)), [sum(len(x) for x in sub) for sub in subs])
    at = np.asarray(levels, dtype=np.float64)[ids]
    ins_all = sdf(ids, np.concatenate(flat)) >= at
    ins_flat = np.split(ins_all, np.cumsum(lens)[:-1])
    runs_flat, pa, pb, pid = _crossings(subs, ins_flat)
    cuts = (geom.bisect(lambda q: sdf(pid, q), np.asarray(pa), np.asarray(pb), np.asarray(levels, np.float64)[pid])
            if pa else np.zeros((0, 3)))
    ci, k = 0, 0
    result = []
    for j, polys, sub_w, stp in zip(jobs, polys_list, subs, stps):
        n = j.config.subdiv
        res_w = []
        for poly, sub in zip(polys, sub_w):
            runs = runs_flat[k]
            k += 1
            out = []
            if len(poly) == 1:
                if runs:
                    out.append((poly, np.ones(1, bool)))
                res_w.append(out)
                continue
            for s0, s1 in runs:
                piece, ci = _run_piece(poly, len(sub), s0, s1, n, stp, cuts, ci)
                out.append(piece)
            res_w.append(out)
        result.append(res_w)
    return result


def _crossings(subs, ins_flat):
    """The inside runs of every subsampled polyline of :func:`clip_all` (``subs[w]``: wound w's, ``ins_flat``:
    inside or not per sample, all wounds in order) and every crossing of a level set: ``(runs per polyline,
    inside samples, outside samples, the crossing's wound)``."""
    runs_flat, pa, pb, pid = [], [], [], []
    k = 0
    for w, sub_w in enumerate(subs):
        for sub in sub_w:
            ins = ins_flat[k]
            k += 1
            runs = geom.runs(ins) if len(sub) > 1 else ([(0, 1)] if ins[0] else [])
            runs_flat.append(runs)
            if len(sub) == 1:
                continue
            for s0, s1 in runs:
                if s0 > 0:
                    pa.append(sub[s0])
                    pb.append(sub[s0 - 1])
                    pid.append(w)
                if s1 < len(sub):
                    pa.append(sub[s1 - 1])
                    pb.append(sub[s1])
                    pid.append(w)
    return runs_flat, pa, pb, np.asarray(pid, dtype=np.int64)


def _run_piece(poly, n_sub: int, s0: int, s1: int, n: int, stp: float, cuts, ci: int):
    """One inside run ``[s0, s1)`` of a polyline's ``n_sub`` samples (``n`` per chord) as ``((points, from_walk),
    next cut)``: its cut points (``cuts[ci]``, ...) at the ends it crosses the level set, the walked vertices
    between them, less a walked vertex closer than ``stp / 4`` (mm) to a cut point beside it."""
    pts, walk_flags = [], []
    if s0 > 0:
        pts.append(cuts[ci])
        walk_flags.append(False)
        ci += 1
    # walked vertices inside the run (sub index multiple of n)
    for v in range(int(math.ceil(s0 / n)), (s1 - 1) // n + 1):
        pts.append(poly[v])
        walk_flags.append(True)
    if s1 < n_sub:
        pts.append(cuts[ci])
        walk_flags.append(False)
        ci += 1
    pts = np.asarray(pts)
    flags = np.asarray(walk_flags)
    # drop walked vertices that crowd a cut point
    keep = np.ones(len(pts), bool)
    if len(pts) >= 3:
        if not flags[0] and np.linalg.norm(pts[1] - pts[0]) < 0.25 * stp and flags[1]:
            keep[1] = False
        if not flags[-1] and np.linalg.norm(pts[-2] - pts[-1]) < 0.25 * stp and flags[-2]:
            keep[-2] = False
    return (pts[keep], flags[keep]), ci


def connector(job, a, b, level, step, follow=False):
    """Interior points of a connector from a to b (canonical), pushed inside the level set (None: it
    does not fit).

    With ``follow`` the points are also pulled *out* onto the level set, so the
    connector runs along the outline (abutting the perimeter) instead of
    cutting across as a chord and leaving a sliver between them. (:func:`connectors`, for one pair.)
    """
    return connectors(job, [(a, b)], level, step, follow)[0]


def connectors(job, pairs, level, step, follow=False) -> list:
    """:func:`connector` for every ``(a, b)`` of ``pairs`` (canonical) at once: one list of results
    (:func:`connectors_all` of one wound)."""
    return connectors_all([job], [pairs], [level], [step], [follow])[0]


def connectors_all(jobs, pairs_list, levels, steps, follows, stack=None) -> list:
    """:func:`connector` for every ``(a, b)`` of ``pairs_list[i]`` of every wound ``jobs[i]`` (its own
    ``levels[i]``, ``steps[i]`` and ``follows[i]``) at once: one list of results per wound.

    The chords' interior points, of all wounds, are pushed (or, ``follow``, pulled) onto their level
    sets together: each point moves along the signed distance's gradient, up to 12 times, until it
    lies in the band; one lookup of the signed distance (and one of its gradient) per round for all
    of them (:mod:`jaxplan.fill.rasters`, each point in its own wound's raster), not per connector or
    wound. A point's moves depend on that point alone, so every connector is the one it is alone.
    ``stack``: the wounds' :func:`jaxplan.fill.rasters.sdf_stack`, if already built.
    """
    regs = [j.wound.region for j in jobs]
    stack = rasters.sdf_stack(regs) if stack is None else stack
    chords, owner = [], []
    for w, (job, pairs, step) in enumerate(zip(jobs, pairs_list, steps)):
        cw = []
        for a, b in pairs:
            dist = np.linalg.norm(b - a)
            n = max(int(math.ceil(dist / step)), 1)
            if n <= 1:
                cw.append(None)
                continue
            t = (np.arange(1, n) / n)[:, None]
            cw.append(job.uv(a[:2] + (b[:2] - a[:2]) * t))
            owner.append(np.full(n - 1, w))
        chords.append(cw)
    if not owner:
        return [[np.zeros((0, 3)) for _ in pairs] for pairs in pairs_list]
    uv = np.concatenate([c for cw in chords for c in cw if c is not None])
    ids = np.concatenate(owner)
    width = np.array([j.params.width for j in jobs], np.float64)[ids]
    tol = np.array([j.config.inside_tol for j in jobs], np.float64)[ids]
    target = (np.asarray(levels, np.float64)[ids] + 0.25 * tol * width)
    follow = np.asarray(follows, bool)[ids]
    cell, h = stack.cell[ids], 0.5 * stack.cell[ids]
    for _ in range(12):
        f = stack.at(ids, uv)
        bad = (f < target) | (follow & (f > target + 0.05 * width))
        if not bad.any():
            break
        ib = ids[bad]
        # the signed distance's gradient (Region.sdf_grad_uv: central differences over half a cell)
        g = np.column_stack(central(lambda q: stack.at(np.tile(ib, 4), q), uv[bad], h[bad]))  # noqa: B023 (called here)
        gn = np.maximum(np.sum(g * g, axis=1, keepdims=True), 1e-6)
        uv[bad] = uv[bad] + 0.8 * (target[bad] - f[bad])[:, None] * g / gn + 0.02 * cell[bad][:, None] * g / np.sqrt(gn)
    short = stack.at(ids, uv) < np.asarray(levels, np.float64)[ids] - tol * width
    h = rasters.height_stack(regs).at(ids, uv)  # every point's height (Region.height_at), in one lookup
    out, k = [], 0
    for job, reg, cw in zip(jobs, regs, chords):
        res = []
        for c in cw:
            if c is None:
                res.append(np.zeros((0, 3)))
                continue
            m = len(c)
            if short[k:k + m].any():
                res.append(None)
            else:
                u = uv[k:k + m]
                # projected one connector at a time, as alone (a matrix product rounds by its row count)
                q = np.empty((m, 3))
                q[:, :2] = u
                q[:, 2] = (reg.lift_at(u, h[k:k + m]) - reg.origin) @ reg.n0
                res.append(job.place(q))
            k += m
        out.append(res)
    return out


def _by_pass(segments) -> dict:
    """``{pass index: [segment indices]}`` of :func:`link`'s segments."""
    by_pass = {}
    for k, (pi, _, _) in enumerate(segments):
        by_pass.setdefault(pi, []).append(k)
    return by_pass


def _next_ends(segments, by_pass, k, forward: bool, max_link: float):
    """The joins :func:`link` may make from segment ``k`` traversed ``forward`` (or back): ``(distance, c, end,
    start)`` for each segment ``c`` of the next pass whose matching end (it is traversed the other way) lies
    within ``max_link`` mm of ``k``'s end."""
    pi, pts, _ = segments[k]
    end = pts[-1] if forward else pts[0]
    for c in by_pass.get(pi + 1, []):
        cp = segments[c][1]
        start = cp[-1] if forward else cp[0]
        d = np.linalg.norm(start - end)
        if d <= max_link:
            yield d, c, end, start


def link_pairs(segments, max_link: float) -> list:
    """Every ``(end, start)`` that :func:`link` may ask its ``connect`` for (:func:`_next_ends` of every
    segment, both ways)."""
    by_pass = _by_pass(segments)
    return [(end, start) for k in range(len(segments)) for forward in (True, False)
            for _, _, end, start in _next_ends(segments, by_pass, k, forward, max_link)]


def perimeter(job) -> list:
    """Closed perimeter loops along the indented outline, in canonical coordinates.

    The contour ``sdf = indentation`` of the wound's outline raster (contourpy),
    lifted onto the height map and resampled at ``min(point_space, width / 2)``.
    Printing it first fills the band between the outline and the zigzag's pass
    ends, which a zigzag alone leaves scalloped (every other pass end has no
    connector). Loops shorter than four filament widths are dropped.
    """
    return perimeters([job])[0]


def perimeters(jobs) -> list:
    """:func:`perimeter` of every wound of ``jobs``: one list of loops per wound, all wounds' loops
    simplified in one call (:func:`jaxplan.fill.geom.simplify_all`, each loop as alone)."""
    pending = []  # (wound, resampled loop, tol, max_len)
    for w, job in enumerate(jobs):
        reg, p = job.wound.region, job.params
        nu, nv = reg.sdf.shape
        x = reg.u0 + reg.cell * np.arange(nu)
        y = reg.v0 + reg.cell * np.arange(nv)
        lines = contourpy.contour_generator(x, y, reg.sdf.T).lines(p.indentation)
        step = min(p.point_space, p.config.perimeter_step * p.width)  # chords on a ragged outline sag: keep them short
        for uv in lines:
            uv = np.asarray(uv, dtype=np.float64)
            if len(uv) < 3:
                continue
            if np.linalg.norm(uv[0] - uv[-1]) > 1e-9:
                uv = np.r_[uv, uv[:1]]
            seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
            total = float(seg.sum())
            if total < 4.0 * p.width:
                continue
            t = np.r_[0.0, np.cumsum(seg)]
            q = np.linspace(0.0, total, max(int(math.ceil(total / step)), 3) + 1)
            pending.append((w, np.c_[np.interp(q, t, uv[:, 0]), np.interp(q, t, uv[:, 1])],
                            p.config.inside_tol * p.width, min(p.point_space, 0.5 * p.width)))
    kept = geom.simplify_all([r for _, r, _, _ in pending], [t for *_, t, _ in pending], [m for *_, m in pending])
    loops = [[] for _ in jobs]
    for (w, res, _, _), k in zip(pending, kept):
        loops[w].append(jobs[w].to_canon(jobs[w].wound.region.lift(res[k])))
    return loops


def link(segments, max_link: float, connect) -> list:
    """Order pass segments into a zigzag; returns a list of strokes.

    ``segments``: list of ``(pass_idx, pts (K, d), extra)``, each oriented along
    +e1. From the first unused segment (by pass, then by its start along e1),
    each segment is followed by the nearest unused one of the next pass within
    ``max_link`` mm, traversed the other way, joined by ``connect(end, start)``
    (the connector's interior points, or None: no connector fits, the stroke
    ends). A stroke is a list of ``(pts, pass_idx, is_connector)``.
    """
    by_pass = _by_pass(segments)
    order = sorted(range(len(segments)), key=lambda k: (segments[k][0], segments[k][1][0, 0]))
    used = np.zeros(len(segments), bool)
    strokes = []
    while not used.all():
        k = next(i for i in order if not used[i])
        forward = True
        stroke = []
        while True:
            used[k] = True
            pi, pts, _ = segments[k]
            oriented = pts if forward else pts[::-1]
            stroke.append((oriented, pi, False))
            end = oriented[-1]
            best = None
            for d, c, _, start in _next_ends(segments, by_pass, k, forward, max_link):
                if not used[c] and (best is None or d < best[0]):
                    best = (d, c, start)
            if best is None:
                break
            con = connect(end, best[2])
            if con is None:
                break
            stroke.append((con, pi, True))
            k = best[1]
            forward = not forward
        strokes.append(stroke)
    return strokes


def max_link(params) -> float:
    """Farthest pass end (mm) that :func:`link` joins to: four line spacings and 1.5 steps."""
    return 4.0 * params.line_space + 1.5 * params.point_space


def drop_dabs(strokes, min_len):
    """The strokes without the single-piece ones shorter than ``min_len`` (mm)."""
    out = []
    for st in strokes:
        if len(st) == 1:
            pts = st[0][0]
            if len(pts) < 2 or float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) < min_len:
                continue
        out.append(st)
    return out


def build(ps: PassSet, loops: list, level: float):
    """The strokes of one wound: its passes (and orphan pieces) cut at ``level`` (mm), linked, the
    perimeter ``loops`` first; a :class:`StrokeSet`, or the reason (str) when no pass fits
    (:func:`build_all` of one wound)."""
    return build_all([ps], [loops], [level])[0]


def build_all(pass_sets, loops_list, levels) -> list:
    """:func:`build` of every wound (``pass_sets[i]``, ``loops_list[i]``, ``levels[i]`` mm): the passes
    of all wounds clipped together (:func:`clip_all`), every connector that each wound's :func:`link`
    may ask for computed together (:func:`connectors_all`), then each wound linked on its own. One
    :class:`StrokeSet` or reason (str) per wound, each what it is alone."""
    jobs = [ps.slot for ps in pass_sets]
    stack = rasters.sdf_stack([j.wound.region for j in jobs])
    polys_list, rows_list = [], []
    for ps in pass_sets:
        rows_list.append(list(range(len(ps.polylines))) + [i for i, _ in ps.orphans])
        polys_list.append(list(ps.polylines) + [q for _, q in ps.orphans])
    clip_at = [level + 0.25 * j.config.inside_tol * j.params.width for j, level in zip(jobs, levels)]
    clipped = clip_all(jobs, polys_list, clip_at, [j.params.point_space for j in jobs], stack)
    segments_list, pairs_list = [], []
    for j, rows_of, pieces_of in zip(jobs, rows_list, clipped):
        segments = [(i, pts, flags) for i, pieces in zip(rows_of, pieces_of) for pts, flags in pieces if len(pts) >= 1]
        segments_list.append(segments)
        pairs_list.append(link_pairs(segments, max_link(j.params)) if segments else [])
    cstep = [max(min(j.params.point_space, j.params.line_space) * 0.5, 1e-3) for j in jobs]
    made_list = connectors_all(jobs, pairs_list, levels, cstep, [j.params.perimeter for j in jobs], stack)
    out = []
    for j, loops, segments, pairs, made in zip(jobs, loops_list, segments_list, pairs_list, made_list):
        p = j.params
        if not segments:
            out.append(f"wound {j.wound.index} is smaller than the filament: no pass fits inside "
                       f"the indented outline")
            continue
        table = {(a.tobytes(), b.tobytes()): c for (a, b), c in zip(pairs, made)}
        strokes = link(segments, max_link(p), lambda a, b: table[a.tobytes(), b.tobytes()])  # noqa: B023 (used here)
        if loops:
            strokes = drop_dabs(strokes, p.width * p.config.dab_widths) or strokes
        out.append(StrokeSet(j, tuple([[(loop, -1, True)] for loop in loops] + strokes), len(loops),
                             int(sum(len(s[1]) for s in segments))))
    return out
