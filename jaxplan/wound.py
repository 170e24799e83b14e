"""Wound coverage paths: a zigzag fill generated directly on a wound's point cloud.

All lengths are millimetres, areas mm², times seconds. This implements the
paper's Section 2.2.1 (Figs. 3, 10, 11): a planar path mapped conformally no
longer covers a curved wound, so the fill is generated point by point on the
wound surface itself.

Which points are the wound (:func:`select_wounds`)
-------------------------------------------------
* a *labelled* cloud: a per-point field (default ``"label"``; 0 = healthy,
  k > 0 = wound k), as written by ``jaxplan surface murine-back``; each label
  value is a wound (split further if it has separate connected parts). The
  whole cloud is the surface the path walks on, so passes can run out over the
  healthy skin before they are clipped;
* a *colour rule* on a whole scan (``"red"`` or ``"color:R,G,B[:TOL]"``);
* a *wound-only* cloud (like the real scans: several wounds in one file): the
  points are split into connected components (neighbours closer than
  ``connect`` mm, default 2.5 sampling pitches), one wound each. Each wound
  then walks on its own points only, so a path never jumps to a neighbour
  even when two wounds almost touch.

Components with fewer than ``min_points`` points are ignored as scanner
speckle. Each wound reports its surface area, extent along/across its
principal direction, principal direction and mean normal.

Direct zigzag generation (:func:`plan_wounds`)
----------------------------------------------
For each wound, in its tangent frame (``e1`` principal direction by PCA or a
fixed ``direction``, ``e2 = n0 x e1``, ``n0`` the mean normal):

1. ``P_init`` is the middle of the widest cross-section orthogonal to ``e1``
   (of the indented region);
2. the *initial dot array*: from ``P_init`` the planner's step kernel
   (:func:`jaxplan.kernels.walk.step`) walks along ``+e2`` and ``-e2`` on the surface.
   Its steps are ``line_space / ceil(line_space / point_space)`` when
   ``line_space >= point_space`` (line_space reached in sub-steps, never one
   big step), else ``point_space``; the dots (pass seeds) sit at arc-length
   multiples of ``line_space`` along it (interpolated and snapped), plus one
   where it crosses the indented outline when the last regular dot stops
   more than ``line_space / 4`` short of it (so the edge strip is filled).
   Levels of the distance field (step 3) beyond the dot array's reach that
   still cross the wound elsewhere (a bulge, a lobe) get a seed of their own
   at their deepest point (:func:`_level_seeds`);
3. from every dot a *pass* is walked on both sides along the direction
   orthogonal to the dot array in the tangent plane (``~e1``), with steps of
   ``point_space`` of the planner's step kernel. Passes walked straight
   (geodesics) converge and cross on bowl-shaped wounds, so each step's turn
   steers its pass towards its own level set of the signed geodesic distance
   from the start line through ``P_init`` along ``e1`` (:class:`_Fields`, solved
   on the wound's height map by fast sweeping, all wounds in one call,
   :mod:`jaxplan.kernels.eikonal`; the regular dot k takes the level ``k * line_space`` exactly, so
   adjacent passes are ``line_space`` apart on the surface). Given the field
   the passes are independent: all live passes of all wounds advance
   together, one vmapped kernel call per column, padded to a few fixed batch
   shapes. The walk tracks its level only to a few hundredths of a mm and
   its chords cut inside curved level sets, which opens slivers between
   passes, so every walked waypoint, plus ``DENSIFY`` points per chord, is
   then moved across the pass onto its level set (Newton on the field). The
   final snap onto the cloud starts from the height-map point at each
   waypoint's (u, v) and moves along the cloud's normal, so the snapped
   waypoint lies over the very point of the field's surface that is on the
   level (on a steep wall a vertical offset between the height map and the
   cloud would otherwise shift the pass sideways);
4. *boundary handling*: every pass is first carried on from both ends along
   its level set over the wound's height map until it leaves the wound's
   extent (:func:`_extend_passes`: a wound-only cloud ends at its outline, a
   walk dies in a hole, and a pass must resume beyond a hole or across a
   notch of the outline); pieces of a pass's level set inside the wound that
   neither the walk nor the extension reached (a level bent back by a cliff
   goes on beyond it) become pieces of that pass (:func:`_orphan_pieces`);
   then every pass is cut to where the signed distance to the wound
   outline is at least ``indentation``; the cut points are the exact
   intersections with the indented outline (bisection on the chord, then
   snapped onto the surface);
5. passes are joined end to end into a continuous zigzag: the connector
   between two pass ends is the chord on the surface, pushed inside the
   indented outline where it would leave it (so it follows the outline). Where
   the outline is perpendicular to the passes the turns are right angles.
   Where no connector fits (a pass split by a concavity or a hole) a new
   *stroke* starts (travel move, nozzle lifted); with a perimeter loop, a
   stroke that would be a single pass piece shorter than a filament width (a
   level set grazing the indented outline, inside the perimeter's swath) is
   not printed (:data:`DAB_WIDTHS`). Every waypoint carries the surface
   normal.

A *perimeter* loop along the indented outline (waypoints every
``width / 8``, simplified where the outline is straight) is printed first;
it fills the band between the outline and the pass ends.

Guarantee: no waypoint lies outside the indented outline (beyond a tolerance
of 2 % of the filament width). Defaults: ``width`` 0.18 mm (the paper's dense
fills), ``line_space = width``, ``indentation = width / 2``, ``point_space``
from Eq. (5) for the wound's density, capped at ``AUTO_STEPS_PER_LINE`` (1.6) line spacings
(coarser steps cut corners between passes on curved wounds and leave gaps).

Bad input: an empty selection, a wound smaller than the filament (no indented
interior), ``line_space`` smaller than half the filament width (a ``line_space``
between ``width / 2`` and ``width`` is allowed: the filaments overlap) or larger
than the wound, non-positive parameters and a ``point_space`` too small for the cloud
density raise :class:`JaxplanError` (for several wounds, a wound that cannot be
planned is reported as *skipped* with its reason; an error is raised only if
none can be planned, or with ``strict=True``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import coverage as _cov
from .cloud import PointCloud, surface_density
from .coverage import WoundRegion
from .errors import JaxplanError

#: Default filament width (mm): the paper's dense fills (Section 3.4).
DEFAULT_WIDTH = 0.18
#: Fewest points of a connected component that counts as a wound.
MIN_POINTS = 30
#: Default connectivity radius, in sampling pitches.
CONNECT_PITCHES = 2.5
#: Tolerance (fraction of the filament width) for "inside the indented outline".
INSIDE_TOL = 0.02
#: Chord subdivisions used to find where a pass crosses the indented outline.
SUBDIV = 8
#: Fewest ROI points a planner step needs (kernel MIN_ROI) at the largest ROI growth (1.5 x 0.75).
_MIN_ROI_AREA = 6.0 / (1.5 * 0.75)


# ====================================================================== wounds
@dataclass(eq=False)
class Wound:
    """One wound: its points, the surface it lies on, its region and frame (mm).

    Attributes:
      index: 1-based wound number in the selection.
      label: label value (labelled clouds) or None.
      points, normals: the wound's points ``(N, 3)`` and unit normals.
      surface: the :class:`PointCloud` the path walks on (the whole labelled
        cloud, or the wound's own points for wound-only clouds).
      region: the wound's :class:`jaxplan.coverage.WoundRegion`.
    """

    index: int
    label: int | None
    points: np.ndarray
    normals: np.ndarray
    surface: PointCloud
    region: WoundRegion
    density: float
    source: str = ""

    @property
    def area_mm2(self) -> float:
        if not hasattr(self, "_area"):
            self._area = self.region.area()
        return self._area

    @property
    def extent_mm(self) -> tuple[float, float]:
        return self.region.extent()

    @property
    def principal(self) -> np.ndarray:
        return self.region.e1

    @property
    def normal(self) -> np.ndarray:
        return self.region.n0

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)

    def describe(self) -> dict:
        """Area (mm²), extent (mm), principal direction, normal, centroid, point count."""
        length, width = self.extent_mm
        return dict(
            wound=self.index,
            label=self.label,
            n_points=int(len(self.points)),
            area_mm2=self.area_mm2,
            extent_mm=[length, width],
            principal_direction=self.principal.tolist(),
            normal=self.normal.tolist(),
            centroid=self.centroid.tolist(),
            density_per_mm2=self.density,
        )


def _parse_labels(spec):
    """``(kind, value)`` from a ``--labels`` spec (see :func:`select_wounds`)."""
    if spec is None:
        return None, None
    if not isinstance(spec, str):
        raise JaxplanError(f"labels must be a string spec, got {spec!r}")
    s = spec.strip()
    if s.lower() == "none" or s.lower() == "all":
        return "all", None
    if s.lower() == "red":
        return "color", ("red", None, None)
    if s.lower().startswith("color:") or s.lower().startswith("colour:"):
        parts = s.split(":")[1:]
        try:
            rgb = [float(x) for x in parts[0].split(",")]
            tol = float(parts[1]) if len(parts) > 1 else 0.15
        except (ValueError, IndexError):
            raise JaxplanError(f"bad colour rule {spec!r}; use color:R,G,B[:TOL] with R,G,B in [0, 1] or 0-255") from None
        if len(rgb) != 3:
            raise JaxplanError(f"bad colour rule {spec!r}; it needs three components R,G,B")
        rgb = np.asarray(rgb)
        if rgb.max() > 1.0:
            rgb = rgb / 255.0
        return "color", ("rgb", rgb, tol)
    if "=" in s:
        name, vals = s.split("=", 1)
        try:
            values = [int(float(v)) for v in vals.split(",") if v.strip()]
        except ValueError:
            raise JaxplanError(f"bad label values in {spec!r}; use FIELD=1,3") from None
        return "field", (name.strip(), values)
    return "field", (s, None)


def _color_mask(colors, rule):
    kind, rgb, tol = rule
    if kind == "red":
        return (colors[:, 0] - np.maximum(colors[:, 1], colors[:, 2])) > 0.15
    return np.linalg.norm(colors - rgb, axis=1) <= tol


def _components(points: np.ndarray, radius: float) -> np.ndarray:
    """Connected-component labels of points closer than ``radius`` (mm)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    a = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(a, directed=False)
    # order components by size, largest first, ties by position
    counts = np.bincount(lab)
    order = np.lexsort((np.arange(len(counts)), -counts))
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[lab]


def select_wounds(
    cloud: PointCloud,
    labels: str | None = None,
    connect: float | None = None,
    min_points: int = MIN_POINTS,
    direction=None,
    band: float = 1.0,
) -> tuple[list[Wound], list[dict]]:
    """Find the wounds in ``cloud`` (mm).

    Args:
      cloud: the scan.
      labels: how to tell wound points: ``None`` = the ``"label"`` field if the
        cloud has one, else the whole cloud is wound (wound-only cloud);
        ``"FIELD"`` = a per-point field, > 0 on wounds (each value one wound);
        ``"FIELD=1,3"`` = only those values; ``"red"`` = reddish points
        (R - max(G, B) > 0.15); ``"color:R,G,B[:TOL]"`` = points within TOL of
        that colour; ``"all"`` = every point is wound.
      connect: connectivity radius (mm) for splitting into connected parts
        (default 2.5 sampling pitches).
      min_points: smaller parts are ignored (scanner speckle).
      direction: optional fixed principal direction (3-vector) for every wound.
      band: see :meth:`WoundRegion.build`.
    Returns:
      ``(wounds, ignored)``: the wounds (largest first within a label) and a
      list of dicts describing ignored tiny parts.
    """
    if not isinstance(cloud, PointCloud):
        raise JaxplanError("select_wounds needs a PointCloud")
    cloud = cloud.with_normals()
    kind, value = _parse_labels(labels)
    if kind is None:
        kind, value = ("field", ("label", None)) if "label" in cloud.fields else ("all", None)
    pts, nrm = cloud.points, cloud.normals
    groups = []  # (label or None, indices)
    if kind == "all":
        wound_only = True
        groups.append((None, np.arange(len(pts))))
    elif kind == "field":
        name, values = value
        if name not in cloud.fields:
            have = ", ".join(sorted(cloud.fields)) or "none"
            raise JaxplanError(f"cloud has no per-point field {name!r} (fields: {have})")
        f = np.asarray(cloud.fields[name])
        if not np.issubdtype(f.dtype, np.number):
            raise JaxplanError(f"field {name!r} is not numeric")
        f = np.rint(f).astype(np.int64)
        vals = sorted(set(np.unique(f[f > 0]).tolist()))
        if values is not None:
            missing = [v for v in values if v not in vals]
            if missing:
                raise JaxplanError(f"no points with {name} = {', '.join(map(str, missing))}")
            vals = sorted(values)
        if not vals:
            raise JaxplanError(f"no wound points: field {name!r} has no value > 0")
        wound_only = False
        for v in vals:
            groups.append((int(v), np.flatnonzero(f == v)))
    else:
        if cloud.colors is None:
            raise JaxplanError("a colour rule needs a cloud with colours")
        m = _color_mask(cloud.colors, value)
        if not m.any():
            raise JaxplanError("the colour rule selects no points")
        wound_only = False
        groups.append((None, np.flatnonzero(m)))

    wounds, ignored = [], []
    surf_tree = None
    for lab, idx in groups:
        if len(idx) < min_points:
            ignored.append(dict(label=lab, n_points=int(len(idx)), reason=f"fewer than {min_points} points"))
            continue
        dens = surface_density(pts[idx], k=min(16, len(idx)))
        pitch = 1.0 / math.sqrt(dens)
        radius = float(connect) if connect is not None else CONNECT_PITCHES * pitch
        if not radius > 0:
            raise JaxplanError(f"connect radius must be positive, got {connect}")
        comp = _components(pts[idx], radius)
        for c in range(comp.max() + 1):
            sel = idx[comp == c]
            if len(sel) < min_points:
                ignored.append(dict(label=lab, n_points=int(len(sel)), reason=f"fewer than {min_points} points"))
                continue
            wp, wn = pts[sel], nrm[sel]
            if wound_only:
                surface = cloud.subset(sel)
                support = None
                support_n = None
            else:
                surface = cloud
                if surf_tree is None:
                    surf_tree = cKDTree(pts)
                lo, hi = wp.min(axis=0), wp.max(axis=0)
                near = np.flatnonzero(np.all((pts >= lo - 5.0) & (pts <= hi + 5.0), axis=1))
                keep = np.setdiff1d(near, sel, assume_unique=False)
                support, support_n = pts[keep], nrm[keep]
            try:
                region = WoundRegion.build(wp, wn, support=support, support_normals=support_n,
                                           direction=direction, band=band, pitch=pitch, up=cloud.up)
            except JaxplanError as exc:
                ignored.append(dict(label=lab, n_points=int(len(sel)), reason=str(exc)))
                continue
            wounds.append(Wound(index=len(wounds) + 1, label=lab, points=wp, normals=wn, surface=surface,
                                region=region, density=dens, source="wound-only" if wound_only else "labelled"))
    if not wounds:
        reasons = sorted({d["reason"] for d in ignored})
        raise JaxplanError("no wound found: " + ("; ".join(reasons) if reasons else "the selection is empty"))
    return wounds, ignored


# ================================================================== parameters
@dataclass
class ZigzagParams:
    """Resolved fill parameters (mm)."""

    point_space: float
    line_space: float
    indentation: float
    width: float
    perimeter: bool = True
    #: what the user should know about these parameters (e.g. an automatic step forced long by a sparse cloud)
    warnings: tuple = ()

    def as_dict(self):
        return dict(point_space=self.point_space, line_space=self.line_space, indentation=self.indentation,
                    width=self.width, perimeter=self.perimeter)


def _num(name, value, allow_zero=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise JaxplanError(f"{name} must be a number of mm, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise JaxplanError(f"{name} must be a finite {'non-negative' if allow_zero else 'positive'} length in mm, got {value!r}")
    return v


#: The automatic point_space is at most this many line spacings (see :func:`resolve_params`).
AUTO_STEPS_PER_LINE = 1.6


def resolve_params(wound: Wound, point_space="auto", line_space=None, indentation=None, width=None,
                   perimeter: bool = True) -> ZigzagParams:
    """Check and complete the fill parameters for ``wound`` (see the module doc)."""
    w = DEFAULT_WIDTH if width is None else _num("width", width)
    ls = w if line_space is None else _num("line_space", line_space)
    ind = w / 2.0 if indentation is None else _num("indentation", indentation, allow_zero=True)
    if ls < 0.5 * w * (1 - 1e-9):
        raise JaxplanError(
            f"line_space {ls:g} mm is smaller than half the filament width {w:g} mm "
            f"(every point would be printed more than twice)"
        )
    min_ps = math.sqrt(_MIN_ROI_AREA / wound.density)
    warnings = []
    if point_space is None or (isinstance(point_space, str) and point_space.strip().lower() == "auto"):
        # Eq. (5) (density * stp * stp/2 = 20), but no longer than AUTO_STEPS_PER_LINE line spacings
        # (and not below 1.25x the sparsest step that still fits a quadric, where walks die):
        # long chords over a curved wound cut corners between passes and leave gaps (murine-back at
        # 6 points/mm^2: Eq. 5 gives 2.6 mm steps and 89.6-91.8 % coverage, 1.2 mm steps 95-96 %; at 15
        # points/mm^2 with 0.5 mm passes 1.2 mm steps give 97.4-97.9 %, 0.8 mm steps 98.1-98.9 %).
        ps = max(min(math.sqrt(40.0 / wound.density), AUTO_STEPS_PER_LINE * ls), 1.25 * min_ps)
        if ps > AUTO_STEPS_PER_LINE * ls * (1 + 1e-9):
            warnings.append(
                f"the cloud is sparse ({wound.density:.3g} points/mm²): the automatic point_space is {ps:.3g} mm, "
                f"{ps / ls:.1f} line spacings (at most {AUTO_STEPS_PER_LINE:g} wanted); the passes cut corners and "
                "the zigzag may break into separate strokes; use a denser scan or a larger --line-space"
            )
    else:
        ps = _num("point_space", point_space)
        if ps < min_ps:
            raise JaxplanError(
                f"point_space {ps:g} mm is too small for a cloud of {wound.density:.3g} points/mm² "
                f"(at least {min_ps:.3g} mm: each step's quadric needs 6 points)"
            )
    length, wid = wound.extent_mm
    if ps > 0.5 * max(length, 1e-9):
        raise JaxplanError(f"point_space {ps:g} mm is larger than half of wound {wound.index} ({length:.3g} mm long)")
    return ZigzagParams(point_space=ps, line_space=ls, indentation=ind, width=w, perimeter=bool(perimeter),
                        warnings=tuple(warnings))


# ============================================================ canonical layout
@dataclass(eq=False)
class _Job:
    """A wound in its canonical frame (u, v, h) shifted to its slot of the merged surface."""

    wound: Wound
    params: ZigzagParams
    offset: np.ndarray  # (3,) slot offset added to canonical coordinates
    rot: np.ndarray  # (3, 3) rows e1, e2, n0
    local_pts: np.ndarray
    local_nrm: np.ndarray
    skipped: str | None = None
    result: dict = field(default_factory=dict)

    def to_canon(self, p):
        return (np.asarray(p) - self.wound.region.origin) @ self.rot.T + self.offset

    def to_world(self, q):
        return (np.asarray(q) - self.offset) @ self.rot + self.wound.region.origin

    def n_to_world(self, n):
        return np.asarray(n) @ self.rot

    def n_to_canon(self, n):
        return np.asarray(n) @ self.rot.T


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


def _prepare(wounds, params_list):
    """Canonical jobs laid out side by side so that one index serves all of them."""
    jobs = []
    x = 0.0
    row_y = 0.0
    row_h = 0.0
    for w, p in zip(wounds, params_list):
        margin = max(3.0 * p.point_space + p.line_space, 3.0)
        rot, q, qn = _local_surface(w, margin)
        jobs.append(_Job(wound=w, params=p, offset=np.zeros(3), rot=rot, local_pts=q, local_nrm=qn))
    # slots: a square-ish grid with gaps of 8 steps between neighbours
    gap = 8.0 * max((j.params.point_space for j in jobs), default=1.0) + 10.0
    n = len(jobs)
    per_row = max(1, int(math.ceil(math.sqrt(n))))
    for i, j in enumerate(jobs):
        lo, hi = j.local_pts.min(axis=0), j.local_pts.max(axis=0)
        if i % per_row == 0:
            x = 0.0
            row_y += row_h + (gap if i else 0.0)
            row_h = 0.0
        j.offset = np.array([x - lo[0], row_y - lo[1], 0.0])
        x += (hi[0] - lo[0]) + gap
        row_h = max(row_h, hi[1] - lo[1])
    return jobs


def _merged_index(jobs, stp_max):
    from . import planner

    pts = np.concatenate([j.local_pts + j.offset for j in jobs])
    nrm = np.concatenate([j.local_nrm for j in jobs])
    cloud = PointCloud(pts, normals=nrm, up=(0.0, 0.0, 1.0))
    return planner.SurfaceIndex.build(cloud, stp_max)


# ================================================================ the zigzag
def _widest(region: WoundRegion, ind: float):
    """(u, v) of the middle of the widest cross-section orthogonal to e1 of the indented region."""
    m = region.sdf >= ind
    if not m.any():
        return None
    cols = np.flatnonzero(m.any(axis=1))
    centre = np.mean(cols)
    # longest run of inside cells in each column: run length ending at each cell, then its maximum
    idx = np.arange(m.shape[1])
    last_out = np.maximum.accumulate(np.where(m, -1, idx[None, :]), axis=1)
    run = np.where(m, idx[None, :] - last_out, 0)[cols]
    longest = run.max(axis=1)
    end = np.argmax(run, axis=1)  # the first of the longest runs
    # the widest column; of equally wide ones the nearest the middle (then the first)
    k = np.lexsort((cols, np.abs(cols - centre), -longest))[0]
    i, n = cols[k], longest[k]
    jmid = end[k] - (n - 1) / 2.0
    return region.u0 + i * region.cell, region.v0 + jmid * region.cell, n * region.cell


def _arc_points(pts, valid, spacing, first_k):
    """Points at arc length k * spacing (k >= first_k) along a walked polyline, with tangents."""
    p = pts[valid]
    if len(p) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    ks = np.arange(first_k, int(math.floor(s[-1] / spacing + 1e-6)) + 1)
    if len(ks) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), ks
    t = np.minimum(ks * spacing, s[-1])
    j = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(p) - 2)
    a = (t - s[j]) / np.maximum(seg[j], 1e-12)
    q = p[j] + (p[j + 1] - p[j]) * a[:, None]
    tang = p[j + 1] - p[j]
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    return q, tang, ks


def _bisect(region_sdf, a, b, level, iters=24):
    """Points on segments a->b (a inside: sdf >= level, b outside) where sdf = level."""
    lo = np.zeros(len(a))
    hi = np.ones(len(a))
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        p = a + (b - a) * mid[:, None]
        ins = region_sdf(p) >= level
        lo = np.where(ins, mid, lo)
        hi = np.where(ins, hi, mid)
    return a + (b - a) * lo[:, None]


def _runs(mask):
    """(start, end) index pairs (end exclusive) of True runs."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _clip_passes(job, polys, level, stp):
    """Intervals of each pass polyline (canonical coords) inside sdf >= level.

    All passes of a wound are evaluated together: ``SUBDIV`` samples per
    chord in one signed-distance lookup, then every crossing of the level
    set is found by one vectorized bisection.

    Returns, per polyline, a list of ``(points (K, 3), from_walk (K,) bool)``;
    the cut points are the intersections with the level set (still to be snapped).
    """
    reg = job.wound.region
    off = job.offset

    def sdf(p):  # canonical coordinates -> region uv is (x, y) - offset
        return reg.sdf_uv(p[:, :2] - off[:2])

    n = SUBDIV
    t = np.arange(n) / n
    subs = []
    for poly in polys:
        if len(poly) == 1:
            subs.append(poly)
            continue
        a, b = poly[:-1], poly[1:]
        sub = (a[:, None, :] + (b - a)[:, None, :] * t[None, :, None]).reshape(-1, 3)
        subs.append(np.r_[sub, poly[-1:]])
    lens = [len(x) for x in subs]
    if not subs:
        return []
    ins_all = sdf(np.concatenate(subs)) >= level
    ins_list = np.split(ins_all, np.cumsum(lens)[:-1])
    # every crossing: (inside sample, outside sample)
    runs_list, pa, pb = [], [], []
    for sub, ins in zip(subs, ins_list):
        runs = _runs(ins) if len(sub) > 1 else ([(0, 1)] if ins[0] else [])
        runs_list.append(runs)
        if len(sub) == 1:
            continue
        for s0, s1 in runs:
            if s0 > 0:
                pa.append(sub[s0])
                pb.append(sub[s0 - 1])
            if s1 < len(sub):
                pa.append(sub[s1 - 1])
                pb.append(sub[s1])
    cuts = _bisect(sdf, np.asarray(pa), np.asarray(pb), level) if pa else np.zeros((0, 3))
    ci = 0
    result = []
    for poly, sub, runs in zip(polys, subs, runs_list):
        out = []
        if len(poly) == 1:
            if runs:
                out.append((poly, np.ones(1, bool)))
            result.append(out)
            continue
        for s0, s1 in runs:
            pts, walk_flags = [], []
            if s0 > 0:
                pts.append(cuts[ci])
                walk_flags.append(False)
                ci += 1
            # walked vertices inside the run (sub index multiple of n)
            for v in range(int(math.ceil(s0 / n)), (s1 - 1) // n + 1):
                pts.append(poly[v])
                walk_flags.append(True)
            if s1 < len(sub):
                pts.append(cuts[ci])
                walk_flags.append(False)
                ci += 1
            pts = np.asarray(pts)
            flags = np.asarray(walk_flags)
            # drop walked vertices that crowd a cut point
            keep = np.ones(len(pts), bool)
            if len(pts) >= 3:
                if not flags[0] and np.linalg.norm(pts[1] - pts[0]) < 0.25 * stp and flags[1]:
                    keep[1] = False
                if not flags[-1] and np.linalg.norm(pts[-2] - pts[-1]) < 0.25 * stp and flags[-2]:
                    keep[-2] = False
            out.append((pts[keep], flags[keep]))
        result.append(out)
    return result


def _extend_passes(job, polys, stp, fields, levels):
    """Carry every pass on from both ends along its level set over the height map (mm).

    A pass's walk ends at the edge of the cloud (a wound-only scan ends at its
    outline), in a hole of the scan, at a defect the quadric cannot fit, or
    where its level set bends back (:data:`MAX_TURN_COS`). From its last two
    waypoints each end goes on in steps of ``stp`` along the pass's level set
    (Newton on the field; a step that would turn more than the same limit
    from the end's heading goes straight), lifted onto the wound's height
    map, until it leaves the wound's extent. Clipping to the indented outline
    then keeps what lies inside: the pass resumes beyond a hole, and across a
    notch of the outline in the lobe on the other side, instead of leaving
    a strip of the wound unfilled. All ends of all passes advance together.

    Args:
      polys: pass polylines (canonical coordinates), one per pass.
      fields: the :class:`_Fields` of the march; ``levels``: ``(field row, level)`` per pass (or None).
    Returns:
      the extended polylines.
    """
    reg = job.wound.region
    off = job.offset
    ulo, uhi, vlo, vhi = reg.uv_bounds()
    U, Dv, jj, tt, who = [], [], [], [], []
    for i, (poly, lv) in enumerate(zip(polys, levels)):
        if len(poly) < 2 or lv is None:
            continue
        for forward in (True, False):
            end, prev = (poly[-1], poly[-2]) if forward else (poly[0], poly[1])
            d = (end - prev)[:2]
            nd = np.linalg.norm(d)
            if nd < 1e-9:
                continue
            U.append(end[:2] - off[:2])
            Dv.append(d / nd)
            jj.append(lv[0])
            tt.append(lv[1])
            who.append((i, forward))
    if not U:
        return polys
    U, Dv, jj, tt = np.asarray(U), np.asarray(Dv), np.asarray(jj), np.asarray(tt)
    D0 = Dv.copy()
    lo = np.array([ulo - stp, vlo - stp])
    hi = np.array([uhi + stp, vhi + stp])
    alive = np.all((U >= lo) & (U <= hi), axis=1)
    ext = [[] for _ in who]
    for _ in range(int(math.ceil(1.5 * ((uhi - ulo) + (vhi - vlo)) / stp)) + 2):
        a = np.flatnonzero(alive)
        if not len(a):
            break
        nxt = U[a] + Dv[a] * stp
        lvp = _to_level(fields, jj[a], np.c_[nxt + off[:2], np.zeros(len(a))], tt[a], iters=1)[:, :2] - off[:2]
        st = lvp - U[a]
        bent = np.sum(st * D0[a], axis=1) < MAX_TURN_COS * np.linalg.norm(st, axis=1)
        nxt = np.where(bent[:, None], nxt, lvp)
        step = nxt - U[a]
        ln = np.linalg.norm(step, axis=1)
        ok = ln > 1e-9
        Dv[a[ok]] = step[ok] / ln[ok, None]
        U[a] = nxt
        for r, q in zip(a[ok], nxt[ok]):
            ext[r].append(q)
        alive[a] = ok & np.all((nxt >= lo) & (nxt <= hi), axis=1)
    out = list(polys)
    for (i, forward), e in zip(who, ext):
        if not e:
            continue
        e = np.asarray(e)
        e3 = np.c_[e + off[:2], reg.height_at(e) + off[2]]
        out[i] = np.r_[out[i], e3] if forward else np.r_[e3[::-1], out[i]]
    return out


def _connector(job, a, b, level, step, follow=False):
    """Interior points of a connector from a to b (canonical), pushed inside the level set.

    With ``follow`` the points are also pulled *out* onto the level set, so the
    connector runs along the outline (abutting the perimeter) instead of
    cutting across as a chord and leaving a sliver between them.
    """
    reg = job.wound.region
    off = job.offset[:2]
    dist = np.linalg.norm(b - a)
    n = max(int(math.ceil(dist / step)), 1)
    if n <= 1:
        return np.zeros((0, 3))
    t = (np.arange(1, n) / n)[:, None]
    uv = (a[:2] + (b[:2] - a[:2]) * t) - off
    target = level + 0.25 * INSIDE_TOL * job.params.width
    for _ in range(12):
        f = reg.sdf_uv(uv)
        bad = (f < target) | (follow & (f > target + 0.05 * job.params.width))
        if not bad.any():
            break
        g = reg.sdf_grad_uv(uv[bad])
        gn = np.maximum(np.sum(g * g, axis=1, keepdims=True), 1e-6)
        uv[bad] = uv[bad] + 0.8 * (target - f[bad])[:, None] * g / gn + 0.02 * reg.cell * g / np.sqrt(gn)
    if np.any(reg.sdf_uv(uv) < level - INSIDE_TOL * job.params.width):
        return None
    p3 = reg.lift(uv) - reg.origin
    return np.c_[uv, p3 @ reg.n0] + job.offset


#: Perimeter waypoint spacing, in filament widths (a 0.5-width chord on a ragged outline sags ~0.05 width).
PERIMETER_STEP = 0.125


def _perimeter(job) -> list:
    """Closed perimeter loops along the indented outline, in canonical coordinates.

    The contour ``sdf = indentation`` of the wound's outline raster (contourpy),
    lifted onto the height map and resampled at ``min(point_space, width / 2)``.
    Printing it first fills the band between the outline and the zigzag's pass
    ends, which a zigzag alone leaves scalloped (every other pass end has no
    connector). Loops shorter than four filament widths are dropped.
    """
    import contourpy

    reg, p = job.wound.region, job.params
    nu, nv = reg.sdf.shape
    x = reg.u0 + reg.cell * np.arange(nu)
    y = reg.v0 + reg.cell * np.arange(nv)
    lines = contourpy.contour_generator(x, y, reg.sdf.T).lines(p.indentation)
    step = min(p.point_space, PERIMETER_STEP * p.width)  # chords on a ragged outline sag: keep them short
    loops = []
    for uv in lines:
        uv = np.asarray(uv, dtype=np.float64)
        if len(uv) < 3:
            continue
        if np.linalg.norm(uv[0] - uv[-1]) > 1e-9:
            uv = np.r_[uv, uv[:1]]
        seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
        total = float(seg.sum())
        if total < 4.0 * p.width:
            continue
        t = np.r_[0.0, np.cumsum(seg)]
        q = np.linspace(0.0, total, max(int(math.ceil(total / step)), 3) + 1)
        res = np.c_[np.interp(q, t, uv[:, 0]), np.interp(q, t, uv[:, 1])]
        res = res[_simplify(res, INSIDE_TOL * p.width, min(p.point_space, 0.5 * p.width))]
        loops.append(job.to_canon(reg.lift(res)))
    return loops


def _simplify(poly: np.ndarray, tol: float, max_len: float) -> np.ndarray:
    """Indices of the vertices kept by Ramer-Douglas-Peucker simplification (mm).

    A dropped vertex lies within ``tol`` of the chord that replaces it, and
    no kept chord is longer than ``max_len`` (the ends are always kept).
    """
    keep = np.zeros(len(poly), bool)
    keep[[0, -1]] = True
    stack = [(0, len(poly) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, b = poly[i], poly[j]
        ab = b - a
        L = float(np.hypot(*ab))
        mid = poly[i + 1:j]
        if L > 0:
            d = np.abs(ab[0] * (mid[:, 1] - a[1]) - ab[1] * (mid[:, 0] - a[0])) / L
        else:
            d = np.hypot(*(mid - a).T)
        k = int(np.argmax(d))
        if d[k] > tol or L > max_len:
            m = i + 1 + k if d[k] > tol else (i + j) // 2
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep)


def _link(job, segments, stp, level=None):
    """Order pass segments into a zigzag; returns a list of strokes.

    ``segments``: list of ``(pass_idx, pts (K,3), from_walk)`` in canonical coords,
    each oriented along +e1. A stroke is a list of ``(pts, pass_idx, is_connector)``.
    Connectors are kept at least ``level`` (default the indentation) inside the outline.
    """
    p = job.params
    level = p.indentation if level is None else level
    max_link = 4.0 * p.line_space + 1.5 * stp
    by_pass = {}
    for k, (pi, pts, _) in enumerate(segments):
        by_pass.setdefault(pi, []).append(k)
    order = sorted(range(len(segments)), key=lambda k: (segments[k][0], segments[k][1][0, 0]))
    used = np.zeros(len(segments), bool)
    strokes = []
    cstep = max(min(stp, p.line_space) * 0.5, 1e-3)
    while not used.all():
        k = next(i for i in order if not used[i])
        forward = True
        stroke = []
        while True:
            used[k] = True
            pi, pts, _ = segments[k]
            oriented = pts if forward else pts[::-1]
            stroke.append((oriented, pi, False))
            end = oriented[-1]
            best = None
            for c in by_pass.get(pi + 1, []):
                if used[c]:
                    continue
                cp = segments[c][1]
                start = cp[-1] if forward else cp[0]  # next is traversed the other way
                d = np.linalg.norm(start - end)
                if d <= max_link and (best is None or d < best[0]):
                    best = (d, c, start)
            if best is None:
                break
            con = _connector(job, end, best[2], level, cstep, follow=p.perimeter)
            if con is None:
                break
            stroke.append((con, pi, True))
            k = best[1]
            forward = not forward
        strokes.append(stroke)
    return strokes


#: A stroke that is a single pass piece shorter than this many filament widths is dropped when a
#: perimeter loop is printed: such a piece is a level set grazing the indented outline, inside the
#: perimeter's swath but for a sliver, and printing it costs a nozzle lift, a travel move and a dab.
DAB_WIDTHS = 1.0


def _drop_dabs(strokes, min_len):
    """The strokes without the single-piece ones shorter than ``min_len`` (mm)."""
    out = []
    for st in strokes:
        if len(st) == 1:
            pts = st[0][0]
            if len(pts) < 2 or float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) < min_len:
                continue
        out.append(st)
    return out


#: How the distance field behind the passes is solved: ``"sweep"`` (fast sweeping on the height map's
#: raster, :func:`jaxplan.kernels.eikonal.surface_distance`, all wounds in one call) or ``"heat"``
#: (potpourri3d's heat method on the height map's triangle mesh, one factorization per wound). On the
#: same height maps the swept field is 5-8x faster (skin scan 49 vs 276 ms per wound, small wounds 2 vs
#: 13 ms; ``benchmarks/bench_field.py``) and differs by a median 2-12 µm (p95 14-104 µm, at most 0.33 mm
#: behind a cliff of the arm scan, where the heat method rounds the distance's kink); its fill covers
#: 0.0-0.2 % more of every coverage case (0.5 mm filament: murine 99.45-99.73 %, scans 99.17-99.53 %;
#: ``experiments/wound_coverage.py``).
FIELD_METHOD = "sweep"
#: Gaussian blur (sigma, raster cells) of the swept distance field, to round the sharp notches its level
#: sets have on steep walls (the heat method's diffusion rounds them by itself). Off: 2 cells cost
#: 0.4-0.7 % coverage on the murine model, and :func:`_drop_hairpins` removes the folds a notch can make.
FIELD_ROUND_CELLS = 0.0
#: Raster nodes per call of the sweeping solver (~0.3 kB of memory per node). Smaller calls stay in
#: cache: 256 benchmark wounds took 2.5 ms each in calls of 2^18 nodes, 3.7 ms in calls of 2^20.
FIELD_NODES_PER_CALL = 1 << 18
#: Rasters are padded to multiples of this many nodes per side (fewer compiled shapes).
FIELD_PAD = 16


def _heat_distance(height: np.ndarray, pitch: float, row: int) -> np.ndarray:
    """Heat-method distance (potpourri3d) from raster column ``row`` on the lifted height map."""
    import potpourri3d as pp3d

    nu, nv = height.shape
    uu, vv = np.meshgrid(np.arange(nu) * pitch, np.arange(nv) * pitch, indexing="ij")
    verts = np.c_[uu.ravel(), vv.ravel(), height.ravel()]
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return pp3d.MeshHeatMethodDistanceSolver(verts, faces).compute_distance_multisource(idx[:, row].tolist()).reshape(nu, nv)


def _swept_distances(heights, pitches, rows) -> list[np.ndarray]:
    """Sweeping-solver distances from raster column ``rows[k]`` on each height map, batched."""
    from .kernels.eikonal import surface_distance

    out = []
    NU = FIELD_PAD * -(-max(h.shape[0] for h in heights) // FIELD_PAD)
    NV = FIELD_PAD * -(-max(h.shape[1] for h in heights) // FIELD_PAD)
    # rasters per call: a power of two (so that every full call has the same compiled shape)
    per = 1 << max(0, (FIELD_NODES_PER_CALL // (NU * NV)).bit_length() - 1)
    for c0 in range(0, len(heights), per):
        hs = heights[c0:c0 + per]
        # a power of two, and every call the same when there are several: one compiled shape
        nb = per if len(heights) > per else 1 << (len(hs) - 1).bit_length()
        X = np.zeros((nb, NU, NV, 3), np.float32)
        S = np.zeros((nb, NU, NV), bool)
        A = np.zeros((nb, NU, NV), bool)
        for b, (h, p, r) in enumerate(zip(hs, pitches[c0:c0 + per], rows[c0:c0 + per])):
            nu, nv = h.shape
            X[b, :nu, :nv, 0] = (np.arange(nu) * p)[:, None]
            X[b, :nu, :nv, 1] = (np.arange(nv) * p)[None, :]
            X[b, :nu, :nv, 2] = h
            S[b, :nu, r] = True
            A[b, :nu, :nv] = True
        T = np.asarray(surface_distance(X, S, A)[0], dtype=np.float64)
        out += [T[b, :h.shape[0], :h.shape[1]] for b, h in enumerate(hs)]
    return out


def _signed_geodesic_fields(heights, pitches, rows, method=None) -> list[np.ndarray]:
    """Signed geodesic distances (mm) on the surfaces ``z = heights[k](u, v)`` from the grid lines ``v = rows[k]``.

    Each height map is a ``pitches[k]``-spaced raster over a wound's tangent
    plane; the distance along the lifted surface from all nodes of column
    ``rows[k]`` is computed by fast sweeping (all wounds at once) or the heat
    method (``method``, default :data:`FIELD_METHOD`), and is negative on the
    side of smaller ``v``. A distance field has ``|grad D| = 1`` on the
    surface, so its level sets are parallel curves: spaced ``line_space``
    apart, they are equidistant passes everywhere (no crowding on the walls of
    a bowl). With a single raster column or row the field is the plain planar
    offset.
    """
    method = method or FIELD_METHOD
    if method not in ("sweep", "heat"):
        raise ValueError(f"unknown field method {method!r}")
    out = [None] * len(heights)
    solve = []
    for k, (h, p, r) in enumerate(zip(heights, pitches, rows)):
        nu, nv = h.shape
        if nv < 2 or nu < 2:
            out[k] = (np.arange(nv, dtype=float)[None, :] - r) * p * np.ones((nu, 1))
        elif method == "heat":
            out[k] = _heat_distance(h, p, r)
        else:
            solve.append(k)
    if solve:
        for k, d in zip(solve, _swept_distances([heights[k] for k in solve], [pitches[k] for k in solve],
                                                [rows[k] for k in solve])):
            out[k] = d
    for k, r in enumerate(rows):
        d = out[k]
        if d.shape[0] < 2 or d.shape[1] < 2:
            continue
        # the heat method leaves the sources themselves off zero (here by up to a raster pitch, varying
        # along the source line; the swept field has them at 0 exactly); the sign flip below would
        # double that into a jump across the line
        d = d - d[:, r:r + 1]
        out[k] = np.where(np.arange(d.shape[1])[None, :] < r, -d, d)
    return out


def _signed_geodesic_field(height: np.ndarray, pitch: float, row: int, method=None) -> np.ndarray:
    """:func:`_signed_geodesic_fields` of one height map."""
    return _signed_geodesic_fields([height], [pitch], [row], method)[0]


def _field_height(region: WoundRegion) -> tuple[np.ndarray, float]:
    """The height map the distance field is solved on, and its pitch (mm): the wound's coarse height
    raster blurred by :data:`FIELD_SMOOTH_CELLS` and taken every :data:`FIELD_STRIDE` nodes."""
    from scipy import ndimage

    hs = ndimage.gaussian_filter(region.height, FIELD_SMOOTH_CELLS, mode="nearest")
    return hs[::FIELD_STRIDE, ::FIELD_STRIDE], region.coarse * FIELD_STRIDE


class _Fields:
    """Signed geodesic distance fields of all jobs, stacked for one vectorized lookup.

    For a wound with tangent-plane height map ``h(u, v)``, the field ``D(u, v)``
    is the signed geodesic distance on the surface from the line through
    ``P_init`` along the principal direction (:func:`_signed_geodesic_field`).
    Its level sets, spaced ``line_space``, are the passes: parallel curves on
    the surface, equidistant and never crossing.
    """

    def __init__(self, jobs):
        from scipy import ndimage

        mats, self.meta = [], []
        self.jobs = list(jobs)
        self.row = {id(j): k for k, j in enumerate(self.jobs)}
        heights, pitches, rows, fracs = [], [], [], []
        for j in jobs:
            reg = j.wound.region
            hs, pitch = _field_height(reg)
            va = (j.result["p_init"][1] - j.offset[1] - reg.cv0) / pitch
            ia = int(np.clip(np.floor(va), 0, max(hs.shape[1] - 2, 0)))
            heights.append(hs)
            pitches.append(pitch)
            rows.append(ia)
            fracs.append(float(np.clip(va - ia, 0.0, 1.0)))
            self.meta.append((reg.cu0 + j.offset[0], reg.cv0 + j.offset[1], pitch, hs.shape))
        fields = _signed_geodesic_fields(heights, pitches, rows)
        if FIELD_METHOD == "sweep" and FIELD_ROUND_CELLS > 0:
            fields = [ndimage.gaussian_filter(c, FIELD_ROUND_CELLS, mode="nearest") for c in fields]
        for c, ia, fa in zip(fields, rows, fracs):
            if c.shape[1] > 1:
                ca = c[:, ia] * (1 - fa) + c[:, ia + 1] * fa
            else:
                ca = c[:, 0]
            mats.append(c - ca[:, None])
        nu = max(m.shape[0] for m in mats)
        nv = max(m.shape[1] for m in mats)
        self.atlas = np.stack([np.pad(m, ((0, nu - m.shape[0]), (0, nv - m.shape[1])), mode="edge") for m in mats])
        self.u0 = np.array([m[0] for m in self.meta])
        self.v0 = np.array([m[1] for m in self.meta])
        self.h = np.array([m[2] for m in self.meta])
        self.nu = np.array([m[3][0] for m in self.meta])
        self.nv = np.array([m[3][1] for m in self.meta])

    def _per_job(self, jid, pts, fn):
        """``fn(region, uv)`` of each point's own wound, at canonical points."""
        out = np.empty(len(pts))
        for k in np.unique(jid):
            m = jid == k
            j = self.jobs[k]
            out[m] = fn(j.wound.region, pts[m, :2] - j.offset[:2])
        return out

    def sdf(self, jid, pts):
        """Signed distance (mm) to each row's own wound outline (canonical points)."""
        return self._per_job(jid, pts, lambda reg, uv: reg.sdf_uv(uv))

    def height(self, jid, pts):
        """Height-map height (along each wound's n0, mm) under canonical points."""
        return self._per_job(jid, pts, lambda reg, uv: reg.height_at(uv))

    def __call__(self, jid, pts):
        from scipy import ndimage

        cu = np.clip((pts[:, 0] - self.u0[jid]) / self.h[jid], 0, self.nu[jid] - 1)
        cv = np.clip((pts[:, 1] - self.v0[jid]) / self.h[jid], 0, self.nv[jid] - 1)
        return ndimage.map_coordinates(self.atlas, np.stack([jid.astype(np.float64), cu, cv]), order=1, mode="nearest")


_STEP_FN = {}
#: Rows of one step-kernel call: larger sets of rows run as several calls of this many rows, and the
#: last (or only) call is padded to a power of two of at least STEP_MIN_ROWS rows, so a study compiles
#: at most 4 shapes (64 ... 512 rows). The kernel has no fixed cost per call to amortize: 8 rows cost
#: 0.6 ms, at the same 55-66 µs per row and core as 4,096 rows; calls of 512 rows already spread over
#: every core (36 µs per row on 2 cores, as 4,096 do) (``benchmarks/bench_step_rows.py``). Padding is
#: thus the only overhead: one call padded to the next power of two ran a 1,116-row column as 2,048.
STEP_CHUNK_ROWS = 512
#: Fewest rows a call is padded to. A wound planned alone makes ~8 calls of 1-22 rows, padded to 64
#: each; in a fresh process each extra shape would cost ~0.75 s to trace and load from the compile
#: cache, so the floor stays at 64. A long-running loop over single wounds may set 8 (1.5x faster).
STEP_MIN_ROWS = 64


def _row_chunks(b: int) -> list[tuple[int, int, int]]:
    """``(start, stop, padded rows)`` of the step-kernel calls that run ``b`` rows."""
    out = []
    for s in range(0, max(b, 1), STEP_CHUNK_ROWS):
        m = min(b, s + STEP_CHUNK_ROWS) - s
        out.append((s, s + m, max(STEP_MIN_ROWS, 1 << int(math.ceil(math.log2(max(m, 1)))))))
    return out


def _row_bucket(b: int) -> int:
    """Rows that a set of ``b`` rows costs the step kernel, padding included."""
    return sum(p for _, _, p in _row_chunks(b))


def _step_batch(index, P, D, N, prev, has_prev, turn, stp):
    """One conformal step of the planner's kernel for each row (vmapped, jit-compiled).

    Positions in mm; runs as the calls of :func:`_row_chunks` (dispatched together, read back once).
    """
    import jax
    import jax.numpy as jnp

    from .kernels import walk as walk_kernel

    cap = index.cap
    fn = _STEP_FN.get(cap)
    if fn is None:
        def one(grid, p, d, n, q, h, t, s):
            x, nx, ok, _ = walk_kernel.step(grid, cap, p, d, n, q, h, t, s)
            return x, nx, ok

        fn = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0, 0, 0)))
        _STEP_FN[cap] = fn
    b = len(P)
    o = index.origin
    f32 = lambda a: np.asarray(a, np.float32)
    args = [f32(np.asarray(P) - o), f32(D), f32(N), f32(np.asarray(prev) - o), np.asarray(has_prev, bool),
            f32(turn), f32(stp)]
    chunks = _row_chunks(b)
    calls = []
    for s, e, bp in chunks:
        sel = np.r_[np.arange(s, e), np.full(bp - (e - s), s)]  # padding repeats a real row, then is dropped
        calls.append(fn(index.grid, *(jnp.asarray(a[sel]) for a in args)))
    take = lambda k: np.concatenate([np.asarray(c[k])[:e - s] for c, (s, e, _) in zip(calls, chunks)])
    x = take(0).astype(np.float64) + o
    nx = take(1).astype(np.float64)
    nx /= np.maximum(np.linalg.norm(nx, axis=1, keepdims=True), 1e-30)
    ok = take(2) & np.all(np.isfinite(x), axis=1)
    return x, nx, ok


