"""Clearance of the tool (needle, syringe, holder) from the scan: KD-tree distance queries.

The tool is a stack of cones / cylinders on the nozzle axis (TCP z, pointing out of the needle into the
tissue), each ``(name, from_mm, to_mm, r_from_mm, r_to_mm)``: it spans ``from..to`` mm behind the tip
(along -z) with its radius going linearly from ``r_from`` to ``r_to``. The default
(:data:`DEFAULT_TOOL`): a 22G needle (outer diameter 0.72 mm, 12.7 mm long), its Luer hub (a cone to
8 mm diameter), a 10 mL syringe barrel (16 mm diameter, 60 mm) and a holder (40 mm diameter up to the
flange, 120 mm behind the tip). A tool file is JSON ``{"parts": [[name, from, to, r_from, r_to], ...]}``.

Clearance of a part at a pose: the distance from points sampled on its axis (at most 1 mm apart, and
a quarter of its smallest radius) to the nearest scan point, minus the part's radius there
(``scipy.spatial.cKDTree``). Scan points within ``tip_exclude_mm`` of the needle tip are the bead's
own surface and ignored. Negative clearance is a collision. Millimetres.

:func:`clearing_tilt` tilts the planned nozzle directions inside the cone where they would collide
(candidate tilts scored by these queries, chosen along each stroke by dynamic programming), before the IK.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError

#: name, from (mm behind the tip), to, radius at from, radius at to (mm).
DEFAULT_TOOL = (("needle", 0.0, 12.7, 0.36, 0.36), ("hub", 12.7, 20.0, 2.0, 4.0),
                ("barrel", 20.0, 80.0, 8.0, 8.0), ("holder", 80.0, 120.0, 20.0, 20.0))
#: Scan points this close to the tip (mm) are the bead's own.
TIP_EXCLUDE_MM = 1.0


def load_tool(path) -> tuple:
    """The tool parts of a tool file (module doc); one-line :class:`JaxplanError` when malformed."""
    p = Path(path)
    try:
        parts = json.loads(p.read_text())["parts"]
        out = tuple((str(n), float(a), float(b), float(ra), float(rb)) for n, a, b, ra, rb in parts)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise JaxplanError(f"tool file {p}: expected JSON {{\"parts\": [[name, from_mm, to_mm, r_from_mm, "
                           f"r_to_mm], ...]}} ({exc.__class__.__name__})") from None
    if not out or any(not (0 <= a < b) or ra < 0 or rb < 0 for _, a, b, ra, rb in out):
        raise JaxplanError(f"tool file {p}: every part needs 0 <= from < to and radii >= 0 (mm)")
    return out


def _samples(tool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis samples: distance behind the tip (mm), radius there (mm), part index."""
    zs, rs, ks = [], [], []
    for k, (_, a, b, ra, rb) in enumerate(tool):
        step = min(1.0, max(min(ra, rb), 0.05) / 4 if min(ra, rb) < 4 else 1.0)
        n = max(2, int(np.ceil((b - a) / step)) + 1)
        z = np.linspace(a, b, n)
        zs.append(z)
        rs.append(ra + (rb - ra) * (z - a) / (b - a))
        ks.append(np.full(n, k))
    return np.concatenate(zs), np.concatenate(rs), np.concatenate(ks)


@dataclass(frozen=True)
class Clearance:
    """Per pose: ``clearance_mm`` (smallest over the parts; +inf where no scan point is near),
    ``part`` (index of the closest part), and ``per_part`` ``(M, parts)`` mm."""

    clearance_mm: np.ndarray
    part: np.ndarray
    per_part: np.ndarray
    names: tuple

    def collisions(self, indices=None) -> list:
        """``[{index, link, clearance_mm}]`` of the poses with negative clearance."""
        idx = np.flatnonzero(self.clearance_mm < 0)
        lab = np.arange(len(self.clearance_mm)) if indices is None else np.asarray(indices)
        return [{"index": int(lab[i]), "link": self.names[int(self.part[i])],
                 "clearance_mm": round(float(self.clearance_mm[i]), 3)} for i in idx]


