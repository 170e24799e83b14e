"""The batch: every wound of a call in one merged surface, and the batched step kernel (mm).

The only module that knows how the wounds are packed: each wound in its *canonical frame* (``u`` along its
principal direction ``e1``, ``v`` along ``e2``, ``h`` along its mean normal ``n0``), shifted to a slot of a
square-ish grid (8 steps + 10 mm apart), so that one :class:`jaxplan.planner.SurfaceIndex` and one vmapped kernel
call serve all of them; the stages work in slot coordinates through a :class:`Slot`'s methods. The step kernel
runs a set of rows as the calls of :func:`row_chunks` (one or two row classes: its time per row does not depend
on the rows of a call, ``benchmarks/bench_step_rows.py``, so padding is the only overhead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import planner
from ..cloud import PointCloud
from ..config import FillConfig
from ..kernels import neighbors
from ..kernels import step as step_kernel
from ..kernels import walk as walk_kernel
from .params import ZigzagParams
from .select import Wound


@dataclass(frozen=True, eq=False)
class Slot:
    """A wound in its canonical frame (u, v, h), shifted to its slot of the merged surface (mm).

    ``k`` is the wound's position in the batch; ``offset (3,)`` is added to
    canonical coordinates; ``rot (3, 3)`` has rows ``e1, e2, n0``;
    ``local_pts, local_nrm`` are the surface points near the wound, canonical.
    """

    k: int
    wound: Wound
    params: ZigzagParams
    offset: np.ndarray
    rot: np.ndarray
    local_pts: np.ndarray
    local_nrm: np.ndarray

    @property
    def config(self) -> FillConfig:
        return self.params.config

    def to_canon(self, p):
        return (np.asarray(p) - self.wound.region.origin) @ self.rot.T + self.offset

    def to_world(self, q):
        return (np.asarray(q) - self.offset) @ self.rot + self.wound.region.origin

    def n_to_world(self, n):
        return np.asarray(n) @ self.rot

    def uv(self, p):
        """The wound-frame ``(u, v)`` of slot points ``(..., >=2)``."""
        return np.asarray(p)[..., :2] - self.offset[:2]

    def xy(self, uv):
        """The slot ``(x, y)`` of wound-frame points ``(..., >=2)``: the inverse of :meth:`uv`."""
        return np.asarray(uv)[..., :2] + self.offset[:2]

    def place(self, q):
        """Slot points of wound-frame points ``(u, v, h)`` ``(..., 3)``."""
        return np.asarray(q) + self.offset

    def place_uv(self, uv, h):
        """Slot points ``(K, 3)`` at wound-frame ``uv (K, 2)`` and heights ``h (K,)`` along ``n0``."""
        return np.c_[self.xy(uv), np.asarray(h) + self.offset[2]]

    def on_height_map(self, uv):
        """Slot points ``(K, 3)`` on the wound's height map at wound-frame ``uv (K, 2)``."""
        return self.place_uv(uv, self.wound.region.height_at(uv))

    def height(self, p):
        """The slot height of the wound's height map under slot points ``(K, >=2)``."""
        return self.wound.region.height_at(self.uv(p)) + self.offset[2]

    def sdf(self, p):
        """Signed distance (mm) to the wound's outline (in its tangent plane) of slot points ``(K, >=2)``."""
        return self.wound.region.sdf_uv(self.uv(p))

    @property
    def surface_points(self) -> np.ndarray:
        """The surface points near the wound (``local_pts``) in the slot."""
        return self.local_pts + self.offset


