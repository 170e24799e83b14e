"""Stage 5 of the wound fill: the passes cut to the indented outline and joined into strokes (mm).

* every pass is cut to where the signed distance to the wound outline is at
  least ``indentation`` (:func:`clip_passes`); the cut points are the exact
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

from . import geom
from .batch import Slot
from .passes import PassSet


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


def clip_passes(job, polys, level, stp):
    """Intervals of each pass polyline (canonical coords) inside sdf >= level.

    All passes of a wound are evaluated together: ``config.subdiv`` samples per
    chord in one signed-distance lookup, then every crossing of the level
    set is found by one vectorized bisection.

    Returns, per polyline, a list of ``(points (K, 3), from_walk (K,) bool)``;
    the cut points are the intersections with the level set (still to be snapped).
    """
    sdf = job.sdf  # of canonical (slot) points
    n = job.config.subdiv
    subs = [_subsample(poly, n) for poly in polys]
    lens = [len(x) for x in subs]
    if not subs:
        return []
    ins_all = sdf(np.concatenate(subs)) >= level
    ins_list = np.split(ins_all, np.cumsum(lens)[:-1])
    # every crossing: (inside sample, outside sample)
    runs_list, pa, pb = [], [], []
    for sub, ins in zip(subs, ins_list):
        runs = geom.runs(ins) if len(sub) > 1 else ([(0, 1)] if ins[0] else [])
        runs_list.append(runs)
        if len(sub) == 1:
            continue
        for s0, s1 in runs:
            if s0 > 0:
                pa.append(sub[s0])
                pb.append(sub[s0 - 1])
            if s1 < len(sub):
                pa.append(sub[s1 - 1])
                pb.append(sub[s1])
    cuts = geom.bisect(sdf, np.asarray(pa), np.asarray(pb), level) if pa else np.zeros((0, 3))
    ci = 0
    result = []
    for poly, sub, runs in zip(polys, subs, runs_list):
        out = []
        if len(poly) == 1:
            if runs:
                out.append((poly, np.ones(1, bool)))
            result.append(out)
            continue
        for s0, s1 in runs:
            pts, walk_flags = [], []
            if s0 > 0:
                pts.append(cuts[ci])
                walk_flags.append(False)
                ci += 1
            # walked vertices inside the run (sub index multiple of n)
            for v in range(int(math.ceil(s0 / n)), (s1 - 1) // n + 1):
                pts.append(poly[v])
                walk_flags.append(True)
            if s1 < len(sub):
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
            out.append((pts[keep], flags[keep]))
        result.append(out)
    return result


def connector(job, a, b, level, step, follow=False):
    """Interior points of a connector from a to b (canonical), pushed inside the level set (None: it
    does not fit).

    With ``follow`` the points are also pulled *out* onto the level set, so the
    connector runs along the outline (abutting the perimeter) instead of
    cutting across as a chord and leaving a sliver between them. (:func:`connectors`, for one pair.)
    """
    return connectors(job, [(a, b)], level, step, follow)[0]


def connectors(job, pairs, level, step, follow=False) -> list:
    """:func:`connector` for every ``(a, b)`` of ``pairs`` (canonical) at once: one list of results.

    The chords' interior points are pushed (or, ``follow``, pulled) onto the level set together: each
    point moves along the signed distance's gradient, up to 12 times, until it lies in the band; one
    lookup of the signed distance (and one of its gradient) per round for all of them, not per
    connector. A point's moves depend on that point alone, so every connector is the one it is alone.
    """
    reg = job.wound.region
    target = level + 0.25 * job.config.inside_tol * job.params.width
    chords = []
    for a, b in pairs:
        dist = np.linalg.norm(b - a)
        n = max(int(math.ceil(dist / step)), 1)
        if n <= 1:
            chords.append(None)
            continue
        t = (np.arange(1, n) / n)[:, None]
        chords.append(job.uv(a[:2] + (b[:2] - a[:2]) * t))
    live = [c for c in chords if c is not None]
    if not live:
        return [np.zeros((0, 3)) for _ in pairs]
    uv = np.concatenate(live)
    for _ in range(12):
        f = reg.sdf_uv(uv)
        bad = (f < target) | (follow & (f > target + 0.05 * job.params.width))
        if not bad.any():
            break
        g = reg.sdf_grad_uv(uv[bad])
        gn = np.maximum(np.sum(g * g, axis=1, keepdims=True), 1e-6)
        uv[bad] = uv[bad] + 0.8 * (target - f[bad])[:, None] * g / gn + 0.02 * reg.cell * g / np.sqrt(gn)
    short = reg.sdf_uv(uv) < level - job.config.inside_tol * job.params.width
    out, k = [], 0
    for c in chords:
        if c is None:
            out.append(np.zeros((0, 3)))
            continue
        m = len(c)
        if short[k:k + m].any():
            out.append(None)
        else:
            u = uv[k:k + m].copy()  # (lifted and projected one connector at a time, as alone)
            p3 = reg.lift(u) - reg.origin
            out.append(job.place(np.c_[u, p3 @ reg.n0]))
        k += m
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
    reg, p = job.wound.region, job.params
    nu, nv = reg.sdf.shape
    x = reg.u0 + reg.cell * np.arange(nu)
    y = reg.v0 + reg.cell * np.arange(nv)
    lines = contourpy.contour_generator(x, y, reg.sdf.T).lines(p.indentation)
    step = min(p.point_space, p.config.perimeter_step * p.width)  # chords on a ragged outline sag: keep them short
    loops = []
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
        res = np.c_[np.interp(q, t, uv[:, 0]), np.interp(q, t, uv[:, 1])]
        res = res[geom.simplify(res, p.config.inside_tol * p.width, min(p.point_space, 0.5 * p.width))]
        loops.append(job.to_canon(reg.lift(res)))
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
    perimeter ``loops`` first; a :class:`StrokeSet`, or the reason (str) when no pass fits."""
    j = ps.slot
    p = j.params
    segments = []
    clip_at = level + 0.25 * p.config.inside_tol * p.width
    rows_of = list(range(len(ps.polylines))) + [i for i, _ in ps.orphans]
    polys = list(ps.polylines) + [q for _, q in ps.orphans]
    for i, pieces in zip(rows_of, clip_passes(j, polys, clip_at, p.point_space)):
        for pts, flags in pieces:
            if len(pts) >= 1:
                segments.append((i, pts, flags))
    if not segments:
        return (f"wound {j.wound.index} is smaller than the filament: no pass fits inside "
                f"the indented outline")
    cstep = max(min(p.point_space, p.line_space) * 0.5, 1e-3)
    # every connector link may ask for, computed together (link's greedy order picks among them)
    pairs = link_pairs(segments, max_link(p))
    made = {(a.tobytes(), b.tobytes()): c for (a, b), c in
            zip(pairs, connectors(j, pairs, level, cstep, follow=p.perimeter))}
    strokes = link(segments, max_link(p), lambda a, b: made[a.tobytes(), b.tobytes()])
    if loops:
        strokes = drop_dabs(strokes, p.width * p.config.dab_widths) or strokes
    return StrokeSet(j, tuple([[(loop, -1, True)] for loop in loops] + strokes), len(loops),
                     int(sum(len(s[1]) for s in segments)))
