"""Touch-up strokes: the spots a layer's fill left out, printed before the next layer (mm, mm³).

The single-layer fill of a layer (:func:`jaxplan.fill.plan.plan_wounds`) can leave a pass out where its
print surface is narrow (a 1 mm slot on a wall of murine wound 1: 18 raster cells of 0.125 mm); when no
layer above reaches there, the repaired surface keeps a hole more than ``h`` deep. A printer's answer is a
short extra stroke: :func:`touch_up` replays the joined path with the bead model
(:mod:`jaxplan.layers.deposit`, levelled beads, each segment's thickness from
:func:`~jaxplan.layers.deposit.bead_heights`), finds the connected spots of the wound lying more than
``tol`` below the rebuilt skin once everything is printed, and adds strokes across each spot:

* **when**: at the start of the layer after the last one whose beads raised the spot (layer 1 when none
  did): the spot's surroundings then stand at the spot's own level, so the nozzle does not dip into a
  well; a spot the last layer itself reached is touched up at the end of the last layer;
* **where**: strokes that stay on the spot: a spot no wider than ``line_space`` across its principal axis
  (a slot) one straight stroke along it, end to end; any other its cells thinned to one seed per
  ``line_space / 2`` square, chained nearest first (a ring gets a stroke around it, a wider patch a
  meander), a jump of more than ``line_space`` starting a new stroke; waypoints every ``step`` mm at the
  height the spot's surface has at that moment (the bead model's column top of the spot's nearest cell:
  never below the bed, never above the skin), normal the skin frame's ``n0``; pass id ``TOUCH_UP_PASS``;
* **how much**: their beads' thickness comes from the same flow as every other segment (the remaining
  depth up to the skin, ``h`` under a later layer's beads), so the G-code (``W x bead x length``) and the
  predicted repair describe the same material.

The path is re-flowed and re-checked after every round (``rounds``): a touch-up changes the flow of
the segments after it. For a parabolic or rigid ink every round's flow is then solved for that bead's
cross-section (:mod:`jaxplan.layers.solve`), so the spots are where the model says the region stays low, and
``edge`` gives the wound's outer ring (which a bead's cross-section does not reach from the outermost pass)
its own, lower tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: ``pass_id`` of a touch-up stroke (-1 is a wound fill's perimeter loop)
TOUCH_UP_PASS = -2


@dataclass(frozen=True)
class TouchUps:
    """What :func:`touch_up` added: per round the number of spots found and strokes added (the last round
    finds none unless ``rounds`` ran out), the strokes' ``layers`` and their printed length (mm)."""

    spots: tuple
    strokes_by_layer: dict
    length_mm: float
    #: the bead model's column tops of the path returned, when its last round found no spot (else None)
    top: object = field(default=None, compare=False, repr=False)

    @property
    def n_strokes(self) -> int:
        return int(sum(self.strokes_by_layer.values()))

    def as_dict(self) -> dict:
        return dict(spots_per_round=list(self.spots), n_strokes=self.n_strokes,
                    strokes_by_layer={str(k): v for k, v in sorted(self.strokes_by_layer.items())},
                    length_mm=self.length_mm)


def _spots(grid, top: np.ndarray, tol: float, min_cells: int, wall=None, edge: tuple | None = None):
    """Connected groups (8-neighbours) of wound cells more than ``tol`` below the skin, wall cells
    (``wall(flat cell indices) -> bool``) left out: flat cell indices. ``edge``: ``(ring, edge_tol)``: cells
    within ``ring`` mm of the wound's edge count from ``edge_tol`` below the skin (the shallow outer ring a
    bead with a real cross-section leaves, under the tolerance of the rest)."""
    from scipy import ndimage

    short = grid.skin - top.reshape(grid.bed.shape)
    low = grid.inside & (short > tol)
    if edge is not None:
        ring = grid.inside & (ndimage.distance_transform_edt(grid.inside) * grid.cell <= edge[0])
        low |= ring & (short > edge[1])
    if wall is not None and low.any():
        cand = np.flatnonzero(low.ravel())
        low.ravel()[cand[wall(cand)]] = False
    lab, n = ndimage.label(low, structure=np.ones((3, 3), int))
    if n == 0:
        return []
    flat = lab.ravel()
    order = np.argsort(flat, kind="stable")
    bounds = np.searchsorted(flat[order], np.arange(1, n + 2))
    groups = [order[bounds[j]:bounds[j + 1]] for j in range(n)]
    return [g for g in groups if len(g) >= min_cells]


