"""Uniform-speed trajectories: equal chord spacing, time stamps, joint continuity.

Paper, section 2.5: the path is divided into uniformly spaced points so the
TCP moves at one constant speed between adjacent points. Here each stroke is
resampled piece by piece (pieces end at pass changes and at corners, which are
kept) so that consecutive waypoints are exactly ``spacing_mm`` apart in a
straight line (chord length, what a linear robot move travels), with the
first and last waypoint of the piece kept: the nominal spacing is adjusted
slightly (bisection) so that a whole number of equal chords spans the
piece. Normals are interpolated linearly along the polyline and renormalised.

Timing: along a stroke the TCP moves at ``speed_mm_s``; between strokes it
travels (no extrusion) at ``travel_speed_mm_s``: lifted by the clearance
along the normal, straight across, lowered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxplan.errors import JaxplanError
from jaxplan.toolpath import ToolPath, make_toolpath

from .config import DEFAULT


def _march(P: np.ndarray, cum: np.ndarray, ds: float):
    """Points along polyline ``P`` at chord distance ``ds`` from each other, from ``P[0]``.

    Returns ``(points, arc_params, leftover)``: the last point is the last
    one that fits; ``leftover`` is its straight distance to ``P[-1]``.
    """
    pts = [P[0]]
    params = [0.0]
    cur = P[0]
    seg = 0
    n = len(P)
    while True:
        # first vertex farther than ds from cur, at or after seg + 1
        j = seg + 1
        while j < n and np.linalg.norm(P[j] - cur) < ds:
            j += 1
        if j >= n:
            break
        a, b = P[j - 1], P[j]
        d = b - a
        f = a - cur
        A = d @ d
        Bq = 2 * f @ d
        C = f @ f - ds * ds
        disc = max(Bq * Bq - 4 * A * C, 0.0)
        u = (-Bq + math.sqrt(disc)) / (2 * A) if A > 0 else 1.0
        u = min(max(u, 0.0), 1.0)
        cur = a + u * d
        seg = j - 1
        pts.append(cur)
        params.append(cum[j - 1] + u * (cum[j] - cum[j - 1]))
    return np.array(pts), np.array(params), float(np.linalg.norm(P[-1] - cur))


def resample_pass(P: np.ndarray, N: np.ndarray, spacing_mm: float):
    """Resample one pass to equal chords (see module doc) -> ``(points, normals, spacing)``."""
    seglen = np.linalg.norm(np.diff(P, axis=0), axis=1)
    keep = np.r_[True, seglen > 1e-9]
    P, N = P[keep], N[keep]
    if len(P) < 2:
        return P.copy(), N.copy(), 0.0
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    chord_total = float(np.linalg.norm(P[-1] - P[0]))
    if cum[-1] <= spacing_mm * 1.0000001 and chord_total > 0:
        return np.array([P[0], P[-1]]), np.array([N[0], N[-1]]), float(np.linalg.norm(P[-1] - P[0]))

    def frac(ds):
        pts, _, left = _march(P, cum, ds)
        return (len(pts) - 1) + left / ds

    m = max(1, int(round(frac(spacing_mm))))
    lo_ds, hi_ds = spacing_mm * 0.5, spacing_mm * 2.0
    ds = spacing_mm
    # bisection on ds for frac(ds) == m (frac decreases with ds)
    for _ in range(60):
        f = frac(ds)
        if abs(f - m) < 1e-9:
            break
        if f > m:
            lo_ds = ds
        else:
            hi_ds = ds
        ds = 0.5 * (lo_ds + hi_ds)
    pts, params, left = _march(P, cum, ds)
    if left > 1e-6 * ds:
        pts = np.vstack([pts, P[-1]])
        params = np.r_[params, cum[-1]]
    else:
        pts[-1] = P[-1]
        params[-1] = cum[-1]
    nrm = np.stack([np.interp(params, cum, N[:, k]) for k in range(3)], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm, ds


def _pieces(P: np.ndarray, runs: np.ndarray, corner_deg: float) -> list[tuple[int, int, bool]]:
    """Pieces ``(first, last, joined)`` of one stroke (inclusive indices) that are resampled alone.

    A piece ends where the ``(layer, pass)`` run changes (``runs[i]`` True: waypoint ``i`` starts a
    new run; the next piece starts at ``i``, ``joined`` False: the original segment between the two
    is kept) and at a corner vertex turning by more than ``corner_deg`` (the next piece starts at
    the corner itself, ``joined`` True).
    """
    d = np.diff(P, axis=0)
    L = np.linalg.norm(d, axis=1)
    u = d / np.maximum(L, 1e-12)[:, None]
    cos = np.sum(u[:-1] * u[1:], axis=1)
    corner = np.r_[False, (cos < math.cos(math.radians(corner_deg))) & (L[:-1] > 1e-9) & (L[1:] > 1e-9), False]
    out, a, joined = [], 0, False
    for i in range(1, len(P)):
        if runs[i]:
            out.append((a, i - 1, joined))
            a, joined = i, False
        elif corner[i]:
            out.append((a, i, joined))
            a, joined = i, True
    out.append((a, len(P) - 1, joined))
    return out


def resample_uniform(path: ToolPath, spacing_mm: float, corner_deg: float = DEFAULT.corner_deg) -> ToolPath:
    """Every stroke resampled to equal chords close to ``spacing_mm`` (mm), corners kept.

    Each stroke is cut into pieces at the changes of its ``(layer, pass)`` (and of its material) and at vertices
    turning by more than ``corner_deg`` (:func:`_pieces`); each piece is resampled alone with its first and last
    waypoint kept, so turns are not cut. Strokes, passes and layers are kept.
    """
    if not (spacing_mm > 0 and math.isfinite(spacing_mm)):
        raise JaxplanError(f"spacing must be a positive number of mm, got {spacing_mm}")
    P, N, S, A, Y, M, T = [], [], [], [], [], [], []
    for sl in path.stroke_slices():
        pts, nrm = path.points[sl], path.normals[sl]
        lay, pas = path.layer[sl], path.pass_id[sl]
        runs = np.r_[True, (np.diff(lay) != 0) | (np.diff(pas) != 0)]
        if path.material is not None:  # a tool change inside a stroke is kept where it is
            runs |= np.r_[False, np.diff(path.material[sl]) != 0]
        for a, b, joined in _pieces(pts, runs, corner_deg):
            p, n, _ = resample_pass(pts[a:b + 1], nrm[a:b + 1], spacing_mm)
            if joined or (a > 0 and np.linalg.norm(p[0] - pts[a - 1]) < 1e-9):
                p, n = p[1:], n[1:]  # the corner (or a repeated waypoint) ends the previous piece already
            if not len(p):
                continue
            P.append(p)
            N.append(n)
            S.append(np.full(len(p), path.stroke[sl][0]))
            A.append(np.full(len(p), pas[a]))
            Y.append(np.full(len(p), lay[a]))
            if path.material is not None:  # a multi-material path (jaxplan fill --materials)
                M.append(np.full(len(p), path.material[sl][a]))
            if path.bead_height is not None:  # jaxplan fill: each new segment keeps its old segment's bead
                T.append(_segment_beads(pts[a:b + 1], path.bead_height[sl][a:b + 1], p, joined or a > 0))
    out = make_toolpath(np.vstack(P), np.vstack(N), np.concatenate(A), np.concatenate(S), np.concatenate(Y),
                        meta=path.meta, material=np.concatenate(M) if M else None,
                        bead_height=np.concatenate(T) if T else None)
    if out.bead_height is not None:
        out.bead_height[~out.printed] = 0.0
    return out


def _segment_beads(old: np.ndarray, bead: np.ndarray, new: np.ndarray, continues: bool) -> np.ndarray:
    """Bead heights of the resampled points ``new`` of one piece ``old`` (``bead[j]``: the segment into
    ``old[j]``): each new segment takes the bead of the old segment nearest its middle; ``new[0]`` the
    bead into the piece's first old point when the piece continues a stroke (its segment is ``old``'s
    first one joined to the previous piece), else 0."""
    out = np.zeros(len(new))
    if len(old) < 2:
        return out
    a, b = old[:-1], old[1:]
    ab = b - a
    ll = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    src = np.r_[old[:1], new]  # the point before new[0] is the piece's first old point
    mid = 0.5 * (src[1:] + src[:-1])
    s = np.clip(np.einsum("mij,ij->mi", mid[:, None, :] - a[None], ab) / ll, 0.0, 1.0)
    d = np.linalg.norm(mid[:, None, :] - (a[None] + s[..., None] * ab[None]), axis=2)
    out[:] = bead[1:][np.argmin(d, axis=1)]
    if not continues:
        out[0] = bead[0]
    return out


def travel_lengths(path: ToolPath, clearance_mm: float) -> np.ndarray:
    """``(M,)`` length (mm) the TCP moves into each waypoint: the segment where printed; at a stroke
    start after the first, the travel move (lift ``clearance_mm`` along the normal, straight across
    at that height, descend: the G-code's ``; travel`` block with the nozzle along the normal; the export
    takes the block as written, lifted along the nozzle's axis, :meth:`~jaxplan.robot.travel.Travel.block_lengths`);
    0 at waypoint 0."""
    L = path.segment_lengths()
    for i in path.stroke_starts[1:]:
        a = path.points[i - 1] + clearance_mm * path.normals[i - 1]
        b = path.points[i] + clearance_mm * path.normals[i]
        L[i] = 2 * clearance_mm + float(np.linalg.norm(b - a))
    return L


def timestamps(path: ToolPath, speed_mm_s: float, travel_speed_mm_s: float | None = None,
               clearance_mm: float = DEFAULT.travel_clearance_mm, feed_mm_s=None,
               travel_feed_mm_s=None, travel_mm=None, travel_time_s=None) -> np.ndarray:
    """Time (s) of every waypoint: ``speed_mm_s`` along the strokes, ``travel_speed_mm_s`` (default: the
    same) along the travel moves between strokes (:func:`travel_lengths`). ``feed_mm_s`` (``(M,)``, mm/s):
    the printing speed of the segment into each waypoint where it differs from ``speed_mm_s`` (the
    G-code's per-stroke feed, :func:`jaxplan.robot.timing.gcode_feeds`): the time stamps of the program
    as written. ``travel_feed_mm_s`` (``(M,)``, mm/s): the travel speed of the move into each stroke start where
    it differs from ``travel_speed_mm_s`` (:func:`jaxplan.robot.timing.travel_feeds`); ``travel_mm`` (``(M,)``,
    mm): the lengths into the waypoints as written (default :func:`travel_lengths`); ``travel_time_s`` (``(M,)``,
    s, ``nan`` where not given): the time of the travel block into a stroke start where it is not its length at
    its feed (a block with a lifted posture change at its own feeds, :func:`jaxplan.robot.timing.posture_feeds`)."""
    if not (speed_mm_s > 0 and math.isfinite(speed_mm_s)):
        raise JaxplanError(f"speed must be a positive number of mm/s, got {speed_mm_s}")
    travel = speed_mm_s if travel_speed_mm_s is None else travel_speed_mm_s
    if not (travel > 0 and math.isfinite(travel)):
        raise JaxplanError(f"travel speed must be a positive number of mm/s, got {travel}")
    d = travel_lengths(path, clearance_mm) if travel_mm is None else np.asarray(travel_mm, np.float64)
    v = np.full(len(d), float(speed_mm_s)) if feed_mm_s is None else np.asarray(feed_mm_s, np.float64)
    if not (np.all(v[path.printed] > 0) and np.all(np.isfinite(v[path.printed]))):
        raise JaxplanError("the printing feed must be a positive number of mm/s on every printed segment")
    vt = np.full(len(d), float(travel)) if travel_feed_mm_s is None else np.asarray(travel_feed_mm_s, np.float64)
    if not (np.all(vt[~path.printed] > 0) and np.all(np.isfinite(vt[~path.printed]))):
        raise JaxplanError("the travel feed must be a positive number of mm/s on every travel move")
    dt = np.where(path.printed, d / np.where(path.printed, v, 1.0), d / np.where(path.printed, 1.0, vt))
    if travel_time_s is not None:
        given = ~path.printed & np.isfinite(np.asarray(travel_time_s, np.float64))
        dt = np.where(given, np.asarray(travel_time_s, np.float64), dt)
    return np.cumsum(dt)


def joint_jumps(q: np.ndarray, stroke: np.ndarray, bound_deg: float = DEFAULT.jump_bound_deg):
    """The one joint-jump detector (IK warm start, check report, export continuity).

    Returns ``(steps_deg, jumps)``: ``(N,)`` largest joint change (deg) from the previous waypoint
    (0 at the first) and the bool mask of the waypoints where it exceeds ``bound_deg`` **inside a
    stroke** (a travel move between strokes may reconfigure the arm).
    """
    q = np.asarray(q, dtype=np.float64)
    if len(q) < 2:
        return np.zeros(len(q)), np.zeros(len(q), bool)
    steps = np.r_[0.0, np.degrees(np.abs(np.diff(q, axis=0)).max(axis=1))]
    same = np.r_[False, np.diff(np.asarray(stroke)) == 0]
    return steps, (steps > bound_deg) & same


@dataclass(frozen=True)
class Continuity:
    """Joint-trajectory continuity. ``steps_deg``: (N,) largest joint change from
    the previous waypoint; ``jumps``: indices where it exceeds the bound within a
    stroke; ``velocity_ratio``: (N,) largest |dq/dt| / joint speed limit;
    ``too_fast``: indices where that ratio exceeds 1."""

    steps_deg: np.ndarray
    jumps: np.ndarray
    velocity_ratio: np.ndarray
    too_fast: np.ndarray
    bound_deg: float

    def summary(self) -> dict:
        return {"max_joint_step_deg": round(float(self.steps_deg.max()), 4),
                "jump_bound_deg": self.bound_deg, "jumps": [int(i) for i in self.jumps],
                "max_joint_speed_ratio": round(float(self.velocity_ratio.max()), 4),
                "too_fast": [int(i) for i in self.too_fast]}


def continuity(q: np.ndarray, t: np.ndarray, stroke: np.ndarray, velocity_limits: np.ndarray,
               bound_deg: float = DEFAULT.jump_bound_deg) -> Continuity:
    """Check a joint trajectory ``q`` (N, dof, rad) at times ``t`` (s) for jumps inside the strokes
    (:func:`joint_jumps`) and for joint speed (every move, travel included)."""
    steps, jump = joint_jumps(q, stroke, bound_deg)
    if len(q) < 2:
        z = np.zeros(len(q))
        return Continuity(z, np.array([], int), z, np.array([], int), bound_deg)
    dq = np.abs(np.diff(q, axis=0))
    dt = np.maximum(np.diff(t), 1e-12)
    ratio = np.r_[0.0, np.max(dq / dt[:, None] / velocity_limits[None, :], axis=1)]
    return Continuity(steps, np.flatnonzero(jump), ratio, np.flatnonzero(ratio > 1.0), bound_deg)
