"""Writing mapped paths: waypoint CSV and metrics JSON (atomic, NaN-free).

CSV columns: ``x,y,z,nx,ny,nz`` (mm, unit normal away from the tissue), plus
``pass`` (segment/pass id) when the path has several. JSON: the metrics dict
with the keys ``J_d, J_a, J, max_angle_dev_rad, n_waypoints, stp, time_s``
and more (see :mod:`jaxplan.metrics`); non-finite numbers become ``null``.
"""

from __future__ import annotations

import io
import math

import numpy as np

from . import _atomic
from .errors import JaxplanError


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def path_table(points, normals, passes=None) -> str:
    """CSV text of waypoints (and pass ids when given)."""
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.shape != normals.shape or points.ndim != 2 or points.shape[1] != 3:
        raise JaxplanError("points and normals must both have shape (M, 3)")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise JaxplanError("refusing to write a path with NaN or infinite values")
    buf = io.StringIO()
    cols = [points, normals]
    header = "x,y,z,nx,ny,nz"
    fmt = ["%.6f"] * 3 + ["%.7f"] * 3
    if passes is not None:
        cols.append(np.asarray(passes, np.float64).reshape(-1, 1))
        header += ",pass"
        fmt.append("%d")
    np.savetxt(buf, np.hstack(cols), delimiter=",", header=header, comments="", fmt=fmt)
    return buf.getvalue()


def write_path_csv(filename, path) -> None:
    """Write a :class:`jaxplan.planner.Path` as CSV (``pass`` column if it has several segments)."""
    passes = path.segment if path.n_segments > 1 else None
    _atomic.write_text(filename, path_table(path.points, path.normals, passes))


def write_metrics_json(filename, metrics: dict) -> None:
    """Write a metrics dict as JSON, with non-finite numbers as null."""
    _atomic.write_json(filename, _clean(metrics))


def path_summary(path) -> dict:
    """Metrics plus the gaps report of a path, ready for JSON."""
    out = dict(path.metrics)
    out["gaps"] = path.gaps
    return _clean(out)
