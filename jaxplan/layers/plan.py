"""The volumetric fill as a pipeline (mm): wounds with their rebuilt skin → layer clouds → one batched
fill of every layer → joined tool path per wound → predicted repair. :func:`plan_layers`."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..cloud import PointCloud
from ..config import FillConfig, resolve
from ..errors import JaxplanError
from ..results import LayersMetrics
from ..toolpath import ToolPath
from .config import LayersConfig, material_of, parse_materials
from .deposit import Deposit, predict
from .depth import VolumeWound, find_wounds, labelled_wounds
from .stack import join_layers, layer_clouds, raster_direction


@dataclass(frozen=True, eq=False)
class WoundLayers:
    """One wound's multi-layer fill (mm), frozen: its :class:`VolumeWound`, layer surfaces, per-layer fill plans
    (``plans[k]``: the parts of layer k+1), the joined ``toolpath``, the predicted ``deposit`` and the
    ``metrics`` (:class:`jaxplan.results.LayersMetrics`); ``skipped`` says why a wound has no path."""

    wound: VolumeWound
    clouds: list = field(default_factory=list)
    plans: list = field(default_factory=list)
    toolpath: ToolPath | None = None
    deposit: Deposit | None = None
    metrics: LayersMetrics = field(default_factory=LayersMetrics)
    skipped: str | None = None


@dataclass(frozen=True, eq=False)
class LayersResult:
    """Every wound of :func:`plan_layers`, the rebuilt ``skin`` cloud, the ignored parts and the settings
    (frozen)."""

    wounds: list
    skin: PointCloud
    ignored: list
    config: LayersConfig
    timing: dict

    def summary(self) -> dict:
        rows = []
        for wl in self.wounds:
            m = wl.metrics
            rows.append({k: m.get(k) for k in ("wound", "label", "found_by", "n_layers", "volume_mm3",
                                               "depth_max_mm", "filled_fraction", "overfill_volume_mm3",
                                               "top_deviation_mm", "time_s", "skipped")})
        return dict(units="mm", n_wounds=len(self.wounds),
                    n_planned=sum(1 for w in self.wounds if w.skipped is None), wounds=rows,
                    ignored_parts=self.ignored, settings=self.config.as_dict(), timing=self.timing)


def fill_config(cfg: LayersConfig, base: FillConfig | None = None) -> FillConfig:
    """The single-layer fill's settings for every layer (width, line space; the rest as ``base``)."""
    base = base if base is not None else FillConfig()
    return base.replace(width=float(cfg.width), line_space=cfg.step_over)


def wounds_of(cloud: PointCloud, labels, cfg: LayersConfig, ignored: list) -> list[VolumeWound]:
    """The wounds: by ``labels`` (a field, values, a colour rule; the ``label`` field when the cloud has one)
    or, with ``labels`` None on a cloud without one or ``labels="depth"``, by their depth."""
    if labels == "depth" or (labels is None and "label" not in cloud.fields):
        return find_wounds(cloud.points, cfg, up=cloud.up, ignored=ignored)
    return labelled_wounds(cloud, labels, cfg)


