"""Choosing the nozzle axis at each waypoint: inside the tolerance cone, smooth.

Paper, section 2.5: the nozzle must stay inside a cone of half-angle
``theta_t`` around the surface normal; within it, orientations are chosen so
that the TCP moves with uniform, continuous speed (smooth orientation beats
exact normality), and a larger printing angle to the path tangent is better.

Here the nozzle *direction* (the TCP z axis, pointing into the tissue) at
waypoint ``i`` is ``-a_i`` where the axis ``a_i`` is built in three steps:

1. **smooth**: Gaussian average of the unit normals along the arc length of
   the pass (standard deviation ``smooth_mm``), so a noisy normal field gives
   a slowly turning nozzle;
2. **upright to the travel direction**: the component of ``a_i`` along the
   path tangent is removed, so the printing angle between nozzle and tangent
   stays 90 degrees (the best case);
3. **clamp into the cone**: where the result is more than ``keep * theta_t``
   away from the normal, it is rotated back towards the normal to exactly that
   angle (``keep`` = 0.9 leaves the IK some slack inside the cone);
4. smoothing (at half the length) and clamping are repeated (:data:`ROUNDS` in all): the clamp
   alone follows a noisy normal field from cone edge to cone edge, and step 2 turns the axis abruptly
   where the path turns a corner; the repeated smoothing and clamping (alternating projections)
   leaves a sequence that is smooth where the cones allow it, still inside every cone (the clamp is
   last), and the printing angle near 90 degrees (exactly 90 on straight runs of a smooth surface);
5. **even out** (:func:`_even_out`): the clamp leaves the whole turn at one waypoint where the normal
   turns faster than the cone (a crease of the scan: the 1 mm-smoothed normal of a real scan turns up to
   25 degrees between waypoints 1 mm apart), and the joints then jump; a constrained least squares of
   the turn between neighbours (projected Jacobi) spreads it over the waypoints around, inside every cone.

The inverse kinematics then tracks these directions; for a waypoint it cannot
reach that way it may tilt the nozzle anywhere inside the cone
(:func:`jaxplan.robot.ik.solve_path`).
"""

from __future__ import annotations

import numpy as np

from jaxplan.toolpath import ToolPath

from .config import DEFAULT


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents of one polyline by central differences (one-sided at the ends).

    A single-point pass gets a zero tangent."""
    if len(points) < 2:
        return np.zeros_like(points)
    d = np.empty_like(points)
    d[1:-1] = points[2:] - points[:-2]
    d[0] = points[1] - points[0]
    d[-1] = points[-1] - points[-2]
    return _unit(d)


def smooth_normals(points: np.ndarray, normals: np.ndarray, smooth_mm: float) -> np.ndarray:
    """Gaussian smoothing (sigma ``smooth_mm``, along arc length) of one pass's normals."""
    n = len(points)
    if smooth_mm <= 0 or n < 3:
        return normals.copy()
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    acc = np.zeros_like(normals)
    wsum = np.zeros(n)
    # window: all neighbours within 3 sigma (at most 400 each side)
    lo = np.searchsorted(s, s - 3 * smooth_mm)
    hi = np.searchsorted(s, s + 3 * smooth_mm, side="right")
    K = int(min(400, max(np.max(np.arange(n) - lo), np.max(hi - 1 - np.arange(n)))))
    idx = np.arange(n)
    for k in range(-K, K + 1):
        j = idx + k
        ok = (j >= 0) & (j < n)
        jj = np.clip(j, 0, n - 1)
        w = np.exp(-0.5 * ((s[jj] - s) / smooth_mm) ** 2) * ok
        acc += w[:, None] * normals[jj]
        wsum += w
    return _unit(acc / wsum[:, None])


def orient_normals(points: np.ndarray, normals: np.ndarray, window_mm: float = 3.0) -> np.ndarray:
    """One pass's unit normals with those that point against their neighbours turned round: a normal
    whose dot product with the Gaussian mean of the normals around it (sigma ``window_mm``, mm) is
    negative is flipped (twice over, so a run of flipped normals is outvoted by the majority). A scan's
    estimated normals are signed by a heuristic; a path's normals flip by up to 170 degrees between
    waypoints 1 mm apart where that heuristic fails, and no smoothing of the signed vectors repairs it."""
    out = normals.copy()
    for _ in range(2):
        m = smooth_normals(points, out, window_mm)
        flip = np.sum(out * m, axis=1) < 0
        if not flip.any():
            break
        out[flip] *= -1.0
    return out


#: Smoothing lengths tried, in multiples of the requested one (:func:`smoothed_normals`).
SCALE_LADDER = (1.0, 1.5, 2.0, 3.0, 4.0)


