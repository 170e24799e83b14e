"""The naive baseline of the wound fill: a planar zigzag over the wound's bounding box, projected (mm)."""

from __future__ import annotations

import math
import time

import numpy as np
from scipy import ndimage

from .. import planner
from ..config import FillConfig, resolve
from ..errors import JaxplanError
from . import geom
from .batch import merged_index, prepare
from .params import resolve_params
from .result import WoundPlan, metrics_for
from .select import Wound
from .strokes import link, max_link


def plan_projection(wound: Wound, config: FillConfig | None = None, *, metrics: bool = True,
                    **overrides) -> WoundPlan:
    """The naive baseline: a planar zigzag over the wound's bounding box, projected.

    The zigzag is designed in the wound's tangent plane (``e1``, ``e2``, the
    projection direction is the mean normal ``n0``; +z for the built-in
    models): lines along ``e1`` every ``line_space`` from the bounding box's
    edge, clipped to the *planar* outline indented by ``indentation``, joined
    end to end, then every waypoint is dropped along ``n0`` onto the surface
    with :func:`jaxplan.planner.project_vertical`. The lines are joined by
    the fill's own linking rule (:func:`jaxplan.fill.strokes.link`), with
    straight connectors. ``config`` and ``overrides`` (its fields by name: ``point_space``, ``line_space``,
    ``indentation``, ``width``, ...) as :func:`jaxplan.fill.plan.plan_wounds`.
    """
    t0 = time.perf_counter()
    p = resolve_params(wound, config=resolve(FillConfig, config, overrides))
    reg = wound.region
    [job] = prepare([wound], [p])
    index = merged_index([job], p.point_space)
    # planar signed distance: distance transform only (no 3-D correction)
    planar = np.where(reg.inside, ndimage.distance_transform_edt(reg.inside) * reg.cell - 0.5 * reg.cell,
                      -(ndimage.distance_transform_edt(~reg.inside) * reg.cell - 0.5 * reg.cell))

    def psdf(uv):
        c = np.stack([(uv[:, 0] - reg.u0) / reg.cell, (uv[:, 1] - reg.v0) / reg.cell])
        return ndimage.map_coordinates(planar, c, order=1, mode="nearest")

    ulo, uhi, vlo, vhi = reg.uv_bounds()
    lvl = p.indentation
    vs = np.arange(vlo + p.indentation, vhi - p.indentation + 1e-9, p.line_space)
    us = np.arange(ulo, uhi + p.point_space, p.point_space)
    segments = []
    for i, v in enumerate(vs):
        line = np.c_[us, np.full(len(us), v)]
        # sub-sample for crossings
        n = p.config.subdiv
        t = np.arange(n) / n
        sub = np.r_[(line[:-1, None] + (line[1:] - line[:-1])[:, None] * t[None, :, None]).reshape(-1, 2), line[-1:]]
        ins = psdf(sub) >= lvl + 1e-4
        for s0, s1 in geom.runs(ins):
            pts = []
            if s0 > 0:
                pts.append(geom.bisect(psdf, sub[s0:s0 + 1], sub[s0 - 1:s0], lvl + 1e-4)[0])
            for vtx in range(int(math.ceil(s0 / n)), (s1 - 1) // n + 1):
                pts.append(line[vtx])
            if s1 < len(sub):
                pts.append(geom.bisect(psdf, sub[s1 - 1:s1], sub[s1:s1 + 1], lvl + 1e-4)[0])
            segments.append((i, np.asarray(pts), None))
    if not segments:
        raise JaxplanError(f"wound {wound.index}: the planar zigzag has no line inside the indented outline")
    # boustrophedon over lines in the plane with straight connectors (no interior points)
    straight = np.zeros((0, 2))
    strokes, pass_ids, cons = [], [], []
    for stroke in link(segments, max_link(p), lambda a, b: straight):
        pieces = [(pts, i) for pts, i, is_con in stroke if not is_con]
        strokes.append(np.concatenate([pts for pts, _ in pieces]))
        pass_ids.append(np.concatenate([np.full(len(pts), i) for pts, i in pieces]))
        cons.append(np.zeros(len(strokes[-1]), bool))
    P, N, PASS, STROKE, CON = [], [], [], [], []
    for s, (uv, pid, con) in enumerate(zip(strokes, pass_ids, cons)):
        q, nq, ok = planner.project_vertical(index, job.xy(uv))
        P.append(q[ok])
        N.append(nq[ok])
        PASS.append(pid[ok])
        STROKE.append(np.full(int(ok.sum()), s))
        CON.append(con[ok])
    P = np.concatenate(P)
    pts = job.to_world(P)
    nw = job.n_to_world(np.concatenate(N))
    plan = WoundPlan(wound, p, pts, nw, np.concatenate(PASS), np.concatenate(STROKE), np.concatenate(CON))
    return metrics_for(plan, time.perf_counter() - t0, cover=metrics, method="projection")