def _walk_straight(index, starts, dirs, normals, counts, steps):
    """Straight walks (turn 0) of ``counts[i]`` steps of ``steps[i]`` mm with the planner's step kernel."""
    R = len(starts)
    P, D, N = starts.copy(), dirs.copy(), normals.copy()
    D -= np.sum(D * N, axis=1, keepdims=True) * N
    D /= np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
    prev = P.copy()
    has_prev = np.zeros(R, bool)
    alive = np.ones(R, bool)
    out = [[P[i].copy()] for i in range(R)]
    for col in range(int(counts.max())):
        a = np.flatnonzero(alive & (col < counts))  # live rows only
        if not len(a):
            break
        x, nx, ok = _step_batch(index, P[a], D[a], N[a], prev[a], has_prev[a], np.zeros(len(a)), steps[a])
        alive[a[~ok]] = False
        g = a[ok]
        x, nx = x[ok], nx[ok]
        nd = x - P[g]
        nd -= np.sum(nd * nx, axis=1, keepdims=True) * nx
        nd /= np.maximum(np.linalg.norm(nd, axis=1, keepdims=True), 1e-12)
        prev[g] = P[g]
        has_prev[g] = True
        P[g], N[g], D[g] = x, nx, nd
        for i, q in zip(g, x):
            out[i].append(q.copy())
    return [np.asarray(o) for o in out]