def _fill_wounds(cloud, wounds, layer_sets, cfg, fcfg):
    """The :class:`jaxplan.fill.select.Wound` parts of every layer: ``[(wound i, layer k, Wound)]``, and per
    ``(wound i, layer k)`` the number of its points left out under an overhang, and per wound i the frame
    ``uv`` of every layer's print surface.

    Every layer, the bed too, is planned on its own print surface (:func:`~.stack.print_surface`: its
    cloud without vertical walls) as a wound-only cloud; layer 1's principal direction sets the raster
    direction of all layers (turned 90 degrees on even layers with ``alternate``)."""
    from ..cloud import surface_density
    from ..fill.select import select_wounds
    from .stack import print_surface, under_overhang

    jobs, shaded, surfaces = [], {}, {}
    for i, (w, lcs) in enumerate(zip(wounds, layer_sets)):
        e1 = None
        wp = cloud.points[w.idx]
        pitch = 1.0 / math.sqrt(surface_density(wp, k=min(16, len(wp))))
        obstacles = np.r_[wp, cloud.points[w.skin.rim_index]]
        for lc in lcs:
            keep = print_surface(lc, w.skin, noise=w.skin.noise, crease_tol=cfg.crease_tol * cfg.layer_height,
                                 crease_variation=cfg.crease_variation, wall_deg=cfg.wall_deg)
            # no print surface under an overhang (an undercut's lip): the nozzle comes down the skin normal
            shade = under_overhang(lc.points[keep], w.skin, obstacles, 0.5 * float(cfg.width),
                                   margin=0.25 * pitch + 3.0 * w.skin.noise, centre=_centre(cloud, w))
            shaded[(i, lc.layer)] = int(shade.sum())
            keep = keep[~shade]
            surfaces.setdefault(i, []).append(w.skin.to_frame(lc.points[keep])[:, :2])
            d = None if e1 is None else raster_direction(e1, w.skin.n0, lc.layer, cfg.alternate)
            try:
                parts, _ = select_wounds(PointCloud(lc.points[keep], normals=lc.normals[keep], up=tuple(w.skin.n0)),
                                         labels="all", direction=d, config=fcfg)
            except JaxplanError:
                continue  # a layer too small to be a wound (fewer than min_points): nothing printed there
            if e1 is None:
                e1 = parts[0].region.e1
            jobs += [(i, lc.layer, fw) for fw in parts]
    return jobs, shaded, {i: np.concatenate(v) for i, v in surfaces.items()}


def _centre(cloud, w):
    """The wound's centre in its skin frame (uv, mm): the mean of its points'."""
    return w.skin.to_frame(cloud.points[w.idx])[:, :2].mean(axis=0)


