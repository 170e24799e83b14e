"""The point cloud that every planner stage reads: validated points, oriented normals.

Coordinates are millimetres. Normals are unit vectors oriented *away from the
tissue* (towards the printing nozzle). For clouds given without normals they
are estimated with open3d from local neighbourhoods and oriented towards
``up`` (default +z: the planar path lives in the cloud's xy plane and the
surface is seen from above).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ._memory import no_hugepage_advice
from .errors import JaxplanError

if TYPE_CHECKING:
    from .surface_index import SurfaceQuery

no_hugepage_advice()  # big arrays are allocated from here on: see jaxplan._memory

#: Fewest distinct points a cloud may have: a quadric has six coefficients.
MIN_POINTS = 6


class PreparedCloud:
    """What is derived from one frozen :class:`PointCloud` and kept for later calls, in one explicit record (the
    cloud's ``prepared``; the cloud's own fields are never written after construction): its
    :class:`~jaxplan.surface_index.SurfaceQuery`, centroid (mm), surface indexes by cell size
    (:func:`~jaxplan.surface_index.as_index`), the convex hull of its xy footprint
    (:func:`jaxplan.mapped.gap_cause`) and its differentiable surfaces (:func:`jaxplan.diff.prepare`)."""

    def __init__(self) -> None:
        self.query: SurfaceQuery | None = None
        self.origin: np.ndarray | None = None
        self.indexes: dict = {}
        self.footprint_hull: np.ndarray | None = None
        self.diff_surfaces: dict = {}


@dataclass(frozen=True, eq=False)
class PointCloud:
    """A validated surface point cloud, millimetres.

    Args:
      points: ``(N, 3)`` coordinates, mm. Must be finite, N >= 6 distinct points.
      normals: optional ``(N, 3)`` normals; normalized and oriented on construction
        towards the side the given normals mostly face (or ``up``).
      colors: optional ``(N, 3)`` RGB in [0, 1].
      fields: optional per-point scalar arrays (for example ``"label"``), each ``(N,)``.
      up: the viewing direction used to orient normals when their majority
        orientation is ambiguous or when normals are estimated.

    Exact duplicate points are dropped (keeping the first), with their colours,
    normals and fields; ``n_duplicates`` tells how many were dropped.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    fields: dict = field(default_factory=dict)
    up: tuple = (0.0, 0.0, 1.0)
    n_duplicates: int = 0
    #: the extent of the points per axis (mm; set on construction)
    extent: np.ndarray = field(init=False, repr=False, compare=False)
    #: what later calls derive from this cloud and keep (:class:`PreparedCloud`; made empty on construction)
    prepared: PreparedCloud = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise JaxplanError(f"point cloud must have shape (N, 3), got {pts.shape}")
        if len(pts) == 0:
            raise JaxplanError("point cloud is empty")
        if not np.all(np.isfinite(pts)):
            bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
            raise JaxplanError(f"point cloud has {bad} point(s) with NaN or infinite coordinates")
        extra = {}
        for name in ("normals", "colors"):
            arr = getattr(self, name)
            if arr is not None:
                arr = np.asarray(arr, dtype=np.float64)
                if arr.shape != pts.shape:
                    raise JaxplanError(f"{name} must have shape {pts.shape}, got {arr.shape}")
                extra[name] = arr
        fields = {}
        for key, val in dict(self.fields).items():
            val = np.asarray(val)
            if val.ndim == 2 and val.shape[1] == 1:
                val = val[:, 0]
            if val.shape[:1] != (len(pts),):
                raise JaxplanError(f"field {key!r} must have {len(pts)} values, got {val.shape}")
            fields[key] = val
        # exact duplicates
        keep = _first_occurrences(pts)
        n_dup = 0 if keep is None else len(pts) - len(keep)
        if n_dup:
            pts = pts[keep]
            extra = {k: v[keep] for k, v in extra.items()}
            fields = {k: v[keep] for k, v in fields.items()}
        if len(pts) < MIN_POINTS:
            what = "distinct points" if n_dup else "points"
            raise JaxplanError(
                f"point cloud has only {len(pts)} {what}; at least {MIN_POINTS} are needed for a quadric fit"
            )
        extent = np.array([np.ptp(pts[:, i]) for i in range(3)])  # per column: 3x faster than axis=0, same values
        object.__setattr__(self, "extent", extent)
        object.__setattr__(self, "prepared", PreparedCloud())
        if np.sort(extent)[-2] <= 1e-9 * max(1.0, float(extent.max())):
            raise JaxplanError("point cloud is degenerate: all points lie on a line")
        up = np.asarray(self.up, dtype=np.float64)
        up = up / np.linalg.norm(up)
        normals = extra.get("normals")
        if normals is not None:
            normals = _orient(_normalize_rows(normals), up)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "normals", normals)
        object.__setattr__(self, "colors", extra.get("colors"))
        object.__setattr__(self, "fields", fields)
        object.__setattr__(self, "up", tuple(float(u) for u in up))
        object.__setattr__(self, "n_duplicates", int(n_dup) + int(self.n_duplicates))

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return len(self.points)

    @property
    def n(self) -> int:
        """Number of points."""
        return len(self.points)

    @property
    def has_normals(self) -> bool:
        return self.normals is not None

    def subset(self, mask_or_index) -> PointCloud:
        """A new cloud of the selected points (boolean mask or index array)."""
        idx = np.asarray(mask_or_index)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        return PointCloud(
            self.points[idx],
            normals=None if self.normals is None else self.normals[idx],
            colors=None if self.colors is None else self.colors[idx],
            fields={k: v[idx] for k, v in self.fields.items()},
            up=self.up,
        )

    def to_open3d(self):
        """The cloud as an ``open3d.geometry.PointCloud`` (legacy API)."""
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        if self.normals is not None:
            pcd.normals = o3d.utility.Vector3dVector(self.normals)
        if self.colors is not None:
            pcd.colors = o3d.utility.Vector3dVector(np.clip(self.colors, 0.0, 1.0))
        return pcd

    # ----------------------------------------------------------------- normals
    def with_normals(self, k: int = 20) -> PointCloud:
        """This cloud with normals: its own if it has them, else estimated.

        Estimation uses open3d's PCA normals over the ``k`` nearest neighbours,
        oriented towards ``up``.
        """
        if self.normals is not None:
            return self
        normals = estimate_normals(self.points, k=k, up=np.asarray(self.up))
        return PointCloud(self.points, normals=normals, colors=self.colors, fields=self.fields, up=self.up)

    # ----------------------------------------------------------------- density
    def density(self, k: int = 16, sample: int = 4000, seed: int = 0) -> float:
        """Surface density in points per mm², from k-nearest-neighbour disc areas.

        For a sample of points, the k-th neighbour distance r_k gives a local
        density ``(k - 1) / (pi r_k^2)`` (the point itself excluded, unbiased
        for a Poisson process); the median over the sample is returned.
        """
        return surface_density(self.points, k=k, sample=sample, seed=seed)

    def spacing(self) -> float:
        """Median nearest-neighbour distance, mm."""
        d = knn(self.points, self.points[_sample_index(len(self.points), 4000, 0)], 2)[1][:, 1]
        return float(np.median(np.sqrt(d)))