def _outline_seed(job, poly, q, tang, ks, sgn):
    """Add a seed where the dot array crosses the indented outline, if the last
    regular seed inside stops short of it by more than a quarter line_space."""
    p = job.params
    reg = job.wound.region
    off = job.offset
    if len(q) == 0 or len(poly) < 2:
        return q, tang, ks
    ins = reg.sdf_uv(q[:, :2] - off[:2]) >= p.indentation
    if not ins[0]:
        return q, tang, ks
    m = int(np.argmin(ins)) if not ins.all() else len(ins)
    # fine samples of the dot array beyond the last inside seed
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    s0 = ks[m - 1] * p.line_space
    s1 = min(s0 + p.line_space, s[-1])
    if s1 - s0 < 0.25 * p.line_space:
        return q, tang, ks
    ts = np.linspace(s0, s1, 33)
    j = np.clip(np.searchsorted(s, ts, side="right") - 1, 0, len(poly) - 2)
    a = (ts - s[j]) / np.maximum(seg[j], 1e-12)
    pts = poly[j] + (poly[j + 1] - poly[j]) * a[:, None]
    f = reg.sdf_uv(pts[:, :2] - off[:2]) >= p.indentation + 0.25 * INSIDE_TOL * p.width
    if f.all():
        if s1 < s[-1]:
            return q, tang, ks
        last = len(ts) - 1  # the walk ended (cloud edge) inside: seed at its end
    else:
        last = int(np.argmin(f)) - 1
    if last < 0 or ts[last] - s0 < 0.25 * p.line_space:
        return q, tang, ks
    tn = poly[j[last] + 1] - poly[j[last]]
    tn /= max(np.linalg.norm(tn), 1e-12)
    kk = ts[last] / p.line_space
    q = np.insert(q, m, pts[last], axis=0)
    tang = np.insert(tang, m, tn, axis=0)
    ks = np.insert(ks, m, kk)
    return q, tang, ks


