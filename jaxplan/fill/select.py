"""Stage 1 of the wound fill: which points are the wound (:func:`select_wounds`), lengths in mm.

* a *labelled* cloud: a per-point field (default ``"label"``; 0 = healthy,
  k > 0 = wound k), as written by ``jaxplan surface murine-back``; each label
  value is a wound (split further if it has separate connected parts). The
  whole cloud is the surface the path walks on, so passes can run out over the
  healthy skin before they are clipped;
* a *colour rule* on a whole scan (``"red"`` or ``"color:R,G,B[:TOL]"``);
* a *wound-only* cloud (like the real scans: several wounds in one file): the
  points are split into connected components (neighbours closer than
  ``connect`` mm, default :attr:`FillConfig.connect_pitches` sampling pitches),
  one wound each. Each wound then walks on its own points only, so a path
  never jumps to a neighbour even when two wounds almost touch.

Components with fewer than ``min_points`` points are ignored as scanner
speckle. Each wound reports its surface area, extent along/across its
principal direction, principal direction and mean normal; its geometry is a
:class:`jaxplan.fill.region.WoundRegion` (stage 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..cloud import PointCloud, surface_density
from ..config import FillConfig
from ..errors import JaxplanError
from .region import WoundRegion


@dataclass(eq=False)
class Wound:
    """One wound: its points, the surface it lies on, its region and frame (mm).

    Attributes:
      index: 1-based wound number in the selection.
      label: label value (labelled clouds) or None.
      points, normals: the wound's points ``(N, 3)`` and unit normals.
      surface: the :class:`PointCloud` the path walks on (the whole labelled
        cloud, or the wound's own points for wound-only clouds).
      region: the wound's :class:`jaxplan.fill.region.WoundRegion`.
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


def proximity_components(points: np.ndarray, radius: float) -> np.ndarray:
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


def label_groups(cloud: PointCloud, labels) -> tuple[list, bool]:
    """``([(label or None, point indices)], wound_only)``: the wound points of ``cloud`` by label."""
    kind, value = _parse_labels(labels)
    if kind is None:
        kind, value = ("field", ("label", None)) if "label" in cloud.fields else ("all", None)
    pts = cloud.points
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
    return groups, wound_only


def select_wounds(
    cloud: PointCloud,
    labels: str | None = None,
    connect: float | None = None,
    min_points: int | None = None,
    direction=None,
    band: float = 1.0,
    config: FillConfig | None = None,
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
      min_points: smaller parts are ignored (scanner speckle; default ``config.min_points``).
      direction: optional fixed principal direction (3-vector) for every wound.
      band: see :meth:`WoundRegion.build`.
      config: the :class:`FillConfig` (default settings when None).
    Returns:
      ``(wounds, ignored)``: the wounds (largest first within a label) and a
      list of dicts describing ignored tiny parts.
    """
    if not isinstance(cloud, PointCloud):
        raise JaxplanError("select_wounds needs a PointCloud")
    cfg = config if config is not None else FillConfig()
    min_points = cfg.min_points if min_points is None else min_points
    cloud = cloud.with_normals()
    pts, nrm = cloud.points, cloud.normals
    groups, wound_only = label_groups(cloud, labels)
    wounds, ignored = [], []
    surf_tree = None
    for lab, idx in groups:
        if len(idx) < min_points:
            ignored.append(dict(label=lab, n_points=int(len(idx)), reason=f"fewer than {min_points} points"))
            continue
        dens = surface_density(pts[idx], k=min(16, len(idx)))
        pitch = 1.0 / math.sqrt(dens)
        radius = float(connect) if connect is not None else cfg.connect_pitches * pitch
        if not radius > 0:
            raise JaxplanError(f"connect radius must be positive, got {connect}")
        comp = proximity_components(pts[idx], radius)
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
