"""The clearing tilt: where the upright nozzle (or its syringe) would hit the scan or the beads laid before, the
nozzle is tilted inside its cone, ramped in and out along the stroke (lengths in mm, angles in degrees).
The clearance it is judged by is :func:`jaxplan.robot.collision.tool_clearance`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .collision import DEFAULT_TOOL, TIP_EXCLUDE_MM, Beads, tool_clearance

#: Tilts the clearing search tries, as fractions of the usable cone (``keep * cone_deg``), and azimuths.
TILT_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 1.0)
TILT_AZIMUTHS = 12
#: Beyond the cone (a window where no direction inside it clears): tilts from the usable cone on in steps of
#: ``WIDE_STEP_DEG`` up to ``wide_deg``, at ``WIDE_AZIMUTHS`` azimuths, each degree beyond the usable cone costing ``BEYOND_COST`` in the graph.
WIDE_STEP_DEG = 2.5
WIDE_AZIMUTHS = 24
BEYOND_COST = 0.5
#: Arc length (mm) each side of a colliding waypoint over which the tilt ramps in and out.
RAMP_MM = 5.0
#: Graph weights of the clearing tilt: turning the nozzle between consecutive waypoints costs
#: ``TURN_COST * deg^2``; clearance above the margin earns 1 per mm up to ``CLEAR_CAP_MM``.
TURN_COST = 0.05
CLEAR_CAP_MM = 2.0
#: The clearance (mm) above the margin the tilt aims for: the IK reaches a nozzle axis a little off the
#: chosen direction (inside its cone), which may bring a barely clearing tool under the margin. A candidate
#: that keeps the margin but not this slack costs ``_SOFT`` (a chosen one under the margin triggers the search
#: beyond the cone).
SLACK_MM = 0.1
_SOFT = 1e3
_FAIL = 1e6


@dataclass(frozen=True)
class ClearTilt:
    """The nozzle directions after the clearing tilt, per waypoint (N): ``directions`` (N, 3, unit, into
    the tissue), ``needed`` (the planned direction came closer than the margin), ``tilted`` (the
    direction was changed: the colliding waypoints and the ramps beside them), ``uncleared`` (still
    closer than the margin at the chosen direction), ``clearance_mm`` there, ``tilt_deg`` (angle to the
    planned direction), ``margin_mm``, ``axes`` (N, 3: the cones' axes, the path's normals except where the
    nozzle was tilted beyond the cone) and ``beyond`` (those waypoints)."""

    directions: np.ndarray
    needed: np.ndarray
    tilted: np.ndarray
    uncleared: np.ndarray
    clearance_mm: np.ndarray
    tilt_deg: np.ndarray
    margin_mm: float
    axes: np.ndarray
    beyond: np.ndarray

    def summary(self) -> dict:
        fin = self.clearance_mm[np.isfinite(self.clearance_mm)]
        return {"n_colliding_planned": int(self.needed.sum()), "n_tilted": int(self.tilted.sum()),
                "n_uncleared": int(self.uncleared.sum()), "margin_mm": self.margin_mm,
                "max_tilt_deg": round(float(self.tilt_deg.max(initial=0.0)), 3),
                "n_beyond_cone": int(self.beyond.sum()),
                "beyond_cone": [int(i) for i in np.flatnonzero(self.beyond)[:20]],
                "min_clearance_mm": round(float(fin.min()), 3) if len(fin) else None}


def _perp(n: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors perpendicular to ``n`` (rows), along ``t`` where it is not parallel to ``n``."""
    e = t - np.sum(t * n, axis=1, keepdims=True) * n
    bad = np.linalg.norm(e, axis=1) < 1e-6
    if bad.any():  # no tangent: the world axis least aligned with n
        ax = np.eye(3)[np.argmin(np.abs(n[bad]), axis=1)]
        e[bad] = ax - np.sum(ax * n[bad], axis=1, keepdims=True) * n[bad]
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def _ring(n, e1, e2, tilt_rad, azimuths=TILT_AZIMUTHS):
    """``(W, azimuths, 3)`` unit vectors ``tilt_rad`` from the rows of ``n``, at every azimuth."""
    phi = np.arange(azimuths) * (2 * np.pi / azimuths)
    side = np.cos(phi)[None, :, None] * e1[:, None] + np.sin(phi)[None, :, None] * e2[:, None]
    return np.cos(tilt_rad) * n[:, None] + np.sin(tilt_rad) * side


def _best_sequence(node, C, D, w, a, b, m):
    """Dynamic programming over a window ``w`` (rows ``a:b`` of a stroke of ``m``): the candidate per waypoint
    (``C`` (W, K, 3)) of least total node cost plus turning, entering and leaving at the planned ``D``."""
    W, K = node.shape
    cost = node[0].copy()
    if a > 0:  # enter from the planned direction of the waypoint before
        cost += TURN_COST * _ang2(D[w[0] - 1][None], C[0])
    back = np.zeros((W, K), dtype=np.int64)
    for i in range(1, W):
        tot = cost[:, None] + TURN_COST * _ang2(C[i - 1][:, None, :], C[i][None, :, :])
        back[i] = np.argmin(tot, axis=0)
        cost = tot[back[i], np.arange(K)] + node[i]
    if b < m:  # leave into the planned direction of the waypoint after
        cost = cost + TURN_COST * _ang2(C[-1], D[w[-1] + 1][None])
    k = np.zeros(W, dtype=np.int64)
    k[-1] = int(np.argmin(cost))
    for i in range(W - 1, 0, -1):
        k[i - 1] = back[i, k[i]]
    return k


