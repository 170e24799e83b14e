"""The repair predicted before printing: a bead model of the deposited material (mm, mm³).

Every printed segment of the tool path is a bead of width ``W`` and height ``h``: its top lies ``h``
along the waypoint's normal above the segment, over a band ``W/2`` either side of it. On a raster of
the skin frame (cell ``cell``) the repaired surface is the highest bead top over each cell, or the
wound bed where no bead lies. Against the rebuilt skin this gives:

* ``filled_fraction``: the cavity volume under both the repaired surface and the skin, over the
  cavity volume (between the bed and the skin);
* ``overfill_volume_mm3``: the deposited volume above the skin;
* ``top_deviation_mm``: ``|repaired - skin|`` over the wound (mean, std, max), and its signed mean;
  the raster itself (``grid``) for the heatmap (paper Fig. 13f).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import cKDTree

from .depth import wound_raster


@dataclass(frozen=True, eq=False)
class Deposit:
    """The predicted repair of one wound: the raster (frame ``u``, ``v`` of the cell centres, ``bed``,
    ``skin``, ``top`` heights along the skin frame's normal, mm) and the figures (module doc)."""

    u: np.ndarray
    v: np.ndarray
    bed: np.ndarray
    skin: np.ndarray
    top: np.ndarray
    cell: float
    metrics: dict


def bead_samples(tp, width: float, h: float, step: float):
    """World points along every printed segment every ``step`` mm, lifted ``h`` along the normal (bead tops)."""
    pr = np.flatnonzero(tp.printed)
    if len(pr) == 0:
        return np.zeros((0, 3))
    a, b = tp.points[pr - 1], tp.points[pr]
    na, nb = tp.normals[pr - 1], tp.normals[pr]
    seg = np.linalg.norm(b - a, axis=1)
    n_sub = np.maximum(1, np.ceil(seg / step).astype(int))
    rep = np.repeat(np.arange(len(pr)), n_sub + 1)
    t = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in n_sub])
    p = a[rep] + t[:, None] * (b[rep] - a[rep])
    n = na[rep] + t[:, None] * (nb[rep] - na[rep])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p + h * n


def predict(points: np.ndarray, wound, tp, width: float, h: float, cell: float) -> Deposit:
    """The bead model of ``tp`` over ``wound`` (a :class:`~jaxplan.layers.depth.VolumeWound` of the scan
    ``points``); see the module doc."""
    skin = wound.skin
    (gu, gv), q, f, inside, nn = wound_raster(points, wound.idx, skin, cell, margin=width, pad=width)
    bed = LinearNDInterpolator(f[:, :2], f[:, 2])(q)
    bad = ~np.isfinite(bed)
    bed[bad] = f[nn[bad], 2]
    sk = skin.height(q)
    top = bed.copy()
    s = bead_samples(tp, width, h, step=cell / 2)
    if len(s):
        fs = skin.to_frame(s)
        lists = cKDTree(q).query_ball_point(fs[:, :2], r=width / 2)
        cnt = np.fromiter((len(x) for x in lists), int, len(lists))
        if cnt.sum():
            idx = np.concatenate([np.asarray(x, int) for x in lists if len(x)])
            np.maximum.at(top, idx, np.repeat(fs[:, 2], cnt))
    a = cell * cell
    cav = np.clip(sk - bed, 0.0, None) * inside
    vol = float(cav.sum() * a)
    filled = float((np.clip(np.minimum(top, sk) - bed, 0.0, None) * inside).sum() * a)
    over = float(np.clip(top - np.maximum(sk, bed), 0.0, None).sum() * a)
    dev = (top - sk)[inside]
    ad = np.abs(dev)
    m = dict(volume_mm3=vol, filled_volume_mm3=filled, filled_fraction=filled / vol if vol > 0 else None,
             overfill_volume_mm3=over, overfill_fraction=over / vol if vol > 0 else None,
             top_deviation_mm=dict(mean=float(ad.mean()), std=float(ad.std()), max=float(ad.max()),
                                   signed_mean=float(dev.mean()), p95=float(np.percentile(ad, 95))),
             deposition_cell_mm=cell)
    shape = (len(gu), len(gv))
    nanout = np.where(inside, 0.0, np.nan)
    return Deposit(gu, gv, (bed + nanout).reshape(shape), sk.reshape(shape), (top + nanout).reshape(shape), cell, m)
