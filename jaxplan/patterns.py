"""Planar patterns in the xy projection plane, and their discretisation.

A pattern is an ``(N, 2)`` float64 numpy polyline of its corner vertices, in
millimetres, in the plane that the planner maps onto the surface (paper,
section 2.1: the planar path ``P(u, v)``). :func:`resample` cuts it into the
step-size ``stp`` waypoints, step lengths and signed turns that the conformal
walk consumes.

Turn convention everywhere: the signed planar turn at a vertex is the angle in
radians from the incoming to the outgoing direction, positive for a left
(counter-clockwise) turn, in ``(-pi, pi]``; zero at the two ends of an open
polyline and on straight runs. A polyline is *closed* when its first vertex
equals its last; its closing turn (at that shared vertex) is stored at the last
index and index 0 holds 0.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .errors import JaxplanError

#: Most waypoints :func:`resample` will produce.
MAX_WAYPOINTS = 10_000_000

#: Turns smaller than this (radians) count as straight in :func:`pass_runs`.
STRAIGHT_TOL = 1e-6


# ------------------------------------------------------------------ helpers
def _finite_positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise JaxplanError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise JaxplanError(f"{name} must be a finite positive length in mm, got {value!r}")
    return v


def _point2(name: str, value) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise JaxplanError(f"{name} must be an (x, y) pair, got {value!r}") from None
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise JaxplanError(f"{name} must be a finite (x, y) pair in mm, got {value!r}")
    return p


def _polyline(uv) -> np.ndarray:
    try:
        arr = np.asarray(uv, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxplanError("polyline must be a numeric (N, 2) array") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise JaxplanError(f"polyline must have shape (N, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise JaxplanError("polyline has NaN or infinite coordinates")
    return arr


def _dedupe(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop consecutive duplicate vertices; return ``(vertices, kept_index)``."""
    if len(uv) == 0:
        return uv, np.zeros(0, dtype=np.int64)
    same = np.all(np.diff(uv, axis=0) == 0.0, axis=1)
    keep = np.concatenate([[True], ~same])
    return uv[keep], np.flatnonzero(keep)


def _is_closed(uv: np.ndarray) -> bool:
    return len(uv) >= 4 and bool(np.all(uv[0] == uv[-1]))


def _rotation(angle_deg: float) -> np.ndarray:
    t = math.radians(angle_deg)
    c, s = math.cos(t), math.sin(t)
    # exact for multiples of 90 degrees
    c, s = (round(c) if abs(c - round(c)) < 1e-15 else c), (round(s) if abs(s - round(s)) < 1e-15 else s)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


# ------------------------------------------------------------------ patterns
def centered(uv, at=(0.0, 0.0)) -> np.ndarray:
    """Translate a polyline so that its bounding-box centre sits at ``at``.

    Args:
      uv: ``(N, 2)`` polyline, mm.
      at: target ``(x, y)`` of the bounding-box centre, mm.

    Returns:
      A new ``(N, 2)`` float64 array, mm.
    """
    arr = _polyline(uv)
    if len(arr) == 0:
        raise JaxplanError("polyline is empty")
    at = _point2("at", at)
    mid = 0.5 * (arr.min(axis=0) + arr.max(axis=0))
    return arr + (at - mid)


