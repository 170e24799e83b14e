"""The wound fill as a pipeline of stages (lengths in mm): :func:`plan_wounds`, :func:`plan_wound`.

Each stage is a function of the previous stage's frozen result, batched over
every wound of the call (the packing into one merged surface is
:mod:`jaxplan.fill.batch`'s):

1. wound selection (:mod:`~jaxplan.fill.select`) → :class:`Wound`;
2. parameters (:mod:`~jaxplan.fill.params`) → :class:`ZigzagParams`;
   region and frame (:mod:`~jaxplan.fill.region`), packed into slots
   (:mod:`~jaxplan.fill.batch`) → :class:`~jaxplan.fill.batch.Slot`;
3. seeds (:mod:`~jaxplan.fill.seeds`) → :class:`~jaxplan.fill.seeds.SeedSet`,
   on the distance field (:mod:`~jaxplan.fill.field`) →
   :class:`~jaxplan.fill.field.Fields`;
4. passes (:mod:`~jaxplan.fill.passes`) → :class:`~jaxplan.fill.passes.PassSet`;
5. strokes: clip, link, perimeter (:mod:`~jaxplan.fill.strokes`) →
   :class:`~jaxplan.fill.strokes.StrokeSet`; then snapped onto the cloud
   (:func:`surface_paths`) → :class:`SurfacePath`;
6. metrics (:mod:`~jaxplan.fill.result`) → :class:`WoundPlan`.

Guarantee: no waypoint lies outside the indented outline (beyond
:attr:`FillConfig.inside_tol` of the filament width). A wound that cannot be
planned is reported as *skipped* with its reason; an error is raised only if
none can be planned, or with ``strict=True``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import planner
from ..cloud import PointCloud
from ..config import FillConfig, resolve
from ..errors import JaxplanError
from ..results import WoundMetrics
from . import passes, seeds, strokes
from .batch import merged_index, prepare
from .field import Fields
from .params import resolve_params
from .result import WoundPlan, finite, metrics_for, spacings_for
from .select import Wound, select_wounds


@dataclass(frozen=True, eq=False)
class SurfacePath:
    """The waypoints of one wound on the cloud (world coordinates, mm), in print order.

    ``pass_`` is the pass index (0.. across the wound; -1 on the perimeter),
    ``stroke`` the stroke index, ``connector`` marks the turns between passes.
    """

    points: np.ndarray
    normals: np.ndarray
    pass_: np.ndarray
    stroke: np.ndarray
    connector: np.ndarray


def _height_map_start(sets):
    """All waypoints of all stroke sets in one array (slot coordinates), and who owns each piece.

    Pass waypoints start from the height-map surface at their (u, v) on the level set, i.e. on the
    surface the distance field lives on, and the snap moves them along the cloud's normal: the
    snapped point then lies over the same height-map point, and a filament laid there covers the
    band the level set was meant to. (Re-projecting the snapped point's own (u, v) onto the level,
    as before, shifts it along a steep wall by the normal offset x tan(slope): passes on cliffs
    came out 0.6-0.7 mm apart instead of 0.5.)
    """
    pts_list, owners = [], []
    for ss in sets:
        for si, stroke in enumerate(ss.strokes):
            for pts, pidx, is_con in stroke:
                pts_list.append(pts)
                owners.append((ss, si, pidx, is_con))
    allp = np.concatenate(pts_list)
    lens = [len(p) for p in pts_list]
    for j, r0, r1, pieces in _wound_ranges(owners, lens):
        # one height-map lookup per wound for its pass waypoints (each height is its own point's: the same
        # numbers as piece by piece)
        lift = np.concatenate([np.full(m, not is_con and pidx >= 0) for (_, _, pidx, is_con), m in pieces])
        if lift.any():
            seg = allp[r0:r1]
            seg[lift, 2] = j.height(seg[lift])
    return allp, owners, lens


def _wound_ranges(owners, lens):
    """``(slot, first row, end row, [(owner, length), ...])`` of each stroke set's consecutive pieces."""
    out, k = [], 0
    for owner, m in zip(owners, lens):
        ss = owner[0]
        if not out or out[-1][0] is not ss.slot:
            out.append([ss.slot, k, k, []])
        out[-1][2] = k + m
        out[-1][3].append((owner, m))
        k += m
    return [tuple(o) for o in out]


def _keep_snapped(j, q, nq, okq, q0):
    """The snapped points and normals, or the height-map ones where the snap failed or went astray.

    A snap lands within the scan's noise of the height map under its start (median 2 µm, p99
    0.03-0.13 mm on the scans); where a quadric fitted across a cliff throws it farther (up to 1.1
    mm on the arm scan, a spike across two passes), the height-map point and normal are kept, and so
    are they where the snap slid the point outside the indented outline (the point and its normal go
    together).
    """
    reg, p, cfg = j.wound.region, j.params, j.config
    lvl = p.indentation - cfg.inside_tol * p.width
    uv0 = j.uv(q0)
    h0 = np.c_[q0[:, :2], j.height(q0)]
    near = okq & (np.linalg.norm(q - h0, axis=1) <= max(cfg.snap_max_widths * p.width, cfg.snap_max_pitches * reg.pitch))
    good = near & (j.sdf(q) >= lvl)
    if not good.all():
        q = np.where(good[:, None], q, h0)
        nq = np.where(good[:, None], nq, reg.normal_uv(uv0))
    return q, nq


