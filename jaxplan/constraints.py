"""Keep-out regions and a maximum slope for a whole mapped path (``map_path(..., keep_out=, max_slope=)``,
``jaxplan map --keep-out FILE.csv --keep-out-radius R --max-slope DEG --solver al``).

The constraints are solved per step by the augmented-Lagrangian step solver (:mod:`kernels.al`):
every walked waypoint keeps at least ``radius`` mm from every keep-out point and polyline segment
(the exact distance to the segment), and its surface normal lies within ``max_slope`` degrees of
the nozzle axis (the cloud's up direction). A step for which no heading meets them fails with the
walk's cause :data:`kernels.walk.CONSTRAINT` (a gap ``"constraint"`` in :attr:`jaxplan.planner.Path.gaps`);
the walk resumes, as at any gap, at the next planar waypoint whose vertical projection meets them
(:meth:`PathConstraints.allows`). They need ``solver="al"``: the exact multisection solves the
unconstrained 1-D problem only, and asking it for constraints is an error (it is not switched
silently).

The keep-out file (:func:`read_keep_out`): CSV rows ``x,y,z`` (mm), each row one keep-out point;
or ``x,y,z,id`` where consecutive rows with the same integer ``id`` are the vertices of one
polyline (a drain, a suture) and a lone row is a point. A header line is allowed. Units: mm, degrees.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .config import MapConfig, check_setting
from .errors import JaxplanError


@dataclass(frozen=True)
class PathConstraints:
    """Checked constraints of a mapped path (mm, degrees).

    ``keep_out``: tuple of ``(M, 3)`` arrays (one point, or a polyline's vertices); ``radius``: the
    clearance (mm) from each; ``max_slope``: the largest angle (degrees) between the surface normal
    and ``up``, or None.
    """

    keep_out: tuple
    radius: float
    max_slope: float | None

    def kernel(self, origin, up):
        """The :class:`kernels.al.Constraints` of the walk (relative to the grid ``origin``)."""
        from .kernels import al

        return al.make_constraints([(k, self.radius) for k in self.keep_out], self.max_slope, origin, up)

    def allows(self, points, normals, up) -> np.ndarray:
        """``(N,)`` bool: which of ``points (N, 3)`` (mm) with unit ``normals`` meet the constraints."""
        from .kernels.al import segment_distance

        points = np.asarray(points, np.float64).reshape(-1, 3)
        ok = np.ones(len(points), bool)
        for k in self.keep_out:
            a, b = (k, k) if len(k) == 1 else (k[:-1], k[1:])
            ok &= segment_distance(points, a, b).min(axis=1) >= self.radius
        if self.max_slope is not None:
            n = np.asarray(normals, np.float64).reshape(-1, 3)
            cos = n @ (np.asarray(up, np.float64) / np.linalg.norm(up))
            ok &= cos >= math.cos(math.radians(self.max_slope)) - 1e-9
        return ok


def label_gaps(path, excluded):
    """``path`` (a frozen :class:`jaxplan.mapped.Path`) with the cause ``"constraint"`` given to its gaps whose
    unmapped planar waypoints include one over the cloud that the constraints exclude (``excluded``, ``(P,)`` bool
    over ``path.planar``), where the walk's own cause was the geometric ``"hole"`` or ``"edge"``."""
    excluded = np.asarray(excluded, bool)
    gaps = list(dict(g, cause="constraint") if g["cause"] in ("hole", "edge")
                 and excluded[g["planar_from"]:g["planar_to"] + 1].any() else g for g in path.gaps)
    return dataclasses.replace(path, gaps=gaps)


def check(keep_out=None, radius=None, max_slope=None, solver: str = "exact",
          method: str = "conformal") -> PathConstraints | None:
    """The :class:`PathConstraints` of ``map_path``'s arguments, or None when there are none.

    Args:
      keep_out: None, an ``(M, 3)`` array of keep-out points (mm), or a list of ``(M, 3)`` arrays
        (each a point or a polyline's vertices).
      radius: clearance (mm, > 0), required with ``keep_out``.
      max_slope: largest surface slope (degrees in (0, 90]) or None.
      solver, method: ``map_path``'s; the constraints need ``solver="al"`` and a walking method.
    Raises:
      :class:`JaxplanError`: one line saying what is wrong.
    """
    if keep_out is None and max_slope is None:
        if radius is not None:
            raise JaxplanError("keep-out radius given without keep-out points (--keep-out FILE.csv)")
        return None
    if method == "projection":
        raise JaxplanError("keep-out regions and a maximum slope constrain the walk: use method conformal or geodesic")
    if solver != "al":
        raise JaxplanError("keep-out regions and a maximum slope need the augmented-Lagrangian step solver "
                           "(solver='al', --solver al)")
    polys = ()
    if keep_out is not None:
        if isinstance(keep_out, np.ndarray) and keep_out.ndim == 2:
            items = [row[None, :] for row in keep_out]  # an (M, 3) array: M points
        else:
            items = list(keep_out) if isinstance(keep_out, (list, tuple)) else [keep_out]
        try:
            polys = tuple(np.asarray(k, np.float64).reshape(-1, 3) for k in items)
        except (TypeError, ValueError):
            raise JaxplanError("keep-out must be (M, 3) points or a list of (M, 3) polylines in mm") from None
        if not polys or any(len(p) == 0 or not np.all(np.isfinite(p)) for p in polys):
            raise JaxplanError("keep-out points must be finite x, y, z in mm (and at least one)")
        if radius is None:
            raise JaxplanError("keep-out points need a clearance: keep_out_radius (--keep-out-radius R mm)")
        try:
            radius = float(radius)
        except (TypeError, ValueError):
            raise JaxplanError(f"keep-out radius must be a length in mm, got {radius!r}") from None
        if not (math.isfinite(radius) and radius > 0):
            raise JaxplanError(f"keep-out radius must be a finite positive length in mm, got {radius!r}")
    check_setting(MapConfig, "max_slope", max_slope)  # the one check of the slope limit (MapConfig's field)
    return PathConstraints(polys, float(radius) if polys else 0.0, None if max_slope is None else float(max_slope))


def read_keep_out(path) -> list:
    """The keep-out points and polylines of a CSV file (see the module doc): a list of ``(M, 3)`` arrays, mm.

    A bad row is refused with one line naming the file and the line (``FILE:LINE: ...``).
    """
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            rows = [(reader.line_num, r) for r in reader if r and any(c.strip() for c in r)]
    except OSError as e:
        raise JaxplanError(f"cannot read keep-out file {path}: {e.strerror or e}") from None
    except (UnicodeDecodeError, csv.Error):
        raise JaxplanError(f"keep-out file {path} is not a CSV text file") from None

    def number(c):
        try:
            return float(c)
        except ValueError:
            return None

    if rows and any(number(c) is None for c in rows[0][1]):
        rows = rows[1:]  # a header
    if not rows:
        raise JaxplanError(f"keep-out file {path} holds no x,y,z rows")
    width = len(rows[0][1])
    if width not in (3, 4):
        raise JaxplanError(f"keep-out file {path}:{rows[0][0]}: every row must be x,y,z or x,y,z,id (mm), "
                           f"got {width} value(s)")
    vals = []
    for line, r in rows:
        if len(r) != width:
            raise JaxplanError(f"keep-out file {path}:{line}: every row must be x,y,z or x,y,z,id (mm) like the "
                               f"first ({width} values), got {len(r)} value(s)")
        v = [number(c) for c in r]
        bad = next((c for c, x in zip(r, v) if x is None or not math.isfinite(x)), None)
        if bad is not None:
            raise JaxplanError(f"keep-out file {path}:{line}: {bad.strip()!r} is not a finite number")
        if width == 4 and v[3] != round(v[3]):
            raise JaxplanError(f"keep-out file {path}:{line}: the 4th column (polyline id) must be an integer, "
                               f"got {r[3].strip()}")
        vals.append(v)
    a = np.asarray(vals, np.float64)
    if width == 3:
        return [p[None, :] for p in a]
    groups, start = [], 0
    for i in range(1, len(a) + 1):
        if i == len(a) or a[i, 3] != a[start, 3]:
            groups.append(a[start:i, :3])
            start = i
    return groups


__all__ = ["PathConstraints", "check", "label_gaps", "read_keep_out"]