class _March:
    """Waypoints of every pass half (forward / backward from its seed), the
    distance field and each pass's level of it."""

    def __init__(self, rows, key, fields, levels):
        self.rows = rows
        self.key = key
        self.fields = fields
        self.levels = levels  # (id(job), pass index) -> (field row, level)

    def row(self, job, i, forward):
        return self.rows[self.key[(id(job), i, forward)]]


#: Gaussian blur (sigma, in raster cells of ``s/2``) of the height map behind the distance field: half
#: a cell keeps the raster's aliasing out of the field; more flattens steep walls, so the passes end up
#: farther apart on the real surface than on the blurred one (skin-phantom wound 1, 0.5 mm filament:
#: coverage 98.9 % at 0.5 cell, 98.5 % at 1 cell, 98.0 % at 1.9 cells, 96.8 % at 3.8 cells)
FIELD_SMOOTH_CELLS = 0.5
#: Raster cells (of ``s/2``) per node of the distance field's raster. With the heat method (whose
#: factorization was most of a large wound's planning time) 2 planned the 6-wound skin scan in 2.5 s
#: instead of 4.0 s, but its coverage was 99.05-99.51 % instead of 99.23-99.48 % (0.5 mm filament).
FIELD_STRIDE = 1

#: With a perimeter loop, passes stop this many filament widths inside the indented outline, so that
#: their end caps overlap the loop without running on top of it (0.5 mm filament, flat disc / skin-phantom
#: wounds 1-6: 99.71 / 98.9-99.5 % at 0.25, 99.79 / 98.9-99.5 % at 0.125 and at 0).
PASS_INSET = 0.125