def smoothed_normals(path: ToolPath, smooth_mm: float, cone_deg: float | None = None,
                     keep: float = 0.9, scales: list | None = None) -> np.ndarray:
    """``(N, 3)`` the path's unit normals, flipped where they point against their neighbours
    (:func:`orient_normals`), Gaussian-smoothed along each stroke (sigma ``smooth_mm``, mm).

    With ``cone_deg``, the smoothing length is chosen per stroke: the first of ``smooth_mm`` times
    :data:`SCALE_LADDER` at which the smoothed normal turns by at most ``2 keep cone_deg`` between
    consecutive waypoints (the turn the nozzle can absorb inside the two cones without turning itself),
    else the longest; a stroke whose normals are smooth keeps ``smooth_mm``, a stroke over a noisy
    scan gets the scale at which its normal field is one a nozzle can follow. ``scales``, when a list,
    receives the length used per stroke (mm).
    """
    out = path.normals.copy()
    if smooth_mm <= 0:
        return out
    lim = 2.0 * keep * cone_deg if cone_deg is not None and cone_deg > 0 else None
    for sl in path.stroke_slices():
        P = path.points[sl]
        N = orient_normals(P, path.normals[sl])
        for f in (SCALE_LADDER if lim is not None else (1.0,)):
            M = smooth_normals(P, N, smooth_mm * f)
            if lim is None or len(M) < 2 or angle_deg(M[1:], M[:-1]).max() <= lim:
                break
        out[sl] = M
        if scales is not None:
            scales.append(smooth_mm * f)
    return out


def clamp_to_cone(axes: np.ndarray, normals: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """Rotate each axis towards its normal until it is at most ``max_angle_rad`` away."""
    cosang = np.clip(np.sum(axes * normals, axis=1), -1.0, 1.0)
    ang = np.arccos(cosang)
    out = axes.copy()
    over = ang > max_angle_rad
    if np.any(over):
        n = normals[over]
        perp = _unit(axes[over] - cosang[over, None] * n)
        out[over] = np.cos(max_angle_rad) * n + np.sin(max_angle_rad) * perp
    return _unit(out)


def nozzle_directions(path: ToolPath, cone_deg: float, smooth_mm: float = DEFAULT.smooth_mm,
                      keep: float = 0.9) -> np.ndarray:
    """``(N, 3)`` unit nozzle directions (TCP z axis, pointing into the tissue).

    Args:
      path: waypoints with unit normals (pointing away from the tissue), mm.
      cone_deg: tolerance half-angle ``theta_t``, degrees (0 = exactly along the normal).
      smooth_mm: smoothing length along each stroke (mm).
      keep: fraction of the cone the planned direction may use.
    """
    axes = np.empty_like(path.normals)
    lim = np.radians(max(cone_deg, 0.0)) * keep
    for sl in path.stroke_slices():
        P, N = path.points[sl], path.normals[sl]
        a = smooth_normals(P, N, smooth_mm) if cone_deg > 0 else N.copy()
        t = tangents(P)
        for it in range(ROUNDS if cone_deg > 0 and smooth_mm > 0 else 1):
            if it:  # alternate: smooth again, then back into the cone (a smooth sequence inside every cone)
                a = smooth_normals(P, a, smooth_mm / 2)
            else:
                a = _upright(a, t, N)
            a = clamp_to_cone(a, N, lim)
        axes[sl] = a
    if cone_deg > 0 and smooth_mm > 0:
        axes = _even_out(axes, path.normals, lim, path.points, np.diff(path.stroke) == 0)
    return -axes


#: Rounds of smoothing and clamping in :func:`nozzle_directions`.
ROUNDS = 6
#: Projected Jacobi sweeps of :func:`_even_out` and the weight of the pull towards its start.
EVEN_SWEEPS = 300
EVEN_PULL = 0.02


def _even_out(a0: np.ndarray, N: np.ndarray, lim: float, P: np.ndarray, joined: np.ndarray,
              sweeps: int = EVEN_SWEEPS, pull: float = EVEN_PULL) -> np.ndarray:
    """The axes ``a0`` (waypoints ``P``, mm; ``joined[i]``: segment ``i -> i + 1`` inside a stroke)
    turned as evenly as the cones allow (step 5 of the module doc).

    Least squares of the turn between consecutive axes of a stroke, ``sum w_i |a_(i+1) - a_i|^2`` with
    ``w_i = 1 / min(l_i, l_med)`` (``l_i`` the segment's length, ``l_med`` the median: a short segment,
    a kept corner, turns as little as its length, a long one no more than a typical step), plus
    ``pull`` times the distance to ``a0``, subject to every axis staying within ``lim`` rad of its
    normal ``N``: projected Jacobi sweeps (each axis moved to the weighted, normalised sum of its
    neighbours and ``pull * a0``, then clamped into its cone). Where the normal turns faster than the
    cones can absorb at one waypoint (a crease of the scan), the nozzle's turn is spread over the
    neighbouring waypoints instead of taken in one step; elsewhere ``a0`` (already smooth) barely moves.
    """
    if len(a0) < 3 or not joined.any():
        return a0
    L = np.linalg.norm(np.diff(P, axis=0), axis=1)
    med = float(np.median(L[joined]))
    w = np.where(joined, 1.0 / np.clip(L, 1e-3, max(med, 1e-3)), 0.0)[:, None]
    a = a0.copy()
    for _ in range(sweeps):
        acc = pull * a0
        acc[1:] += w * a[:-1]
        acc[:-1] += w * a[1:]
        a = clamp_to_cone(_unit(acc), N, lim)
    return a


def _upright(a: np.ndarray, t: np.ndarray, N: np.ndarray) -> np.ndarray:
    """``a`` without its component along the tangent ``t`` (unit; the normal where nothing is left)."""
    a = _unit(a - np.sum(a * t, axis=1, keepdims=True) * t)
    bad = np.linalg.norm(a, axis=1) < 0.5
    a[bad] = N[bad]
    return a


def angle_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angles between rows of unit vectors, degrees."""
    return np.degrees(np.arccos(np.clip(np.sum(u * v, axis=-1), -1.0, 1.0)))
