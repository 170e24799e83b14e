"""Conformal mapping of planar paths onto point clouds (the paper's Section 2.1).

This is the host-side front of the jit-compiled kernels in
:mod:`jaxplan.kernels`: it validates inputs, builds the spatial hash of a
cloud, discretizes planar polylines, pads batches to fixed shapes (so a
second call with same-shaped inputs reuses the compiled walk), runs the walk
and turns device arrays back into :class:`Path` objects with metrics.

Conventions:

* the planar path lives in the cloud's xy plane; ``SP_0`` is the surface point
  vertically above/below ``P_0`` and the start direction is the planar start
  direction projected onto the tangent plane;
* all lengths are millimetres; turns are radians, positive to the left
  (counter-clockwise seen from the normal's side);
* normals point away from the tissue (the side the cloud's normals face, or
  the cloud's ``up``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import metrics as _metrics
from . import patterns
from .cloud import PointCloud
from .errors import JaxplanError
from .kernels import walk as walk_kernel
from .surface_index import (  # noqa: F401  (the index and the surface queries, re-exported)
    CAPS, K_SURFACE, MAX_CAP, SLOTS, SurfaceIndex, SurfaceQuery, _bucket, _up_of, as_index,
    distance_to_surface, project_vertical, snap,
)

#: Points per ROI that the paper's Eq. (5) aims for: density * stp * stp/2 = 20.
ROI_POINTS = 20.0


def auto_stp(density: float) -> float:
    """Eq. (5): the step ``stp`` (mm) for which ``density * stp * stp / 2 = 20``.

    Args:
      density: surface density of the cloud, points per mm^2.
    """
    if not (density > 0 and math.isfinite(density)):
        raise JaxplanError(f"cannot derive stp from density {density!r}")
    return math.sqrt(2.0 * ROI_POINTS / density)


# --------------------------------------------------------------------------- walking
#: Steps per compiled walk call: long paths run as several calls of one compiled shape.
CHUNK = 64


@partial(jax.jit, static_argnames=("cap",))
def _walk_chunk(grid, cap, state, turns, steps, r_pts, r_normals, r_dirs, r_ok):
    def one(st, t, s, rp, rn, rd, ro):
        return walk_kernel.walk(grid, cap, st, walk_kernel.StepInput(t, s, rp, rn, rd, ro))

    return jax.vmap(one)(state, turns, steps, r_pts, r_normals, r_dirs, r_ok)


@dataclass
class Walk:
    """Result of :func:`walk`: waypoints per pass, start included (index 0).

    ``points (B, L + 1, 3)`` and ``normals`` in mm / unit vectors, ``valid (B, L + 1)``,
    ``segment (B, L + 1)`` (increments where a walk restarted after a gap) and
    ``roi_count (B, L + 1)`` (ROI points used for each step's quadric; 0 at the start).
    """

    points: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    segment: np.ndarray
    roi_count: np.ndarray


def walk(index: SurfaceIndex, starts, start_dirs, turns, steps, start_normals=None, restart=None) -> Walk:
    """Walk ``B`` passes over the surface together (``vmap`` of a ``lax.scan``).

    Args:
      index: the surface (steps must not exceed ``index.max_step``).
      starts: ``(B, 3)`` start points on the surface, mm (from :func:`snap` or
        :func:`project_vertical`).
      start_dirs: ``(B, 3)`` start directions (made tangent).
      turns: ``(B, L)`` signed turn (rad) taken at the start of each step; the
        angle at waypoint ``j`` is driven to ``pi - |turns[:, j]|`` on that side.
      steps: ``(B, L)`` chord length of each step, mm; 0 marks padding.
      start_normals: ``(B, 3)`` normals at the starts (default: from :func:`snap`).
      restart: optional ``(points (B, L, 3), normals, dirs, ok (B, L))`` telling where
        a walk that left the cloud resumes (used by :func:`map_path` to split at gaps).
    Returns:
      :class:`Walk`. A walk that leaves the cloud stops there (``valid`` False).
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    b = len(starts)
    dirs = np.broadcast_to(np.asarray(start_dirs, dtype=np.float64), (b, 3))
    turns = np.asarray(turns, dtype=np.float64).reshape(b, -1)
    steps = np.asarray(steps, dtype=np.float64).reshape(b, -1)
    if turns.shape != steps.shape:
        raise JaxplanError(f"turns {turns.shape} and steps {steps.shape} must have the same shape")
    if not (np.all(np.isfinite(steps)) and np.all(steps >= 0)):
        raise JaxplanError("steps must be finite and non-negative")
    if steps.max(initial=0.0) > index.max_step * (1 + 1e-6):
        raise JaxplanError(f"step {steps.max():g} mm exceeds the index's maximum {index.max_step:g} mm")
    if start_normals is None:
        _, start_normals, _ = snap(index, starts)
    start_normals = np.broadcast_to(np.asarray(start_normals, dtype=np.float64), (b, 3))
    length = steps.shape[1]
    lp, bp = int(math.ceil(length / CHUNK)) * CHUNK, _bucket(b, 1)

    def pad(a, fill=0.0):
        out = np.full((bp, lp) + a.shape[2:], fill, dtype=np.float64)
        out[:b, :length] = a
        return out

    if restart is None:
        r_pts = np.zeros((b, length, 3))
        r_n = np.tile([0.0, 0.0, 1.0], (b, length, 1))
        r_d = np.tile([1.0, 0.0, 0.0], (b, length, 1))
        r_ok = np.zeros((b, length), bool)
    else:
        r_pts, r_n, r_d, r_ok = restart
    padb = lambda a: np.concatenate([a, np.repeat(a[:1], bp - b, axis=0)]) if bp > b else a
    o = index.origin
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    s0 = f32(padb(starts - o))
    d0 = f32(padb(dirs))
    state = walk_kernel.State(
        point=s0, direction=d0, normal=f32(padb(start_normals)), previous=s0 - d0,
        has_previous=jnp.zeros(bp, bool), alive=jnp.ones(bp, bool), segment=jnp.zeros(bp, jnp.int32),
    )
    inputs = [pad(turns), pad(steps), pad(r_pts - o), pad(r_n), pad(r_d), pad(r_ok, False).astype(bool)]
    chunks = []
    for c0 in range(0, lp, CHUNK):
        sl = [x[:, c0:c0 + CHUNK] for x in inputs]
        state, outs = _walk_chunk(index.grid, index.cap, state, *(f32(x) for x in sl[:5]), jnp.asarray(sl[5]))
        chunks.append(outs)
    out = [np.concatenate([np.asarray(c[i]) for c in chunks], axis=1) for i in range(5)]
    pts, nrm, val, seg, cnt = (np.asarray(a) for a in out)
    pts = pts[:b, :length].astype(np.float64) + o
    nrm = nrm[:b, :length].astype(np.float64)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-30)
    val = val[:b, :length] & np.all(np.isfinite(pts), axis=-1)
    seg = seg[:b, :length]
    cnt = cnt[:b, :length]
    cat = lambda first, rest: np.concatenate([first[:, None], rest], axis=1)
    return Walk(
        points=cat(starts, pts),
        normals=cat(start_normals, nrm),
        valid=cat(np.ones(b, bool), val),
        segment=cat(np.zeros(b, np.int64), seg.astype(np.int64)),
        roi_count=cat(np.zeros(b, np.int64), cnt.astype(np.int64)),
    )


