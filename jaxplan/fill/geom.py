"""Small polyline helpers of the fill stages (lengths in mm): arc-length sampling, bisection onto a
level, runs of a mask, Ramer-Douglas-Peucker simplification, subdivision."""

from __future__ import annotations

import math

import numpy as np


def arc_points(pts, valid, spacing, first_k):
    """Points at arc length k * spacing (k >= first_k) along a walked polyline, with tangents."""
    p = pts[valid]
    if len(p) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    ks = np.arange(first_k, int(math.floor(s[-1] / spacing + 1e-6)) + 1)
    if len(ks) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), ks
    t = np.minimum(ks * spacing, s[-1])
    j = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(p) - 2)
    a = (t - s[j]) / np.maximum(seg[j], 1e-12)
    q = p[j] + (p[j + 1] - p[j]) * a[:, None]
    tang = p[j + 1] - p[j]
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    return q, tang, ks


def bisect(region_sdf, a, b, level, iters=24):
    """Points on segments a->b (a inside: sdf >= level, b outside) where sdf = level."""
    lo = np.zeros(len(a))
    hi = np.ones(len(a))
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        p = a + (b - a) * mid[:, None]
        ins = region_sdf(p) >= level
        lo = np.where(ins, mid, lo)
        hi = np.where(ins, hi, mid)
    return a + (b - a) * lo[:, None]


def runs(mask):
    """(start, end) index pairs (end exclusive) of True runs."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def simplify(poly: np.ndarray, tol: float, max_len: float) -> np.ndarray:
    """Indices of the vertices kept by Ramer-Douglas-Peucker simplification (mm).

    A dropped vertex lies within ``tol`` of the chord that replaces it, and
    no kept chord is longer than ``max_len`` (the ends are always kept).
    (:func:`simplify_all` of one polyline.)
    """
    return simplify_all([poly], [tol], [max_len])[0]


def simplify_all(polys, tols, max_lens) -> list:
    """:func:`simplify` of every polyline of ``polys`` (each its own ``tol`` and ``max_len``, mm) in one
    array program: the kept indices of each.

    The recursion runs breadth first: every pending chord of a round, of every polyline, is tested
    together (a chord's split depends on its own vertices alone, so each kept set is the depth-first
    one of its polyline alone).
    """
    polys = [np.asarray(q) for q in polys]
    if not polys:
        return []
    sizes = np.array([len(q) for q in polys], np.int64)
    first_of = np.cumsum(sizes) - sizes
    poly = np.concatenate(polys)
    keep = np.zeros(len(poly), bool)
    keep[first_of[sizes > 0]] = True
    keep[(first_of + sizes - 1)[sizes > 0]] = True
    tol_of = np.repeat(np.asarray(tols, dtype=np.float64), sizes)  # per vertex: a chord takes its first's
    len_of = np.repeat(np.asarray(max_lens, dtype=np.float64), sizes)
    lo, hi = first_of[sizes > 0], (first_of + sizes - 1)[sizes > 0]
    while len(lo):
        wide = hi - lo >= 2
        lo, hi = lo[wide], hi[wide]
        if not len(lo):
            break
        a, b = poly[lo], poly[hi]
        ab = b - a
        L = np.hypot(ab[:, 0], ab[:, 1])
        n = hi - lo - 1  # interior vertices of each chord
        seg = np.repeat(np.arange(len(lo)), n)
        idx = np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n) + lo[seg] + 1
        x, y = poly[idx, 0], poly[idx, 1]
        ax, ay = a[seg, 0], a[seg, 1]
        flat = L[seg] > 0
        d = np.where(flat, np.abs(ab[seg, 0] * (y - ay) - ab[seg, 1] * (x - ax)) / np.where(flat, L[seg], 1.0),
                     np.hypot(x - ax, y - ay))
        first = np.cumsum(n) - n
        top = np.maximum.reduceat(d, first)
        hit = np.flatnonzero(d == top[seg])
        _, at = np.unique(seg[hit], return_index=True)  # the first farthest vertex of each chord
        k = hit[at] - first
        far = top > tol_of[lo]
        split = far | (L > len_of[lo])
        m = np.where(far, lo + 1 + k, (lo + hi) // 2)[split]
        keep[m] = True
        lo, hi = np.r_[lo[split], m], np.r_[m, hi[split]]
    kept = np.flatnonzero(keep)
    return [part - f for part, f in zip(np.split(kept, np.searchsorted(kept, first_of[1:])), first_of)]


def subdivide(lines, tags, step):
    """Points ``(u, v, tag)`` along 2-D polylines, every ``step`` or closer (vertices included)."""
    if not lines:
        return np.zeros((0, 3))
    P = np.concatenate(lines)
    T = np.concatenate([np.full(len(q), t, dtype=np.float64) for q, t in zip(lines, tags)])
    last = np.cumsum([len(q) for q in lines]) - 1
    a = np.setdiff1d(np.arange(len(P) - 1), last)  # segments within a polyline
    n = np.maximum(np.ceil(np.linalg.norm(P[a + 1] - P[a], axis=1) / step).astype(int), 1)
    seg = np.repeat(a, n)
    f = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    mid = P[seg] + f[:, None] * (P[seg + 1] - P[seg])
    return np.r_[np.c_[mid, T[seg]], np.c_[P[last], T[last]]]