# --------------------------------------------------------------------- helpers
def _first_occurrences(pts: np.ndarray) -> np.ndarray | None:
    """Sorted indices of the first occurrence of each distinct row, or None when all rows differ.

    Rows are hashed to one 64-bit integer (their coordinates' bits mixed; ``-0.0`` counts as ``0.0``),
    so only a 1-D integer sort of the hashes runs over the whole cloud; rows whose hash is shared
    are compared exactly (equal rows always share a hash, so none is missed). Keeps the first of
    each set of equal rows, as ``np.unique(..., return_index=True)`` does.
    """
    bits = np.ascontiguousarray(pts + 0.0).view(np.uint64).reshape(-1, 3)
    with np.errstate(over="ignore"):
        h = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)
        h ^= (h >> np.uint64(29)) ^ (bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F))
        h ^= (h >> np.uint64(32)) ^ (bits[:, 2] * np.uint64(0x165667B19E3779F9))
        h ^= h >> np.uint64(31)
    hs = np.sort(h)
    shared = hs[1:] == hs[:-1]
    if not shared.any():
        return None
    cand = np.flatnonzero(np.isin(h, hs[1:][shared]))  # rows whose hash is not unique (few)
    _, first = np.unique(pts[cand], axis=0, return_index=True)
    drop = np.ones(len(cand), bool)
    drop[first] = False  # of each set of equal candidate rows, np.unique keeps the first
    if not drop.any():
        return None
    keep = np.ones(len(pts), bool)
    keep[cand[drop]] = False
    return np.flatnonzero(keep)


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(norm)):
        raise JaxplanError("normals contain zero-length or non-finite vectors")
    return v / norm