def unreachable_cells(cloud, w, grid, tp, width: float):
    """``cells -> bool`` over the deposition raster, where no touch-up is printed: cells farther than ``width``
    from every waypoint of the fill ``tp`` (frame), on a vertical wall (touchup.wall_test) or under an
    overhang (stack.under_overhang of the cell's bed point)."""
    from scipy.spatial import cKDTree

    from ..cloud import surface_density
    from .stack import under_overhang
    from .touchup import wall_test

    wp = cloud.points[w.idx]
    box = np.ptp(wp, axis=0).max() + 2.0 * width
    near = np.all(np.abs(cloud.points - wp.mean(axis=0)) <= box, axis=1)
    pitch = 1.0 / math.sqrt(surface_density(wp, k=min(16, len(wp))))
    wall = wall_test(grid, w.skin.to_frame(cloud.points[near]), pitch)
    tree = cKDTree(w.skin.to_frame(tp.points)[:, :2])
    obstacles = np.r_[wp, cloud.points[w.skin.rim_index]]
    centre = _centre(cloud, w)
    nv = grid.bed.shape[1]

    def test(cells):
        uvh = np.c_[grid.gu[cells // nv], grid.gv[cells % nv], grid.bed.ravel()[cells]]
        out = tree.query(uvh[:, :2])[0] > width
        out |= wall(cells)
        out |= under_overhang(w.skin.to_world(uvh), w.skin, obstacles, 0.5 * width,
                              margin=0.25 * pitch + 3.0 * w.skin.noise, centre=centre)
        return out

    return test


def _plan_jobs(jobs, fcfg, batch, progress):
    """``{job index: WoundPlan}`` (skipped parts left out); ``batch``: 'all' (one call), 'wound', 'layer'."""
    from ..fill.plan import plan_wounds

    groups = {}
    for j, (i, k, _) in enumerate(jobs):
        key = 0 if batch == "all" else (i if batch == "wound" else (i, k))
        groups.setdefault(key, []).append(j)
    out = {}
    for js in groups.values():
        try:
            plans = plan_wounds([jobs[j][2] for j in js], config=fcfg, progress=progress)
        except JaxplanError:
            continue
        for j, p in zip(js, plans):
            if p.skipped is None:
                out[j] = p
    return out


def _bed_below(points, w: VolumeWound, q):
    """Per point of ``q``: how far (mm, along the skin normal) it lies below the bed, the lowest wound point
    within one sampling pitch over the skin frame (the lower envelope: a vertical wall stands over the bed,
    not in it); 0 where it does not."""
    from scipy.spatial import cKDTree

    from ..cloud import surface_density

    f = w.skin.to_frame(points[w.idx])
    fq = w.skin.to_frame(q)
    pitch = 1.0 / math.sqrt(surface_density(points[w.idx], k=min(16, len(w.idx))))
    lists = cKDTree(f[:, :2]).query_ball_point(fq[:, :2], r=pitch)
    below = np.zeros(len(q))
    for i, js in enumerate(lists):
        if js:
            below[i] = max(0.0, float(f[js, 2].min() - fq[i, 2]))
    return below


def _check_heights(points, w: VolumeWound, tp, h):
    """``(largest height above the rebuilt skin, deepest point below the bed)`` of the waypoints (mm)."""
    above = float(-w.skin.depth(tp.points).min())
    return above, float(_bed_below(points, w, tp.points).max())


def plan_layers(cloud: PointCloud, config: LayersConfig | None = None, *, labels: str | None = None,
                fill: FillConfig | None = None, progress: bool | None = None, batch: str = "all",
                **overrides) -> LayersResult:
    """Plan the multi-layer fill of every wound of a whole scan ``cloud`` (mm), up to the rebuilt skin.

    Args:
      cloud: the whole scan (healthy skin around the wounds is needed to rebuild the skin).
      labels: which points are wound, as ``jaxplan wound --labels`` (default the ``label`` field when the
        cloud has one); ``None`` on a cloud without labels, or ``"depth"``: found by depth below the rebuilt
        skin (``min_depth``).
      config: :class:`LayersConfig` (default its defaults); ``overrides`` (its fields by name, ``layer_height=...,
        width=...``) replace its fields (``config.replace``).
      fill: the single-layer fill's other settings (:class:`FillConfig`; width and line space come from
        ``config``).
      batch: ``"all"`` plans every layer of every wound in one batched call; ``"wound"`` one call per
        wound, ``"layer"`` one per layer (the same paths, slower).
    Returns:
      :class:`LayersResult`; per wound a :class:`WoundLayers` whose ``metrics`` hold ``n_layers``,
      ``layer_height``, ``depth_max_mm``, ``volume_mm3``, ``filled_fraction``, ``overfill_volume_mm3``,
      ``top_deviation_mm`` (``mean``, ``std``, ``max``), ``time_s`` and ``layers`` (per layer ``layer``,
      ``n_waypoints``, ``area_mm2``, ``coverage``, ...).
    """
    if not isinstance(cloud, PointCloud):
        raise JaxplanError("plan_layers needs a PointCloud")
    cfg = resolve(LayersConfig, config, overrides)
    if batch not in ("all", "wound", "layer"):
        raise JaxplanError(f"batch must be 'all', 'wound' or 'layer', got {batch!r}")
    bands = parse_materials(cfg.materials)
    fcfg = fill_config(cfg, fill)
    t0 = time.perf_counter()
    cloud = cloud.with_normals()
    ignored: list = []
    wounds = wounds_of(cloud, labels, cfg, ignored)
    t_skin = time.perf_counter() - t0
    layer_sets = [layer_clouds(cloud.points, w, cfg, support=cloud.points[w.skin.rim_index],
                               normals=cloud.normals[w.idx]) for w in wounds]
    t_layers = time.perf_counter() - t0 - t_skin
    jobs, shaded, _ = _fill_wounds(cloud, wounds, layer_sets, cfg, fcfg)
    t1 = time.perf_counter()
    plans = _plan_jobs(jobs, fcfg, batch, progress) if jobs else {}
    t_plan = time.perf_counter() - t1
    t_shared = (t_skin + t_layers) / max(len(wounds), 1) + t_plan / max(len(wounds), 1)
    results = []
    for i, (w, lcs) in enumerate(zip(wounds, layer_sets)):
        per_layer = {}
        for j, (wi, k, _) in enumerate(jobs):
            if wi == i and j in plans:
                per_layer.setdefault(k, []).append(plans[j])
        shade = {k: v for (wi, k), v in shaded.items() if wi == i}
        results.append(_wound_layers(cloud, w, lcs, per_layer, shade, cfg, fcfg, bands, t_shared))
    skin = skin_cloud(cloud, wounds)
    timing = dict(skin_s=t_skin, layer_clouds_s=t_layers, plan_s=t_plan, batch=batch,
                  total_s=time.perf_counter() - t0)
    if all(r.skipped for r in results):
        raise JaxplanError("nothing to fill: " + "; ".join(r.skipped.removeprefix("nothing to fill: ")
                                                           for r in results))
    return LayersResult(results, skin, ignored, cfg, timing)


def _wound_layers(cloud, w: VolumeWound, lcs, per_layer: dict, shaded: dict, cfg: LayersConfig, fcfg, bands,
                t_shared: float) -> WoundLayers:
    """One wound's :class:`WoundLayers` from its layer clouds ``lcs`` and its planned parts ``per_layer``
    (``{layer: [WoundPlan]}``): the layers joined, lifted onto the bed, flowed and touched up for the ink's bead
    model, the repair predicted. ``shaded``: ``{layer: points left out under an overhang}``."""
    tw = time.perf_counter()
    h = float(cfg.layer_height)
    base = dict(w.describe(), layer_height=h, width=float(cfg.width))
    skipped = None
    if not lcs:
        skipped = (f"nothing to fill: wound {w.index} is {w.depth_max_mm:.3g} mm deep, shallower than "
                   f"half the layer height ({h / 2:g} mm)")
    layers = [per_layer[k] for k in sorted(per_layer)]
    if lcs and not layers:
        skipped = f"wound {w.index}: no layer could be planned"
    if skipped:
        return WoundLayers(w, clouds=lcs, metrics=LayersMetrics.of(base, n_layers=0, skipped=skipped, layers=[]),
                           skipped=skipped)
    rows, mats = _layer_rows(lcs, per_layer, shaded, h, bands)
    tp = _joined_path(cloud, w, layers, mats, h, bands)
    tp, bead, tu, feet, grid, cell = _flowed(cloud, w, tp, lcs, shaded, cfg, fcfg)
    tp = ToolPath(tp.points, tp.normals, tp.layer, tp.pass_id, tp.stroke,
                  {**tp.meta, "bead_width": float(cfg.width)}, tp.material, bead)
    _bead_rows(rows, tp, bead, tu)
    dep = predict(cloud.points, w, tp, float(cfg.width), h, cell, grid=grid, feet=feet, model=cfg.bead)
    above, below = _check_heights(cloud.points, w, tp, h)
    m = dict(base, n_layers=len(layers), volume_mm3=w.volume_mm3,
             filled_fraction=dep.metrics["filled_fraction"],
             overfill_volume_mm3=dep.metrics["overfill_volume_mm3"],
             overfill_fraction=dep.metrics["overfill_fraction"],
             top_deviation_mm=dep.metrics["top_deviation_mm"],
             deposited_volume_mm3=dep.metrics["deposited_volume_mm3"],
             deposition=dict(dep.metrics), n_waypoints=len(tp), n_strokes=tp.n_strokes,
             max_above_skin_mm=above, max_below_bed_mm=below, touch_ups=tu.as_dict(),
             n_under_overhang=int(sum(shaded.values())),
             materials=[b[0] for b in bands] if bands else None,
             time_s=t_shared + time.perf_counter() - tw, layers=rows)
    return WoundLayers(w, clouds=lcs, plans=layers, toolpath=tp.with_meta(metrics=m), deposit=dep,
                       metrics=LayersMetrics.of(m))


def _layer_rows(lcs, per_layer: dict, shaded: dict, h: float, bands) -> tuple[list, list]:
    """Per planned layer its JSON row (``layer``, ``n_waypoints``, ``area_mm2``, ``coverage``, ...) and its
    material (tool) index by the depth of its bead centre (0 without ``bands``)."""
    by_layer = {lc.layer: lc for lc in lcs}
    mats, rows = [], []
    for n, k in enumerate(sorted(per_layer), start=1):
        parts = per_layer[k]
        lc = by_layer.get(k)
        bead_depth = float(np.median(lc.depth)) - h / 2 if lc is not None else 0.0
        mat = material_of(bead_depth, bands) if bands else None
        mats.append(mat if mat is not None else 0)
        cov_area = sum(p.metrics.get("covered_area_mm2") or 0.0 for p in parts)
        area = sum(p.metrics.get("area_mm2") or 0.0 for p in parts)
        rows.append(dict(layer=n, n_parts=len(parts), n_waypoints=int(sum(len(p.points) for p in parts)),
                         area_mm2=area, coverage=cov_area / area if area > 0 else None,
                         gap_area_mm2=sum(p.metrics.get("gap_area_mm2") or 0.0 for p in parts),
                         overfill_area_mm2=sum(p.metrics.get("overfill_area_mm2") or 0.0 for p in parts),
                         indentation=parts[0].params.indentation, line_space=parts[0].params.line_space,
                         surface_depth_mm=float(np.median(lc.depth)) if lc is not None else None,
                         n_cloud_points=int(len(lc.points)) if lc is not None else None,
                         n_principal_offset=int(lc.n_principal) if lc is not None else None,
                         n_under_overhang=shaded.get(lc.layer, 0) if lc is not None else 0,
                         material=bands[mat][0] if bands else None))
    return rows, mats


def _joined_path(cloud, w: VolumeWound, layers: list, mats: list, h: float, bands):
    """The layers' parts joined into one tool path (:func:`~.stack.join_layers`), its waypoints lifted onto the
    bed where the fill's height map dipped them below (a crease where a wall meets it, up to 0.12 mm on the
    cylindrical hole)."""
    parts_arrays = [[(p.points, p.normals, p.pass_id, p.stroke) for p in parts] for parts in layers]
    meta = dict(source=f"jaxplan fill, wound {w.index}", layer_height=h,
                materials=[b[0] for b in bands] if bands else None)
    tp = join_layers(parts_arrays, materials=mats if bands else None, meta=meta)
    lift = _bed_below(cloud.points, w, tp.points)
    if lift.any():
        from ..toolpath import make_toolpath

        tp = make_toolpath(tp.points + lift[:, None] * w.skin.n0, tp.normals, tp.pass_id, tp.stroke, tp.layer,
                           meta=tp.meta, material=tp.material)
    return tp


def _flowed(cloud, w: VolumeWound, tp, lcs, shaded: dict, cfg: LayersConfig, fcfg):
    """Every waypoint's bead thickness (``h`` under the next layer's beads, else up to the rebuilt skin) and the
    touch-up strokes where the layers' fill left a spot out (touchup.py), on the wound's deposition raster:
    ``(tool path, bead, TouchUps, footprints, raster, cell)``."""
    from .deposit import wound_grid
    from .touchup import touch_up

    h = float(cfg.layer_height)
    cell = cfg.cell or cfg.width / 8.0
    grid = wound_grid(cloud.points, w, float(cfg.width), cell)
    # an undercut wound (more than 1 % of its layers' points under an overhang) gets no touch-up: the raster's
    # single-valued bed cannot tell the underside of its lip from the floor
    undercut = sum(shaded.values()) > 0.01 * sum(len(lc.points) for lc in lcs)
    tp, bead, tu, feet = touch_up(tp, grid, w.skin, h, float(cfg.width), float(fcfg.line_space or cfg.width),
                                  float(cfg.max_bead), tol=float(cfg.touch_up_tol) * h,
                                  rounds=0 if undercut else int(cfg.touch_up_rounds),
                                  wall=unreachable_cells(cloud, w, grid, tp, float(cfg.width)), model=cfg.bead,
                                  edge=cfg.edge())
    return tp, bead, tu, feet, grid, cell


def _bead_rows(rows: list, tp, bead, tu) -> None:
    """Each layer's row gets its beads' thickness (min, median, max), its touch-up strokes and waypoints."""
    from .touchup import TOUCH_UP_PASS

    for row in rows:
        b = bead[(tp.layer == row["layer"]) & tp.printed]
        row.update(bead_height_mm=dict(min=float(b.min()), median=float(np.median(b)), max=float(b.max()))
                   if len(b) else None)
        tu_sel = (tp.layer == row["layer"]) & (tp.pass_id == TOUCH_UP_PASS)
        row.update(n_touch_ups=int(tu.strokes_by_layer.get(row["layer"], 0)),
                   n_waypoints=row["n_waypoints"] + int(tu_sel.sum()))


def skin_cloud(cloud: PointCloud, wounds) -> PointCloud:
    """The rebuilt skin over every wound as a cloud (at the wound points' frame positions, with normals and a
    ``wound`` field)."""
    P, N, W = [], [], []
    for w in wounds:
        uv = w.skin.to_frame(cloud.points[w.idx])[:, :2]
        P.append(w.skin.surface(uv))
        N.append(w.skin.normals(uv))
        W.append(np.full(len(uv), w.index))
    return PointCloud(np.concatenate(P), normals=np.concatenate(N), fields={"wound": np.concatenate(W)})