def _local_surface(wound: Wound, margin: float):
    """The surface points near the wound (mm), in the wound's canonical frame (no offset)."""
    r = wound.region
    rot = np.stack([r.e1, r.e2, r.n0])
    sp = wound.surface.points
    sn = wound.surface.normals
    if len(sp) != len(wound.points):
        lo, hi = wound.points.min(axis=0) - margin, wound.points.max(axis=0) + margin
        m = np.all((sp >= lo) & (sp <= hi), axis=1)
        sp, sn = sp[m], sn[m]
    q = (sp - r.origin) @ rot.T
    qn = sn @ rot.T
    # keep the sheet the wound is on: points whose normal faces the wound side
    keep = qn[:, 2] > -0.2
    ulo, uhi, vlo, vhi = r.uv_bounds()
    keep &= (q[:, 0] > ulo - margin) & (q[:, 0] < uhi + margin) & (q[:, 1] > vlo - margin) & (q[:, 1] < vhi + margin)
    return rot, q[keep], qn[keep]


def prepare(wounds, params_list) -> list[Slot]:
    """The wounds in their canonical frames, laid out side by side so that one index serves all of them."""
    local = []
    for w, p in zip(wounds, params_list):
        margin = max(3.0 * p.point_space + p.line_space, 3.0)
        local.append(_local_surface(w, margin))
    # slots: a square-ish grid with gaps of 8 steps between neighbours
    gap = 8.0 * max((p.point_space for p in params_list), default=1.0) + 10.0
    per_row = max(1, int(math.ceil(math.sqrt(len(local)))))
    slots = []
    x = row_y = row_h = 0.0
    for i, (w, p, (rot, q, qn)) in enumerate(zip(wounds, params_list, local)):
        lo, hi = q.min(axis=0), q.max(axis=0)
        if i % per_row == 0:
            x = 0.0
            row_y += row_h + (gap if i else 0.0)
            row_h = 0.0
        offset = np.array([x - lo[0], row_y - lo[1], 0.0])
        x += (hi[0] - lo[0]) + gap
        row_h = max(row_h, hi[1] - lo[1])
        slots.append(Slot(k=i, wound=w, params=p, offset=offset, rot=rot, local_pts=q, local_nrm=qn))
    return slots


def merged_index(slots, stp_max: float):
    """One :class:`jaxplan.planner.SurfaceIndex` over the surfaces of all ``slots``."""
    pts = np.concatenate([j.surface_points for j in slots])
    nrm = np.concatenate([j.local_nrm for j in slots])
    cloud = PointCloud(pts, normals=nrm, up=(0.0, 0.0, 1.0))
    return planner.SurfaceIndex.build(cloud, stp_max)


def row_chunks(b: int, config: FillConfig | None = None) -> list[tuple[int, int, int]]:
    """``(start, stop, padded rows)`` of the step-kernel calls that run ``b`` rows: one call of
    ``config.step_min_rows`` rows where they fit, else calls of ``config.step_chunk_rows`` (the last padded)."""
    cfg = config if config is not None else FillConfig()
    if b <= cfg.step_min_rows:
        return [(0, b, cfg.step_min_rows)]
    big = cfg.step_chunk_rows
    return [(s, min(b, s + big), big) for s in range(0, b, big)]


def row_bucket(b: int, config: FillConfig | None = None) -> int:
    """Rows that a set of ``b`` rows costs the step kernel, padding included."""
    return sum(p for _, _, p in row_chunks(b, config))


def _one_step(grid, cap, roi_min, p, d, n, q, h, t, s):
    # (vmapped: the laid-out gather where it needs no lax.cond, else the 27 cells searched: neighbors.batchable)
    return step_kernel.step(neighbors.batchable(grid), cap, p, d, n, q, h, t, s, 1.0, roi_min, unroll=True)[:3]