def wall_test(grid, frame_points: np.ndarray, pitch: float, tan_max: float = 4.0):
    """``cells -> bool``: the raster cells over a wall, where of the scan points within one sampling ``pitch``
    (frame ``uv``) one stands above another by more than ``tan_max`` times their distance in the frame
    (steeper than 76 degrees, as :func:`~jaxplan.layers.stack.print_surface`). A vertical wall has no area
    seen from above: the columns of the raster there take the interpolated heights of the wall's points, and
    a nozzle lays no bead on it."""
    from scipy.spatial import cKDTree

    tree = cKDTree(frame_points[:, :2])
    z = frame_points[:, 2]
    nv = grid.bed.shape[1]

    def wall(cells):
        q = np.c_[grid.gu[cells // nv], grid.gv[cells % nv]]
        out = np.zeros(len(cells), bool)
        for i, js in enumerate(tree.query_ball_point(q, r=pitch)):
            if len(js) > 1:
                p = frame_points[js]
                duv = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=2)
                out[i] = bool(np.any(z[js][:, None] - z[js][None, :] > tan_max * duv + 1e-9))
        return out

    return wall


def _strokes(grid, cells: np.ndarray, line_space: float, step: float, min_len: float):
    """Strokes (frame ``uv`` arrays) that stay on the spot's cells: one straight stroke along a spot no wider
    than ``line_space`` across its principal axis; else seed cells one per ``line_space / 2`` square of the spot, chained nearest first from the lowest ``(u, v)``; a jump longer than ``line_space``
    starts a new stroke; each chain densified every ``step`` mm (a lone seed: a stroke ``min_len`` long along
    the spot's principal axis)."""
    nv = grid.bed.shape[1]
    uv = np.c_[grid.gu[cells // nv], grid.gv[cells % nv]]
    d = uv - uv.mean(axis=0)
    if len(uv) > 1:
        a = np.linalg.eigh(d.T @ d)[1][:, -1]
    else:
        a = np.array([1.0, 0.0])
    a = a if (a[0], a[1]) >= (0.0, 0.0) else -a  # one sign: the same spot gives the same stroke
    s, t = d @ a, d @ np.array([-a[1], a[0]])
    if np.ptp(t) <= line_space:  # a straight slot (or a small spot): one stroke along it, end to end
        lo, hi = float(s.min()), float(s.max())
        if hi - lo < min_len:
            lo, hi = 0.5 * (lo + hi) - 0.5 * min_len, 0.5 * (lo + hi) + 0.5 * min_len
        m = max(2, int(np.ceil((hi - lo) / step)) + 1)
        off = 0.5 * float(t.max() + t.min())
        return [uv.mean(axis=0) + np.outer(np.linspace(lo, hi, m), a) + off * np.array([-a[1], a[0]])]
    pitch = 0.5 * line_space
    key = np.floor(uv / pitch).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    seeds = []
    for b in range(int(inv.max()) + 1):
        mine = np.flatnonzero(inv == b)
        centre = uv[mine].mean(axis=0)
        seeds.append(uv[mine[np.argmin(np.linalg.norm(uv[mine] - centre, axis=1))]])
    seeds = np.array(seeds)
    order = [int(np.lexsort((seeds[:, 1], seeds[:, 0]))[0])]
    left = np.ones(len(seeds), bool)
    left[order[0]] = False
    while left.any():
        d = np.linalg.norm(seeds - seeds[order[-1]], axis=1)
        d[~left] = np.inf
        j = int(np.argmin(d))
        order.append(j)
        left[j] = False
    chain = seeds[order]
    jumps = np.flatnonzero(np.linalg.norm(np.diff(chain, axis=0), axis=1) > line_space + 1e-9) + 1
    lines = []
    for piece in np.split(chain, jumps):
        if len(piece) == 1:
            piece = piece[0] + np.outer([-0.5 * min_len, 0.5 * min_len], a)
        seg = np.linalg.norm(np.diff(piece, axis=0), axis=1)
        pts = [piece[:1]]
        for p0, p1, L in zip(piece[:-1], piece[1:], seg):
            m = max(1, int(np.ceil(L / step)))
            pts.append(p0 + np.outer(np.arange(1, m + 1) / m, p1 - p0))
        lines.append(np.concatenate(pts))
    return lines


def _insert(tp, where: dict):
    """``tp`` with the strokes ``where[(layer, at_end)] = [(points, normals), ...]`` inserted at the start (or
    the end) of that layer; strokes renumbered in order, the touch-ups' pass ``TOUCH_UP_PASS``. Also returns
    each new waypoint's index in ``tp`` (-1: a touch-up's)."""
    from ..toolpath import ToolPath

    n = len(tp)
    layers = tp.layer
    pieces = []
    pos = 0
    keys = sorted(where, key=lambda kv: _insert_index(layers, *kv))
    for key in keys:
        at = _insert_index(layers, *key)
        if at > pos:
            pieces.append(("path", slice(pos, at)))
        for P, N in where[key]:
            pieces.append(("new", (key[0], P, N)))
        pos = at
    if pos < n:
        pieces.append(("path", slice(pos, n)))
    Ps, Ns, Ls, As, Ss, Ms, Bs, Os = [], [], [], [], [], [], [], []
    sid = -1
    mat_of = {int(k): int(tp.material[np.flatnonzero(layers == k)[0]]) for k in np.unique(layers)} \
        if tp.material is not None else None
    for kind, item in pieces:
        if kind == "path":
            st = tp.stroke[item]
            change = np.r_[True, st[1:] != st[:-1]]
            ids = sid + np.cumsum(change)
            sid = int(ids[-1])
            Ps.append(tp.points[item]), Ns.append(tp.normals[item]), Ls.append(layers[item])
            As.append(tp.pass_id[item]), Ss.append(ids)
            if tp.material is not None:
                Ms.append(tp.material[item])
            Bs.append(tp.bead_height[item] if tp.bead_height is not None else np.zeros(item.stop - item.start))
            Os.append(np.arange(item.start, item.stop))
        else:
            k, P, N = item
            sid += 1
            Ps.append(P), Ns.append(N), Ls.append(np.full(len(P), k)), As.append(np.full(len(P), TOUCH_UP_PASS))
            Ss.append(np.full(len(P), sid))
            if tp.material is not None:
                Ms.append(np.full(len(P), mat_of[k]))
            Bs.append(np.zeros(len(P)))
            Os.append(np.full(len(P), -1))
    mat = np.concatenate(Ms).astype(tp.material.dtype) if tp.material is not None else None
    return ToolPath(np.concatenate(Ps), np.concatenate(Ns), np.concatenate(Ls).astype(tp.layer.dtype),
                    np.concatenate(As).astype(tp.pass_id.dtype), np.concatenate(Ss).astype(tp.stroke.dtype),
                    tp.meta, mat, np.concatenate(Bs)), np.concatenate(Os)


def _insert_index(layers: np.ndarray, k: int, at_end: bool) -> int:
    idx = np.flatnonzero(layers == k)
    return int(idx[-1]) + 1 if at_end else int(idx[0])


def touch_up(tp, grid, skin, h: float, width: float, line_space: float, max_bead: float = 2.0,
             tol: float | None = None, rounds: int = 3, step: float = 0.25, min_cells: int = 1, wall=None,
             level: dict | None = None, feet: list | None = None, model: str = "levelled",
             edge: tuple | None = None):
    """Add touch-up strokes to the joined multi-layer path ``tp`` (module doc) over the raster ``grid`` of the
    wound with rebuilt skin ``skin``. ``tol``: the depth below the skin (mm) a spot must exceed, default
    ``h / 2``; ``wall``: ``cells -> bool``, the cells where no touch-up is printed (:func:`wall_test`; the
    planner adds the cells under an overhang); ``level``: :func:`~jaxplan.layers.deposit.bead_heights`'s (a
    re-plan's targets); ``feet``: the footprints of ``tp``'s segments, when known; ``model``: the ink's bead
    model (:func:`~jaxplan.layers.deposit.lay_path`); ``edge``: ``(ring mm, tol mm)``, the outer ring's own
    tolerance (:func:`_spots`). Returns ``(tool path, bead thickness per waypoint, TouchUps)``;
    with nothing to touch up the
    path comes back unchanged, and the footprints of its segments (for :func:`~jaxplan.layers.deposit.predict`)."""
    from scipy.spatial import cKDTree

    from .deposit import segment_footprints

    tol = 0.5 * h if tol is None else float(tol)
    n_layers, first = int(tp.layer.max()), int(tp.layer.min())  # a re-plan's path starts at layer K + 1
    if feet is None:
        feet = segment_footprints(grid, skin, width, tp)
    record = []  # the flow lays the beads: its record is lay_path(..., record=True)'s
    bead = _flow(tp, grid, skin, h, width, max_bead, feet, level, model, record)
    found, per_layer, length, final = [], {}, 0.0, None
    for _ in range(max(0, int(rounds))):
        laid = record.pop()
        top, before, last = laid.top, laid.before, laid.last
        spots = _spots(grid, top, tol, min_cells, wall, edge)
        found.append(len(spots))
        if not spots:
            final = top
            break
        where = {}
        for cells in spots:
            k_last = int(last[cells].max())
            if k_last >= n_layers:
                k, at_end, tops = n_layers, True, top
            else:
                k, at_end = max(first, k_last + 1), False
                tops = before[k]
            nv = grid.bed.shape[1]
            at = cKDTree(np.c_[grid.gu[cells // nv], grid.gv[cells % nv]])
            for uv in _strokes(grid, cells, line_space, step, 0.25 * width):
                z = tops[cells[at.query(uv)[1]]]  # the spot's own surface, not a higher neighbour's
                P = skin.to_world(np.c_[uv, z])
                N = np.tile(skin.n0, (len(P), 1))
                where.setdefault((k, at_end), []).append((P, N))
                per_layer[k] = per_layer.get(k, 0) + 1
                length += float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())
        tp, origin = _insert(tp, where)
        # a segment between two waypoints that were consecutive before keeps its footprint
        fresh = segment_footprints(grid, skin, width, tp, only=_new_segments(tp, origin))
        feet = [fresh[i] if fresh[i] is not None or o < 0 or i == 0 or origin[i - 1] != o - 1 else feet[o]
                for i, o in enumerate(origin)]
        bead = _flow(tp, grid, skin, h, width, max_bead, feet, level, model, record)
    return tp, bead, TouchUps(tuple(found), per_layer, length, final), feet


def _flow(tp, grid, skin, h, width, max_bead, feet, level, model, record):
    """The beads' thicknesses (:func:`~jaxplan.layers.deposit.bead_heights`; for a rigid or parabolic ink then
    :func:`~jaxplan.layers.solve.solve_beads`), the replay of the beads laid appended to ``record``."""
    from .deposit import bead_heights, lay_path, profiles
    from .solve import solve_beads

    # a parabolic bead's profile over its footprint: computed once, for the flow, the solve and the replay
    prof = profiles(grid, skin, width, tp, feet) if model == "parabolic" else None
    bead = bead_heights(tp, grid, skin, h, width, max_bead, feet=feet, level=level, model=model, laid=record,
                        prof=prof)
    if model in ("rigid", "parabolic"):
        bead = solve_beads(tp, grid, skin, h, width, feet, model, bead, max_bead, level=level, prof=prof)
        record[-1] = lay_path(grid, skin, tp, width, bead, levelled=False, feet=feet, record=True,
                              parabolic=model == "parabolic", prof=prof)
    return bead


def _new_segments(tp, origin: np.ndarray) -> np.ndarray:
    """Waypoints of ``tp`` whose segment is new (a touch-up's, or one whose start came from elsewhere)."""
    prev = np.r_[-2, origin[:-1]]
    return np.flatnonzero((origin < 0) | (prev != origin - 1))
