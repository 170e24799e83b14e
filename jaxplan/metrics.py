"""Path quality metrics, float64 numpy (reused by every stage that plans a path).

All lengths are millimetres, angles radians unless a key says ``_deg``.

* ``J_d = mean_i | |SP_i - SP_{i-1}| - stp_i | / stp_i`` over mapped steps;
* ``J_a = mean_i | cos(angle at SP_i) - cos(theta_i) | / 2`` over interior
  waypoints, ``theta_i = pi - |turn_i|`` the planar angle;
* ``J = J_d + J_a`` (the paper's Eq. 4 evaluated on the whole path);
* ``max_angle_dev_rad`` the largest ``|angle - theta|``, and per corner (planar
  turn not ~0) the same deviation;
* for zigzag-like paths, the spacing between adjacent passes measured in 3-D
  (point-to-polyline distance, which equals the on-surface spacing to second
  order in spacing x curvature);
* the distance of each waypoint from the cloud surface (to a local quadric fit).

Only steps and angles whose waypoints are consecutive on the planar path and
lie in the same segment count (gaps are excluded, not penalized).
"""

from __future__ import annotations

import numpy as np

from . import patterns

#: Planar turns larger than this (rad) count as corners.
CORNER_TOL = 1e-6


def cos_angles(prev: np.ndarray, mid: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """Cosine of the angle at ``mid`` between its neighbours (rows)."""
    a = prev - mid
    b = nxt - mid
    return np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)


def _segments(pieces: list):
    """``(a (S, 3), ab (S, 3), first (S,), last (S,))``: the chords of the polylines ``pieces`` in order (a
    one-point piece: one chord of length 0), each flagged where it is its piece's first or last."""
    a, ab, first, last = [], [], [], []
    for q in pieces:
        n = max(len(q) - 1, 1)
        a.append(q[:n])
        ab.append(q[1:] - q[:-1] if len(q) > 1 else np.zeros((1, 3)))
        first.append(np.arange(n) == 0)
        last.append(np.arange(n) == n - 1)
    return np.concatenate(a), np.concatenate(ab), np.concatenate(first), np.concatenate(last)


def _nearest_pieces(points: np.ndarray, group: np.ndarray, targets: list):
    """For each of ``points (K, 3)``: its distance to the nearest of the polylines ``targets[group[i]]`` (a
    list of pieces) and whether that nearest point is an end of its piece. All groups
    in one array program (the chords padded to the longest group's count); the same arithmetic, point by
    chord, as one group at a time, so the same numbers bit for bit."""
    segs = [_segments(t) for t in targets]
    width = max(len(s[0]) for s in segs)
    g = len(segs)
    a = np.zeros((g, width, 3))
    ab = np.zeros((g, width, 3))
    first = np.zeros((g, width), bool)
    last = np.zeros((g, width), bool)
    real = np.zeros((g, width), bool)
    for i, (sa, sab, sf, sl) in enumerate(segs):
        n = len(sa)
        a[i, :n], ab[i, :n], first[i, :n], last[i, :n], real[i, :n] = sa, sab, sf, sl, True
    a, ab = a[group], ab[group]
    ap = points[:, None] - a
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    d = np.where(real[group], np.linalg.norm(ap - t[..., None] * ab, axis=-1), np.inf)
    k = d.argmin(axis=1)  # the first nearest chord: of the first nearest piece, as piece after piece
    rows = np.arange(len(points))
    tk = t[rows, k]
    at_end = (first[group, k] & (tk <= 0.0)) | (last[group, k] & (tk >= 1.0))
    return d[rows, k], at_end


def pass_spacing(passes: list, ends: bool = True) -> dict:
    """Spacing (mm) between adjacent passes, measured in 3-D: for every waypoint of pass k its
    distance to the polylines of pass k + 1, summarized over all pairs.

    Args:
      passes: the passes in order across the fill; each a ``(K, 3)`` polyline or a list of them (the
        pieces of a pass cut by a hole or a notch of an outline).
      ends: keep distances whose nearest point is an end of a piece. A mapped zigzag keeps them (its
        passes end together); a wound fill leaves them out (they measure where a pass ends, not the
        spacing), and so it leaves out the jump between two pieces of a pass.
    Returns:
      ``{"mean", "std", "min", "max", "cv", "n", "per_pair_mean": [...]}`` (``cv = std / mean``; NaN
      statistics and ``n = 0`` when no pair of passes has a distance).
    """
    return pass_spacings([passes], ends)[0]