#: Cosine of the largest angle (in the wound's tangent plane) between a pass step and the pass's start
#: heading; a steeper step ends the walk of that pass half (75 degrees).
MAX_TURN_COS = math.cos(math.radians(75.0))

#: Extra kernel calls per pass step that re-aim its turn at the level set (Newton on the turn). 0: the
#: one-step prediction alone, since the waypoints are projected onto the level set afterwards anyway
#: (:func:`_densify`); with 1 the murine-back coverage was the same to 0.02 % at twice the kernel work.
LEVEL_CORRECTIONS = 0


def _march(index, per_job, seeds, normals, dirs, fields):
    """March all pass halves column by column with the planner's step kernel.

    Each step is the planner's conformal step of length ``point_space``; its
    turn steers the pass back onto its level set of the signed geodesic
    distance field (:class:`_Fields`), so that adjacent passes stay
    ``line_space`` apart on the surface. All rows of all wounds advance in one
    vmapped kernel call per column.
    """
    P, N, Dd, jid, lev, ncol, stp, lsp, key = [], [], [], [], [], [], [], [], {}
    r = 0
    for ji, (j, k0, n, nf, nb) in enumerate(per_job):
        s = seeds[k0:k0 + n]
        ji = fields.row[id(j)]
        lv = fields(np.full(n, ji), s)
        # the dot array's regular seeds sit at arc-length multiples of line_space: their passes take the
        # exact level k * line_space of the distance field (adjacent levels exactly line_space apart);
        # the extra seed on the outline keeps its own level
        ids = np.asarray(j.result.get("seed_ids", []), dtype=np.float64)
        if len(ids) == n:
            whole = np.abs(ids - np.round(ids)) < 1e-9
            lv = np.where(whole, ids * j.params.line_space, lv)
        for forward, cnt in ((True, nf), (False, nb)):
            P.append(s)
            N.append(normals[k0:k0 + n])
            Dd.append(dirs[k0:k0 + n] * (1.0 if forward else -1.0))
            jid.append(np.full(n, ji))
            lev.append(lv)
            ncol.append(cnt)
            stp.append(np.full(n, j.params.point_space))
            lsp.append(np.full(n, j.params.line_space))
            for i in range(n):
                key[(id(j), i, forward)] = r + i
            r += n
    P, N, Dd = np.concatenate(P), np.concatenate(N), np.concatenate(Dd)
    jid, lev, ncol, stp = np.concatenate(jid), np.concatenate(lev), np.concatenate(ncol), np.concatenate(stp)
    lsp = np.concatenate(lsp)
    R = len(P)
    prev = P.copy()
    has_prev = np.zeros(R, bool)
    alive = np.ones(R, bool)
    out = [[P[i].copy()] for i in range(R)]
    d0 = Dd[:, :2] / np.maximum(np.linalg.norm(Dd[:, :2], axis=1, keepdims=True), 1e-12)
    for col in range(int(ncol.max())):
        act_mask = alive & (col < ncol)
        if not act_mask.any():
            break
        act = np.flatnonzero(act_mask)  # live rows only (padded to a few bucket sizes in _step_batch)
        p, d, n = P[act], Dd[act], N[act]
        ahead = p + stp[act, None] * d
        e = lev[act] - fields(jid[act], ahead)
        left = np.cross(n, d)
        sgn = np.sign(left[:, 1])
        sgn[sgn == 0] = 1.0
        turn = sgn * np.arcsin(np.clip(e / stp[act], -0.6, 0.6))
        x, nx, ok = _step_batch(index, p, d, n, prev[act], has_prev[act], turn, stp[act])
        # Newton corrections of the turn: land on the level set
        for _ in range(LEVEL_CORRECTIONS):
            e = lev[act] - fields(jid[act], x)
            turn = turn + sgn * np.arcsin(np.clip(e / stp[act], -0.5, 0.5))
            x2, nx2, ok2 = _step_batch(index, p, d, n, prev[act], has_prev[act], turn, stp[act])
            x = np.where(ok2[:, None], x2, x)
            nx = np.where(ok2[:, None], nx2, nx)
            ok = ok | ok2
        # a pass that turns far from its start heading follows a level set bent by a defect of the scan
        # (a spike, a hole's rim) and would come back along itself: it ends there (and is extended)
        step_uv = x[:, :2] - p[:, :2]
        cos_h = np.sum(step_uv * d0[act], axis=1) / np.maximum(np.linalg.norm(step_uv, axis=1), 1e-12)
        ok = ok & (cos_h >= MAX_TURN_COS)
        good = act[ok]
        alive[act[~ok]] = False
        newd = x[ok] - P[good]
        newd -= np.sum(newd * nx[ok], axis=1, keepdims=True) * nx[ok]
        newd /= np.maximum(np.linalg.norm(newd, axis=1, keepdims=True), 1e-12)
        prev[good] = P[good]
        has_prev[good] = True
        P[good], N[good], Dd[good] = x[ok], nx[ok], newd
        for i, q in zip(good, x[ok]):
            out[i].append(q)
        # a pass well outside its wound is done (it would only wander)
        far = np.zeros(R, bool)
        far[good] = fields.sdf(jid[good], x[ok]) < -(2.0 * stp[good] + lsp[good])
        alive &= ~far
    rows = [np.asarray(o) for o in out]
    levels = {}
    for (jk, i, forward), r in key.items():
        levels[(jk, i)] = (int(jid[r]), float(lev[r]))
    rows = _densify(fields, rows, jid, lev, DENSIFY)
    return _March(rows, key, fields, levels)


#: Extra waypoints inserted on the level set between consecutive walked pass waypoints.
DENSIFY = 1


#: Largest move of the final snap away from the height map, in filament widths or sampling pitches
#: (whichever is larger); a point the snap throws farther keeps its height-map position and normal.
SNAP_MAX_WIDTHS = 0.25
SNAP_MAX_PITCHES = 0.5



