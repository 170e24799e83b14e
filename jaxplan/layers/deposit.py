"""The repair predicted before printing, and the flow that makes it end on the skin (mm, mm³).

**The bead model.** Every printed segment of the tool path lays a bead of width ``W`` and of the
thickness ``t`` the path carries (``ToolPath.bead_height``: per waypoint, the segment takes the mean
of its two ends; ``h`` where the path has none), the material the G-code extrudes
(``robot/export.py``: ``W * t * length`` per segment). The bead conforms to what lies beneath it: on
a raster of the skin frame (cell ``cell``) it raises every column under its footprint (the nozzle's disc of diameter ``W`` swept along the
segment on its tangent plane, projected onto the frame), by ``t / cos`` (``cos``: the normal's component along the skin frame's normal), so the
material is conserved: the raised volume is ``W t length``. The repaired surface is the bed plus every
bead's rise; overlapping beads stack. Against the rebuilt skin this gives:

* ``filled_fraction``: the cavity volume under both the repaired surface and the skin, over the
  cavity volume (between the bed and the skin);
* ``overfill_volume_mm3``: the repaired volume above the skin;
* ``deposited_volume_mm3``: the beads' volume (= filled + overfill, up to the raster);
* ``top_deviation_mm``: ``|repaired - skin|`` over the wound (mean, std, max), and its signed mean;
  the raster itself for the heatmap (paper Fig. 13f).

**The flow** (:func:`bead_heights`): the planner sets each waypoint's thickness with the same model,
in print order (all layers, bottom up), so that every column ends on the skin: a waypoint under the
next layer's beads gets the layer height ``h`` (layer k + 1 is layer k offset by ``h``), one with no
bead above it (the layer's outline ring, the last layer) the remaining depth up to the rebuilt skin,
and both less where the layer's own earlier beads already lie there (a zigzag's turn along the
perimeter loop, a pass end over the loop). For a parabolic or rigid ink the touch-ups then solve every
bead's thickness together (:mod:`jaxplan.layers.solve`): an overlapping neighbour laid later no longer
makes a bead's column too high.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._interp import linear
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


@dataclass(frozen=True, eq=False)
class Raster:
    """The skin-frame raster of one wound (mm): axes ``gu``, ``gv``, ``bed``, ``skin`` heights ``(nu, nv)``,
    ``inside`` (a cell of the wound), ``lo`` the corner of cell (0, 0) and the ``cell`` size."""

    gu: np.ndarray
    gv: np.ndarray
    bed: np.ndarray
    skin: np.ndarray
    inside: np.ndarray
    lo: np.ndarray
    cell: float


def wound_grid(points: np.ndarray, wound, width: float, cell: float) -> Raster:
    """The raster of ``wound`` (a :class:`~jaxplan.layers.depth.VolumeWound` of the scan ``points``): its
    extent widened by ``W``; the bed is the scan linearly interpolated, the skin the rebuilt one."""
    skin = wound.skin
    (gu, gv), q, f, inside, nn = wound_raster(points, wound.idx, skin, cell, margin=width, pad=width)
    bed = linear(f[:, :2], f[:, 2], q, nearest=nn)  # LinearNDInterpolator's, nearest outside the hull
    shape = (len(gu), len(gv))
    return Raster(gu, gv, bed.reshape(shape), skin.height(q).reshape(shape), inside.reshape(shape),
                  np.array([gu[0], gv[0]]) - cell / 2, float(cell))


#: the parabolic bead swept along its stroke (each cell raised by its nearest segment; :meth:`BeadStack.profile`)
SWEPT = True
#: a cell near the boundary between two consecutive segments of a stroke is shared between them: within
#: ``BLEND`` cells of the boundary (its distance from it the signed square root of the difference of its squared
#: distances to the two, the distance along a straight stroke), each segment takes its share linearly (half on
#: the boundary; the shares sum to one). A hard nearest-segment rule flips whole rows of cells from one segment
#: to the other when the path moves by micrometres (a re-plan's path printed after a registration 4 µm off:
#: touch-up strokes run on cell centres, their boundaries through rows of cells), and with the segments'
#: thicknesses different the bead's rise there jumped by up to 1.3 mm; the share makes the rise continuous
BLEND = 0.5


class BeadStack:
    """The bead model on a :class:`Raster`: the current top of every column, raised segment by segment."""

    def __init__(self, grid: Raster, skin, width: float):
        self.g, self.skin, self.W = grid, skin, float(width)
        self.top = grid.bed.copy().ravel()
        self.R = np.stack([skin.e1, skin.e2, skin.n0])  # world -> frame rotation

    def footprint(self, a, b, n) -> np.ndarray:
        """Raster cells (flat indices) under the segment ``a -> b`` (frame coordinates) with unit frame normal
        ``n``: the cells whose point on the segment's tangent plane lies within ``W/2`` (plus half a cell) of
        the segment (the nozzle's disc swept along it), projected on the frame."""
        g, W = self.g, self.W
        nz = float(n[2])
        if nz < 0.1:  # a segment on a wall steeper than 84 degrees raises no column from above
            return np.zeros(0, int)
        r = W / 2 + g.cell / 2  # a cell the disc reaches into counts (adjacent passes W apart leave no hairline)
        lo = np.floor((np.minimum(a[:2], b[:2]) - r - g.lo) / g.cell).astype(int)
        hi = np.floor((np.maximum(a[:2], b[:2]) + r - g.lo) / g.cell).astype(int)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, np.array(g.bed.shape) - 1)
        if np.any(hi < lo):
            return np.zeros(0, int)
        I, J = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        d = g.lo + (np.c_[I.ravel(), J.ravel()] + 0.5) * g.cell - a[:2]
        X = np.c_[d, -(n[0] * d[:, 0] + n[1] * d[:, 1]) / nz]  # on the tangent plane, relative to a
        T = b - a
        LL = float(T @ T)
        s = np.clip(X @ T / LL, 0.0, 1.0) if LL > 1e-18 else np.zeros(len(X))
        ok = np.einsum("ij,ij->i", X - s[:, None] * T, X - s[:, None] * T) <= r * r
        return I.ravel()[ok] * g.bed.shape[1] + J.ravel()[ok]

    def profile(self, cells, a, b, n, prev=None, nxt=None, swept: bool | None = None) -> np.ndarray:
        """Per cell of ``cells`` (a footprint of the segment ``a -> b``, frame, unit frame normal ``n``): the
        parabolic bead's relative height ``1 - 4 x² / W²`` at the cell's distance ``x`` from the segment on its
        tangent plane (0 beyond ``W/2``); a flat profile where every cell lies that far out.

        ``prev`` / ``nxt``: the stroke's segments before and after this one (``(start, end)`` frame points,
        ``None`` at a stroke's ends): the bead is swept along the stroke, so a cell belongs to the segment
        nearest it in the frame (shared with the neighbour near the boundary between them, :data:`BLEND`), and only
        that segment raises it: along a straight stroke the segments tile the bead end to end, the inside of a turn is not laid twice, the outside
        gets its wedge, and a stroke's ends their round caps (a stroke of one segment: both). ``swept``: the
        swept model (default: where ``prev`` or ``nxt`` is given); without it (the old model) a segment lays
        across itself only (no caps)."""
        g = self.g
        nv = g.bed.shape[1]
        uv = g.lo + (np.c_[cells // nv, cells % nv] + 0.5) * g.cell
        d = uv - a[:2]
        nz = max(float(n[2]), 0.1)
        X = np.c_[d, -(n[0] * d[:, 0] + n[1] * d[:, 1]) / nz]
        T = b - a
        LL = float(T @ T)
        s = X @ T / LL if LL > 1e-18 else np.zeros(len(X))
        swept = (prev is not None or nxt is not None) if swept is None else bool(swept)
        sc = np.clip(s, 0.0, 1.0) if swept else s
        x2 = np.einsum("ij,ij->i", X - sc[:, None] * T, X - sc[:, None] * T)
        w = np.clip(1.0 - 4.0 * x2 / (self.W * self.W), 0.0, None)
        if not swept:
            # across the segment only (no caps: consecutive segments tile a stroke's bead end to end)
            w = np.where((s >= 0.0) & (s < 1.0), w, 0.0)
        else:
            mine = _seg_d2(uv, a[:2], b[:2])
            if prev is not None:
                w *= _share(_seg_d2(uv, prev[0][:2], prev[1][:2]) - mine, g.cell)
            if nxt is not None:
                w *= _share(_seg_d2(uv, nxt[0][:2], nxt[1][:2]) - mine, g.cell)
        return w if w.sum() > 0 else np.ones(len(cells))

    def need(self, cells, target) -> float:
        """Volume (mm³) that fills the columns ``cells`` up to ``target`` (per cell)."""
        return float(np.maximum(target - self.top[cells], 0.0).sum()) * self.g.cell ** 2

    def lay(self, cells, volume: float, nz: float | None = None, weights: np.ndarray | None = None,
            current: np.ndarray | None = None) -> None:
        """Deposit ``volume`` mm³ over ``cells``: levelled (``nz`` None: the columns filled from the lowest up
        to one common height), rigid (raised by ``volume / area``: a bead of constant thickness conforming
        to what lies beneath) or, with ``weights``, raised in proportion to them (the parabolic bead:
        :meth:`profile`). ``current``: the columns' tops now (``top[cells]``), when the caller has them."""
        if volume <= 0 or len(cells) == 0:
            return
        a = self.g.cell ** 2
        # a footprint lists each cell once: plain fancy indexing adds to each once
        if weights is not None:  # a bead of that cross-section (parabolic: peak 1.5 volume / (W length))
            self.top[cells] += volume * weights / (float(weights.sum()) * a)
            return
        if nz is not None:
            self.top[cells] += volume / (len(cells) * a)
            return
        now = self.top[cells] if current is None else current
        c = np.sort(now)
        # the level L with sum(max(L - c, 0)) * a = volume: between two sorted column heights
        cum = np.cumsum(c)
        need = (_counts(len(c)) * c - cum) * a  # volume to raise the k lowest columns to the k-th height
        j = int(np.searchsorted(need, volume, side="right"))  # the level lies above c[j-1]
        level = (volume / a + cum[j - 1]) / j
        self.top[cells] = np.maximum(now, level)


_COUNTS = [np.arange(1, 1025)]


def _counts(n: int) -> np.ndarray:
    """``np.arange(1, n + 1)`` (a view of one kept array, grown as needed)."""
    if n > len(_COUNTS[0]):
        _COUNTS[0] = np.arange(1, 2 * n + 1)
    return _COUNTS[0][:n]


def _share(dd: np.ndarray, cell: float) -> np.ndarray:
    """A segment's share (0..1) of the cells whose squared distance to the neighbouring segment exceeds theirs to
    it by ``dd`` (mm²): 1/2 on the boundary, linear in the signed root of ``dd`` over ``BLEND`` cells either side
    (:data:`BLEND`); the neighbour's share is one minus it."""
    z = np.sign(dd) * np.sqrt(np.abs(dd))
    return np.clip(0.5 + z / (2.0 * BLEND * cell), 0.0, 1.0)


def _seg_d2(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance (mm²) of the 2-D points ``q`` to the segment ``a -> b``."""
    T = b - a
    LL = float(T @ T)
    s = np.clip((q - a) @ T / LL, 0.0, 1.0) if LL > 1e-18 else np.zeros(len(q))
    r = q - a - s[:, None] * T
    return np.einsum("ij,ij->i", r, r)


def stroke_neighbours(f: np.ndarray, printed: np.ndarray, i: int, swept: bool):
    """The stroke's segments before and after the segment into waypoint ``i`` (frame points), for
    :meth:`BeadStack.profile`; ``(None, None)`` unless ``swept``."""
    if not swept:
        return None, None
    prev = (f[i - 2], f[i - 1]) if i >= 2 and printed[i - 1] else None
    nxt = (f[i], f[i + 1]) if i + 1 < len(f) and printed[i + 1] else None
    return prev, nxt


def profiles(grid: Raster, skin, width: float, tp, feet: list) -> list:
    """Per waypoint of ``tp``: the parabolic bead's relative heights over the footprint ``feet[i]`` of the segment
    into it (:meth:`BeadStack.profile`, swept along the stroke as :data:`SWEPT` says), ``None`` where nothing is laid;
    every segment at once (numpy over the concatenated footprints, the same arithmetic as :meth:`BeadStack.profile`),
    so that the flow, the solve and the replay share one computation."""
    st = BeadStack(grid, skin, width)
    f, nf = bead_frame(st, tp)
    printed = tp.printed
    n = len(tp)
    nrm = np.r_[nf[:1], nf[1:] + nf[:-1]]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    out = [None] * n
    idx = np.array([i for i in np.flatnonzero(printed) if feet[i] is not None and len(feet[i])], int)
    if len(idx) == 0:
        return out
    lens = np.array([len(feet[i]) for i in idx])
    cells = np.concatenate([feet[i] for i in idx])
    sid = np.repeat(np.arange(len(idx)), lens)
    i_of = idx[sid]
    nv = grid.bed.shape[1]
    uv = grid.lo + (np.c_[cells // nv, cells % nv] + 0.5) * grid.cell
    a, b, nn = f[i_of - 1], f[i_of], nrm[i_of]
    d = uv - a[:, :2]
    nz = np.maximum(nn[:, 2], 0.1)
    X = np.c_[d, -(nn[:, 0] * d[:, 0] + nn[:, 1] * d[:, 1]) / nz]
    T = b - a
    LL = np.einsum("ij,ij->i", T, T)
    s = np.where(LL > 1e-18, np.einsum("ij,ij->i", X, T) / np.where(LL > 1e-18, LL, 1.0), 0.0)
    has_prev = (idx >= 2) & printed[np.maximum(idx - 1, 0)]
    has_next = (idx + 1 < n) & printed[np.minimum(idx + 1, n - 1)]
    if not SWEPT:
        has_prev[:] = has_next[:] = False
    swept = np.full(len(sid), SWEPT)
    sc = np.where(swept, np.clip(s, 0.0, 1.0), s)
    r = X - sc[:, None] * T
    w = np.clip(1.0 - 4.0 * np.einsum("ij,ij->i", r, r) / (st.W * st.W), 0.0, None)
    w = np.where(swept | ((s >= 0.0) & (s < 1.0)), w, 0.0)
    mine = _seg_d2_many(uv, a[:, :2], b[:, :2])
    hp, hn = has_prev[sid], has_next[sid]
    j = np.flatnonzero(hp)
    w[j] *= _share(_seg_d2_many(uv[j], f[i_of[j] - 2, :2], f[i_of[j] - 1, :2]) - mine[j], grid.cell)
    j = np.flatnonzero(hn)
    w[j] *= _share(_seg_d2_many(uv[j], f[i_of[j], :2], f[i_of[j] + 1, :2]) - mine[j], grid.cell)
    ends = np.cumsum(lens)
    for j in np.flatnonzero(np.add.reduceat(w, ends - lens) <= 0):  # no cell that close: a flat profile
        w[ends[j] - lens[j]:ends[j]] = 1.0
    for q, ws in zip(idx, np.split(w, ends[:-1])):
        out[q] = ws
    return out


def _seg_d2_many(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance (mm²) of each 2-D point ``q[j]`` to its segment ``a[j] -> b[j]`` (:func:`_seg_d2`)."""
    T = b - a
    LL = np.einsum("ij,ij->i", T, T)
    big = LL > 1e-18
    s = np.where(big, np.clip(np.einsum("ij,ij->i", q - a, T) / np.where(big, LL, 1.0), 0.0, 1.0), 0.0)
    r = q - a - s[:, None] * T
    return np.einsum("ij,ij->i", r, r)


def bead_frame(stack, tp):
    """The waypoints of ``tp`` in the skin frame of ``stack`` (mm) and their normals in it (unit)."""
    return stack.skin.to_frame(tp.points), tp.normals @ stack.R.T


def segment_footprints(grid: Raster, skin, width: float, tp, only: np.ndarray | None = None) -> list:
    """Per waypoint of ``tp``: the raster cells (flat indices) under the printed segment into it
    (:meth:`BeadStack.footprint`, the segment's normal the mean of its ends'), ``None`` at a stroke's start
    (and, with ``only``, at every waypoint not listed there)."""
    st = BeadStack(grid, skin, width)
    f, nf = bead_frame(st, tp)
    printed = tp.printed
    nrm = np.r_[nf[:1], nf[1:] + nf[:-1]]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    want = np.ones(len(tp), bool) if only is None else np.isin(np.arange(len(tp)), only)
    out = [None] * len(tp)
    idx = np.flatnonzero(printed & want)
    for i, cells in zip(idx, _footprints(st, f[idx - 1], f[idx], nrm[idx])):
        out[i] = cells
    return out


def _footprints(st: BeadStack, a: np.ndarray, b: np.ndarray, n: np.ndarray) -> list:
    """:meth:`BeadStack.footprint` of every segment ``a[j] -> b[j]`` (frame, unit frame normal ``n[j]``) at once:
    the same candidate cells in the same order and the same test, numpy over all of them."""
    g, W = st.g, st.W
    shape = np.array(g.bed.shape)
    r = W / 2 + g.cell / 2
    lo = np.maximum(np.floor((np.minimum(a[:, :2], b[:, :2]) - r - g.lo) / g.cell).astype(int), 0)
    hi = np.minimum(np.floor((np.maximum(a[:, :2], b[:, :2]) + r - g.lo) / g.cell).astype(int), shape - 1)
    ni, nj = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    count = np.where((n[:, 2] >= 0.1) & (ni > 0) & (nj > 0), ni * nj, 0)
    sid = np.repeat(np.arange(len(a)), count)
    k = np.arange(len(sid)) - np.repeat(np.cumsum(count) - count, count)
    I, J = lo[sid, 0] + k // nj[sid], lo[sid, 1] + k % nj[sid]
    A, T, N = a[sid], (b - a)[sid], n[sid]
    d0 = g.lo[0] + (I + 0.5) * g.cell - A[:, 0]
    d1 = g.lo[1] + (J + 0.5) * g.cell - A[:, 1]
    d2 = -(N[:, 0] * d0 + N[:, 1] * d1) / N[:, 2]
    LL = T[:, 0] * T[:, 0] + T[:, 1] * T[:, 1] + T[:, 2] * T[:, 2]
    big = LL > 1e-18
    s = np.where(big, np.clip((d0 * T[:, 0] + d1 * T[:, 1] + d2 * T[:, 2]) / np.where(big, LL, 1.0), 0.0, 1.0), 0.0)
    e0, e1, e2 = d0 - s * T[:, 0], d1 - s * T[:, 1], d2 - s * T[:, 2]
    ok = e0 * e0 + e1 * e1 + e2 * e2 <= r * r
    cells = (I * g.bed.shape[1] + J)[ok]
    return np.split(cells, np.cumsum(np.bincount(sid[ok], minlength=len(a)))[:-1])


def bead_heights(tp, grid: Raster, skin, h: float, width: float, max_bead: float = 2.0,
                 feet: list | None = None, level: dict | None = None, model: str = "levelled",
                 laid: list | None = None, prof: list | None = None) -> np.ndarray:
    """Per waypoint of the joined path ``tp`` (layers in print order): the thickness (mm, along the normal) of
    the bead laid on the segment into it (0 at a stroke's first waypoint), by the module doc's flow.

    A segment of layer k fills every column of its footprint up to the skin, except the columns that layer
    k + 1's footprints cover: those up to ``h / cos`` above the surface layer k is laid on (layer k + 1 is
    layer k offset by ``h``), and never above the skin. ``feet``: :func:`segment_footprints` of ``tp``, when
    known. ``level``: ``{layer k: flat column tops}``, the heights layer k's columns under layer k + 1 are
    filled to instead (a re-plan: the tops the plan predicted after layer k, whatever lies beneath now).
    ``model``: the beads laid as they settle (``levelled``, ``rigid``, ``parabolic``: :func:`lay_path`); a
    parabolic bead's shortfall is measured across its segment only (where it lies) and its thickness capped
    so that its crest stays at the target under its middle: the median, over the bead's core, of the room left
    under the target divided by the rise a unit thickness gives that cell (1.5 on a flat straight stretch, more
    on a slope or where the stroke's neighbouring segments take part of its strip). ``laid``: a list to which the
    :class:`Laid` record of the beads just flowed is appended (the replay :func:`lay_path` with ``record`` gives
    of the path and these thicknesses: the flow lays the same beads in the same order). ``prof``: the parabolic
    profiles of ``feet`` (:func:`profiles`), when known."""
    st = BeadStack(grid, skin, width)
    f, nf = bead_frame(st, tp)
    n = len(tp)
    printed = tp.printed
    nrm = np.r_[nf[:1], nf[1:] + nf[:-1]]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    if feet is None:
        feet = segment_footprints(grid, skin, width, tp)
    cover = _layer_covers(tp, feet, grid.bed.size)
    t = np.zeros(n)
    sk = grid.skin.ravel()
    seg = np.r_[0.0, np.linalg.norm(np.diff(f, axis=0), axis=1)]
    a = grid.cell ** 2
    nxt, base = None, st.top.copy()
    before, last = ({}, np.zeros(grid.bed.size, int)) if laid is not None else (None, None)
    if before is not None and n:
        before[int(tp.layer[0])] = st.top.copy()
    for i in range(1, n):
        k = int(tp.layer[i])
        if i == 1 or k != tp.layer[i - 1]:
            nxt = cover.get(k + 1)
            base = st.top.copy()  # the surface this layer is laid on
            if before is not None and k not in before:
                before[k] = base.copy()
        cells = feet[i]
        L = float(seg[i])
        if cells is None or len(cells) == 0 or L < 1e-9:  # nothing to lay (a repeated waypoint: no extrusion)
            continue
        target = sk[cells]
        if nxt is not None:  # columns under the next layer: up to h above the surface this layer is laid on
            goal = (level[k][cells] if level is not None and k in level
                    else base[cells] + h / max(float(nrm[i, 2]), 0.1))
            target = np.where(nxt[cells], np.minimum(target, goal), target)
        old = st.top[cells]
        if model == "parabolic":  # the bead lies across the segment only: what it must fill is there
            wts = (prof[i] if prof is not None
                   else st.profile(cells, f[i - 1], f[i], nrm[i], *stroke_neighbours(f, printed, i, SWEPT), swept=SWEPT))
            t[i] = _parabolic_thickness(st, cells, target, wts, width * L, max_bead * h)
            st.lay(cells, width * L * t[i], None, wts)
        else:  # st.need and st.lay on the tops just read
            t[i] = min(float(np.maximum(target - old, 0.0).sum()) * a / (width * L), max_bead * h)
            st.lay(cells, width * L * t[i], None if model == "levelled" else max(float(nrm[i, 2]), 0.1), current=old)
        if last is not None:
            last[cells[st.top[cells] > old + 1e-9]] = k
    if laid is not None:
        laid.append(Laid(st.top, before, last))
    return t


def _layer_covers(tp, feet: list, size: int) -> dict:
    """``{layer k: bool per raster cell}``: the cells under layer k's printed segments' footprints."""
    cover = {}
    for k in np.unique(tp.layer):
        m = np.zeros(size, bool)
        for i in np.flatnonzero((tp.layer == k) & tp.printed):
            m[feet[i]] = True
        cover[int(k)] = m
    return cover


def _parabolic_thickness(st: BeadStack, cells, target, wts, area: float, t_max: float) -> float:
    """A parabolic bead's thickness (mm) on the segment over ``cells`` with profile ``wts``
    (:meth:`BeadStack.profile`) and plan area ``area`` (W x length, mm²): the shortfall under ``target`` across
    its strip (``wts > 0``), capped at ``t_max`` and so that its crest stays at the target under its middle
    (``wts > 0.8``): the median of the room left there over what a unit thickness raises each cell by
    (``area w / (sum w x cell²)``: 1.5 w on a flat, straight stretch; more on a slope or a short strip)."""
    strip = wts > 0
    t = min(st.need(cells[strip], target[strip]) / area, t_max)
    core = wts > 0.8
    if core.any():
        rise = area * wts[core] / (float(wts.sum()) * st.g.cell ** 2)
        room = np.clip(target[core] - st.top[cells[core]], 0.0, None) / rise
        t = min(t, _median(room))
    return t


def _median(x: np.ndarray) -> float:
    """``np.median`` of a 1-D array (the same value), without its overhead on the small arrays of the flow."""
    v = np.sort(x)
    m = len(v) // 2
    return float(v[m]) if len(v) % 2 else float((v[m - 1] + v[m]) / 2)


def _unit(v):
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _samples(tp, step: float, h: float):
    """Points along every printed segment every ``step`` mm or less: ``(p, n, t, T)`` position, unit normal,
    bead thickness (mm) and unit tangent of the segment."""
    pr = np.flatnonzero(tp.printed)
    if len(pr) == 0:
        z = np.zeros((0, 3))
        return z, z, np.zeros(0), z
    a, b = tp.points[pr - 1], tp.points[pr]
    na, nb = tp.normals[pr - 1], tp.normals[pr]
    th = tp.bead_height if tp.bead_height is not None else np.full(len(tp), float(h))
    ta, tb = th[pr - 1], th[pr]
    seg = np.linalg.norm(b - a, axis=1)
    n_sub = np.maximum(1, np.ceil(seg / step).astype(int))
    rep = np.repeat(np.arange(len(pr)), n_sub + 1)
    s = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in n_sub])
    p = a[rep] + s[:, None] * (b[rep] - a[rep])
    n = na[rep] + s[:, None] * (nb[rep] - na[rep])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    T = (b - a) / np.maximum(seg, 1e-12)[:, None]
    return p, n, ta[rep] + s * (tb[rep] - ta[rep]), T[rep]


def bead_samples(tp, width: float, h: float, step: float):
    """World points along every printed segment every ``step`` mm, lifted ``h`` along the normal."""
    p, n, _, _ = _samples(tp, step, h)
    return p + h * n


def predict(points: np.ndarray, wound, tp, width: float, h: float, cell: float, grid: Raster | None = None,
            feet: list | None = None, model: str = "levelled") -> Deposit:
    """The bead model of ``tp`` over ``wound`` (a :class:`~jaxplan.layers.depth.VolumeWound` of the scan
    ``points``); see the module doc. ``metrics["rigid_beads"]``: the same figures with rigid beads (each
    raising the columns under it by its thickness, conforming to what lies beneath, not levelled). With
    ``model`` ``"rigid"`` or ``"parabolic"`` (the ink's) the figures are that model's, and
    ``metrics["levelled_beads"]`` the levelled ones."""
    g = grid if grid is not None else wound_grid(points, wound, width, cell)
    if feet is None:
        feet = segment_footprints(g, wound.skin, width, tp)
    m, top = _replay(g, wound.skin, tp, width, h, levelled=model == "levelled", feet=feet,
                     parabolic=model == "parabolic")
    if model != "levelled":
        m["levelled_beads"], _ = _replay(g, wound.skin, tp, width, h, levelled=True, feet=feet)
    m["rigid_beads"], _ = _replay(g, wound.skin, tp, width, h, levelled=False, feet=feet)
    top, inside = top.reshape(g.bed.shape), g.inside
    nanout = np.where(inside, 0.0, np.nan)
    return Deposit(g.gu, g.gv, g.bed + nanout, g.skin, top + nanout, g.cell, m)


@dataclass(frozen=True, eq=False)
class Laid:
    """A replay of a tool path on a :class:`Raster` (:func:`lay_path`): the column tops once every segment is
    laid (flat, mm along the skin frame's normal), and with ``record`` the tops at the start of every layer
    (``{layer: flat tops}``) and per cell the last layer whose beads raised it (0: none)."""

    top: np.ndarray
    before: dict | None = None
    last: np.ndarray | None = None


def lay_path(g: Raster, skin, tp, width: float, bead: np.ndarray, levelled: bool = True,
             feet: list | None = None, record: bool = False, parabolic: bool = False,
             top: np.ndarray | None = None, prof: list | None = None) -> Laid:
    """Lay every printed segment of ``tp`` on ``g`` in print order, levelled or rigid beads (:meth:`BeadStack.lay`)
    of width ``width`` and thickness ``bead`` per waypoint (mm; the segment into it), over the footprints
    ``feet`` (:func:`segment_footprints`; computed here when ``None``). ``record``: also the tops at each layer's
    start and the last layer that raised each cell (:class:`Laid`). ``parabolic``: each segment's material
    (``W x bead x length``) in a parabolic cross-section ``p (1 - 4 x² / W²)`` of the same area (``2 W p / 3``:
    its peak ``p`` is 1.5 times the bead thickness), conforming to what lies beneath. ``top``: the column tops
    to start from (flat; default the raster's bed). ``prof``: the parabolic profiles of ``feet``
    (:func:`profiles`), when known."""
    st = BeadStack(g, skin, width)
    if top is not None:
        st.top = np.asarray(top, float).copy()
    f, nf = bead_frame(st, tp)
    printed = tp.printed
    before, last = ({}, np.zeros(g.bed.size, int)) if record else (None, None)
    steps = range(len(tp)) if record else np.flatnonzero(printed)  # recording: every waypoint (the layer starts)
    # per segment (into waypoint i): its length and unit mean normal, in the frame
    seg = np.r_[0.0, np.linalg.norm(np.diff(f, axis=0), axis=1)]
    mean_n = np.r_[nf[:1], nf[1:] + nf[:-1]]
    mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1, keepdims=True), 1e-12)
    vol = width * seg * np.asarray(bead, float)
    layer = tp.layer
    for i in steps:
        if record:
            k = int(layer[i])
            if k not in before:
                before[k] = st.top.copy()
            if not printed[i]:
                continue
        nrm = mean_n[i]
        cells = feet[i] if feet is not None else st.footprint(f[i - 1], f[i], nrm)
        old = st.top[cells] if record or levelled else None  # a copy (fancy indexing)
        wts = None
        if parabolic and len(cells):
            wts = (prof[i] if prof is not None and prof[i] is not None
                   else st.profile(cells, f[i - 1], f[i], nrm, *stroke_neighbours(f, printed, i, SWEPT), swept=SWEPT))
        st.lay(cells, float(vol[i]), None if levelled else max(float(nrm[2]), 0.1), wts, current=old)
        if record:
            last[cells[st.top[cells] > old + 1e-9]] = k
    return Laid(st.top, before, last)