def _orient(normals: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Flip normals to agree with the side that most of them face.

    The reference side is the sign of the mean normal along its own dominant
    direction; where that mean is ~zero the ``up`` vector decides.
    """
    mean = normals.mean(axis=0)
    ref = mean if np.linalg.norm(mean) > 0.2 else up
    ref = ref / np.linalg.norm(ref)
    # Flip normals clearly facing the other way; near-perpendicular ones (a rim
    # seen edge-on) are ambiguous and kept as given.
    s = normals @ ref
    flip = s < -0.1
    out = normals.copy()
    out[flip] *= -1.0
    return out


def _sample_index(n: int, sample: int, seed: int) -> np.ndarray:
    if n <= sample:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=sample, replace=False))


#: Fewest queries that :meth:`NeighborIndex.search` spreads over all cores.
PARALLEL_QUERIES = 4096


class NeighborIndex:
    """Exact k-nearest-neighbour search over a fixed set of points (built once, queried many times).

    scipy's ``cKDTree`` (built without median balancing, which halves its build time at millions
    of points; queries on all cores): the same neighbour sets, in the same order (by distance),
    as the open3d search it replaces, and the squared distances are computed from the
    coordinates (float64, summed as open3d does: bit-identical), so results do not depend on the tree.
    It builds faster than open3d's KD-tree on a multi-million-point scan (BENCHMARKS.md, issue 17, ``speed2``).
    """

    def __init__(self, points: np.ndarray, leafsize: int = 16):
        from scipy.spatial import cKDTree

        self._points = np.ascontiguousarray(points, dtype=np.float64)
        self._tree = cKDTree(self._points, leafsize=leafsize, balanced_tree=False, compact_nodes=False)
        self.n = len(points)

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(indices (Q, k) int64, squared distances (Q, k))`` of the ``k`` nearest points."""
        k = int(min(k, self.n))
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        # all cores for many queries; one thread for a path's few hundred, where starting the workers costs more
        # than the search (a warm map_path of 203 waypoints on a reused 100k-point cloud, best of 10 in 5
        # alternated rounds: 27.2-28.0 ms against 28.7-31.6 ms); the same neighbours either way
        _, idx = self._tree.query(q, k=k, workers=-1 if len(q) >= PARALLEL_QUERIES else 1)
        idx = np.asarray(idx, dtype=np.int64).reshape(len(q), k)
        d = self._points[idx] - q[:, None, :]
        # summed x, y, then z: bit for bit the squared distances of open3d's search
        return idx, (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]


