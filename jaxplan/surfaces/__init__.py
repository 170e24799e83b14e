"""Substrate surfaces, mm: the analytic generators (:mod:`.shapes`) and the registry by name with the sampling of
triangle meshes (:mod:`.registry`).

``jaxplan.surfaces.semi_ellipsoid(density=20)`` builds one surface directly;
``jaxplan.surfaces.make_surface("murine-back", density=6)`` builds one by name.
"""

from __future__ import annotations

from .registry import SURFACE_AREAS, SURFACES, make_surface, register_surface, sample_mesh, surface_area
from .shapes import (
    MAX_POINTS,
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

__all__ = ["MAX_POINTS", "SURFACES", "SURFACE_AREAS", "cosine_surface", "cosine_surface_area", "cylinder",
           "cylinder_area", "make_surface", "origami", "origami_area", "plane", "plane_area", "point_count",
           "register_surface", "sample_mesh", "semi_ellipsoid", "semi_ellipsoid_area", "sphere_cap",
           "sphere_cap_area", "surface_area"]
