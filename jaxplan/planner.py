"""Conformal mapping of planar paths onto point clouds (the paper's Section 2.1): the host-side front of
:mod:`jaxplan.kernels` (docs/method.md, *How the planner works*).

It checks inputs, discretizes planar polylines, pads batches to fixed shapes (a second call with same-shaped
inputs reuses the compiled walk), runs the walk and turns its arrays into :class:`Path` objects with metrics.
The planar path lives in the cloud's xy plane; lengths in mm, turns in radians (positive to the left seen from
the normal's side); normals point away from the tissue.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np

from . import _xla
from . import patterns
from .cloud import PointCloud
from .config import MapConfig, resolve
from .aot import aot
from .errors import JaxplanError
from .mapped import Path, distances, finish, with_metrics  # noqa: F401  (Path re-exported)
from .kernels import neighbors
from .kernels import step as step_kernel
from .kernels import walk as walk_kernel
from .surface_index import (  # noqa: F401  (the index and the surface queries, re-exported)
    CAPS, HIT_BLOCK, K_SURFACE, MAX_CAP, NEAR_SPACINGS, ROI_FALLBACK_POINTS, SLOTS, SurfaceIndex, SurfaceQuery,
    as_index, bucket, on_device, distance_to_surface, walk_params, project_vertical, roi_length, snap,
)

#: The walking methods (``projection`` is the baseline that does not walk).
METHODS = ("conformal", "geodesic", "projection")
#: Step solvers: the exact multisection, or the augmented Lagrangian of kernels/al.py.
SOLVERS = ("exact", "al")
#: Gap causes reported in :attr:`Path.gaps` (see :func:`gap_cause`).
GAP_CAUSES = ("edge", "hole", "fit_failed", "constraint")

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
#: Steps one compiled walk call holds, whatever the path's length: only a shorter path's real steps run (a
#: ``while_loop``), a longer one runs as several calls (the state carried over); one compiled shape.
CHUNK = 512


#: How many times the points a cloud's mean density puts in the ROI's box (:func:`kernels.walk.roi_box`)
#: the walk's packed candidates hold (:func:`roi_slots`); a step with more redoes the walk unpacked.
ROI_SLACK = 2.0


def roi_slots(grid, density: float, length: float):
    """``grid`` with the walk's ROI candidates packed into ``M`` slots (``Grid.roi_slots``): the smallest of
    ``SLOTS`` holding :data:`ROI_SLACK` times the points the box of an ROI of unit length ``length`` mm holds at
    ``density`` points/mm², plus 16 (unpacked where that is over two thirds of its ``K`` slots). The same points
    (outside the box a point weighs 0); where a box holds more, :func:`walk` walks again unpacked."""
    k = grid.slots.shape[0]
    need = ROI_SLACK * density * walk_kernel.box_area(length) + 16
    m = next((s for s in SLOTS if s >= need), None)
    if m is None or 3 * m > 2 * k:
        return grid._replace(roi_slots=None)
    return grid._replace(roi_slots=_slot_ids(m))


@cache
def _slot_ids(m: int) -> jax.Array:
    """``0 .. m - 1`` on the device (one array per size, not one per walk)."""
    return on_device(np.arange(m), np.int32)


def _cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # (not Linux)
        return max(1, os.cpu_count() or 1)


def passes_apart(b: int) -> bool:
    """Whether :func:`walk` walks a batch of ``b`` passes as single passes on :func:`_cores` threads rather than
    one batched (``vmap``) walk: on a CPU with jaxplan's XLA option (:mod:`jaxplan._xla`), where a single pass is
    one kernel on its calling thread (faster there, BENCHMARKS.md issue 17; each its walk alone bit for bit)."""
    return b > 1 and _xla.in_effect() and jax.default_backend() == "cpu"


#: The walk's arithmetic (:func:`walk`'s ``precision``).
PRECISIONS = ("float32", "float64")


#: The walk's step, jitted (``inline``: no call in the compiled module) only so that the loop's body reuses the
#: trace ``eval_shape`` made of it.
_traced_step = jax.jit(step_kernel.walk_step, static_argnums=(1, 6, 7, 10, 11), inline=True)


@aot("walk_chunk", static_argnames=("cap", "method", "step_solver", "batched", "inline"))
def walk_chunk(grid, state, turns, steps, r_pts, r_normals, r_dirs, r_ok, n, roi_min, near, tangent_r,
                constraints=None, *, cap, method="conformal", step_solver="exact", batched=True, inline=False):
    """The first ``n`` steps of every pass (inputs ``(B, Lp, ...)``), one ``while_loop`` on the device.

    ``batched=False`` (a single pass) runs it without ``vmap``: each fallback ROI (a ``lax.cond``) computed only
    where needed, other float32 roundings than the batch's (~1e-5 mm apart: XLA's FMA contraction follows the
    fusion). A batched walk writes its heading loops out (:func:`kernels.step.heading`'s ``unroll``) and reads
    :func:`kernels.neighbors.batchable`'s grid. ``inline`` (a single pass under :mod:`jaxplan._xla`): the fits
    written for one loop kernel (:func:`kernels.quadric.fit`).
    """

    if batched:  # (the occupied cells' laid-out gather's lax.cond would run both branches for every row)
        grid = neighbors.batchable(grid)

    def one(st, t, s, rp, rn, rd, ro):
        inp = walk_kernel.StepInput(t, s, rp, rn, rd, ro)
        step = lambda st, i: _traced_step(grid, cap, st, jax.tree_util.tree_map(lambda a: a[i], inp), roi_min, near,
                                          method, step_solver, tangent_r, constraints, inline, batched)
        shapes = jax.eval_shape(step, st, 0)[1]  # (traces the step: the loop's body below reuses that trace)
        outs = tuple(jnp.zeros(t.shape[:1] + o.shape, o.dtype) for o in shapes)

        def body(carry):
            i, st, outs = carry
            st, o = step(st, i)
            return i + 1, st, tuple(a.at[i].set(v) for a, v in zip(outs, o))

        _, st, outs = jax.lax.while_loop(lambda c: c[0] < n, body, (jnp.int32(0), st, outs))
        return st, outs

    args = (state, turns, steps, r_pts, r_normals, r_dirs, r_ok)
    if batched:
        return jax.vmap(one)(*args)
    st, outs = one(*jax.tree_util.tree_map(lambda a: a[0], args))
    return jax.tree_util.tree_map(lambda a: a[None], (st, outs))


def _check_walk(index, turns, steps, method, solver, precision) -> None:
    """One clear error for :func:`walk`'s bad arguments."""
    if turns.shape != steps.shape:
        raise JaxplanError(f"turns {turns.shape} and steps {steps.shape} must have the same shape")
    if not (np.all(np.isfinite(steps)) and np.all(steps >= 0)):
        raise JaxplanError("steps must be finite and non-negative")
    if method not in ("conformal", "geodesic"):
        raise JaxplanError(f"walk method must be 'conformal' or 'geodesic', got {method!r}")
    if solver not in SOLVERS:
        raise JaxplanError(f"step solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if precision not in PRECISIONS:
        raise JaxplanError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if steps.max(initial=0.0) > index.max_step * (1 + 1e-6):
        raise JaxplanError(f"step {steps.max():g} mm exceeds the index's maximum {index.max_step:g} mm")


@dataclass
class Walk:
    """Result of :func:`walk`: waypoints per pass ``(B, L + 1, ...)``, the start at index 0."""

    points: np.ndarray  # (B, L + 1, 3) mm
    normals: np.ndarray  # (B, L + 1, 3) unit
    valid: np.ndarray  # (B, L + 1)
    segment: np.ndarray  # (B, L + 1) increments where a walk restarted after a gap
    roi_count: np.ndarray  # (B, L + 1) ROI points of each step's quadric (0 at the start)
    cause: np.ndarray  # (B, L + 1) why the step to each waypoint failed (kernels.walk.OK, 0, where it did not)
    repacked: bool = False  # walked again unpacked (:func:`roi_slots`; the same result)


def _as_walk(out, starts, start_normals, o, length: int, repacked: bool) -> Walk:
    """:class:`Walk` of the device walk's outputs ``out`` (padded), the starts prepended, in mm."""
    b = len(starts)
    pts, nrm, val, seg, cnt, why = (np.asarray(a)[:b, :length] for a in out[:6])
    pts = pts.astype(np.float64) + o
    nrm = nrm.astype(np.float64)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-30)
    val = val & np.all(np.isfinite(pts), axis=-1)
    cat = lambda first, rest: np.concatenate([first[:, None], rest], axis=1)
    zero = np.zeros(b, np.int64)
    return Walk(points=cat(starts, pts), normals=cat(start_normals, nrm), valid=cat(np.ones(b, bool), val),
                segment=cat(zero, seg.astype(np.int64)), roi_count=cat(zero, cnt.astype(np.int64)),
                cause=cat(zero, why.astype(np.int64)), repacked=repacked)


def _walk_inputs(starts, dirs, normals, turns, steps, restart, o, bp: int, lp: int, real):
    """:func:`walk`'s device inputs, ``bp`` passes of ``lp`` steps (padded), in numpy of the walk's precision
    ``real`` (the same roundings as on the device; put there as they are: no eager JAX op): the start
    :class:`kernels.walk.State` as ``(array, dtype)`` pairs, and the per-step inputs of :func:`walk_chunk`."""
    b, length = steps.shape

    def pad(a, fill=0.0, dtype=real):
        out = np.full((bp, lp) + a.shape[2:], fill, dtype=dtype)
        out[:b, :length] = a
        return out

    if restart is None:
        restart = (np.zeros((b, length, 3)), np.tile([0.0, 0.0, 1.0], (b, length, 1)),
                   np.tile([1.0, 0.0, 0.0], (b, length, 1)), np.zeros((b, length), bool))
    r_pts, r_n, r_d, r_ok = restart
    padb = lambda a: np.concatenate([a, np.repeat(a[:1], bp - b, axis=0)]) if bp > b else a
    s0 = np.asarray(padb(starts - o), real)
    d0 = np.asarray(padb(dirs), real)
    state = walk_kernel.State(
        point=(s0, real), direction=(d0, real), normal=(padb(normals), real), previous=(s0 - d0, real),
        has_previous=(np.zeros(bp), bool), alive=(np.ones(bp), bool), segment=(np.zeros(bp), np.int32))
    return state, [pad(turns), pad(steps), pad(r_pts - o), pad(r_n), pad(r_d), pad(r_ok, False, bool)]


def walk(index: SurfaceIndex, starts, start_dirs, turns, steps, start_normals=None, restart=None,
         method: str = "conformal", adaptive: bool = True, solver: str = "exact", constraints=None,
         precision: str = "float32") -> Walk:
    """Walk ``B`` passes over the surface together: one batched walk (``vmap`` of the step's ``while_loop``), or,
    on a CPU with jaxplan's XLA option, the passes apart on a thread per core (:func:`passes_apart`).

    Args:
      index: the surface (steps must not exceed ``index.max_step``).
      starts: ``(B, 3)`` start points on the surface, mm (from :func:`snap` or :func:`project_vertical`).
      start_dirs: ``(B, 3)`` start directions (made tangent).
      turns: ``(B, L)`` signed turn (rad) taken at the start of each step; the
        angle at waypoint ``j`` is driven to ``pi - |turns[:, j]|`` on that side.
      steps: ``(B, L)`` chord length of each step, mm; 0 marks padding.
      start_normals: ``(B, 3)`` normals at the starts (default: from :func:`snap`).
      restart: optional ``(points (B, L, 3), normals, dirs, ok (B, L))``: where a walk that left the cloud
        resumes (:func:`map_path` splits at gaps).
      method: ``"conformal"`` (Eq. 4) or ``"geodesic"`` (the planar turn in the tangent plane).
      adaptive: the fallback ROI, the off-cloud tolerance and the tangent plane's radius of
        :func:`walk_params`; False: the paper's ROI only.
      constraints: with ``solver="al"``, a :class:`kernels.al.Constraints` (relative to ``index.origin``).
      precision: ``"float32"`` or ``"float64"`` (the walk's arithmetic under ``jax.enable_x64`` for this call;
        the cloud's points stay float32): float32 rounds with XLA's fusion (a pass alone, in a batch, on another
        device: ~1e-5 mm apart), float64 agrees to ~1e-13 mm.
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    b = len(starts)
    dirs = np.broadcast_to(np.asarray(start_dirs, dtype=np.float64), (b, 3))
    turns = np.asarray(turns, dtype=np.float64).reshape(b, -1)
    steps = np.asarray(steps, dtype=np.float64).reshape(b, -1)
    _check_walk(index, turns, steps, method, solver, precision)
    q = SurfaceQuery.of(index)  # cached on the cloud
    roi_min, near, tangent_r = walk_params(q, index.cell, adaptive)
    if start_normals is None:
        _, start_normals, _ = snap(index, starts)
    start_normals = np.broadcast_to(np.asarray(start_normals, dtype=np.float64), (b, 3))
    length, chunk = steps.shape[1], CHUNK
    apart = passes_apart(b)
    lp, bp = int(math.ceil(length / chunk)) * chunk, (b if apart else 1 << (b - 1).bit_length())

    real = np.float64 if precision == "float64" else np.float32

    state, inputs = _walk_inputs(starts, dirs, start_normals, turns, steps, restart, index.origin, bp, lp, real)
    wide = (lambda: jax.enable_x64(True)) if precision == "float64" else contextlib.nullcontext
    extra = {} if constraints is None else {"constraints": constraints}

    def rows(grid, sel, batched, inline):
        """The walk of the passes ``sel`` (a slice), chunk after chunk: its 7 outputs as numpy arrays."""
        with wide():  # (a context of this thread: each of the passes' threads enters its own)
            st = walk_kernel.State(*(np.asarray(a[sel], dt) for a, dt in state))  # (placed by walk_chunk's call)
            chunks = []
            for c0 in range(0, lp, chunk):
                sl = [x[sel, c0:c0 + chunk] for x in inputs]
                st, outs = walk_chunk(grid, st, *sl, np.int32(min(chunk, length - c0)), real(roi_min), real(near),
                                       real(tangent_r), cap=index.cap, method=method, step_solver=solver,
                                       batched=batched, inline=inline, **extra)
                chunks.append(outs)
            return [np.concatenate([np.asarray(c[i]) for c in chunks], axis=1) for i in range(7)]

    def run(grid):
        if not apart:
            return rows(grid, slice(None), bp > 1, bp == 1 and _xla.in_effect())
        pool = ThreadPoolExecutor(min(_cores(), b))  # each pass its own one-kernel walk, the cores busy
        try:
            parts = list(pool.map(lambda i: rows(grid, slice(i, i + 1), False, True), range(b)))
        finally:  # (Ctrl-C or an error: the passes not yet started are dropped, not walked)
            pool.shutdown(wait=True, cancel_futures=True)
        return [np.concatenate([p[i] for p in parts]) for i in range(7)]

    with wide():
        grid = roi_slots(index.grid, q.density, max(float(steps.max(initial=0.0)), roi_min))
    out = run(grid)
    repacked = bool(grid.roi_slots is not None and out[6].any())
    if repacked:  # some ROI's box held more points than its slots: walk again with all of them
        out = run(grid._replace(roi_slots=None))
    return _as_walk(out, starts, start_normals, index.origin, length, repacked)


# ------------------------------------------------------------------------- map_path
def resolve_stp(cloud: PointCloud, stp) -> float:
    """``stp`` as a float in mm: a positive number, or ``"auto"`` for Eq. (5); non-positive, non-finite and
    absurd values (over half the cloud's extent) are refused."""
    if isinstance(stp, str) and stp.strip().lower() == "auto":
        return auto_stp(SurfaceQuery.of(cloud).density)
    try:
        stp = float(stp)
    except (TypeError, ValueError):
        raise JaxplanError(f"stp must be a number of mm or 'auto', got {stp!r}") from None
    if not math.isfinite(stp) or stp <= 0:
        raise JaxplanError(f"stp must be a finite positive length in mm, got {stp!r}")
    extent = float(cloud.extent.max())
    if stp > 0.5 * extent:
        raise JaxplanError(f"stp {stp:g} mm is absurd for a cloud {extent:.3g} mm across")
    return stp


#: Smallest step, in mean point spacings, that :func:`check_density` accepts.
MIN_STEP_SPACINGS = 0.25


def check_density(cloud_or_index, stp: float) -> list[str]:
    """The warnings (one line each) of a walk at ``stp`` (mm) on this cloud: where the paper's largest ROI
    expects fewer than ``MIN_ROI`` points the fits run on the fallback ROI (:func:`roi_length`) and holes
    narrower than about it are bridged. A step under :data:`MIN_STEP_SPACINGS` mean spacings is refused."""
    q = SurfaceQuery.of(cloud_or_index)
    if stp < MIN_STEP_SPACINGS * q.mean_spacing:
        raise JaxplanError(
            f"cloud too sparse for stp {stp:.4g} mm: its points are {q.mean_spacing:.3g} mm apart "
            f"({q.density:.3g} points/mm^2); use stp >= {MIN_STEP_SPACINGS * q.mean_spacing:.3g} mm or 'auto' "
            f"({auto_stp(q.density):.3g} mm)"
        )
    g = max(walk_kernel.GROWTH)
    expected = q.density * (g * stp) * (0.5 * g * stp)
    if expected < walk_kernel.MIN_ROI:
        return [
            f"stp {stp:.4g} mm is short for {q.density:.3g} points/mm^2: the paper's largest ROI holds "
            f"{expected:.1f} points (a quadric needs {walk_kernel.MIN_ROI}), so the walk fits its quadrics over "
            f"{roi_length(q.density):.3g} mm and may bridge holes narrower than about that (stp >= "
            f"{walk_kernel.min_step(q.density):.3g} mm keeps the paper's ROI)"
        ]
    return []


def map_path(cloud, uv, config: MapConfig | None = None, *, index=None, **overrides):
    """Map planar polyline(s) onto the surface of ``cloud``.

    Args:
      cloud: a :class:`PointCloud` (mm), or its :class:`SurfaceIndex`.
      uv: ``(N, 2)`` planar polyline in the cloud's xy plane (mm), or a list of
        them to plan together (one batched walk).
      config: the settings (:class:`jaxplan.config.MapConfig`, which documents them; default its defaults);
        ``overrides`` (its fields by name, e.g. ``stp=0.5, method="geodesic"``) replace its fields. The polyline
        is resampled at ``stp`` keeping its corners; ``keep_out`` may also be ``(M, 3)`` points or a list of
        polylines (mm); steps that cannot meet the constraints end in a gap with cause ``"constraint"``.
      index: an optional prebuilt :class:`SurfaceIndex` of ``cloud``.
    Returns:
      A :class:`Path`, or a list of them when ``uv`` is a list; the warnings of
      :func:`check_density` are in ``metrics["warnings"]``.
    """
    t0 = time.perf_counter()
    cfg = resolve(MapConfig, config, overrides)
    if isinstance(cloud, SurfaceIndex):
        index, cloud = cloud, cloud.cloud
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud))
    batch = isinstance(uv, (list, tuple))
    polylines = list(uv) if batch else [uv]
    if not polylines:
        raise JaxplanError("no polylines given")
    from . import constraints as _constraints

    keep_out = cfg.keep_out
    if isinstance(keep_out, (str, os.PathLike)):
        keep_out = _constraints.read_keep_out(keep_out)
    limits = _constraints.check(keep_out, cfg.keep_out_radius, cfg.max_slope, cfg.solver, cfg.method)
    stp = resolve_stp(cloud, cfg.stp)
    warnings = check_density(cloud, stp) if cfg.method != "projection" else []
    roi_min = roi_length(SurfaceQuery.of(cloud).density) if cfg.adaptive else 0.0
    index = as_index(index if index is not None else cloud, stp, roi_min)
    resampled = [patterns.resample(p, stp) for p in polylines]

    projections, excluded = _projections(index, cloud, resampled, limits, batch)
    if cfg.method == "projection":
        paths = _map_projected(cloud, resampled, projections, stp)
    else:
        kernel = None if limits is None else limits.kernel(index.origin, SurfaceQuery.of(cloud).up)
        paths = _map_conformal(index, cloud, resampled, projections, cfg.on_gap, stp, cfg.method, cfg.adaptive,
                               cfg.solver, kernel, cfg.precision)
    if excluded:
        paths = [_constraints.label_gaps(p, ex) for p, ex in zip(paths, excluded)]
    elapsed = time.perf_counter() - t0
    more = dict(warnings=list(warnings)) if warnings else {}
    paths = [p.with_metrics(time_s=elapsed / len(paths), **more) for p in paths]
    return paths if batch else paths[0]