def _assemble(j, items) -> SurfacePath:
    """One wound's snapped pieces ``(stroke, points, normals, pass, is_connector)`` as a :class:`SurfacePath`."""
    P = np.concatenate([q for _, q, _, _, _ in items])
    N = np.concatenate([nq for _, _, nq, _, _ in items])
    passes_ = np.concatenate([np.full(len(q), pidx) for _, q, _, pidx, _ in items])
    nw = j.n_to_world(N)
    # renumber passes 0.. in order across the wound
    uniq = np.unique(passes_[passes_ >= 0])
    return SurfacePath(points=j.to_world(P), normals=nw / np.linalg.norm(nw, axis=1, keepdims=True),
                       pass_=np.where(passes_ >= 0, np.searchsorted(uniq, passes_), -1),  # -1: perimeter
                       stroke=np.concatenate([np.full(len(q), si) for si, q, _, _, _ in items]),
                       connector=np.concatenate([np.full(len(q), c) for _, q, _, _, c in items]))


def surface_paths(index, sets) -> dict:
    """Snap every stroke set's waypoints onto the cloud in one call; ``{slot.k: SurfacePath}``."""
    if not sets:
        return {}
    allp, owners, lens = _height_map_start(sets)
    snp, snn, sok = planner.snap(index, allp)
    per = {}
    for j, r0, r1, pieces in _wound_ranges(owners, lens):
        # a wound's pieces checked together (each point on its own: the same as piece by piece)
        q, nq = _keep_snapped(j, snp[r0:r1], snn[r0:r1], sok[r0:r1], allp[r0:r1])
        k = 0
        for (_ss, si, pidx, is_con), m in pieces:
            per.setdefault(j.k, (j, []))[1].append((si, q[k:k + m], nq[k:k + m], pidx, is_con))
            k += m
    return {key: _assemble(j, items) for key, (j, items) in per.items()}


def _strokes_of(pass_sets, fields, progress):
    """Stage 5 for every wound: ``(stroke sets, {slot.k: reason})``. The pass extension, the perimeters,
    the clipping and the connectors run for all wounds at once; the orphan pieces (a contour of each
    wound's field, ``progress`` shows them) and the linking wound by wound."""
    extended = passes.extend_all(pass_sets, fields)
    drawn = iter(strokes.perimeters([ps.slot for ps in pass_sets if ps.slot.params.perimeter]))
    loops = [next(drawn) if ps.slot.params.perimeter else [] for ps in pass_sets]
    levels = [strokes.pass_level(ps.slot.params, bool(lp)) for ps, lp in zip(pass_sets, loops)]
    rows = list(zip(pass_sets, extended, levels))
    done = [passes.complete(ps, fields, level, ext) for ps, ext, level in
            (progress(rows) if progress is not None else rows)]
    out, skipped = [], {}
    for ps, res in zip(pass_sets, strokes.build_all(done, loops, levels)):
        if isinstance(res, str):
            skipped[ps.slot.k] = res
        else:
            out.append(res)
    return out, skipped


def run_batch(slots, progress=None) -> tuple[dict, dict, dict]:
    """Stages 3-5 for all ``slots`` together: ``({slot.k: SurfacePath}, {slot.k: reason}, timing)``."""
    t0 = time.perf_counter()
    index = merged_index(slots, max(j.params.point_space for j in slots))
    t_index = time.perf_counter() - t0
    starts, skipped = seeds.starts(slots)
    dots, skip = seeds.dot_arrays(index, starts)
    skipped.update(skip)
    t_seed = time.perf_counter() - t0 - t_index
    if not dots:
        return {}, skipped, {}
    fields = Fields([d.start.slot for d in dots], [d.start.p_init for d in dots], slots[0].config)
    seed_sets, skip = seeds.seed_sets(index, dots, fields)
    skipped.update(skip)
    if not seed_sets:
        return {}, skipped, {}
    t1 = time.perf_counter()
    pass_sets = passes.march(index, seed_sets, fields)
    t_pass = time.perf_counter() - t1
    stroke_sets, skip = _strokes_of(pass_sets, fields, progress)
    skipped.update(skip)
    paths = surface_paths(index, stroke_sets)
    timing = dict(index_s=t_index, seed_walk_s=t_seed, pass_walk_s=t_pass, total_s=time.perf_counter() - t0)
    return paths, skipped, timing


def _params_of(wounds, cfg, strict):
    """Stage 2 for every wound: ``(params or None, reason or None)`` lists."""
    params, reasons = [], []
    for w in wounds:
        try:
            params.append(resolve_params(w, config=cfg))
            reasons.append(None)
        except JaxplanError as exc:
            if strict or len(wounds) == 1:
                raise
            params.append(None)
            reasons.append(str(exc))
    return params, reasons