#: Most point-by-chord entries of one :func:`_nearest_pieces` call in :func:`pass_spacings` (bounds its memory).
SPACING_BLOCK = 1 << 16


def pass_spacings(pass_lists: list, ends: bool = True) -> list:
    """:func:`pass_spacing` of each of ``pass_lists`` (many paths' or wounds' passes), all pairs of passes of
    all of them in one array program (blocks of at most :data:`SPACING_BLOCK` point-chord entries, ~15 MB at a
    time; a single larger pair alone), not a few numpy calls per pair: the same numbers bit for bit as one list
    at a time."""

    def pieces(p):
        if isinstance(p, np.ndarray) and p.ndim == 2:
            p = [p]
        return [np.asarray(q, dtype=np.float64).reshape(-1, 3) for q in p if len(q)]

    sources, targets, owner = [], [], []
    for li, passes in enumerate(pass_lists):
        for a, b in zip(passes[:-1], passes[1:]):
            pa, pb = pieces(a), pieces(b)
            if pa and pb:
                sources.append(np.concatenate(pa))
                targets.append(pb)
                owner.append(li)
    dist, at_end = [], []
    i = 0
    while i < len(sources):  # pairs in blocks: points x the block's most chords bounded
        j, width, size = i, 0, 0
        while j < len(sources):
            w = max(width, sum(max(len(q) - 1, 1) for q in targets[j]))
            n = size + len(sources[j])
            if j > i and n * w > SPACING_BLOCK:
                break
            width, size, j = w, n, j + 1
        lens = [len(x) for x in sources[i:j]]
        d, e = _nearest_pieces(np.concatenate(sources[i:j]), np.repeat(np.arange(j - i), lens), targets[i:j])
        dist += np.split(d, np.cumsum(lens)[:-1])
        at_end += np.split(e, np.cumsum(lens)[:-1])
        i = j
    ds: list[list] = [[] for _ in pass_lists]
    per: list[list] = [[] for _ in pass_lists]
    for li, d, e in zip(owner, dist, at_end):
        dk = d if ends else d[~e]
        if len(dk):
            ds[li].append(dk)
            per[li].append(float(dk.mean()))
    out = []
    for dl, pl in zip(ds, per):
        v = np.concatenate(dl) if dl else np.zeros(0)
        if len(v) == 0:
            nan = float("nan")
            out.append(dict(mean=nan, std=nan, min=nan, max=nan, cv=nan, n=0, per_pair_mean=[]))
        else:
            out.append(dict(mean=float(v.mean()), std=float(v.std()), min=float(v.min()), max=float(v.max()),
                            cv=float(v.std() / v.mean()), n=int(len(v)), per_pair_mean=pl))
    return out


def _zigzag_passes(planar: np.ndarray) -> list | None:
    """Planar index ranges of the passes of a zigzag-like path (parallel runs), else None."""
    try:
        runs = patterns.pass_runs(planar)
    except Exception:
        return None
    if len(runs) < 2:
        return None
    dirs = [planar[e] - planar[s] for s, e in runs]
    d0 = dirs[0] / np.linalg.norm(dirs[0])
    for d in dirs[1:]:
        d = d / np.linalg.norm(d)
        if abs(d0[0] * d[1] - d0[1] * d[0]) > 1e-6:
            return None
    return runs