def zigzag(spacing, length, width, angle_deg=0.0, center=(0.0, 0.0)) -> np.ndarray:
    """A boustrophedon (zigzag) raster, mm.

    Passes of ``length`` run along the direction at ``angle_deg`` from +x
    (counter-clockwise) and are stacked to its left at ``spacing``:
    ``n_passes = floor(width / spacing + 1e-9) + 1`` passes, so the stack is
    ``(n_passes - 1) * spacing <= width`` wide. Consecutive passes alternate in
    direction and are joined by connectors of length ``spacing``; every corner
    is a right angle (turns ``+pi/2, +pi/2, -pi/2, -pi/2, ...``). The bounding
    box of the un-rotated raster (the rectangle ``length x (n_passes-1)*spacing``)
    is centred on ``center``; since its four corners are vertices, the
    axis-aligned bounding box of the rotated raster is centred there too.

    Args:
      spacing: distance between adjacent passes (line spacing), mm, > 0.
      length: pass length, mm, > 0.
      width: extent across the passes, mm, >= 0.
      angle_deg: pass direction, degrees from +x.
      center: ``(x, y)`` of the bounding-box centre, mm.

    Returns:
      ``(2 * n_passes, 2)`` float64 corner vertices, starting at the beginning
      of the first pass.
    """
    spacing = _finite_positive("spacing", spacing)
    length = _finite_positive("length", length)
    try:
        width = float(width)
        angle = float(angle_deg)
    except (TypeError, ValueError):
        raise JaxplanError("width and angle_deg must be numbers") from None
    if not math.isfinite(width) or width < 0:
        raise JaxplanError(f"width must be a finite length >= 0 mm, got {width!r}")
    if not math.isfinite(angle):
        raise JaxplanError(f"angle_deg must be finite, got {angle_deg!r}")
    center = _point2("center", center)
    n_passes = int(math.floor(width / spacing + 1e-9)) + 1
    if n_passes > MAX_WAYPOINTS // 2:
        raise JaxplanError(f"zigzag would have {n_passes} passes; spacing {spacing} mm is absurdly small for "
                           f"width {width} mm")
    i = np.arange(n_passes)
    y = i * spacing
    start_x = np.where(i % 2 == 0, 0.0, length)
    end_x = length - start_x
    local = np.empty((2 * n_passes, 2))
    local[0::2, 0], local[0::2, 1] = start_x, y
    local[1::2, 0], local[1::2, 1] = end_x, y
    local -= np.array([0.5 * length, 0.5 * y[-1]])
    return local @ _rotation(angle).T + center


def square_spiral(pitch, turns, center=(0.0, 0.0)) -> np.ndarray:
    """A rectilinear square spiral growing outward from ``center``, mm.

    Starts at ``center`` heading +x and turns left (+pi/2) at every corner.
    Arm ``k`` (0-based) has length ``(k // 2 + 1) * pitch``, so parallel
    neighbouring arms are ``pitch`` apart; one full turn is four arms.

    Args:
      pitch: growth per half turn and spacing between neighbouring arms, mm, > 0.
      turns: number of full turns, integer >= 1 (``4 * turns`` arms).
      center: ``(x, y)`` of the start vertex (the spiral centre), mm.

    Returns:
      ``(4 * turns + 1, 2)`` float64 corner vertices.
    """
    pitch = _finite_positive("pitch", pitch)
    try:
        ok = not isinstance(turns, bool) and float(turns).is_integer() and int(turns) >= 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise JaxplanError(f"turns must be a whole number >= 1, got {turns!r}")
    turns = int(turns)
    if 4 * turns + 1 > MAX_WAYPOINTS:
        raise JaxplanError(f"square spiral with {turns} turns is absurdly large")
    center = _point2("center", center)
    k = np.arange(4 * turns)
    lengths = (k // 2 + 1) * pitch
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])[k % 4]
    steps = dirs * lengths[:, None]
    return np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)]) + center


#: The knot on its integer grid (see :func:`knot`): 7 x 7 units, x, y in [-1, 6].
_KNOT_GRID = np.array(
    [
        (-1, 1), (5, 1), (5, 2), (0, 2), (0, 3), (5, 3), (5, 4), (0, 4),  # horizontal weave
        (0, 5), (1, 5),                                                    # top-left ear
        (1, 0), (2, 0), (2, 5), (3, 5), (3, 0), (4, 0), (4, 6),            # vertical weave
        (6, 6), (6, -1), (-1, -1), (-1, 1),                                # outer frame, closed
    ],
    dtype=np.float64,
)