def knn(points: np.ndarray, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k nearest neighbours of each query among ``points`` (a one-off :class:`NeighborIndex`).

    Returns ``(indices (Q, k) int64, squared distances (Q, k))``.
    """
    return NeighborIndex(points).search(queries, k)


def surface_density(points: np.ndarray, k: int = 16, sample: int = 4000, seed: int = 0,
                    index: NeighborIndex | None = None) -> float:
    """Median local surface density of ``points`` in points per mm² (see :meth:`PointCloud.density`).

    ``index``: an existing :class:`NeighborIndex` of ``points`` to reuse.
    """
    q = points[_sample_index(len(points), sample, seed)]
    k = int(min(k, len(points)))
    _, d2 = (index or NeighborIndex(points)).search(q, k)
    r2 = d2[:, -1]
    r2 = r2[r2 > 0]
    if len(r2) == 0:
        raise JaxplanError("cannot estimate density: neighbours coincide")
    return float(np.median((k - 1) / (np.pi * r2)))


def estimate_normals(points: np.ndarray, k: int = 20, up: np.ndarray | None = None) -> np.ndarray:
    """Unit normals by open3d's k-NN PCA, oriented towards ``up`` (default +z)."""
    import open3d as o3d

    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(min(k, len(points)))))
    pcd.orient_normals_to_align_with_direction(up)
    normals = np.asarray(pcd.normals).copy()
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