def _projections(index, cloud, resampled, limits, batch: bool):
    """Every pattern's planar waypoints dropped onto the surface together (one neighbour search; device calls of
    ``HIT_BLOCK`` points, so that a pattern's numbers do not depend on the others): per pattern ``(points,
    normals, ok)``, ``ok`` only where the constraints ``limits`` allow a start or restart, and the waypoints
    they exclude."""
    projections, excluded = [], []
    cuts = np.cumsum([len(r[0]) for r in resampled])[:-1]
    dropped = zip(*(np.split(a, cuts) for a in project_vertical(index, np.concatenate([r[0] for r in resampled]),
                                                                 block=HIT_BLOCK)))
    for k, ((pts2, _steps, _turns), (p3, n3, ok)) in enumerate(zip(resampled, dropped)):
        if not ok.any():
            raise JaxplanError(
                f"pattern{'' if not batch else f' {k}'} lies outside the cloud: none of its "
                f"{len(pts2)} waypoints is over the cloud's xy footprint"
            )
        if limits is not None:  # starts and restarts only where the constraints hold
            excluded.append(ok & ~limits.allows(p3, n3, SurfaceQuery.of(cloud).up))
            ok = ok & ~excluded[-1]
            if not ok.any():
                raise JaxplanError(f"the keep-out regions and the slope limit exclude every waypoint of the "
                                   f"pattern{'' if not batch else f' {k}'}: no path meets them")
        projections.append((p3, n3, ok))
    return projections, excluded