def knot(size=10.0, center=(0.0, 0.0)) -> np.ndarray:
    """A simplified Chinese-knot pattern: one closed, self-crossing rectilinear curve, mm.

    On a 7 x 7 unit grid (x, y in [-1, 6]) the curve traces

    * a horizontal weave: four passes at y = 1, 2, 3, 4 (boustrophedon, ears
      at x = 5 and x = 0 joining them),
    * a top-left ear ``(0, 4) -> (0, 5) -> (1, 5)``,
    * a vertical weave: four passes at x = 1, 2, 3, 4 (boustrophedon, ears at
      y = 0 and y = 5), interlacing the horizontal one in a 4 x 4 grid of
      16 transverse crossings,
    * an outer frame ``(4, 6) -> (6, 6) -> (6, -1) -> (-1, -1) -> (-1, 1)``
      that closes the curve at its start.

    Every turn is exactly +-90 degrees (8 left, 12 right: total turning -2 pi,
    traced clockwise), no two segments overlap, and the curve crosses itself
    only transversally, at the 16 weave crossings. The grid is scaled so that
    the bounding box is ``size x size``, centred on ``center``.

    Args:
      size: side of the bounding box, mm, > 0.
      center: ``(x, y)`` of the bounding-box centre, mm.

    Returns:
      ``(21, 2)`` float64 vertices; the first equals the last (closed).
    """
    size = _finite_positive("size", size)
    center = _point2("center", center)
    return (_KNOT_GRID - 2.5) * (size / 7.0) + center