def _window(query, D, w, a, b, m, n, e1, e2, lim, wide, margin_mm):
    """The clearing tilt of one window: ``(directions, cone axes, clearance, beyond)`` per waypoint of ``w``.
    Inside the usable cone ``lim`` (rad) first; where that leaves a waypoint under the margin (a collision) and
    ``wide > lim``, again with the tilts beyond it up to ``wide`` (the cone's axis then turned by the excess towards the
    direction, so the nozzle stays ``lim`` inside its cone), each degree beyond costing :data:`BEYOND_COST`."""
    C = np.concatenate([D[w][:, None], -n[:, None]] + [-_ring(n, e1, e2, f * lim) for f in TILT_FRACTIONS], axis=1)
    A = np.repeat(n[:, None], C.shape[1], axis=1)
    over = np.zeros(C.shape[1])
    cl = query(w, C)
    for rnd in range(2):
        aim = margin_mm + SLACK_MM
        node = np.where(cl >= aim, -np.minimum(cl - aim, CLEAR_CAP_MM),
                        np.where(cl >= margin_mm, _SOFT, _FAIL) + np.minimum(aim - cl, 1e3))
        k = _best_sequence(node + BEYOND_COST * np.degrees(over)[None], C, D, w, a, b, m)
        got = cl[np.arange(len(w)), k]
        if rnd or (got >= margin_mm).all() or wide <= lim:
            break
        step = np.radians(WIDE_STEP_DEG)
        tilts = lim + step * np.arange(1, int(np.ceil((wide - lim) / step - 1e-9)) + 1)
        tilts[-1] = min(tilts[-1], wide)
        Cw = np.concatenate([-_ring(n, e1, e2, t, WIDE_AZIMUTHS) for t in tilts], axis=1)
        Aw = np.concatenate([_ring(n, e1, e2, t - lim, WIDE_AZIMUTHS) for t in tilts], axis=1)
        cl = np.concatenate([cl, query(w, Cw)], axis=1)
        C, A = np.concatenate([C, Cw], axis=1), np.concatenate([A, Aw], axis=1)
        over = np.r_[over, np.repeat(tilts - lim, WIDE_AZIMUTHS)]
    j = np.arange(len(w))
    return C[j, k], A[j, k], got, over[k] > 0


def clearing_tilt(cloud_points: np.ndarray, path, directions: np.ndarray, cone_deg: float, tool=DEFAULT_TOOL,
                  margin_mm: float = 0.0, keep: float = 0.9, ramp_mm: float = RAMP_MM,
                  tip_exclude_mm: float = TIP_EXCLUDE_MM, tree=None, beads: Beads | None = None,
                  wide_deg: float = 0.0, rows=None) -> ClearTilt:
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
    Outside the windows the directions are unchanged. With ``beads`` (:class:`Beads` of ``path``) the beads
    deposited before each waypoint are obstacles too.

    With ``wide_deg`` above ``keep * cone_deg``, a window that the cone leaves uncleared (the tool at the
    foot of a wall the normal leans over, the scan's normals smoothed across it) is searched again with the
    tilts beyond the usable cone up to ``wide_deg`` from the normal, in :data:`WIDE_STEP_DEG` steps; the
    graph takes them only where nothing inside clears (each degree beyond costs :data:`BEYOND_COST`), and
    there the cone's axis (``axes``, ``beyond``) turns by the excess so the nozzle is ``keep * cone_deg``
    inside its cone. Deterministic. Millimetres, degrees.

    ``rows`` (``(N,)`` bool, default all): the waypoints whose planned direction is checked; the others count as
    clear (their ``clearance_mm`` infinite) and are tilted only as a ramp beside a colliding one (a refined round
    of the export re-tilts only the strokes it solves again: :mod:`jaxplan.robot.rounds`).
    """
    from scipy.spatial import cKDTree

    from .orientation import tangents

    D = np.asarray(directions, np.float64)
    if tree is None and cloud_points is not None and len(cloud_points):
        tree = cKDTree(cloud_points)
    G = None if beads is None else beads.G
    if rows is None:
        c0 = tool_clearance(cloud_points, path.points, D, tool, tip_exclude_mm, tree, beads, G).clearance_mm
    else:
        r = np.flatnonzero(np.asarray(rows, bool))
        c0 = np.full(len(D), np.inf)
        if len(r):
            c0[r] = tool_clearance(cloud_points, path.points[r], D[r], tool, tip_exclude_mm, tree, beads,
                                   None if G is None else G[r]).clearance_mm
    need = c0 < margin_mm
    out, clear, axes = D.copy(), c0.copy(), np.array(path.normals, np.float64)
    beyond = np.zeros(len(D), bool)

    def query(w, C):
        W, K = C.shape[:2]
        return tool_clearance(cloud_points, np.repeat(path.points[w], K, axis=0), C.reshape(-1, 3), tool,
                              tip_exclude_mm, tree, beads, None if G is None else np.repeat(G[w], K)
                              ).clearance_mm.reshape(W, K)

    if need.any():
        lim = np.radians(max(cone_deg, 0.0)) * keep
        wide = max(np.radians(max(wide_deg, 0.0)), lim)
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
                out[w], axes[w], clear[w], beyond[w] = _window(query, D, w, a, b, len(idx), n, e1, np.cross(n, e1),
                                                               lim, wide, margin_mm)
    tilt = np.degrees(np.arccos(np.clip(np.sum(out * D, axis=1), -1.0, 1.0)))
    return ClearTilt(out, need, np.any(out != D, axis=1), clear < margin_mm, clear, tilt, float(margin_mm), axes,
                     beyond)


def _ang2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Squared angles (deg^2) between unit vectors (broadcast over leading axes)."""
    return np.degrees(np.arccos(np.clip(np.sum(u * v, axis=-1), -1.0, 1.0))) ** 2


# --------------------------------------------------------------------------- the export's check