def tool_clearance(cloud_points: np.ndarray, tips: np.ndarray, axes: np.ndarray, tool=DEFAULT_TOOL,
                   tip_exclude_mm: float = TIP_EXCLUDE_MM, tree=None) -> Clearance:
    """Clearance of ``tool`` from ``cloud_points`` (mm) at poses with needle tips ``tips`` (M, 3) and
    nozzle axes ``axes`` (M, 3, unit, pointing into the tissue), all in one frame (module doc)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud_points) if tree is None else tree
    z, r, k = _samples(tool)
    tips = np.asarray(tips, np.float64)
    axes = np.asarray(axes, np.float64)
    S = tips[:, None, :] - z[None, :, None] * axes[:, None, :]  # (M, S, 3): behind the tip, along -axis
    pts = np.asarray(cloud_points, np.float64)
    Q = S.reshape(-1, 3)
    owner = np.repeat(np.arange(len(tips)), len(z))
    best = np.full(len(Q), np.inf)
    todo = np.arange(len(Q))
    kq = 16
    while len(todo):  # nearest scan point not the bead's own; more neighbours where all were the bead's
        k_eff = min(kq, len(pts))
        d, j = tree.query(Q[todo], k=k_eff)
        d, j = d.reshape(len(todo), k_eff), j.reshape(len(todo), k_eff)
        valid = j < len(pts)
        own = np.linalg.norm(pts[np.where(valid, j, 0)] - tips[owner[todo]][:, None, :], axis=2) < tip_exclude_mm
        dd = np.where(valid & ~own, d, np.inf).min(axis=1)
        best[todo] = dd
        again = ~np.isfinite(dd) & valid.all(axis=1) & (k_eff < len(pts))
        todo = todo[again]
        kq *= 4
    d = best.reshape(len(tips), len(z))
    c = d - r[None, :]
    per = np.full((len(tips), len(tool)), np.inf)
    for p in range(len(tool)):
        per[:, p] = c[:, k == p].min(axis=1)
    part = np.argmin(per, axis=1)
    return Clearance(per[np.arange(len(tips)), part], part, per, tuple(t[0] for t in tool))


# --------------------------------------------------------------------------- the clearing tilt

#: Tilts the clearing search tries, as fractions of the usable cone (``keep * cone_deg``), and azimuths.
TILT_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 1.0)
TILT_AZIMUTHS = 12
#: Arc length (mm) each side of a colliding waypoint over which the tilt ramps in and out.
RAMP_MM = 5.0
#: Graph weights of the clearing tilt: turning the nozzle between consecutive waypoints costs
#: ``TURN_COST * deg^2``; clearance above the margin earns 1 per mm up to ``CLEAR_CAP_MM``.
TURN_COST = 0.05
CLEAR_CAP_MM = 2.0
_FAIL = 1e6


@dataclass(frozen=True)
class ClearTilt:
    """The nozzle directions after the clearing tilt, per waypoint (N): ``directions`` (N, 3, unit, into
    the tissue), ``needed`` (the planned direction came closer than the margin), ``tilted`` (the
    direction was changed: the colliding waypoints and the ramps beside them), ``uncleared`` (still
    closer than the margin at the chosen direction), ``clearance_mm`` there, ``tilt_deg`` (angle to the
    planned direction) and ``margin_mm``."""

    directions: np.ndarray
    needed: np.ndarray
    tilted: np.ndarray
    uncleared: np.ndarray
    clearance_mm: np.ndarray
    tilt_deg: np.ndarray
    margin_mm: float

    def summary(self) -> dict:
        fin = self.clearance_mm[np.isfinite(self.clearance_mm)]
        return {"n_colliding_planned": int(self.needed.sum()), "n_tilted": int(self.tilted.sum()),
                "n_uncleared": int(self.uncleared.sum()), "margin_mm": self.margin_mm,
                "max_tilt_deg": round(float(self.tilt_deg.max(initial=0.0)), 3),
                "min_clearance_mm": round(float(fin.min()), 3) if len(fin) else None}


def _perp(n: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors perpendicular to ``n`` (rows), along ``t`` where it is not parallel to ``n``."""
    e = t - np.sum(t * n, axis=1, keepdims=True) * n
    bad = np.linalg.norm(e, axis=1) < 1e-6
    if bad.any():  # no tangent: the world axis least aligned with n
        ax = np.eye(3)[np.argmin(np.abs(n[bad]), axis=1)]
        e[bad] = ax - np.sum(ax * n[bad], axis=1, keepdims=True) * n[bad]
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def clearing_tilt(cloud_points: np.ndarray, path, directions: np.ndarray, cone_deg: float, tool=DEFAULT_TOOL,
                  margin_mm: float = 0.0, keep: float = 0.9, ramp_mm: float = RAMP_MM,
                  tip_exclude_mm: float = TIP_EXCLUDE_MM, tree=None) -> ClearTilt:
    """Tilt the nozzle inside the cone where the tool would come closer than ``margin_mm`` to the scan.

    ``path`` (mm, one frame with ``cloud_points``) carries the normals the cone is measured about;
    ``directions`` are the planned nozzle directions (into the tissue). Where a planned direction
    collides, the waypoints within ``ramp_mm`` of arc length of it (same stroke) form a window; at each
    waypoint of a window the candidates are the planned direction, the normal and the directions
    :data:`TILT_FRACTIONS` of ``keep * cone_deg`` away from the normal at :data:`TILT_AZIMUTHS`
    azimuths (all inside the cone), their clearances one batch of KD-tree queries. Dynamic programming
    over the window picks the sequence that clears every waypoint it can, with the most clearance (up to
    :data:`CLEAR_CAP_MM` above the margin) and the least turning between waypoints, entering and leaving
    the window at the planned directions, so the tilt ramps in and out and the joints do not jump.
    Outside the windows the directions are unchanged. Deterministic. Millimetres, degrees.
    """
    from scipy.spatial import cKDTree

    from .orientation import tangents

    D = np.asarray(directions, np.float64)
    N = len(D)
    tree = cKDTree(cloud_points) if tree is None else tree
    c0 = tool_clearance(cloud_points, path.points, D, tool, tip_exclude_mm, tree).clearance_mm
    need = c0 < margin_mm
    out, clear = D.copy(), c0.copy()
    if need.any():
        lim = np.radians(max(cone_deg, 0.0)) * keep
        for sl in path.stroke_slices():
            idx = np.arange(sl.start, sl.stop)
            if not need[idx].any():
                continue
            P = path.points[idx]
            s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
            sn = s[need[idx]]
            near = np.abs(s[:, None] - sn[None, :]).min(axis=1) <= ramp_mm
            edges = np.flatnonzero(np.diff(np.r_[0, near.astype(int), 0]))
            tang = tangents(P)
            for a, b in zip(edges[::2], edges[1::2]):
                w = idx[a:b]
                n = path.normals[w]
                e1 = _perp(n, tang[a:b])
                e2 = np.cross(n, e1)
                cands = [D[w], -n]
                for f in TILT_FRACTIONS:
                    for phi in np.arange(TILT_AZIMUTHS) * (2 * np.pi / TILT_AZIMUTHS):
                        ax = np.cos(f * lim) * n + np.sin(f * lim) * (np.cos(phi) * e1 + np.sin(phi) * e2)
                        cands.append(-ax)
                C = np.stack(cands, axis=1)  # (W, K, 3)
                W, K = C.shape[:2]
                cl = tool_clearance(cloud_points, np.repeat(path.points[w], K, axis=0), C.reshape(-1, 3), tool,
                                    tip_exclude_mm, tree).clearance_mm.reshape(W, K)
                ok = cl >= margin_mm
                node = np.where(ok, -np.minimum(cl - margin_mm, CLEAR_CAP_MM),
                                _FAIL + np.minimum(margin_mm - cl, 1e3))
                cost = node[0].copy()
                if a > 0:  # enter from the planned direction of the waypoint before
                    cost += TURN_COST * _ang2(D[w[0] - 1][None], C[0])
                back = np.zeros((W, K), dtype=np.int64)
                for i in range(1, W):
                    tot = cost[:, None] + TURN_COST * _ang2(C[i - 1][:, None, :], C[i][None, :, :])
                    back[i] = np.argmin(tot, axis=0)
                    cost = tot[back[i], np.arange(K)] + node[i]
                if b < len(idx):  # leave into the planned direction of the waypoint after
                    cost = cost + TURN_COST * _ang2(C[-1], D[w[-1] + 1][None])
                k = np.zeros(W, dtype=np.int64)
                k[-1] = int(np.argmin(cost))
                for i in range(W - 1, 0, -1):
                    k[i - 1] = back[i, k[i]]
                out[w] = C[np.arange(W), k]
                clear[w] = cl[np.arange(W), k]
    tilt = np.degrees(np.arccos(np.clip(np.sum(out * D, axis=1), -1.0, 1.0)))
    return ClearTilt(out, need, np.any(out != D, axis=1), clear < margin_mm, clear, tilt, float(margin_mm))


def _ang2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Squared angles (deg^2) between unit vectors (broadcast over leading axes)."""
    return np.degrees(np.arccos(np.clip(np.sum(u * v, axis=-1), -1.0, 1.0))) ** 2
