"""The surface index of a cloud and the queries on it: vertical projection, snapping (lengths in mm).

:class:`SurfaceIndex` is a cloud prepared for the jit-compiled walk (spatial
hash, origin, orientation); :class:`SurfaceQuery` holds its nearest-neighbour
index (scipy cKDTree, :class:`jaxplan.cloud.NeighborIndex`); :func:`project_vertical` and :func:`snap` put points on the
surface through a quadric fitted to their neighbours
(:func:`jaxplan.kernels.surface.line_hits`). :mod:`jaxplan.planner`
re-exports all of these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import numpy as np

from .cloud import LocalNeighbors, NeighborIndex, PointCloud, surface_density
from .aot import AotFunction
from .errors import JaxplanError
from .kernels import neighbors, surface, walk as walk_kernel

#: Neighbours used by vertical projection and snapping.
K_SURFACE = 24
#: Largest per-cell slot count of the spatial hash (denser cells are subsampled): the walk's ``cap`` for every
#: capped grid (:func:`build_grid`).
MAX_CAP = 96
#: Per-cell counts that bound a grid's gather slots (:data:`SLOTS`) to 27 times the smallest of them holding its
#: fullest cell (they were the walk's caps, one compiled shape each; the slots are kept as they were).
CAPS = (16, 32, 64, 96)
#: Packed slots per neighbourhood query (a cloud gets the smallest that holds its fullest 3x3x3 block), and the
#: walk's packed ROI slots (:func:`jaxplan.planner.roi_slots`): powers of two, so that clouds whose density x stp²
#: differ by up to 2x share one compiled walk (a slot that holds no point has weight 0).
SLOTS = (32, 64, 128, 256, 512, 1024, 2048, 27 * MAX_CAP)


def on_device(a, dtype) -> jax.Array:
    """``a`` as a device array of ``dtype`` (converted by numpy: the same values as ``jnp.asarray(a, dtype)``,
    without the eager conversion kernel that a fresh process would load from the compile cache)."""
    return jax.device_put(np.asarray(a, dtype=dtype))


def bucket(n: int, minimum: int = 16) -> int:
    """Round ``n`` up to a size from a geometric ladder (ratio sqrt 2), to limit recompiles."""
    n = max(int(n), 1)
    size = minimum
    while size < n:
        size = int(math.ceil(size * 1.41421356 / 8.0) * 8)
    return size


#: The sizes a grid's point rows and cell rows are padded to (:func:`grid_rows`): powers of two from these. The
#: floor of the point rows is high (16,384: the built-in surfaces at their 20 points/mm²), so that every cloud of up
#: to 16,384 points (with its 8,192 cell rows, :func:`cell_rows`) is one class: padding only lengthens what the walk
#: gathers from and binary-searches, so a small cloud walks the same waypoints (was 4,096: three classes below it).
GRID_MIN_POINTS, GRID_MIN_CELLS = 16384, 1024


def cell_rows(n_cells: int, point_rows: int) -> int:
    """The padded row count of a grid's ``n_cells`` occupied cells: at least half its padded point rows
    (:func:`grid_rows`), so that the cell rows follow from the point rows and a cloud's compiled walk does not
    change with its step (the cell size); more (a power of two) only where the cells are so small that most hold
    one point. The cells are only binary-searched: padding them changes no waypoint."""
    return grid_rows(n_cells, max(GRID_MIN_CELLS, point_rows // 2))


#: The most entries (rows x slots) of a laid-out gather padded to the grid's cell rows (:func:`layout_rows`).
LAYOUT_CELL_ROWS_MAX = 2**25
#: The most entries (rows x slots, padded) of a gather laid out for the dilation of the occupied cells
#: (:attr:`kernels.neighbors.Grid.block_keys`, no ``lax.cond``: batched walks read it too); a grid whose dilation
#: needs more (a big scan: its memory) lays out its occupied cells only (single walks read it, a query in an empty
#: cell searching; batched walks search). The switch is :func:`build_grid`'s.
LAYOUT_DILATED_MAX = 2**27


def layout_rows(n_rows: int, cell_rows_: int, slots: int) -> int:
    """The padded row count ``B`` of the laid-out gather (:attr:`kernels.neighbors.Grid.block_rows`) of ``n_rows``
    laid-out cells (the occupied cells, or their dilation) of a grid of ``cell_rows_`` padded cell rows and
    ``slots`` gathered slots: where a layout of the cell rows holds at most :data:`LAYOUT_CELL_ROWS_MAX` entries,
    the power of two from the cell rows that holds them (the cell rows themselves for the occupied cells, and for
    a dilation but where most cells hold a few points: so ``B`` follows from the point rows and the slots, as the
    cell rows do, and the compiled walk does not change with the step), else the power of two from
    :data:`GRID_MIN_CELLS` that holds them (a big scan: ``B`` then follows its cells).
    Padding rows are never read (a query reads the row of its own cell), so ``B`` moves no waypoint.
    """
    if cell_rows_ * slots <= LAYOUT_CELL_ROWS_MAX:
        return grid_rows(n_rows, cell_rows_)
    return grid_rows(n_rows, GRID_MIN_CELLS)


def grid_rows(n: int, minimum: int) -> int:
    """The padded row count of a grid's ``n`` points or cells: the power of two ``minimum * 2**k`` that holds
    them. A grid's row counts set only the size of what the walk gathers from (its points, and the cells it
    binary-searches), not the shape of any arithmetic, so padding changes no waypoint; the coarse ladder (was
    ratio sqrt 2 from 1,024 points and 256 cells) makes most clouds of similar size one compiled walk shape."""
    size = minimum
    while size < n:
        size *= 2
    return size


#: The per-cell cap of an uncapped grid (:func:`build_grid` with ``capped=False``): every point of a cell is
#: gathered.
NO_CAP = 2**30


def _sorted_cell_keys(pts: np.ndarray, origin, lo, dims, cell: float, seed: int):
    """``(keys, perm)`` of :func:`build_grid`: each point's cell key, the points shuffled (``seed``) then sorted
    by key (``keys`` sorted, ``perm[i]`` the row of ``pts`` at position ``i``)."""
    n = len(pts)
    order = np.random.default_rng(seed).permutation(n)
    # each point's cell key, column by column (float64, exact below 2**31: the same integers as
    # floor((points - origin - lo) / cell)), then the keys of the shuffled points sorted together
    # with their shuffled positions as one int64 (key << bits | position): a plain sort, the same
    # order as a stable argsort of the shuffled keys, several times faster
    key = None
    for c in (2, 1, 0):
        t = pts[:, c] - origin[c]
        t -= lo[c]
        t /= cell
        np.floor(t, out=t)
        np.minimum(t, dims[c] - 1, out=t)
        if key is None:
            key = t
        else:
            key *= dims[c]
            key += t
    del t
    bits = max(1, int(n - 1).bit_length())
    comp = key.astype(np.int64)[order]
    del key
    comp <<= bits
    comp |= np.arange(n, dtype=np.int64)
    comp.sort()
    srt = comp & ((1 << bits) - 1)
    comp >>= bits
    key = comp
    perm = order[srt]
    del srt, order
    return key, perm


def _cap_and_slots(ijk_cells, counts, dims, capped: bool) -> tuple[int, int]:
    """The per-cell cap and the gather's slots of :func:`build_grid`'s grid (cells ``ijk_cells`` holding
    ``counts`` points)."""
    if capped:
        # the gather's slots as before the one cap: bounded by 27 times the smallest of CAPS that holds the fullest
        # cell; the cap itself is MAX_CAP for every cloud (one compiled shape): a cell holding at most MAX_CAP points
        # gives all of them under any cap that holds it, so only cells of more than MAX_CAP are subsampled, as before
        holds = next(c for c in CAPS if c >= min(MAX_CAP, counts.max()))
        cap = MAX_CAP
        fullest = neighbors.block_capacity(ijk_cells, counts, cap, dims)
        slots = min(next(k for k in SLOTS if k >= min(fullest, SLOTS[-1])), 27 * holds)
    else:
        cap = NO_CAP
        fullest = neighbors.block_capacity(ijk_cells, counts, int(counts.max()), dims)
        slots = next((k for k in SLOTS if k >= fullest), None) or bucket(fullest, SLOTS[-1])
    return cap, slots


def _layout(ukeys, starts, counts, dims, cap: int, slots: int, cell_rows_: int):
    """``(block_rows, block_counts, block_keys)`` of :func:`build_grid`'s laid-out gather: rows for the 3x3x3
    dilation of the occupied cells ``ukeys`` (sorted padded keys, int32 max padding) where they fit
    :data:`LAYOUT_DILATED_MAX` (and the padded grid's keys fit int32), else rows of the occupied cells
    (``block_keys`` ``None``)."""
    if float(np.prod(np.asarray(dims, np.float64) + 2)) < 2**31 - 1:
        centres = neighbors.dilation(ukeys, dims)
        b = layout_rows(len(centres), cell_rows_, slots)
        if b * slots <= LAYOUT_DILATED_MAX:
            rows, total = neighbors.block_layout(ukeys, starts, counts, dims, cap, slots, b, centres)
            pk = neighbors.padded_keys(centres, dims)
            return rows, total, np.concatenate([pk, np.full(b - len(pk), 2**31 - 1)])
    return (*neighbors.block_layout(ukeys, starts, counts, dims, cap, slots,
                                    layout_rows(len(ukeys), cell_rows_, slots)), None)


def build_grid(pts: np.ndarray, origin: np.ndarray, cell: float, seed: int = 0, capped: bool = True,
               dtype=np.float32, layout: bool = True):
    """The spatial hash (:class:`kernels.neighbors.Grid`) of the points ``pts`` (``(N, 3)`` mm) relative to
    ``origin``, in cells of ``cell`` mm: the one grid builder of the planner (:meth:`SurfaceIndex.build`) and
    the differentiable planner (:func:`jaxplan.diff.prepare`), with one padding policy (points and cells
    padded to the :func:`grid_rows` ladder, the gather's slots to :data:`SLOTS`).

    The points are shuffled (deterministically, ``seed``) before sorting by cell, so that where ``capped``
    a cell holding more than its cap (:data:`MAX_CAP`) is subsampled at random; ``capped=False``: every point of
    every cell is gathered (cap :data:`NO_CAP`). ``dtype``: the points' and the grid's float type on the device.
    ``layout``: the gather laid out once per cloud (:func:`kernels.neighbors.block_layout`: a query's ``K`` rows
    are one row of the grid's ``block_rows``, padded by :func:`layout_rows`), for every cell of the occupied
    cells' 3x3x3 dilation (``block_keys``: no query searches) or, where that would exceed
    :data:`LAYOUT_DILATED_MAX` entries, for the occupied cells only (:func:`_layout`); ``False``: each query
    searches its 27 cells (the same rows).

    Returns:
      ``(grid, cap, rows)``: ``rows[i]`` is the row of ``pts`` at grid row ``i`` (``(N,)``; the padding rows
      after them hold no point).
    """
    # per column (3x faster than reducing over axis 0; min and max commute with the shift by origin)
    lo = np.array([pts[:, c].min() - origin[c] for c in range(3)]) - 1e-3 * cell
    dims = np.floor((np.array([pts[:, c].max() - origin[c] for c in range(3)]) - lo) / cell).astype(np.int64) + 1
    if float(np.prod(dims.astype(np.float64))) >= 2**31 - 1:
        raise JaxplanError(f"stp {cell / walk_kernel.CELL_PER_STEP:.4g} mm (cells of {cell:.4g} mm) is too small for a "
                           f"cloud of extent {np.ptp(pts, axis=0).round(1).tolist()} mm")
    n = len(pts)
    key, perm = _sorted_cell_keys(pts, origin, lo, dims, cell, seed)
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])  # the keys are sorted: no second sort
    ukeys = key[starts]
    counts = np.diff(np.r_[starts, len(key)])
    ijk_cells = np.stack([ukeys % dims[0], (ukeys // dims[0]) % dims[1], ukeys // (dims[0] * dims[1])], axis=1)
    cap, slots = _cap_and_slots(ijk_cells, counts, dims, capped)
    # pad to bucketed sizes so similar clouds share compiled code
    n_pad = grid_rows(n, GRID_MIN_POINTS) - n
    m_pad = cell_rows(len(ukeys), n + n_pad) - len(ukeys)
    points = np.empty((n + n_pad, 3), dtype)
    rel = pts[perm]
    rel -= origin
    points[:n] = rel  # the shuffled, sorted points relative to the origin, as ``dtype``
    points[n:] = 1e9
    del rel
    layout = _layout(ukeys, starts, counts, dims, cap, slots, len(ukeys) + m_pad) if layout else None
    keys = np.concatenate([ukeys, np.full(m_pad, 2**31 - 1)]).astype(np.int32)
    starts = np.concatenate([starts, np.zeros(m_pad, np.int64)]).astype(np.int32)
    counts = np.concatenate([counts, np.zeros(m_pad, np.int64)]).astype(np.int32)
    # converted by numpy and put on the device as they are: no eager JAX op (each would load one
    # small executable from the compile cache in a fresh process)
    grid = neighbors.Grid(
        points=on_device(points, dtype),
        keys=on_device(keys, np.int32),
        starts=on_device(starts, np.int32),
        counts=on_device(counts, np.int32),
        lo=on_device(lo, dtype),
        cell=on_device(cell, dtype),
        dims=on_device(dims, np.int32),
        slots=on_device(np.arange(slots), np.int32),
        **({} if layout is None else dict(zip(("block_rows", "block_counts", "block_keys"),
                                               (None if a is None else on_device(a, np.int32) for a in layout)))),
    )
    return grid, cap, perm


# ----------------------------------------------------------------------------- index
@dataclass(frozen=True, eq=False)
class SurfaceIndex:
    """A cloud prepared for the jit-compiled walk: spatial hash + orientation.

    Build it with :meth:`build`. Device coordinates are float32 millimetres
    relative to ``origin`` (the cloud centroid, float64), which keeps float32
    accurate at scanner coordinates of several hundred millimetres.
    """

    cloud: PointCloud
    grid: neighbors.Grid
    cap: int
    origin: np.ndarray
    cell: float
    up: np.ndarray

    @classmethod
    def build(cls, cloud: PointCloud, stp: float, seed: int = 0, roi_min: float = 0.0) -> SurfaceIndex:
        """Index ``cloud`` for walks with steps up to ``stp`` mm and ROIs up to ``roi_min`` mm long.

        The hash cells are ``max(CELL_PER_STEP * stp, roi_min)`` wide (``roi_min``: the walk's
        fallback ROI, :func:`roi_length`, which the 3x3x3 block around the walk's query holds
        when it is at most one cell; 0 = the paper's ROI only); points are shuffled
        (deterministically, ``seed``) before sorting so that a cell holding more
        than ``cap`` points is subsampled at random.
        """
        if not isinstance(cloud, PointCloud):
            cloud = PointCloud(np.asarray(cloud))
        stp = float(stp)
        if not (stp > 0 and math.isfinite(stp)):
            raise JaxplanError(f"stp must be a finite positive length in mm, got {stp!r}")
        origin = _origin_of(cloud)
        cell = max(walk_kernel.CELL_PER_STEP * stp, float(roi_min))
        grid, cap, _ = build_grid(cloud.points, origin, cell, seed)
        return cls(cloud=cloud, grid=grid, cap=cap, origin=origin, cell=cell, up=_up_of(cloud))

    @property
    def max_step(self) -> float:
        """Largest step (mm) this index supports."""
        return self.cell / walk_kernel.CELL_PER_STEP


class SurfaceQuery:
    """Nearest-neighbour queries on a cloud (:class:`jaxplan.cloud.NeighborIndex`, scipy cKDTree), cached per cloud.

    Holds the cloud's centroid (``origin``), the side its normals face
    (``up``) and its mean point spacing (mm).
    """

    def __init__(self, cloud: PointCloud):
        self.cloud = cloud
        self.origin = _origin_of(cloud)
        self.up = _up_of(cloud)
        self._nn = LocalNeighbors(cloud.points)
        self.density = surface_density(cloud.points, index=self._nn)
        #: ``1 / sqrt(density)``, mm: a cloud point lies within 2.5 of these of almost any surface point.
        self.mean_spacing = 1.0 / math.sqrt(self.density)

    @classmethod
    def of(cls, cloud_or_index) -> SurfaceQuery:
        cloud = cloud_or_index.cloud if isinstance(cloud_or_index, SurfaceIndex) else cloud_or_index
        if not isinstance(cloud, PointCloud):
            raise JaxplanError("expected a PointCloud or SurfaceIndex")
        prep = cloud.prepared
        if prep.query is None:
            prep.query = cls(cloud)
        return prep.query

    def index(self, planar: bool = False) -> NeighborIndex:
        """The cloud's full neighbour index in 3-D, or in xy only (``planar``), built on first use.

        :meth:`knn` does not need it: it searches only the points near its queries
        (:class:`jaxplan.cloud.LocalNeighbors`) until its queries are spread over much of the cloud.
        """
        return self._nn.full(planar)

    def knn(self, queries: np.ndarray, k: int, planar: bool = False):
        """``(indices (Q, k), squared distances (Q, k))``; ``planar`` searches in xy only."""
        return self._nn.search(queries, k, planar=planar)


def _origin_of(cloud: PointCloud) -> np.ndarray:
    """The cloud's centroid (float64, mm), computed once per cloud."""
    prep = cloud.prepared
    if prep.origin is None:
        prep.origin = cloud.points.mean(axis=0)
    return prep.origin


def _up_of(cloud: PointCloud) -> np.ndarray:
    """Unit vector the surface normals should face (away from the tissue)."""
    if cloud.normals is not None:
        m = cloud.normals.mean(axis=0)
        if np.linalg.norm(m) > 0.2:
            return m / np.linalg.norm(m)
    return np.asarray(cloud.up, dtype=np.float64)


#: Points the walk's fallback ROI (its smallest level, ``L x L/2``) expects: see :func:`roi_length`.
ROI_FALLBACK_POINTS = 8.0
#: A waypoint must lie within this many mean point spacings of a cloud point (or half a step).
NEAR_SPACINGS = 2.0


def roi_length(density: float) -> float:
    """Length ``L`` (mm) of the walk's fallback ROI at ``density`` points/mm².

    Where none of the paper's ``stp x stp/2`` ROI levels holds enough points (a step short
    for the cloud), each step fits its quadric to the same levels at ``L x L/2`` instead:
    ``density * L * L / 2 = ROI_FALLBACK_POINTS`` in the smallest, four times that in the
    largest (``max(GROWTH) = 2``), so on a continuous cloud the fit never runs short.
    """
    return math.sqrt(2.0 * ROI_FALLBACK_POINTS / density)


def walk_params(q: SurfaceQuery, cell: float, adaptive: bool = True) -> tuple[float, float, float]:
    """``(roi_min, near, tangent_r)`` (mm) of a walk on the cloud of ``q`` with grid cells of ``cell`` mm: the
    fallback ROI's length (:func:`roi_length`, at most one cell: the query block holds it), the off-cloud
    tolerance (``NEAR_SPACINGS`` mean spacings) and the geodesic tangent plane's least fit radius (where the
    density puts ``TANGENT_POINTS`` points); all 0 without ``adaptive`` (the paper's ROI only)."""
    if not adaptive:
        return 0.0, 0.0, 0.0
    return (min(roi_length(q.density), cell), NEAR_SPACINGS * q.mean_spacing,
            math.sqrt(walk_kernel.TANGENT_POINTS / (math.pi * q.density)))


#: Surface indexes kept on a cloud (different cell sizes), most recently used last.
INDEX_CACHE = 4


def as_index(cloud_or_index, stp: float, roi_min: float = 0.0) -> SurfaceIndex:
    """Return ``cloud_or_index`` as a :class:`SurfaceIndex` valid for steps up to ``stp``
    and ROIs up to ``roi_min`` mm (its cells hold both).

    A :class:`PointCloud`'s indexes are built once per cell size and kept on the cloud (the last
    :data:`INDEX_CACHE` of them): a later path at the same step reuses its index.
    """
    if isinstance(cloud_or_index, SurfaceIndex):
        if stp <= cloud_or_index.max_step * (1 + 1e-6) and roi_min <= cloud_or_index.cell * (1 + 1e-6):
            return cloud_or_index
        cloud_or_index = cloud_or_index.cloud
    if not isinstance(cloud_or_index, PointCloud):
        return SurfaceIndex.build(cloud_or_index, stp, roi_min=roi_min)
    stp = float(stp)
    cell = max(walk_kernel.CELL_PER_STEP * stp, float(roi_min)) if stp > 0 and math.isfinite(stp) else None
    cache = cloud_or_index.prepared.indexes
    if cell is not None and cell in cache:
        index = cache.pop(cell)
        cache[cell] = index
        return index
    index = SurfaceIndex.build(cloud_or_index, stp, roi_min=roi_min)
    cache[index.cell] = index
    while len(cache) > INDEX_CACHE:
        cache.pop(next(iter(cache)))
    return index


# ------------------------------------------------------------------- surface queries
#: :func:`jaxplan.kernels.surface.line_hits`, its lowered module kept across runs (:mod:`jaxplan.aot`).
_line_hits = AotFunction("line_hits", jax.vmap(surface.line_hit, in_axes=(0, 0, 0, None, None)))


#: Queries of one :func:`_line_hits` call where a caller asks for fixed blocks (``block``; :func:`jaxplan.planner.map_path`
#: does): every call then has this shape (the last block padded), so that a query's hit is the same float32
#: numbers whatever else is asked with it (one path alone or in a batch of paths). Without ``block`` the queries
#: go in one call padded to a size of :func:`hit_rows`, whose kernel XLA rounds differently for some sizes (by up
#: to ~1e-5 mm; the wound fill, whose seeds and strokes amplify that, keeps it).
HIT_BLOCK = 256

#: The sizes a call of :func:`_line_hits` without ``block`` is padded to (:func:`hit_rows`): these, then powers of
#: two (the padding repeats a real query and is dropped). XLA rounds the kernel alike over ranges of sizes, not at
#: every size; the ladder keeps each size of the former one (sqrt 2 steps from 64) in its range on this project's
#: CPU, so the fill's hits are the same with a third of the shapes (BENCHMARKS.md, issue 30, branch i30f).
HIT_ROWS = (64, 256, 1184, 2048)


def hit_rows(m: int) -> int:
    """The queries a call of ``m`` queries is padded to (:data:`HIT_ROWS`, then powers of two)."""
    size = next((k for k in HIT_ROWS if k >= m), None)
    return size if size is not None else 1 << (max(int(m), 1) - 1).bit_length()


def _hits(cloud_or_index, queries: np.ndarray, direction: np.ndarray | None, planar: bool, block: int | None = None):
    index = SurfaceQuery.of(cloud_or_index)
    queries = np.asarray(queries, dtype=np.float64)
    idx, d2 = index.knn(queries, K_SURFACE, planar=planar)
    m = len(queries)
    mp = hit_rows(m) if block is None else max(1, -(-m // block)) * block
    size = mp if block is None else block
    idx = np.concatenate([idx, np.repeat(idx[:1], mp - m, axis=0)])
    nb = np.asarray(index.cloud.points[idx] - index.origin, np.float32)  # (Mp, K, 3)
    q = np.asarray(np.concatenate([queries, np.repeat(queries[:1], mp - m, axis=0)]) - index.origin, np.float32)
    dirs = np.broadcast_to(np.zeros(3, np.float32) if direction is None else np.asarray(direction, np.float32),
                           q.shape)
    up = on_device(index.up, np.float32)
    parts = [_line_hits(nb[i:i + size], q[i:i + size], dirs[i:i + size], direction is None, up)
             for i in range(0, mp, size)]
    p, n, inplane = (np.concatenate([np.asarray(b[j]) for b in parts])[:m] for j in range(3))
    p = np.asarray(p, dtype=np.float64) + index.origin
    n = np.asarray(n, dtype=np.float64)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    near = np.sqrt(d2[:, 0]) <= 2.5 * index.mean_spacing
    ok = near & np.all(np.isfinite(p), axis=1) & (np.linalg.norm(np.asarray(inplane), axis=1) <= 1.5)
    return p, n, ok


def project_vertical(cloud_or_index, xy, block: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direct projection: each planar point ``(x, y)`` dropped along z onto the surface.

    The vertical line through ``(x, y)`` is intersected with a quadric fitted to
    the ``K_SURFACE`` cloud points nearest in xy.

    Args:
      cloud_or_index: a :class:`PointCloud` or :class:`SurfaceIndex`.
      xy: ``(M, 2)`` planar points, mm.
      block: ask the surface in calls of this many points (:data:`HIT_BLOCK`: a point's answer then does not
        depend on the others asked with it); ``None``: one call.
    Returns:
      ``(points (M, 3), normals (M, 3), valid (M,))``; ``valid`` is False where
      ``(x, y)`` is not over the cloud (no cloud point within 2.5 mean spacings in xy,
      or the hit would be an extrapolation).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise JaxplanError("planar points contain NaN or infinite coordinates")
    z0 = SurfaceQuery.of(cloud_or_index).origin[2]
    return _hits(cloud_or_index, np.c_[xy, np.full(len(xy), z0)], np.array([0.0, 0.0, 1.0]), planar=True, block=block)


def snap(cloud_or_index, points, block: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move 3-D points onto the surface along the local quadric's normal (``block``: see :func:`project_vertical`).

    Returns ``(points (M, 3), normals (M, 3), valid (M,))``; ``valid`` is False
    for points farther than 2.5 mean spacings from every cloud point.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise JaxplanError("points contain NaN or infinite coordinates")
    return _hits(cloud_or_index, pts, None, planar=False, block=block)


def distance_to_surface(points: np.ndarray, cloud_or_index, block: int | None = None) -> np.ndarray:
    """Distance (mm) of each point from the cloud surface (a local quadric fit; ``block``: see
    :func:`project_vertical`)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0)
    foot, _, ok = snap(cloud_or_index, points, block)
    d = np.linalg.norm(points - foot, axis=1)
    return np.where(ok, d, np.inf)