# ------------------------------------------------------------------------- map_path
@dataclass
class Path:
    """A mapped path: waypoints on the surface with normals and metrics.

    Attributes:
      points: ``(M, 3)`` waypoints, mm (only waypoints on the cloud).
      normals: ``(M, 3)`` unit surface normals (away from the tissue; the nozzle
        axis is ``-normals``).
      segment: ``(M,)`` segment id; it increments where the path was split
        because the planar path crossed a gap or edge of the cloud.
      source: ``(M,)`` index of each waypoint's planar waypoint in ``planar``.
      planar: ``(P, 2)`` the discretized planar path (mm).
      steps: ``(P - 1,)`` target chord length of each planar step (mm).
      turns: ``(P,)`` signed planar turn at each planar waypoint (rad).
      method: ``"conformal"`` or ``"projection"``.
      stp: the step the planar path was discretized at (mm).
      metrics: see :func:`jaxplan.metrics.path_metrics`.
      gaps: one dict per run of planar waypoints that did not map (where the
        walk left the cloud): planar index range and the last mapped point.
    """

    points: np.ndarray
    normals: np.ndarray
    segment: np.ndarray
    source: np.ndarray
    planar: np.ndarray
    steps: np.ndarray
    turns: np.ndarray
    method: str
    stp: float
    metrics: dict = field(default_factory=dict)
    gaps: list = field(default_factory=list)

    @property
    def n_segments(self) -> int:
        return int(len(np.unique(self.segment))) if len(self.segment) else 0