class LocalNeighbors:
    """Exact k-nearest-neighbour search for a few queries at a time, without a tree over the whole cloud.

    The same neighbours, in the same order, with the same squared distances, as :class:`NeighborIndex`
    over all ``points`` (3-D, or in xy with ``planar``, as an index of ``(x, y, 0)`` gives them), at a
    fraction of the cost when the queries are few or clustered: a KD-tree over a multi-million-point
    scan costs seconds to build, while a path's few hundred projections or the density's
    4,000 samples only need the points near them.

    The points are sorted once by xy cell (``cell`` mm squares, about the radius of :data:`LOCAL_K`
    neighbours at the cloud's xy density; one integer sort, 4 bytes a point). Each query compares
    itself with the points of the ``(2r + 1)^2`` cells around its own (``r = 1`` at first; numpy,
    float64, the squared distance summed x, y, then z as :class:`NeighborIndex` does) and keeps the
    ``k`` nearest. That is exact where its ``k``-th neighbour lies within ``r`` cells (every point
    nearer than that, in 3-D or in xy, is in those cells); a query where it does not is searched
    again over the cells out to its ``k``-th candidate's distance (an upper bound of the ``k``-th
    neighbour's, so that round is exact). The full :class:`NeighborIndex` (built once and kept)
    answers instead: a query that would compare itself with more than ``full_candidates`` points
    (far off the cloud), and every query on a cloud of fewer than ``min_points`` points or in a batch
    of more than ``max_query_share`` queries per point (the tree is cheaper there; the defaults are
    the class constants below). Exactly equal distances (a regular grid) may come in another order
    than the tree's.
    """

    #: Neighbours the cell size is chosen for (the largest ``k`` the planner asks for).
    LOCAL_K = 24
    #: Most candidates one query compares itself with before the full index is used instead.
    FULL_CANDIDATES = 20_000
    #: Query-candidate pairs compared at once (memory: about 40 bytes each).
    CHUNK_PAIRS = 2_000_000
    #: Smallest cloud searched locally (below it the full index), and the most queries per point: with
    #: more the full index is cheaper. Measured (2 busy cores): the density's 4,000 queries on a
    #: 12,550-point semi-ellipsoid 0.45 s locally (a third of them need a second, wider round on its
    #: steep rim) against 0.012 s for the tree; on a 5,000,000-point scan 0.2-0.4 s against 2-4 s.
    LOCAL_MIN_POINTS = 200_000
    MAX_QUERY_SHARE = 0.01

    def __init__(self, points: np.ndarray, min_points: int | None = None, max_query_share: float | None = None,
                 full_candidates: int | None = None):
        self._points = np.ascontiguousarray(points, dtype=np.float64)
        self.n = len(self._points)
        self.min_points = self.LOCAL_MIN_POINTS if min_points is None else int(min_points)
        self.max_query_share = self.MAX_QUERY_SHARE if max_query_share is None else float(max_query_share)
        self.full_candidates = self.FULL_CANDIDATES if full_candidates is None else int(full_candidates)
        self._ready = False
        self._full: dict = {}

    def full(self, planar: bool = False) -> NeighborIndex:
        """The :class:`NeighborIndex` of all the points (in xy only: ``planar``), built on first use and kept."""
        if planar not in self._full:
            pts = self._points
            self._full[planar] = NeighborIndex(np.c_[pts[:, :2], np.zeros(len(pts))] if planar else pts)
        return self._full[planar]

    def _setup(self) -> None:
        pts = self._points
        lo = np.array([pts[:, 0].min(), pts[:, 1].min()])  # per column: 3x faster than axis=0
        ext = np.maximum(np.array([pts[:, 0].max(), pts[:, 1].max()]) - lo, 1e-9)
        area = float(ext[0] * ext[1])
        cell = math.sqrt(self.LOCAL_K * area / (math.pi * self.n))
        cell = max(cell, math.sqrt(area / 2**24), 1e-9 * float(ext.max()))  # at most ~16M cells
        inv = 1.0 / cell
        # one spare column and row: a point's cell (the same rounding as a query's) is always inside
        dims = (ext * inv).astype(np.int64) + 2
        self._lo, self._inv, self._cell, self._dims = lo, inv, cell, dims
        # points lie above lo: truncation is the floor of _cells
        x = pts[:, 0] - lo[0]
        x *= inv
        keys = x.astype(np.int32)
        x = pts[:, 1] - lo[1]
        x *= inv
        iy = x.astype(np.int32)
        del x
        iy *= np.int32(dims[0])
        keys += iy
        del iy
        # the points sorted by cell (one int64 sort of key << 32 | index), and each cell's first slot
        comp = keys.astype(np.int64)
        comp <<= 32
        comp |= np.arange(self.n, dtype=np.int64)
        comp.sort()
        comp &= 0xFFFFFFFF
        self._order = comp.astype(np.int32 if self.n < 2**31 else np.int64)
        del comp
        self._starts = np.zeros(int(dims[0] * dims[1]) + 1, np.int64)
        np.cumsum(np.bincount(keys, minlength=int(dims[0] * dims[1])), out=self._starts[1:])
        self._ready = True

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer cell coordinates (unclipped, as floats) of the points ``xy`` (``(M, >= 2)``)."""
        ix = np.floor((xy[:, 0] - self._lo[0]) * self._inv)
        iy = np.floor((xy[:, 1] - self._lo[1]) * self._inv)
        return ix, iy

    def _ranges(self, ix, iy, r):
        """Per query, the slot ranges ``(first, size)`` (``(Q, C)``) of the rows of cells within ``r``."""
        nx, ny = int(self._dims[0]), int(self._dims[1])
        x0 = np.clip(ix - r, 0, nx).astype(np.int64)
        x1 = np.clip(ix + r + 1, 0, nx).astype(np.int64)
        y0 = np.clip(iy - r, 0, ny).astype(np.int64)
        y1 = np.clip(iy + r + 1, 0, ny).astype(np.int64)
        rows = np.arange(int(2 * r + 1))
        yy = y0[:, None] + rows[None, :]
        ok = yy < y1[:, None]
        # a row of cells is one run of slots: the cells are sorted by key = y * nx + x
        base = np.where(ok, yy, 0) * nx
        first = self._starts[base + x0[:, None]]
        end = self._starts[base + np.maximum(x1, x0)[:, None]]
        return first, np.where(ok, end - first, 0)

    def _brute(self, q, k, planar, first, size):
        """k nearest among each query's candidate slots; ``(idx, d2, count)`` (``count``: candidates)."""
        count = size.sum(axis=1)
        width = max(int(count.max()), k)
        nq, c = size.shape
        flat = size.ravel()
        total = int(flat.sum())
        run = np.repeat(np.arange(nq * c), flat)
        start_of_run = np.cumsum(flat) - flat
        slot = first.ravel()[run] + (np.arange(total) - start_of_run[run])
        qid = run // c
        pos = np.arange(total) - (np.cumsum(count) - count)[qid]
        pidx = self._order[slot].astype(np.int64)
        d = self._points[pidx] - q[qid]
        if planar:
            d[:, 2] = 0.0
        d2 = np.full((nq, width), np.inf)
        d2[qid, pos] = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]
        ids = np.full((nq, width), -1, np.int64)
        ids[qid, pos] = pidx
        o = np.argsort(d2, axis=1, kind="stable")[:, :k]
        return np.take_along_axis(ids, o, axis=1), np.take_along_axis(d2, o, axis=1), count

    def search(self, queries: np.ndarray, k: int, planar: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(indices (Q, k) int64, squared distances (Q, k))`` of the ``k`` nearest points
        (``planar``: nearest in xy, the distances in xy)."""
        k = int(min(k, self.n))
        q = np.array(queries, dtype=np.float64).reshape(-1, 3)
        if planar:
            q[:, 2] = 0.0
        if (planar in self._full or len(q) == 0 or self.n < self.min_points
                or len(q) > self.max_query_share * self.n or not np.all(np.isfinite(q))):
            return self.full(planar).search(q, k)
        if not self._ready:
            self._setup()
        idx = np.zeros((len(q), k), np.int64)
        d2 = np.zeros((len(q), k))
        ix, iy = self._cells(q)
        # a query off the grid starts with the cells out to the grid's nearest point and one more
        off = np.hypot(np.maximum.reduce([-ix, ix - (self._dims[0] - 1), np.zeros(len(q))]),
                       np.maximum.reduce([-iy, iy - (self._dims[1] - 1), np.zeros(len(q))]))
        r = 1.0 + np.ceil(off)
        pending = np.ones(len(q), bool)
        while pending.any():
            # a block wider than the grid (a query far off the cloud): the full index
            wide = pending & (r > float(self._dims.max()) + 2.0)
            if wide.any():
                i, d = self.full(planar).search(q[wide], k)
                idx[wide], d2[wide] = i, d
                pending &= ~wide
                if not pending.any():
                    break
            todo = np.flatnonzero(pending)
            for rr in np.unique(r[todo]):
                group = todo[r[todo] == rr]
                first, size = self._ranges(ix[group], iy[group], rr)
                count = size.sum(axis=1)
                big = count > self.full_candidates
                if big.any():  # far off the cloud: the full index
                    i, d = self.full(planar).search(q[group[big]], k)
                    idx[group[big]], d2[group[big]] = i, d
                    pending[group[big]] = False
                    group, first, size, count = group[~big], first[~big], size[~big], count[~big]
                per = max(1, self.CHUNK_PAIRS // max(int(count.max(initial=0)), k))
                for s in range(0, len(group), per):
                    g = group[s:s + per]
                    i, d, n = self._brute(q[g], k, planar, first[s:s + per], size[s:s + per])
                    reach = (rr - 1e-6) * self._cell
                    done = (n >= k) & (d[:, -1] <= reach * reach)
                    idx[g[done]], d2[g[done]] = i[done], d[done]
                    pending[g[done]] = False
                    # the k-th candidate's distance bounds the k-th neighbour's: the next round holds it
                    bound = np.ceil(np.sqrt(d[~done, -1]) * self._inv) + 2.0
                    nxt = np.where(n[~done] >= k, bound, 2.0 * rr)
                    r[g[~done]] = np.maximum(nxt, rr + 1.0)
        return idx, d2