# ------------------------------------------------------------------ file input
def load_polyline_csv(path) -> np.ndarray:
    """Read a planar polyline from a text file of ``u, v`` rows, mm.

    Rows hold two numbers separated by a comma or whitespace; an optional
    first header line (anything non-numeric) and blank or ``#`` comment lines
    are skipped.

    Returns:
      ``(N, 2)`` float64 vertices as written (consecutive duplicates kept).

    Raises:
      JaxplanError: unreadable file, a row without exactly two numbers, NaN or
      infinite values, or fewer than 2 distinct vertices.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise JaxplanError(f"cannot read polyline file {path}: {exc.__class__.__name__}: {exc}") from None
    rows = []
    first = True
    for lineno, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        tokens = [t for t in text.replace(",", " ").split()]
        try:
            vals = [float(t) for t in tokens]
        except ValueError:
            if first:
                first = False
                continue  # header
            raise JaxplanError(f"{path}:{lineno}: not a number in row {line.strip()!r}") from None
        first = False
        if len(vals) != 2:
            raise JaxplanError(f"{path}:{lineno}: expected 2 values (u, v), got {len(vals)}")
        rows.append(vals)
    uv = np.array(rows, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(uv)):
        raise JaxplanError(f"{path}: polyline has NaN or infinite coordinates")
    if len(np.unique(uv, axis=0)) < 2:
        raise JaxplanError(f"{path}: polyline needs at least 2 distinct vertices, got {len(np.unique(uv, axis=0))}")
    return uv


# ------------------------------------------------------------------ analysis
def _turns_distinct(uv: np.ndarray) -> np.ndarray:
    """Signed turns of a polyline without consecutive duplicates (module convention)."""
    n = len(uv)
    turns = np.zeros(n)
    if n < 3:
        return turns
    d = np.diff(uv, axis=0)
    a, b = d[:-1], d[1:]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = np.einsum("ij,ij->i", a, b)
    turns[1:-1] = np.arctan2(cross, dot)
    if _is_closed(uv):
        a, b = d[-1], d[0]
        turns[-1] = math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])
    return turns


def turn_angles(uv) -> np.ndarray:
    """Signed planar turn at each vertex, radians (+ = left / counter-clockwise).

    Zero at the ends of an open polyline and on straight runs; for a closed
    polyline (first vertex == last) the closing turn is at the last index and
    index 0 is 0. A vertex repeating its predecessor gets 0; the turn is
    measured between distinct neighbours.

    Args:
      uv: ``(N, 2)`` polyline, mm.

    Returns:
      ``(N,)`` float64 turns in ``(-pi, pi]``.
    """
    arr = _polyline(uv)
    distinct, kept = _dedupe(arr)
    out = np.zeros(len(arr))
    out[kept] = _turns_distinct(distinct)
    return out


def pass_runs(uv, tol: float = STRAIGHT_TOL) -> list[tuple[int, int]]:
    """The long straight passes of a zigzag-like polyline.

    The polyline is split at every vertex whose turn exceeds ``tol`` radians
    into maximal straight runs; runs at least half as long as the longest one
    are returned, in path order, as ``(start_vertex, end_vertex)`` index pairs
    into ``uv`` (inclusive). On a zigzag (corner or resampled) these are its
    passes, not its connectors.

    Args:
      uv: ``(N, 2)`` polyline, mm, at least 2 distinct vertices.
      tol: largest turn (radians) still counted as straight.

    Returns:
      List of ``(start, end)`` int pairs with ``start < end``.
    """
    arr = _polyline(uv)
    distinct, kept = _dedupe(arr)
    if len(distinct) < 2:
        raise JaxplanError("polyline needs at least 2 distinct vertices")
    turns = _turns_distinct(distinct)
    breaks = [0] + [i for i in range(1, len(distinct) - 1) if abs(turns[i]) > tol] + [len(distinct) - 1]
    seg = np.linalg.norm(np.diff(distinct, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    runs = [(breaks[j], breaks[j + 1]) for j in range(len(breaks) - 1)]
    lengths = np.array([cum[e] - cum[s] for s, e in runs])
    longest = lengths.max()
    # map back to indices of the input: start at the first copy, end at the first copy too
    return [(int(kept[s]), int(kept[e])) for (s, e), L in zip(runs, lengths) if L >= 0.5 * longest]


def resample(uv, stp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discretise a polyline into waypoints at most ``stp`` apart, keeping every corner.

    Consecutive duplicate vertices are removed first. Each segment of length
    ``L`` is then split into ``ceil(L / stp - 1e-9)`` equal sub-steps, so every
    original vertex is kept exactly (bit for bit) as a waypoint, every step is
    ``<= stp`` (up to the 1e-9 relative tolerance), and the steps sum to the
    path length. A polyline already at that spacing comes back unchanged.

    Args:
      uv: ``(N, 2)`` polyline, mm, at least 2 distinct vertices.
      stp: the preset searching step (paper: ``stp``), mm, > 0 and no larger
        than the path length.

    Returns:
      ``(points (M, 2), steps (M-1,), turns (M,))``: waypoints (mm), chord
      length of each step (mm), and the signed planar turn at each waypoint
      (radians, module convention; 0 at inserted waypoints).

    Raises:
      JaxplanError: bad ``stp``, non-finite coordinates, fewer than 2 distinct
      vertices, ``stp`` larger than the path, or more than 10 million waypoints.
    """
    try:
        step = float(stp)
    except (TypeError, ValueError):
        raise JaxplanError(f"stp must be a number, got {stp!r}") from None
    if not math.isfinite(step) or step <= 0:
        raise JaxplanError(f"stp must be a finite positive step in mm, got {stp!r}")
    arr, _ = _dedupe(_polyline(uv))
    if len(arr) < 2:
        raise JaxplanError("polyline needs at least 2 distinct vertices")
    seg_len = np.linalg.norm(np.diff(arr, axis=0), axis=1)
    total = float(seg_len.sum())
    if step > total * (1 + 1e-12):
        raise JaxplanError(f"stp {step:g} mm is larger than the whole path length {total:g} mm")
    # guard before allocating
    if float(np.sum(seg_len / step)) > MAX_WAYPOINTS:
        raise JaxplanError(f"stp {step:g} mm would give more than {MAX_WAYPOINTS} waypoints for a {total:g} mm path")
    n_sub = np.maximum(np.ceil(seg_len / step - 1e-9), 1).astype(np.int64)
    m = int(n_sub.sum()) + 1
    if m > MAX_WAYPOINTS:
        raise JaxplanError(f"stp {step:g} mm would give {m} waypoints (limit {MAX_WAYPOINTS})")
    corner_turns = _turns_distinct(arr)
    seg_of = np.repeat(np.arange(len(seg_len)), n_sub)
    offs = np.arange(m - 1) - np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
    frac = (offs / n_sub[seg_of])[:, None]
    pts = np.empty((m, 2))
    pts[:-1] = arr[seg_of] + frac * (arr[seg_of + 1] - arr[seg_of])
    corner_idx = np.concatenate([[0], np.cumsum(n_sub)])
    pts[corner_idx] = arr  # exact corners
    turns = np.zeros(m)
    turns[corner_idx] = corner_turns
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return pts, steps, turns


__all__ = [
    "zigzag",
    "square_spiral",
    "knot",
    "load_polyline_csv",
    "resample",
    "turn_angles",
    "pass_runs",
    "centered",
    "MAX_WAYPOINTS",
]