def resolve_stp(cloud: PointCloud, stp) -> float:
    """``stp`` as a float in mm: a positive number, or ``"auto"`` for Eq. (5).

    Rejects non-positive, non-finite and absurd values (larger than half the
    cloud's extent, or below a tenth of its point spacing).
    """
    if isinstance(stp, str):
        if stp.strip().lower() != "auto":
            try:
                stp = float(stp)
            except ValueError:
                raise JaxplanError(f"stp must be a number of mm or 'auto', got {stp!r}") from None
        else:
            return auto_stp(SurfaceQuery.of(cloud).density)
    try:
        stp = float(stp)
    except (TypeError, ValueError):
        raise JaxplanError(f"stp must be a number of mm or 'auto', got {stp!r}") from None
    if not math.isfinite(stp) or stp <= 0:
        raise JaxplanError(f"stp must be a finite positive length in mm, got {stp!r}")
    extent = float(np.ptp(cloud.points, axis=0).max())
    if stp > 0.5 * extent:
        raise JaxplanError(f"stp {stp:g} mm is absurd for a cloud {extent:.3g} mm across")
    return stp


def check_density(cloud_or_index, stp: float) -> None:
    """Refuse a step too small for the cloud: fewer than 6 points expected in the fully grown ROI."""
    q = SurfaceQuery.of(cloud_or_index)
    g = max(walk_kernel.GROWTH)
    expected = q.density * (g * stp) * (0.5 * g * stp)
    if expected < walk_kernel.MIN_ROI:
        raise JaxplanError(
            f"cloud too sparse for a quadric fit at stp {stp:.4g} mm: {q.density:.3g} points/mm^2 gives "
            f"{expected:.1f} points in the largest ROI (need {walk_kernel.MIN_ROI}); use stp >= "
            f"{walk_kernel.min_step(q.density):.3g} mm or 'auto' ({auto_stp(q.density):.3g} mm)"
        )


def map_path(cloud, uv, stp="auto", method: str = "conformal", on_gap: str = "split", index=None):
    """Map planar polyline(s) onto the surface of ``cloud``.

    Args:
      cloud: a :class:`PointCloud` (mm).
      uv: ``(N, 2)`` planar polyline in the cloud's xy plane (mm), or a list of
        them to plan together (one batched walk).
      stp: step length in mm, or ``"auto"`` (Eq. 5: ``density * stp * stp / 2 = 20``).
        The polyline is resampled at ``stp`` keeping its corners.
      method: ``"conformal"`` (the paper's optimization-based mapping) or
        ``"projection"`` (the baseline: vertical drop of every planar waypoint).
      on_gap: ``"split"`` (default) resumes after a gap in the cloud at the
        vertical projection of the next planar waypoint over it, as a new
        segment; ``"stop"`` ends the path where it first leaves the cloud.
      index: an optional prebuilt :class:`SurfaceIndex` of ``cloud``.
    Returns:
      A :class:`Path`, or a list of them when ``uv`` is a list.
    """
    t0 = time.perf_counter()
    if method not in ("conformal", "projection"):
        raise JaxplanError(f"method must be 'conformal' or 'projection', got {method!r}")
    if on_gap not in ("split", "stop"):
        raise JaxplanError(f"on_gap must be 'split' or 'stop', got {on_gap!r}")
    if isinstance(cloud, SurfaceIndex):
        index, cloud = cloud, cloud.cloud
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud))
    batch = isinstance(uv, (list, tuple))
    polylines = list(uv) if batch else [uv]
    if not polylines:
        raise JaxplanError("no polylines given")
    stp = resolve_stp(cloud, stp)
    check_density(cloud, stp)
    index = as_index(index if index is not None else cloud, stp)
    resampled = [patterns.resample(p, stp) for p in polylines]

    projections = []
    for k, (pts2, steps, turns) in enumerate(resampled):
        p3, n3, ok = project_vertical(index, pts2)
        if not ok.any():
            raise JaxplanError(
                f"pattern{'' if not batch else f' {k}'} lies outside the cloud: none of its "
                f"{len(pts2)} waypoints is over the cloud's xy footprint"
            )
        projections.append((p3, n3, ok))

    if method == "projection":
        paths = _map_projected(cloud, resampled, projections, stp)
    else:
        paths = _map_conformal(index, cloud, resampled, projections, on_gap, stp)
    elapsed = time.perf_counter() - t0
    for p in paths:
        p.metrics["time_s"] = elapsed / len(paths)
    return paths if batch else paths[0]