def path_metrics(path, surface_distance=None, spacing=None) -> dict:
    """All metrics of a :class:`jaxplan.planner.Path` (see the module doc).

    ``surface_distance`` (mm, one per waypoint, inf where unknown; see
    :func:`jaxplan.planner.distance_to_surface`) enables the distance-to-surface entries. ``spacing``: the
    path's ``(mapped, planar)`` :func:`pass_spacing` if computed already (:func:`paths_metrics`).
    """
    src, seg = path.source, path.segment
    pts = path.points
    n = len(pts)
    out = {"n_waypoints": int(n), "n_segments": int(path.n_segments), "stp": float(path.stp),
           "method": path.method, "n_planar": int(len(path.planar))}
    if n >= 2:
        cons = (np.diff(src) == 1) & (np.diff(seg) == 0)
        chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)[cons]
        target = path.steps[src[:-1][cons]]
        rel = np.abs(chord - target) / target
    else:
        rel = np.zeros(0)
    out["J_d"] = float(rel.mean()) if len(rel) else 0.0
    out["max_step_error_rel"] = float(rel.max()) if len(rel) else 0.0
    if n >= 3:
        inner = (np.diff(src[:-1]) == 1) & (np.diff(src[1:]) == 1) & (seg[:-2] == seg[1:-1]) & (seg[1:-1] == seg[2:])
        k = np.flatnonzero(inner) + 1
        c = np.clip(cos_angles(pts[k - 1], pts[k], pts[k + 1]), -1.0, 1.0)
        theta = np.pi - np.abs(path.turns[src[k]])
        ja = np.abs(c - np.cos(theta)) / 2.0
        dev = np.abs(np.arccos(c) - theta)
        corner = np.abs(path.turns[src[k]]) > CORNER_TOL
        out["J_a"] = float(ja.mean()) if len(ja) else 0.0
        out["max_angle_dev_rad"] = float(dev.max()) if len(dev) else 0.0
        out["n_corners"] = int(corner.sum())
        if corner.any():
            out["corner_angle_dev_rad"] = [float(x) for x in dev[corner]]
            out["max_corner_angle_dev_rad"] = float(dev[corner].max())
            out["mean_corner_angle_deg"] = float(np.degrees(np.arccos(c[corner])).mean())
            out["min_corner_angle_deg"] = float(np.degrees(np.arccos(c[corner])).min())
    else:
        out.update(J_a=0.0, max_angle_dev_rad=0.0, n_corners=0)
    out["J"] = out["J_d"] + out["J_a"]
    if spacing is None:
        spacing = _spacing_inputs(path)
        spacing = None if spacing is None else (pass_spacing(spacing[0]), pass_spacing(spacing[1]))
    if spacing is not None:
        sp, planar_sp = spacing
        if sp["n"]:
            out["pass_spacing_mean"] = sp["mean"]
            out["pass_spacing_min"] = sp["min"]
            out["pass_spacing_max"] = sp["max"]
            out["planar_pass_spacing"] = planar_sp.get("mean")
    if surface_distance is not None and n:
        d = np.asarray(surface_distance, np.float64)
        finite = np.isfinite(d)
        out["surface_distance_mean"] = float(d[finite].mean()) if finite.any() else None
        out["surface_distance_max"] = float(d[finite].max()) if finite.any() else None
    out["n_gaps"] = int(len(getattr(path, "gaps", [])))
    return out


def _spacing_inputs(path):
    """``(mapped passes, planar passes)`` of a zigzag-like path for :func:`pass_spacing`, else None."""
    runs = _zigzag_passes(path.planar)
    if runs is None:
        return None
    src = path.source
    return ([path.points[(src >= s) & (src <= e)] for s, e in runs],
            [np.c_[path.planar[s:e + 1], np.zeros(e - s + 1)] for s, e in runs])


def paths_metrics(paths: list, surface_distances=None) -> list:
    """:func:`path_metrics` of each of ``paths`` (a batch), their pass spacings all in one
    :func:`pass_spacings` (the same numbers as path by path). ``surface_distances``: one per path, or None."""
    inputs = [_spacing_inputs(p) for p in paths]
    zig = [i for i, x in enumerate(inputs) if x is not None]
    both = pass_spacings([inputs[i][0] for i in zig] + [inputs[i][1] for i in zig])
    spacing: list[tuple | None] = [None] * len(paths)
    for k, i in enumerate(zig):
        spacing[i] = (both[k], both[len(zig) + k])
    dists = [None] * len(paths) if surface_distances is None else surface_distances
    return [path_metrics(p, d, sp) for p, d, sp in zip(paths, dists, spacing)]