def _replay(g, skin, tp, width, h, levelled: bool, feet: list | None = None,
            parabolic: bool = False) -> tuple[dict, np.ndarray]:
    """Lay every printed segment of ``tp`` on ``g`` (levelled or rigid beads, :func:`lay_path`) and measure the
    repair: ``(metrics, flat column tops)``."""
    th = tp.bead_height if tp.bead_height is not None else np.full(len(tp), float(h))
    laid = lay_path(g, skin, tp, width, th, levelled and not parabolic, feet, parabolic=parabolic)
    top, sk, bed, inside = laid.top.reshape(g.bed.shape), g.skin, g.bed, g.inside
    a = g.cell * g.cell
    cav = np.clip(sk - bed, 0.0, None) * inside
    vol = float(cav.sum() * a)
    filled = float((np.clip(np.minimum(top, sk) - bed, 0.0, None) * inside).sum() * a)
    over = float(np.clip(top - np.maximum(sk, bed), 0.0, None).sum() * a)
    deposited = tp.bead_volume_mm3(width) if tp.bead_height is not None else float(width * h * tp.printed_length_mm())
    dev = (top - sk)[inside]
    ad = np.abs(dev)
    return dict(volume_mm3=vol, filled_volume_mm3=filled, filled_fraction=filled / vol if vol > 0 else None,
                overfill_volume_mm3=over, overfill_fraction=over / vol if vol > 0 else None,
                deposited_volume_mm3=deposited, deposited_fraction=deposited / vol if vol > 0 else None,
                raised_volume_mm3=float((top - bed).sum() * a),
                top_deviation_mm=dict(mean=float(ad.mean()), std=float(ad.std()), max=float(ad.max()),
                                      signed_mean=float(dev.mean()), p95=float(np.percentile(ad, 95))),
                deposition_cell_mm=g.cell,
                bead_model="parabolic" if parabolic else "levelled" if levelled else "rigid"), laid.top