def _level_seeds(job, fields, ids, clip):
    """Seeds for the levels of the distance field the dot array does not reach (canonical, mm).

    The dot array crosses the wound at its widest cross-section only; where
    the wound reaches farther across the passes elsewhere (a bulge, a lobe,
    an outline slanting away), the levels beyond the dot array's last dot
    still cross the wound and need passes of their own. For each such level
    ``k * line_space`` (``k`` = the outermost seed of ``ids`` plus or minus a
    whole number: adjacent passes stay ``line_space`` apart) that has raster cells
    deeper than ``clip`` inside the outline, the deepest of them, moved onto
    the level, seeds a pass.

    Returns:
      list of ``(k, point (3,), tangent (3,))`` like the dot array's seeds
      (the tangent points up the field, ``~ +e2``).
    """
    reg, p = job.wound.region, job.params
    ls = p.line_space
    fi = fields.row[id(job)]
    nu, nv = fields.nu[fi], fields.nv[fi]
    D = fields.atlas[fi, :nu, :nv]
    cu = fields.u0[fi] - job.offset[0] + fields.h[fi] * np.arange(nu)
    cv = fields.v0[fi] - job.offset[1] + fields.h[fi] * np.arange(nv)
    U, V = np.meshgrid(cu, cv, indexing="ij")
    sd = reg.sdf_uv(np.c_[U.ravel(), V.ravel()]).reshape(nu, nv)
    deep = sd >= clip + 0.25 * INSIDE_TOL * p.width
    if not deep.any() or not ids:
        return []
    have = np.asarray(ids, dtype=np.float64) * ls
    # the levels go on from the outermost seeds in steps of line_space (the outermost seed may be the
    # edge dot, at a fraction of a step): adjacent passes stay line_space apart wherever the outline
    # reaches farther than at the dot array
    hi, lo = max(ids), min(ids)
    n_hi = int(math.floor(D[deep].max() / ls - hi + 1e-9))
    n_lo = int(math.floor(lo - D[deep].min() / ls + 1e-9))
    out = []
    for k in [hi + n for n in range(1, n_hi + 1)] + [lo - n for n in range(1, n_lo + 1)]:
        if np.min(np.abs(have - k * ls)) < 0.5 * ls:
            continue
        near = deep & (np.abs(D - k * ls) <= fields.h[fi])
        if not near.any():
            continue
        i, m = np.unravel_index(np.argmax(np.where(near, sd, -np.inf)), sd.shape)
        q = np.array([[cu[i] + job.offset[0], cv[m] + job.offset[1], 0.0]])
        q = _to_level(fields, np.array([fi]), q, np.array([k * ls]))
        uv = q[:, :2] - job.offset[:2]
        if reg.sdf_uv(uv)[0] < clip:
            continue
        h = fields.h[fi]
        g = np.array([fields(np.array([fi]), q + [[h, 0, 0]])[0] - fields(np.array([fi]), q - [[h, 0, 0]])[0],
                      fields(np.array([fi]), q + [[0, h, 0]])[0] - fields(np.array([fi]), q - [[0, h, 0]])[0], 0.0])
        if np.linalg.norm(g) < 1e-9:
            continue
        pt = np.array([q[0, 0], q[0, 1], reg.height_at(uv)[0] + job.offset[2]])
        out.append((float(k), pt, g / np.linalg.norm(g)))
    return out


def _subdivide(lines, tags, step):
    """Points ``(u, v, tag)`` along 2-D polylines, every ``step`` or closer (vertices included)."""
    if not lines:
        return np.zeros((0, 3))
    P = np.concatenate(lines)
    T = np.concatenate([np.full(len(q), t, dtype=np.float64) for q, t in zip(lines, tags)])
    last = np.cumsum([len(q) for q in lines]) - 1
    a = np.setdiff1d(np.arange(len(P) - 1), last)  # segments within a polyline
    n = np.maximum(np.ceil(np.linalg.norm(P[a + 1] - P[a], axis=1) / step).astype(int), 1)
    seg = np.repeat(a, n)
    f = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    mid = P[seg] + f[:, None] * (P[seg + 1] - P[seg])
    return np.r_[np.c_[mid, T[seg]], np.c_[P[last], T[last]]]


def _orphan_pieces(job, fields, polys, levels, clip):
    """Pieces of the passes' level sets inside the wound that no pass reached (canonical, mm).

    A level set of the distance field can have several pieces inside the
    wound: where a cliff or a spike bends it back, the walk ends (a turn of
    more than 75°) and so does the pass's extension, and the level goes on
    beyond as another piece of the same contour, or as another contour.
    Each level's contours (marching squares on the field raster, contourpy)
    are compared with that level's passes (``polys`` after extension): a run
    of contour points deeper than ``clip`` inside the outline and more than
    ``line_space / 2`` from every pass of the level, at least two filament
    widths long, becomes a new piece of that pass, resampled at
    ``point_space`` on the height map.

    Returns:
      list of ``(row index of the level's pass, points (K, 3))``, oriented along ``+e1``.
    """
    import contourpy

    reg, p = job.wound.region, job.params
    fi = fields.row[id(job)]
    nu, nv, h = fields.nu[fi], fields.nv[fi], fields.h[fi]
    if nu < 2 or nv < 2:
        return []
    cu = fields.u0[fi] - job.offset[0] + h * np.arange(nu)
    cv = fields.v0[fi] - job.offset[1] + h * np.arange(nv)
    gen = contourpy.contour_generator(cu, cv, fields.atlas[fi, :nu, :nv].T, line_type="Separate")
    rows_at = {}
    for i, lv in enumerate(levels):
        if lv is not None:
            rows_at.setdefault(round(lv[1], 9), []).append(i)
    if not rows_at:
        return []
    # one lookup for all levels: points carry their level as a third coordinate, far apart per level
    sep = 1e3 / p.line_space
    pts = [(polys[i][:, :2] - job.offset[:2], t) for t, rows in rows_at.items() for i in rows if len(polys[i])]
    served = _subdivide([q for q, _ in pts], [t * sep for _, t in pts], h)
    lines, owner = [], []  # marching-squares vertices are at most a raster diagonal apart
    for t, rows in rows_at.items():
        for line in gen.lines(t):
            if len(line) >= 2:
                lines.append(np.asarray(line, dtype=np.float64))
                owner.append((t, rows[0]))
    if not lines:
        return []
    uv = np.concatenate(lines)
    tt = np.concatenate([np.full(len(q), t) for q, (t, _) in zip(lines, owner)])
    orphan = reg.sdf_uv(uv) >= clip
    if len(served) and orphan.any():
        orphan[orphan] = cKDTree(served).query(np.c_[uv[orphan], tt[orphan] * sep])[0] > 0.5 * p.line_space
    out = []
    start = 0
    for q, (t, row) in zip(lines, owner):
        m = orphan[start:start + len(q)]
        start += len(q)
        for a, b in _runs(m) if m.any() else []:
            r = q[a:b]
            if len(r) < 2 or np.linalg.norm(np.diff(r, axis=0), axis=1).sum() < 2.0 * p.width:
                continue
            r = _cov.resample(np.c_[r, np.zeros(len(r))], p.point_space)[:, :2]
            if r[-1, 0] < r[0, 0]:
                r = r[::-1]
            out.append((row, np.c_[r + job.offset[:2], reg.height_at(r) + job.offset[2]]))
    return out


#: A pass waypoint where the pass turns back by more than this angle (degrees, seen from above) is dropped.
HAIRPIN_DEG = 120.0


def _drop_hairpins(poly: np.ndarray) -> np.ndarray:
    """Drop the waypoints of a pass polyline (canonical, mm) where it doubles back on itself.

    A level set with a sharp notch (the distance field's kink behind a cliff) can leave a pass
    that runs past the notch and back (a fold, seen from above as a spike of up to 0.3 mm on the
    arm scan); a pass turns gently everywhere else (its level set is smooth on the scale of a
    step), so a turn sharper than :data:`HAIRPIN_DEG` is such a fold.
    """
    lim = math.cos(math.radians(180.0 - HAIRPIN_DEG))
    for _ in range(16):
        if len(poly) < 3:
            return poly
        d = np.diff(poly[:, :2], axis=0)
        n = np.linalg.norm(d, axis=1)
        c = np.sum(d[:-1] * d[1:], axis=1) / np.maximum(n[:-1] * n[1:], 1e-18)
        bad = c < -lim
        if not bad.any():
            return poly
        bad[1:] &= ~bad[:-1]  # of two neighbouring hairpin points, drop the first only this round
        poly = np.delete(poly, 1 + np.flatnonzero(bad), axis=0)
    return poly


def _to_level(fields, jid, pts, target, iters=3):
    """Move canonical points across their level set onto ``target`` (Newton on the field, mm).

    The move is in the wound's tangent plane (u, v); the height is left to the caller.
    """
    m = pts.copy()
    h = fields.h[jid]
    du = np.c_[h, 0 * h, 0 * h]
    dv = np.c_[0 * h, h, 0 * h]
    for _ in range(iters):
        f = fields(jid, m)
        gu = (fields(jid, m + du) - fields(jid, m - du)) / (2 * h)
        gv = (fields(jid, m + dv) - fields(jid, m - dv)) / (2 * h)
        e = (target - f) / np.maximum(gu * gu + gv * gv, 1e-6)
        m[:, 0] += e * gu
        m[:, 1] += e * gv
    return m


def _densify(fields, rows, jid, lev, k):
    """Put each pass half on its own level set, with ``k`` points inserted per chord (canonical, mm).

    The walk tracks its level set only to a few hundredths of a millimetre
    (one Newton correction of the turn per step), and a chord between two
    waypoints on a curved level set cuts inside it by its sag ``L^2 kappa / 8``;
    adjacent passes err at different places, so their spacing varies and
    slivers open between them. Every walked waypoint (the seed included) and
    ``k`` points per chord are therefore moved across the pass onto its level
    set (:func:`_to_level`), following the height map's change of height (not
    the chord's sag), so that the final snap along the normal barely moves them.
    """
    lens = np.array([len(r) for r in rows])
    if not (lens >= 2).any():
        return rows
    a = np.concatenate([r[:-1] for r in rows if len(r) >= 2])
    b = np.concatenate([r[1:] for r in rows if len(r) >= 2])
    rid = np.concatenate([np.full(n - 1, i) for i, n in enumerate(lens) if n >= 2])
    t = np.arange(0, k + 2) / (k + 1)  # both ends and k interior points of every chord
    m = (a[:, None, :] + (b - a)[:, None, :] * t[None, :, None]).reshape(-1, 3)
    jj, target = np.repeat(jid[rid], k + 2), np.repeat(lev[rid], k + 2)
    tt = np.tile(t, len(a))
    ha = fields.height(jj, np.repeat(a, k + 2, axis=0))
    hb = fields.height(jj, np.repeat(b, k + 2, axis=0))
    m2 = _to_level(fields, jj, m, target)
    m2[:, 2] += fields.height(jj, m2) - (ha + (hb - ha) * tt)
    m2 = m2.reshape(-1, k + 2, 3)
    out, c = [], 0
    for r in rows:
        n = len(r)
        if n < 2:
            out.append(r)
            continue
        ins = m2[c:c + n - 1]
        c += n - 1
        q = np.empty((n + (n - 1) * k, 3))
        for i in range(k + 1):
            q[i:-1:k + 1] = ins[:, i]
        q[-1] = ins[-1, -1]
        out.append(q)
    return out


