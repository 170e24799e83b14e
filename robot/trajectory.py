"""Uniform-speed trajectories: equal chord spacing, time stamps, joint continuity.

Paper, section 2.5: the path is divided into uniformly spaced points so the
TCP moves at one constant speed between adjacent points. Here each pass is
resampled so that consecutive waypoints are exactly ``spacing_mm`` apart in a
straight line (chord length, what a linear robot move travels), with the
first and last waypoint of the pass kept: the nominal spacing is adjusted
slightly (secant iteration) so that a whole number of equal chords spans the
pass. Normals are interpolated linearly along the polyline and renormalised.

Timing: within a pass the TCP moves at ``speed_mm_s``; between passes it
travels (no extrusion) at ``travel_speed_mm_s`` in a straight line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxplan.errors import JaxplanError

from .path_io import ToolPath, make_path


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


def resample_uniform(path: ToolPath, spacing_mm: float) -> ToolPath:
    """Every pass resampled to equal chord spacing close to ``spacing_mm`` (mm)."""
    if not (spacing_mm > 0 and math.isfinite(spacing_mm)):
        raise JaxplanError(f"spacing must be a positive number of mm, got {spacing_mm}")
    P, N, S = [], [], []
    for sl in path.pass_slices():
        p, n, _ = resample_pass(path.points[sl], path.normals[sl], spacing_mm)
        P.append(p)
        N.append(n)
        S.append(np.full(len(p), path.passes[sl][0]))
    return make_path(np.vstack(P), np.vstack(N), np.concatenate(S))


def timestamps(path: ToolPath, speed_mm_s: float, travel_speed_mm_s: float | None = None) -> np.ndarray:
    """Time (s) of every waypoint: constant ``speed_mm_s`` within passes, travel between them."""
    if not (speed_mm_s > 0 and math.isfinite(speed_mm_s)):
        raise JaxplanError(f"speed must be a positive number of mm/s, got {speed_mm_s}")
    travel = speed_mm_s if travel_speed_mm_s is None else travel_speed_mm_s
    if not (travel > 0 and math.isfinite(travel)):
        raise JaxplanError(f"travel speed must be a positive number of mm/s, got {travel}")
    d = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    same = np.diff(path.passes) == 0
    dt = np.where(same, d / speed_mm_s, d / travel)
    return np.r_[0.0, np.cumsum(dt)]


@dataclass
class Continuity:
    """Joint-trajectory continuity. ``steps_deg``: (N,) largest joint change from
    the previous waypoint; ``jumps``: indices where it exceeds the bound within a
    pass; ``velocity_ratio``: (N,) largest |dq/dt| / joint speed limit;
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


def continuity(q: np.ndarray, t: np.ndarray, passes: np.ndarray, velocity_limits: np.ndarray,
               bound_deg: float = 10.0) -> Continuity:
    """Check a joint trajectory ``q`` (N, dof, rad) at times ``t`` (s) for jumps and joint speed."""
    if len(q) < 2:
        z = np.zeros(len(q))
        return Continuity(z, np.array([], int), z, np.array([], int), bound_deg)
    dq = np.abs(np.diff(q, axis=0))
    steps = np.r_[0.0, np.degrees(dq.max(axis=1))]
    same = np.r_[False, np.diff(passes) == 0]
    jumps = np.flatnonzero((steps > bound_deg) & same)
    dt = np.maximum(np.diff(t), 1e-12)
    ratio = np.r_[0.0, np.max(dq / dt[:, None] / velocity_limits[None, :], axis=1)]
    return Continuity(steps, jumps, ratio, np.flatnonzero(ratio > 1.0), bound_deg)