def _skipped_plan(w, params, reason) -> WoundPlan:
    return WoundPlan(w, params, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int),
                     np.zeros(0, bool), WoundMetrics.of(finite(dict(w.describe(), skipped=reason))), skipped=reason)


def plan_wounds(wounds: list[Wound], config: FillConfig | None = None, *, strict: bool = False, metrics: bool = True,
                progress: bool | None = None, **overrides) -> list[WoundPlan]:
    """Plan the zigzag fill of many wounds in one batched call (mm).

    All passes of all wounds run through one padded, vmapped walk of the
    planner (on the GPU when JAX has one); the wounds are laid out side by
    side in their own tangent frames so that one surface index serves them
    all.

    Args:
      wounds: from :func:`select_wounds` (any mix of clouds).
      config: the settings (:class:`FillConfig`, default its defaults); ``overrides`` (its fields by name:
        ``width``, ``point_space`` (mm or ``"auto"``, Eq. 5), ``line_space``, ``indentation``, ``perimeter`` (a
        closed loop along the indented outline first, a separate stroke ``pass = -1``), ...) replace its fields
        (``config.replace``; an unknown name raises :class:`JaxplanError`).
      strict: raise for any wound that cannot be planned (else it is skipped).
      metrics: compute coverage metrics (the slow part for fine filaments).
      progress: show a tqdm bar (None: only when it takes more than a second).
    Returns:
      One :class:`WoundPlan` per wound. ``metrics`` has at least ``area_mm2``,
      ``coverage`` (S_e/S_d), ``gap_area_mm2``, ``overfill_area_mm2``,
      ``n_waypoints``, ``n_passes``, ``line_space``, ``point_space``,
      ``time_s`` (this wound's share of the batch time).
    """
    if not wounds:
        raise JaxplanError("no wounds to plan")
    t0 = time.perf_counter()
    cfg = resolve(FillConfig, config, overrides)
    params, reasons = _params_of(wounds, cfg, strict)
    ok = [i for i, r in enumerate(reasons) if r is None]
    paths, timing = {}, {}
    if ok:
        slots = prepare([wounds[i] for i in ok], [params[i] for i in ok])
        found, skipped, timing = run_batch(slots, progress=_progress_factory(progress, len(ok)))
        for slot, i in zip(slots, ok):
            reasons[i] = skipped.get(slot.k)
            if slot.k in found:
                paths[i] = found[slot.k]
            elif reasons[i] is None:
                reasons[i] = f"wound {wounds[i].index}: no path could be planned"
    elapsed = time.perf_counter() - t0
    n_ok = max(len(paths), 1)
    plans = []
    for i, w in enumerate(wounds):
        if reasons[i] is not None:
            if strict or len(wounds) == 1:
                raise JaxplanError(reasons[i])
            plans.append(_skipped_plan(w, params[i], reasons[i]))
            continue
        r = paths[i]
        plans.append(WoundPlan(w, params[i], r.points, r.normals, r.pass_, r.stroke, r.connector))
    planned = [k for k, plan in enumerate(plans) if not plan.skipped]
    spacing = dict(zip(planned, spacings_for([plans[k] for k in planned])))  # all wounds' spacings at once
    bar = _progress_factory(progress, len(planned), desc="coverage") if metrics else None
    for k in (bar(planned) if bar else planned):
        plans[k] = metrics_for(plans[k], elapsed / n_ok, cover=metrics, spacing=spacing[k], timing=finite(timing))
    if all(p.skipped for p in plans):
        raise JaxplanError("no wound could be planned: " + "; ".join(p.skipped for p in plans))
    return plans


def _progress_factory(progress, n, desc="planning wounds"):
    if progress is False:
        return None
    from tqdm import tqdm

    def bar(it):
        return tqdm(it, total=n, desc=desc, unit="wound", delay=0.0 if progress else 1.0, leave=False)

    return bar


def plan_wound(cloud: PointCloud, config: FillConfig | None = None, *, labels: str | None = None, direction=None,
               strict: bool = False, metrics: bool = True, progress: bool | None = None,
               **overrides) -> list[WoundPlan]:
    """Select the wounds of ``cloud`` and plan a zigzag fill for each (mm).

    See :func:`select_wounds` for ``labels`` and ``direction`` (a fixed principal direction, 3-vector);
    ``config`` and ``overrides`` (any :class:`FillConfig` field by name: ``width``, ``point_space``,
    ``connect``, ``min_points``, ...), ``strict``, ``metrics`` and ``progress`` as :func:`plan_wounds`.
    Returns one :class:`WoundPlan` per wound.
    """
    cfg = resolve(FillConfig, config, overrides)
    wounds, _ = select_wounds(cloud, labels=labels, connect=cfg.connect, min_points=cfg.min_points,
                              direction=direction, config=cfg)
    return plan_wounds(wounds, cfg, strict=strict, metrics=metrics, progress=progress)
