"""Where the patient's scan sits in the robot base frame.

A placement is a rigid 4x4 transform, translations in **millimetres**, that
maps path (scanner) coordinates into the robot base frame:
``p_base = R p_scan + t``, ``n_base = R n_scan``.

File format (``--placement``): four whitespace-separated rows of four
numbers, or JSON ``{"matrix": [[...], ...]}``.

Default (no file): the path's centroid goes to :data:`DEFAULT_WORKING_POINT_MM`
(in front of the arm, 600 mm along the base x axis, 200 mm above the mounting
plane) and the path's mean normal is turned to point straight up (+z), by the
smallest such rotation.

A placement must keep the scan out of the robot base: no waypoint may lie in
the keep-out cylinder around the base z axis (radius :data:`BASE_RADIUS_MM`,
from :data:`BASE_BOTTOM_MM` to :data:`BASE_TOP_MM` in z, the iiwa base and
first link up to the shoulder).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError
from jaxplan.toolpath import ToolPath

from .frames import check_rigid, read_matrix_file, rotation_between

#: Where the default placement puts the path centroid, base frame, mm.
DEFAULT_WORKING_POINT_MM = (600.0, 0.0, 200.0)
#: Keep-out cylinder of the robot base, mm.
BASE_RADIUS_MM = 150.0
BASE_BOTTOM_MM = -100.0
BASE_TOP_MM = 360.0


@dataclass
class Placement:
    """A scan placement: ``matrix`` (4x4, mm) and where it came from (``source``)."""

    matrix: np.ndarray
    source: str

    def describe(self) -> str:
        return self.source


def load_placement(path: str | Path) -> Placement:
    """Read and validate a placement file (4x4 text rows or JSON ``{"matrix": ...}``)."""
    M = read_matrix_file(path, "placement")
    return Placement(check_rigid(M, f"placement matrix in {path}"), f"file {path}")


def default_placement(path: ToolPath, working_point_mm=DEFAULT_WORKING_POINT_MM) -> Placement:
    """Centroid -> ``working_point_mm``, mean normal -> +z (see module doc)."""
    wp = np.asarray(working_point_mm, dtype=np.float64)
    mean_n = path.normals.mean(axis=0)
    if np.linalg.norm(mean_n) < 1e-6:
        raise JaxplanError("path normals cancel out (no mean direction); give a --placement")
    R = rotation_between(mean_n, [0.0, 0.0, 1.0])
    c = path.points.mean(axis=0)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = wp - R @ c
    return Placement(T, "default: path centroid at working point ({:g}, {:g}, {:g}) mm, mean normal up (+z)"
                     .format(*wp))


def inside_base(points_mm: np.ndarray) -> np.ndarray:
    """Boolean mask of base-frame points inside the robot base keep-out cylinder."""
    r = np.linalg.norm(points_mm[:, :2], axis=1)
    return (r < BASE_RADIUS_MM) & (points_mm[:, 2] > BASE_BOTTOM_MM) & (points_mm[:, 2] < BASE_TOP_MM)


def place_path(path: ToolPath, placement: Placement) -> ToolPath:
    """The path in the robot base frame; refuses a placement that puts it inside the base."""
    out = path.transformed(placement.matrix)
    bad = np.flatnonzero(inside_base(out.points))
    if len(bad):
        p = out.points[bad[0]]
        raise JaxplanError(f"placement ({placement.source}) puts the scan inside the robot base: waypoint {bad[0]} "
                           f"at ({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) mm is within {BASE_RADIUS_MM:g} mm of the base "
                           f"axis ({len(bad)} waypoint(s))")
    return out


def placement_json(placement: Placement) -> dict:
    """``{"matrix": [[...]], "source": ...}`` for writing a placement file."""
    return {"matrix": [[float(v) for v in row] for row in placement.matrix], "units": "mm",
            "maps": "path coordinates -> robot base frame", "source": placement.source}