def _map_projected(cloud, resampled, projections, stp) -> list:
    """The baseline: every planar waypoint dropped onto the surface (segments where it leaves the cloud)."""
    paths = []
    for (pts2, steps, turns), (p3, n3, ok) in zip(resampled, projections):
        seg = np.cumsum(np.r_[0, (~ok[1:] & ok[:-1]) | (ok[1:] & ~ok[:-1])])[ok]
        seg = np.unique(seg, return_inverse=True)[1]
        paths.append(_finish(cloud, pts2, steps, turns, p3[ok], n3[ok], seg, np.flatnonzero(ok), "projection", stp))
    return paths


def _map_conformal(index, cloud, resampled, projections, on_gap, stp) -> list:
    """The conformal walk of every resampled polyline, all in one batched walk."""
    paths = []
    starts, sdirs, snorms, tlist, slist, rlist = [], [], [], [], [], []
    firsts = []
    for (pts2, steps, turns), (p3, n3, ok) in zip(resampled, projections):
        first = int(np.argmax(ok))
        firsts.append(first)
        d2 = np.diff(pts2, axis=0)
        d3 = np.c_[d2, np.zeros(len(d2))]
        starts.append(p3[first])
        snorms.append(n3[first])
        sdirs.append(d3[first])
        # step j goes from planar waypoint first+j to first+j+1
        tl = turns[first:-1].copy()
        tl[0] = 0.0
        tlist.append(tl)
        slist.append(steps[first:])
        nxt = slice(first + 1, None)
        rok = ok[nxt] if on_gap == "split" else np.zeros(len(ok) - first - 1, bool)
        rlist.append((p3[nxt], n3[nxt], d3[first:], rok))
    length = max(len(s) for s in slist)

    def stack(items, fill, shape=()):
        out = np.full((len(items), length) + shape, fill, dtype=np.float64)
        for i, a in enumerate(items):
            out[i, : len(a)] = a
        return out

    r = (
        stack([x[0] for x in rlist], 0.0, (3,)),
        stack([x[1] for x in rlist], 0.0, (3,)),
        stack([x[2] for x in rlist], 0.0, (3,)),
        stack([x[3] for x in rlist], 0.0).astype(bool),
    )
    res = walk(index, np.array(starts), np.array(sdirs), stack(tlist, 0.0), stack(slist, 0.0), np.array(snorms), r)
    for i, ((pts2, steps, turns), first) in enumerate(zip(resampled, firsts)):
        m = len(pts2) - first
        valid = res.valid[i, :m]
        src = np.arange(first, len(pts2))[valid]
        seg = np.unique(res.segment[i, :m][valid], return_inverse=True)[1]
        paths.append(
            _finish(cloud, pts2, steps, turns, res.points[i, :m][valid], res.normals[i, :m][valid], seg, src,
                    "conformal", stp)
        )
    return paths


def _finish(cloud, planar, steps, turns, pts, nrm, seg, src, method, stp) -> Path:
    gaps = []
    mapped = np.zeros(len(planar), bool)
    mapped[src] = True
    i = 0
    while i < len(planar):
        if not mapped[i]:
            j = i
            while j < len(planar) and not mapped[j]:
                j += 1
            before = np.flatnonzero(src < i)
            last = pts[before[-1]].tolist() if len(before) else None
            gaps.append({"planar_from": int(i), "planar_to": int(j - 1), "last_point": last,
                         "planar_uv": planar[i].tolist()})
            i = j
        else:
            i += 1
    path = Path(points=pts, normals=nrm, segment=np.asarray(seg, np.int64), source=np.asarray(src, np.int64),
                planar=planar, steps=steps, turns=turns, method=method, stp=float(stp), gaps=gaps)
    path.metrics = _metrics.path_metrics(path, distance_to_surface(pts, cloud) if cloud is not None else None)
    return path