def step_batch(index, P, D, N, prev, has_prev, turn, stp, config: FillConfig | None = None):
    """One conformal step of the planner's kernel for each row (vmapped, jit-compiled).

    Positions in mm; runs as the calls of :func:`row_chunks` (dispatched together, read back once).
    """
    import jax
    import jax.numpy as jnp

    global _step_rows
    if _step_rows is None:
        _step_rows = jax.jit(jax.vmap(_one_step, in_axes=(None, None, None, 0, 0, 0, 0, 0, 0, 0)),
                             static_argnums=1)
    b = len(P)
    o = index.origin
    f32 = lambda a: np.asarray(a, np.float32)
    args = [f32(np.asarray(P) - o), f32(D), f32(N), f32(np.asarray(prev) - o), np.asarray(has_prev, bool),
            f32(turn), f32(stp)]
    chunks = row_chunks(b, config)
    roi_min = np.float32(_roi_min(index))
    calls = []
    for s, e, bp in chunks:
        sel = np.r_[np.arange(s, e), np.full(bp - (e - s), s)]  # padding repeats a real row, then is dropped
        calls.append(_step_rows(index.grid, index.cap, roi_min, *(jnp.asarray(a[sel]) for a in args)))
    take = lambda k: np.concatenate([np.asarray(c[k])[:e - s] for c, (s, e, _) in zip(calls, chunks)])
    x = take(0).astype(np.float64) + o
    nx = take(1).astype(np.float64)
    nx /= np.maximum(np.linalg.norm(nx, axis=1, keepdims=True), 1e-30)
    ok = take(2) & np.all(np.isfinite(x), axis=1)
    return x, nx, ok


_step_rows = None


def _roi_min(index) -> float:
    """The fill's fallback ROI length (mm), the mapping walk's (:func:`jaxplan.planner.walk_params`)."""
    return planner.walk_params(planner.SurfaceQuery.of(index), index.cell)[0]


def walk_straight(index, starts, dirs, normals, counts, steps, config: FillConfig | None = None):
    """Straight walks (turn 0) of ``counts[i]`` steps of ``steps[i]`` mm (mm, world frame) on the device: the
    planner's walk (:func:`jaxplan.planner.walk_chunk`, rows vmapped, the calls of :func:`row_chunks`, up to
    ``planner.CHUNK`` steps each), a row ending at its first failed step. Returns each row's waypoints,
    its start included."""
    R, o = len(starts), index.origin
    counts = np.asarray(counts, np.int64)
    D = np.asarray(dirs, np.float64) - np.sum(dirs * normals, axis=1, keepdims=True) * normals
    D /= np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
    lp = max(1, int(math.ceil(counts.max(initial=0) / planner.CHUNK))) * planner.CHUNK
    stp = np.where(np.arange(lp) < counts[:, None], np.asarray(steps, np.float64)[:, None], 0.0)
    f32 = lambda a: np.asarray(a, np.float32)
    p0 = f32(np.asarray(starts) - o)
    state = (p0, f32(D), f32(normals), p0, np.zeros(R, bool), np.ones(R, bool), np.zeros(R, np.int32))
    pts, ok = np.zeros((R, lp, 3), np.float32), np.zeros((R, lp), bool)
    c = planner.CHUNK
    for s, e, bp in row_chunks(R, config):
        sel = np.r_[np.arange(s, e), np.full(bp - (e - s), s)]  # padding repeats a real row, then is dropped
        st = walk_kernel.State(*(a[sel] for a in state))
        z = np.zeros((bp, c), np.float32)
        no_restart = (np.zeros((bp, c, 3), np.float32), z[..., None] + f32([0, 0, 1]), z[..., None] + f32([1, 0, 0]),
                      np.zeros((bp, c), bool))
        for c0 in range(0, int(counts[s:e].max(initial=0)), c):
            n = np.int32(min(c, counts[s:e].max() - c0))
            st, out = planner.walk_chunk(index.grid, st, z, f32(stp[sel, c0:c0 + c]), *no_restart, n,
                                         np.float32(_roi_min(index)), np.float32(0.0), np.float32(0.0), cap=index.cap)
            pts[s:e, c0:c0 + c] = np.asarray(out[0])[:e - s]
            ok[s:e, c0:c0 + c] = np.asarray(out[2])[:e - s]
    pts = pts.astype(np.float64) + o
    return [np.concatenate([np.asarray(starts[i], np.float64)[None], pts[i][ok[i] & np.all(np.isfinite(pts[i]), 1)]])
            for i in range(R)]