def _plan_jobs(jobs, progress=None):
    """Run the batched zigzag generation for all jobs (those not skipped)."""
    from . import planner

    live = [j for j in jobs if j.skipped is None]
    if not live:
        return
    t0 = time.perf_counter()
    stp_max = max(j.params.point_space for j in live)
    index = _merged_index(live, stp_max)
    t_index = time.perf_counter() - t0

    # ---- 1. initial points and dot arrays (one walk for all wounds, 2 per wound)
    starts, sdirs, steps_list, meta = [], [], [], []
    for j in live:
        reg, p = j.wound.region, j.params
        wid = _widest(reg, p.indentation)
        if wid is None:
            j.skipped = (f"wound {j.wound.index} is smaller than the filament: no interior farther than "
                         f"the indentation {p.indentation:g} mm from its outline")
            continue
        u, v, chord = wid
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        if p.line_space > (vhi - vlo):
            j.skipped = (f"line_space {p.line_space:g} mm is larger than wound {j.wound.index} "
                         f"({vhi - vlo:.3g} mm wide across its principal direction)")
            continue
        h = reg.height_at(np.array([[u, v]]))[0]
        j.result["p_init"] = np.array([u, v, h]) + j.offset
        if p.line_space >= p.point_space:
            sub = p.line_space / math.ceil(p.line_space / p.point_space - 1e-9)
        else:
            sub = p.point_space
        j.result["sub"] = sub
        for sgn, reach in ((1.0, vhi - v), (-1.0, v - vlo)):
            n = int(math.ceil(1.6 * (reach + p.line_space) / sub)) + 2
            starts.append(j.result["p_init"])
            sdirs.append([0.0, sgn, 0.0])
            steps_list.append(np.full(n, sub))
            meta.append((j, sgn))
    live = [j for j in live if j.skipped is None]
    if not live:
        return
    sp, sn, sok = planner.snap(index, np.asarray(starts))
    for (j, sgn), ok in zip(meta, sok):
        if not ok:
            j.skipped = f"wound {j.wound.index}: its initial point is not on the surface"
    dot_rows = _walk_straight(index, sp, np.asarray(sdirs, dtype=np.float64), sn,
                              np.array([len(s) for s in steps_list]), np.array([s[0] for s in steps_list]))
    t_seed = time.perf_counter() - t0 - t_index

    # ---- 2. seeds at arc-length multiples of line_space (+ one on the indented outline)
    seeds = {}
    for i, (j, sgn) in enumerate(meta):
        if j.skipped is not None:
            continue
        poly = dot_rows[i]
        q, tang, ks = _arc_points(poly, np.ones(len(poly), bool), j.params.line_space, 0 if sgn > 0 else 1)
        q, tang, ks = _outline_seed(j, poly, q, tang, ks.astype(np.float64), sgn)
        seeds.setdefault(id(j), []).append((sgn, q, tang, ks))
    p_starts, p_dirs, p_meta = [], [], []
    fields = _Fields([j for j in live if j.skipped is None])
    for j in live:
        if j.skipped is not None:
            continue
        reg, p = j.wound.region, j.params
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        rows = []
        for sgn, q, tang, ks in seeds.get(id(j), []):
            for qq, tt, kk in zip(q, tang, ks):
                rows.append((float(sgn * kk), qq, tt * sgn))
        clip = p.indentation + (PASS_INSET * p.width if p.perimeter else 0.0)
        rows += _level_seeds(j, fields, [r[0] for r in rows], clip)
        rows.sort(key=lambda r: r[0])
        # keep seeds within the wound's reach across e2
        rows = [r for r in rows if vlo - p.line_space <= r[1][1] - j.offset[1] <= vhi + p.line_space]
        if not rows:
            j.skipped = f"wound {j.wound.index}: the initial dot array could not be walked"
            continue
        j.result["n_seeds"] = len(rows)
        j.result["seed_ids"] = [r[0] for r in rows]
        seed_pts = np.asarray([r[1] for r in rows])
        seed_tan = np.asarray([r[2] for r in rows])
        p_starts.append(seed_pts)
        p_dirs.append(seed_tan)
        p_meta.append((j, len(rows)))
    if not p_meta:
        return
    sp2, sn2, ok2 = planner.snap(index, np.concatenate(p_starts))
    tan = np.concatenate(p_dirs)
    dirs = np.cross(tan, sn2)  # tangent x normal points along +e1 for a dot array along +e2
    flip = dirs[:, 0] < 0
    dirs[flip] *= -1
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    # ---- 3. passes: marched column by column, all passes of all wounds together
    per_job = []
    k0 = 0
    for j, n in p_meta:
        reg, p = j.wound.region, j.params
        ulo, uhi, vlo, vhi = reg.uv_bounds()
        u_seed = sp2[k0:k0 + n, 0] - j.offset[0]
        nf = np.ceil(4.0 * (uhi - u_seed + p.line_space) / p.point_space).astype(int) + 2
        nb = np.ceil(4.0 * (u_seed - ulo + p.line_space) / p.point_space).astype(int) + 2
        per_job.append((j, k0, n, nf, nb))
        k0 += n
    t1 = time.perf_counter()
    march = _march(index, per_job, sp2, sn2, dirs, fields)
    t_pass = time.perf_counter() - t1

    # ---- 4. clip, cut, link per wound
    iterator = per_job
    if progress is not None:
        iterator = progress(per_job)
    for j, k0, n, nf, nb in iterator:
        p = j.params
        perimeter = _perimeter(j) if p.perimeter else []
        # with a perimeter the passes stop PASS_INSET filament widths deeper: their end caps overlap it
        # (deeper cuts leave slivers where the outline runs nearly parallel to the passes)
        level = p.indentation + (PASS_INSET * p.width if perimeter else 0.0)
        polys = []
        for i in range(n):
            f, b = march.row(j, i, True), march.row(j, i, False)
            polys.append(np.r_[b[::-1], f[1:]])
        lv = [march.levels.get((id(j), i)) for i in range(n)]
        polys = [_drop_hairpins(q) for q in _extend_passes(j, polys, p.point_space, march.fields, lv)]
        orphans = _orphan_pieces(j, march.fields, polys, lv, level)
        segments = []
        clip_at = level + 0.25 * INSIDE_TOL * p.width
        rows_of = list(range(n)) + [i for i, _ in orphans]
        for i, pieces in zip(rows_of, _clip_passes(j, polys + [q for _, q in orphans], clip_at, p.point_space)):
            for pts, flags in pieces:
                if len(pts) >= 1:
                    segments.append((i, pts, flags))
        if not segments:
            j.skipped = (f"wound {j.wound.index} is smaller than the filament: no pass fits inside "
                         f"the indented outline")
            continue
        strokes = _link(j, segments, p.point_space, level)
        if perimeter:
            strokes = _drop_dabs(strokes, p.width * DAB_WIDTHS) or strokes
        j.result["strokes_canon"] = [[(loop, -1, True)] for loop in perimeter] + strokes
        j.result["n_perimeter"] = len(perimeter)
        j.result["walk_points"] = int(sum(len(s[1]) for s in segments))
    # ---- 5. snap everything that did not come from the walk, in one call
    pts_list, owners = [], []
    for j in jobs:
        if j.skipped is not None or "strokes_canon" not in j.result:
            continue
        for si, stroke in enumerate(j.result["strokes_canon"]):
            for pi, (pts, pidx, is_con) in enumerate(stroke):
                pts_list.append(pts)
                owners.append((j, si, pi, pidx, is_con))
    if not pts_list:
        return
    allp = np.concatenate(pts_list)
    # Pass waypoints start from the height-map surface at their (u, v) on the level set, i.e. on the
    # surface the distance field lives on, and the snap moves them along the cloud's normal: the
    # snapped point then lies over the same height-map point, and a filament laid there covers the
    # band the level set was meant to. (Re-projecting the snapped point's own (u, v) onto the level,
    # as before, shifts it along a steep wall by the normal offset x tan(slope): passes on cliffs
    # came out 0.6-0.7 mm apart instead of 0.5.)
    k = 0
    for (j, si, pi, pidx, is_con), pts in zip(owners, pts_list):
        if not is_con and pidx >= 0:
            allp[k:k + len(pts), 2] = j.wound.region.height_at(pts[:, :2] - j.offset[:2]) + j.offset[2]
        k += len(pts)
    snp, snn, sok = planner.snap(index, allp)
    # keep the snapped point unless snapping failed or pushed it outside the indented outline
    k = 0
    tol = INSIDE_TOL
    per = {}
    for (j, si, pi, pidx, is_con), pts in zip(owners, pts_list):
        m = len(pts)
        q, nq, okq, q0 = snp[k:k + m], snn[k:k + m], sok[k:k + m], allp[k:k + m]
        k += m
        reg = j.wound.region
        lvl = j.params.indentation - tol * j.params.width
        # a snap lands within the scan's noise of the height map under its start (median 2 µm, p99
        # 0.03-0.13 mm on the scans); where a quadric fitted across a cliff throws it farther (up to 1.1
        # mm on the arm scan, a spike across two passes), the height-map point and normal are kept
        uv0 = q0[:, :2] - j.offset[:2]
        h0 = np.c_[q0[:, :2], reg.height_at(uv0) + j.offset[2]]
        near = okq & (np.linalg.norm(q - h0, axis=1)
                      <= max(SNAP_MAX_WIDTHS * j.params.width, SNAP_MAX_PITCHES * reg.pitch))
        # (and so are they where the snap slid the point outside the indented outline: the point and
        # its normal go together)
        good = near & (reg.sdf_uv(q[:, :2] - j.offset[:2]) >= lvl)
        if not good.all():
            q = np.where(good[:, None], q, h0)
            nq = np.where(good[:, None], nq, reg.normal_uv(uv0))
        per.setdefault(id(j), (j, []))[1].append((si, q, nq, pidx, is_con))
    for j, items in per.values():
        P, N, PASS, STROKE, CON = [], [], [], [], []
        for si, q, nq, pidx, is_con in items:
            P.append(q)
            N.append(nq)
            PASS.append(np.full(len(q), pidx))
            STROKE.append(np.full(len(q), si))
            CON.append(np.full(len(q), is_con))
        P = np.concatenate(P)
        N = np.concatenate(N)
        j.result["points"] = j.to_world(P)
        nw = j.n_to_world(N)
        j.result["normals"] = nw / np.linalg.norm(nw, axis=1, keepdims=True)
        passes = np.concatenate(PASS)
        # renumber passes 0.. in order across the wound
        uniq = np.unique(passes[passes >= 0])
        j.result["pass"] = np.where(passes >= 0, np.searchsorted(uniq, passes), -1)  # -1: perimeter
        j.result["stroke"] = np.concatenate(STROKE)
        j.result["connector"] = np.concatenate(CON)
        j.result["canon"] = P
    timing = dict(index_s=t_index, seed_walk_s=t_seed, pass_walk_s=t_pass, total_s=time.perf_counter() - t0)
    for j in live:
        j.result["timing"] = timing


# ===================================================================== results
@dataclass(eq=False)
class WoundPlan:
    """The fill path of one wound and its metrics (mm).

    ``points (M, 3)``, ``normals (M, 3)`` (unit, away from the tissue), ``pass_id``
    and ``stroke`` ``(M,)`` in path order; ``connector (M,)`` marks the turns
    between passes. ``metrics`` holds the JSON fields (see :func:`plan_wounds`).
    ``skipped`` is the reason when the wound could not be planned (no path).
    """

    wound: Wound
    params: ZigzagParams | None
    points: np.ndarray
    normals: np.ndarray
    pass_id: np.ndarray
    stroke: np.ndarray
    connector: np.ndarray
    metrics: dict
    skipped: str | None = None
    #: the coverage simulation's raster (``grid_u``, ``grid_v``, ``grid_inside``, ``grid_covered``,
    #: ``grid_factor``, ``cell``; see :func:`jaxplan.coverage.coverage`), when metrics were computed
    coverage_map: dict | None = None

    def passes(self) -> list[np.ndarray]:
        """The pass polylines (connectors excluded), in order across the wound."""
        out = []
        m = ~self.connector
        for k in np.unique(self.pass_id[m]):
            sel = m & (self.pass_id == k)
            out.append(self.points[sel])
        return out

    def pass_pieces(self) -> list[list[np.ndarray]]:
        """Per pass (in order across the wound), its pieces: runs of consecutive waypoints of the
        path (a pass cut by a hole or a notch of the outline has several)."""
        out = []
        m = ~self.connector
        for k in np.unique(self.pass_id[m]):
            idx = np.flatnonzero(m & (self.pass_id == k))
            cut = np.flatnonzero((np.diff(idx) != 1) | (np.diff(self.stroke[idx]) != 0)) + 1
            out.append([self.points[r] for r in np.split(idx, cut)])
        return out

    def strokes(self) -> list[np.ndarray]:
        """The continuously printed polylines (connectors included)."""
        return [self.points[self.stroke == s] for s in np.unique(self.stroke)]

    def stroke_normals(self) -> list[np.ndarray]:
        """Normals matching :meth:`strokes`."""
        return [self.normals[self.stroke == s] for s in np.unique(self.stroke)]


def _metrics_for(plan: WoundPlan, elapsed: float, cover: bool = True) -> dict:
    w, p = plan.wound, plan.params
    reg = w.region
    d = w.describe()
    sdf = reg.sdf_at(plan.points)
    cov = _cov.coverage(reg, plan.strokes(), p.width, normals=plan.stroke_normals(), grid=True) if cover else {}
    if cov:
        plan.coverage_map = {k: cov.pop(k) for k in [k for k in cov if k.startswith("grid_")]}
        plan.coverage_map["cell"] = cov["coverage_cell_mm"]
    pieces = plan.pass_pieces()
    # between adjacent passes, piece by piece (the jump between the pieces of a cut pass is no spacing)
    spacing = _cov.pass_spacing(pieces)
    d.update(
        area_mm2=cov.get("area_mm2", w.area_mm2),
        coverage=cov.get("coverage"),
        covered_area_mm2=cov.get("covered_area_mm2"),
        gap_area_mm2=cov.get("gap_area_mm2"),
        gap_fraction=cov.get("gap_fraction"),
        overfill_area_mm2=cov.get("overfill_area_mm2"),
        n_waypoints=int(len(plan.points)),
        n_passes=int(len(pieces)),
        n_strokes=int(len(np.unique(plan.stroke))),
        line_space=p.line_space,
        point_space=p.point_space,
        indentation=p.indentation,
        width=p.width,
        pass_spacing=spacing,
        min_indent_margin_mm=float(np.min(sdf) - p.indentation) if len(sdf) else None,
        time_s=float(elapsed),
    )
    return _finite(d)


