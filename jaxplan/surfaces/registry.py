"""Substrate surfaces by name, and area-uniform sampling of triangle meshes, mm.

The registry :data:`SURFACES` maps names to generators; :func:`make_surface`
builds one by name, :func:`surface_area` gives its true area and
:func:`register_surface` adds new ones. :func:`sample_mesh` samples a triangle
mesh at a density in points per mm².

The built-in generators are the analytic surfaces of
:mod:`jaxplan.surfaces.shapes` and the wound models of :mod:`jaxplan.murine`
(``"murine-back"``, ``"forearm"``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

import numpy as np

from ..cloud import PointCloud
from ..errors import JaxplanError
from ..murine import forearm_cloud, murine_back_cloud
from .shapes import (
    cosine_surface,
    cosine_surface_area,
    cylinder,
    cylinder_area,
    origami,
    origami_area,
    plane,
    plane_area,
    point_count,
    semi_ellipsoid,
    semi_ellipsoid_area,
    sphere_cap,
    sphere_cap_area,
)


# ------------------------------------------------------------------ meshes
def sample_mesh(vertices, triangles, density, seed=0, vertex_normals=None) -> PointCloud:
    """Area-uniform point sampling of a triangle mesh, mm.

    ``round(density * total_area)`` points; each picks a triangle with
    probability proportional to its area, then a uniform barycentric point in
    it. Normals are the barycentric interpolation of ``vertex_normals`` when
    given (renormalised), else the flat face normal (from the vertex winding);
    :class:`PointCloud` then orients them towards the side most of them face.
    Zero-area triangles are ignored.

    Args:
      vertices: ``(V, 3)`` coordinates, mm.
      triangles: ``(T, 3)`` vertex indices.
      density: points per mm² of mesh area, > 0.
      seed: seed of ``numpy.random.default_rng``.
      vertex_normals: optional ``(V, 3)`` per-vertex normals.

    Returns:
      A :class:`PointCloud` with normals.
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
        t = np.asarray(triangles)
    except (TypeError, ValueError):
        raise JaxplanError("mesh vertices and triangles must be numeric arrays") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise JaxplanError(f"mesh vertices must have shape (V, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise JaxplanError("mesh has NaN or infinite vertex coordinates")
    if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
        raise JaxplanError(f"mesh triangles must have shape (T, 3) with T > 0, got {t.shape}")
    if not np.issubdtype(t.dtype, np.integer):
        raise JaxplanError("mesh triangle indices must be integers")
    if t.min() < 0 or t.max() >= len(v):
        raise JaxplanError(f"mesh triangle indices must be in [0, {len(v) - 1}]")
    p0, p1, p2 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    cross = np.cross(p1 - p0, p2 - p0)
    dbl = np.linalg.norm(cross, axis=1)
    good = dbl > 1e-12 * max(1.0, float(np.ptp(v, axis=0).max())) ** 2
    if not np.any(good):
        raise JaxplanError("mesh has no triangle with non-zero area")
    area = 0.5 * dbl * good
    total = float(area.sum())
    n = point_count(density, total)
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(t), size=n, p=area / total)
    r1, r2 = rng.random(n), rng.random(n)
    fold = r1 + r2 > 1.0
    r1, r2 = np.where(fold, 1.0 - r1, r1), np.where(fold, 1.0 - r2, r2)
    w0 = 1.0 - r1 - r2
    pts = w0[:, None] * p0[tri] + r1[:, None] * p1[tri] + r2[:, None] * p2[tri]
    if vertex_normals is not None:
        vn = np.asarray(vertex_normals, dtype=np.float64)
        if vn.shape != v.shape or not np.all(np.isfinite(vn)):
            raise JaxplanError(f"vertex normals must be finite with shape {v.shape}, got {vn.shape}")
        tt = t[tri]
        nrm = w0[:, None] * vn[tt[:, 0]] + r1[:, None] * vn[tt[:, 1]] + r2[:, None] * vn[tt[:, 2]]
        length = np.linalg.norm(nrm, axis=1)
        face = cross[tri] / dbl[tri, None]
        nrm = np.where(length[:, None] > 1e-9, nrm / np.maximum(length, 1e-300)[:, None], face)
    else:
        nrm = cross[tri] / dbl[tri, None]
    return PointCloud(pts, normals=nrm)


# ------------------------------------------------------------------ registry
#: Surface generators by name: ``fn(**kwargs) -> PointCloud``.
SURFACES: dict[str, Callable[..., PointCloud]] = {
    "semi-ellipsoid": semi_ellipsoid,
    "cosine": cosine_surface,
    "origami": origami,
    "plane": plane,
    "sphere": sphere_cap,
    "cylinder": cylinder,
    "murine-back": murine_back_cloud,
    "forearm": forearm_cloud,
}

#: True surface area (mm²) by name, from the generator's shape keywords; optional.
SURFACE_AREAS: dict[str, Callable[..., float]] = {
    "semi-ellipsoid": semi_ellipsoid_area,
    "cosine": cosine_surface_area,
    "origami": origami_area,
    "plane": plane_area,
    "sphere": sphere_cap_area,
    "cylinder": cylinder_area,
}


def register_surface(name: str, fn: Callable[..., PointCloud], area: Callable[..., float] | None = None) -> None:
    """Add (or replace) a named surface generator.

    Args:
      name: registry key, e.g. ``"murine-back"``.
      fn: ``fn(**kwargs) -> PointCloud`` (should accept ``density``, ``noise``, ``seed``).
      area: optional ``area(**shape_kwargs) -> mm²`` of the true surface.
    """
    if not isinstance(name, str) or not name.strip():
        raise JaxplanError(f"surface name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise JaxplanError(f"surface generator for {name!r} is not callable")
    SURFACES[name] = fn
    if area is not None:
        SURFACE_AREAS[name] = area
    else:
        SURFACE_AREAS.pop(name, None)


def _lookup(name: str) -> Callable[..., PointCloud]:
    if name not in SURFACES:
        raise JaxplanError(f"unknown surface {name!r}; choose one of: {', '.join(sorted(SURFACES))}")
    return SURFACES[name]


def _check_kwargs(name: str, fn: Callable, kwargs: dict) -> None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # builtins without signatures
        return
    try:
        sig.bind(**kwargs)
    except TypeError:
        accepted = [p for p in sig.parameters if sig.parameters[p].kind is not inspect.Parameter.VAR_KEYWORD]
        unknown = [k for k in kwargs if k not in sig.parameters]
        raise JaxplanError(
            f"surface {name!r} has no parameter(s) {', '.join(unknown) or '?'}; it takes: {', '.join(accepted)}"
        ) from None


def make_surface(name: str, **kwargs) -> PointCloud:
    """Build the registered surface ``name`` with keyword arguments (e.g. ``density=50``).

    Raises:
      JaxplanError: unknown name (the message lists the known ones), unknown
      keyword, or an invalid value.
    """
    fn = _lookup(name)
    _check_kwargs(name, fn, kwargs)
    return fn(**kwargs)


def surface_area(name: str, **kwargs) -> float | None:
    """True area (mm²) of the registered surface ``name`` with these keywords, or None if unknown.

    Sampling keywords (``density``, ``noise``, ``seed``) are ignored.
    """
    _lookup(name)
    fn = SURFACE_AREAS.get(name)
    if fn is None:
        return None
    shape = {k: v for k, v in kwargs.items() if k not in ("density", "noise", "seed")}
    _check_kwargs(name, fn, shape)
    return float(fn(**shape))


__all__ = ["SURFACES", "SURFACE_AREAS", "make_surface", "register_surface", "surface_area", "sample_mesh"]