def _map_projected(cloud, resampled, projections, stp) -> list:
    """The baseline: every planar waypoint dropped onto the surface (segments where it leaves the cloud)."""
    paths = []
    dist = distances(cloud, [p3[ok] for p3, _, ok in projections])
    for (pts2, steps, turns), (p3, n3, ok) in zip(resampled, projections):
        seg = np.cumsum(np.r_[0, (~ok[1:] & ok[:-1]) | (ok[1:] & ~ok[:-1])])[ok]
        seg = np.unique(seg, return_inverse=True)[1]
        paths.append(finish(cloud, pts2, steps, turns, p3[ok], n3[ok], seg, np.flatnonzero(ok), "projection", stp,
                             np.zeros(len(pts2), np.int64)))
    return with_metrics(paths, dist)


def _map_conformal(index, cloud, resampled, projections, on_gap, stp, method="conformal", adaptive=True,
                   solver="exact", constraints=None, precision="float32") -> list:
    """The walk (``method``: conformal or geodesic) of every resampled polyline, all in one batched walk."""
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

    r = tuple(stack([x[k] for x in rlist], 0.0, (3,)) for k in range(3)) + (stack([x[3] for x in rlist], 0.0) > 0,)
    res = walk(index, np.array(starts), np.array(sdirs), stack(tlist, 0.0), stack(slist, 0.0), np.array(snorms), r,
               method=method, adaptive=adaptive, solver=solver, constraints=constraints, precision=precision)
    valids = [res.valid[i, :len(pts2) - first] for i, ((pts2, _, _), first) in enumerate(zip(resampled, firsts))]
    dist = distances(cloud, [res.points[i, :len(v)][v] for i, v in enumerate(valids)])
    for i, ((pts2, steps, turns), first, valid) in enumerate(zip(resampled, firsts, valids)):
        m = len(pts2) - first
        src = np.arange(first, len(pts2))[valid]
        seg = np.unique(res.segment[i, :m][valid], return_inverse=True)[1]
        cause = np.zeros(len(pts2), np.int64)
        cause[first:] = res.cause[i, :m]
        paths.append(
            finish(cloud, pts2, steps, turns, res.points[i, :m][valid], res.normals[i, :m][valid], seg, src,
                    method, stp, cause)
        )
    return with_metrics(paths, dist)