def _finite(obj):
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def plan_wounds(
    wounds: list[Wound],
    point_space="auto",
    line_space=None,
    indentation=None,
    width=None,
    strict: bool = False,
    metrics: bool = True,
    progress: bool | None = None,
    perimeter: bool = True,
) -> list[WoundPlan]:
    """Plan the zigzag fill of many wounds in one batched call (mm).

    All passes of all wounds run through one padded, vmapped walk of the
    planner (on the GPU when JAX has one); the wounds are laid out side by
    side in their own tangent frames so that one surface index serves them
    all.

    Args:
      wounds: from :func:`select_wounds` (any mix of clouds).
      point_space: step along the passes (mm) or ``"auto"`` (Eq. 5).
      line_space: spacing between passes (mm, default the width).
      indentation: inward offset of the outline (mm, default width / 2).
      width: filament width (mm, default 0.18).
      strict: raise for any wound that cannot be planned (else it is skipped).
      metrics: compute coverage metrics (the slow part for fine filaments).
      progress: show a tqdm bar (None: only when it takes more than a second).
      perimeter: print a closed loop along the indented outline first (a separate
        stroke, ``pass = -1``) and stop the zigzag's passes PASS_INSET (1/8) filament deeper,
        so that their ends overlap it; without it the band between alternate pass
        ends and the outline stays scalloped (a flat disc: 96.8 % coverage).
    Returns:
      One :class:`WoundPlan` per wound. ``metrics`` has at least ``area_mm2``,
      ``coverage`` (S_e/S_d), ``gap_area_mm2``, ``overfill_area_mm2``,
      ``n_waypoints``, ``n_passes``, ``line_space``, ``point_space``,
      ``time_s`` (this wound's share of the batch time).
    """
    if not wounds:
        raise JaxplanError("no wounds to plan")
    t0 = time.perf_counter()
    params, jobs_skip = [], []
    for w in wounds:
        try:
            params.append(resolve_params(w, point_space, line_space, indentation, width, perimeter))
            jobs_skip.append(None)
        except JaxplanError as exc:
            if strict or len(wounds) == 1:
                raise
            params.append(None)
            jobs_skip.append(str(exc))
    ok = [i for i, s in enumerate(jobs_skip) if s is None]
    jobs = [None] * len(wounds)
    if ok:
        prepared = _prepare([wounds[i] for i in ok], [params[i] for i in ok])
        for i, j in zip(ok, prepared):
            jobs[i] = j
        bar = _progress_factory(progress, len(ok))
        _plan_jobs(prepared, progress=bar)
    elapsed = time.perf_counter() - t0
    n_ok = max(sum(1 for j in jobs if j is not None and j.skipped is None), 1)
    plans = []
    bar = _progress_factory(progress, len(wounds), desc="coverage") if metrics else None
    items = list(enumerate(wounds))
    for i, w in (bar(items) if bar else items):
        j = jobs[i]
        reason = jobs_skip[i] if j is None else j.skipped
        if reason is None and "points" not in j.result:
            reason = f"wound {w.index}: no path could be planned"
        if reason is not None:
            if strict or len(wounds) == 1:
                raise JaxplanError(reason)
            plans.append(WoundPlan(w, params[i], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int),
                                   np.zeros(0, int), np.zeros(0, bool), _finite(dict(w.describe(), skipped=reason)),
                                   skipped=reason))
            continue
        r = j.result
        plan = WoundPlan(w, params[i], r["points"], r["normals"], r["pass"], r["stroke"], r["connector"], {})
        plan.metrics = _metrics_for(plan, elapsed / n_ok, cover=metrics)
        plan.metrics["timing"] = _finite(r.get("timing", {}))
        plans.append(plan)
    if all(p.skipped for p in plans):
        raise JaxplanError("no wound could be planned: " + "; ".join(p.skipped for p in plans))
    return plans


def _progress_factory(progress, n, desc="planning wounds"):
    if progress is False:
        return None
    from tqdm import tqdm

    def bar(it):
        return tqdm(it, total=n, desc=desc, unit="wound", delay=0.0 if progress else 1.0, leave=False)

    return bar


def plan_wound(
    cloud: PointCloud,
    labels: str | None = None,
    point_space="auto",
    line_space=None,
    indentation=None,
    width=None,
    direction=None,
    connect: float | None = None,
    min_points: int = MIN_POINTS,
    strict: bool = False,
    metrics: bool = True,
    progress: bool | None = None,
    perimeter: bool = True,
) -> list[WoundPlan]:
    """Select the wounds of ``cloud`` and plan a zigzag fill for each (mm).

    See :func:`select_wounds` for ``labels``, ``connect``, ``min_points`` and
    ``direction`` (a fixed principal direction, 3-vector) and
    :func:`plan_wounds` for the rest. Returns one :class:`WoundPlan` per wound.
    """
    wounds, _ = select_wounds(cloud, labels=labels, connect=connect, min_points=min_points, direction=direction)
    return plan_wounds(wounds, point_space, line_space, indentation, width, strict=strict, metrics=metrics,
                       progress=progress, perimeter=perimeter)


# ================================================================ projection
def plan_projection(
    wound: Wound,
    point_space="auto",
    line_space=None,
    indentation=None,
    width=None,
    metrics: bool = True,
) -> WoundPlan:
    """The naive baseline: a planar zigzag over the wound's bounding box, projected.

    The zigzag is designed in the wound's tangent plane (``e1``, ``e2``, the
    projection direction is the mean normal ``n0``; +z for the built-in
    models): lines along ``e1`` every ``line_space`` from the bounding box's
    edge, clipped to the *planar* outline indented by ``indentation``, joined
    end to end, then every waypoint is dropped along ``n0`` onto the surface
    with :func:`jaxplan.planner.project_vertical`.
    """
    from . import planner

    t0 = time.perf_counter()
    p = resolve_params(wound, point_space, line_space, indentation, width)
    reg = wound.region
    [job] = _prepare([wound], [p])
    cloud = PointCloud(job.local_pts + job.offset, normals=job.local_nrm, up=(0.0, 0.0, 1.0))
    index = planner.SurfaceIndex.build(cloud, p.point_space)
    # planar signed distance: distance transform only (no 3-D correction)
    from scipy import ndimage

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
        n = SUBDIV
        t = np.arange(n) / n
        sub = np.r_[(line[:-1, None] + (line[1:] - line[:-1])[:, None] * t[None, :, None]).reshape(-1, 2), line[-1:]]
        ins = psdf(sub) >= lvl + 1e-4
        for s0, s1 in _runs(ins):
            pts = []
            if s0 > 0:
                pts.append(_bisect(psdf, sub[s0:s0 + 1], sub[s0 - 1:s0], lvl + 1e-4)[0])
            for vtx in range(int(math.ceil(s0 / n)), (s1 - 1) // n + 1):
                pts.append(line[vtx])
            if s1 < len(sub):
                pts.append(_bisect(psdf, sub[s1 - 1:s1], sub[s1:s1 + 1], lvl + 1e-4)[0])
            segments.append((i, np.asarray(pts)))
    if not segments:
        raise JaxplanError(f"wound {wound.index}: the planar zigzag has no line inside the indented outline")
    # boustrophedon over lines in the plane with straight connectors
    strokes, pass_ids, cons = [], [], []
    used = np.zeros(len(segments), bool)
    by = {}
    for k, (i, _) in enumerate(segments):
        by.setdefault(i, []).append(k)
    while not used.all():
        k = int(np.flatnonzero(~used)[0])
        fwd = True
        pts_s, pid_s, con_s = [], [], []
        while True:
            used[k] = True
            i, pts = segments[k]
            o = pts if fwd else pts[::-1]
            pts_s.append(o)
            pid_s.append(np.full(len(o), i))
            con_s.append(np.zeros(len(o), bool))
            best = None
            for c in by.get(i + 1, []):
                if not used[c]:
                    s = segments[c][1][-1] if fwd else segments[c][1][0]
                    d = np.linalg.norm(s - o[-1])
                    if d <= 4 * p.line_space + 1.5 * p.point_space and (best is None or d < best[0]):
                        best = (d, c)
            if best is None:
                break
            k = best[1]
            fwd = not fwd
        strokes.append(np.concatenate(pts_s))
        pass_ids.append(np.concatenate(pid_s))
        cons.append(np.concatenate(con_s))
    P, N, PASS, STROKE, CON = [], [], [], [], []
    for s, (uv, pid, con) in enumerate(zip(strokes, pass_ids, cons)):
        q, nq, ok = planner.project_vertical(index, uv + job.offset[:2])
        P.append(q[ok])
        N.append(nq[ok])
        PASS.append(pid[ok])
        STROKE.append(np.full(int(ok.sum()), s))
        CON.append(con[ok])
    P = np.concatenate(P)
    pts = job.to_world(P)
    nw = job.n_to_world(np.concatenate(N))
    plan = WoundPlan(wound, p, pts, nw, np.concatenate(PASS), np.concatenate(STROKE), np.concatenate(CON), {})
    plan.metrics = _metrics_for(plan, time.perf_counter() - t0, cover=metrics)
    plan.metrics["method"] = "projection"
    return plan


# ====================================================================== output
def write_outputs(plans: list[WoundPlan], out_dir, figures: bool = True, extra: dict | None = None) -> dict:
    """Write DIR/wound_k.csv, wound_k.json, wound_k.png and summary.json; returns the summary."""
    from pathlib import Path

    from ._atomic import write_json, write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for plan in plans:
        k = plan.wound.index
        m = dict(plan.metrics)
        if plan.skipped is None:
            lines = ["x,y,z,nx,ny,nz,pass,stroke"]
            for p, n, a, s in zip(plan.points, plan.normals, plan.pass_id, plan.stroke):
                lines.append(f"{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{n[0]:.6f},{n[1]:.6f},{n[2]:.6f},{int(a)},{int(s)}")
            write_text(out / f"wound_{k}.csv", "\n".join(lines) + "\n")
            m["csv"] = f"wound_{k}.csv"
            if figures:
                from .wound_figures import plot_wound

                plot_wound(plan, out / f"wound_{k}.png")
                m["figure"] = f"wound_{k}.png"
        write_json(out / f"wound_{k}.json", _finite(m))
        rows.append({key: m.get(key) for key in ("wound", "label", "area_mm2", "coverage", "gap_area_mm2",
                                                 "overfill_area_mm2", "n_waypoints", "n_passes", "n_strokes",
                                                 "time_s", "skipped", "csv", "figure")})
    summary = dict(units="mm", n_wounds=len(plans), n_planned=sum(1 for p in plans if p.skipped is None),
                   wounds=rows)
    if plans and plans[0].params is not None:
        summary["parameters"] = plans[0].params.as_dict()
    if extra:
        summary.update(extra)
    write_json(out / "summary.json", _finite(summary))
    return summary


def table(plans: list[WoundPlan]) -> str:
    """A printable table of the plans."""
    head = f"{'wound':>5} {'area mm2':>9} {'coverage':>9} {'gap mm2':>8} {'overfill':>9} {'passes':>6} {'waypts':>7} {'time s':>7}"
    lines = [head]
    for p in plans:
        m = p.metrics
        if p.skipped:
            lines.append(f"{p.wound.index:>5} skipped: {p.skipped}")
            continue
        lines.append(
            f"{p.wound.index:>5} {m['area_mm2']:9.1f} {100 * (m['coverage'] or 0):8.2f}% {m['gap_area_mm2']:8.2f} "
            f"{m['overfill_area_mm2']:9.2f} {m['n_passes']:6d} {m['n_waypoints']:7d} {m['time_s']:7.2f}"
        )
    return "\n".join(lines)


def demo_wounds(out_dir, density: float = 6.0, width: float = 0.5, seed: int = 0) -> str:
    """Plan every wound of the murine-back model, write the outputs under ``out_dir``, return a table.

    The demo uses a 0.5 mm filament (line_space 0.5 mm) so that it runs in a
    few seconds; the outputs are those of ``jaxplan wound`` (CSV, JSON and a
    figure per wound, summary.json).
    """
    from .murine import murine_back

    cloud, info = murine_back(density=density, noise=0.02, seed=seed)
    plans = plan_wound(cloud, width=width)
    write_outputs(plans, out_dir, extra=dict(model="murine-back", density=density, noise=0.02))
    return "murine-back wounds (conformal zigzag, width %.2f mm):\n" % width + table(plans)
