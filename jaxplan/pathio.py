"""Writing mapped paths: the tool-path file and its metrics JSON (atomic, NaN-free).

The path file is the one tool-path format (:mod:`jaxplan.toolpath`): CSV
``x,y,z,nx,ny,nz,layer,pass,stroke`` (mm, unit normal away from the tissue) or
PLY. JSON: the metrics dict with the keys ``J_d, J_a, J, max_angle_dev_rad,
n_waypoints, stp, time_s`` and more (see :mod:`jaxplan.metrics`), the gaps and
the ``"toolpath"`` block; non-finite numbers become ``null``.
"""

from __future__ import annotations

from . import _atomic
from .toolpath import clean_json, from_mapping, write_toolpath


def write_path_csv(filename, path) -> None:
    """Write a :class:`jaxplan.planner.Path` as a tool-path file (:mod:`jaxplan.toolpath`): CSV
    ``x,y,z,nx,ny,nz,layer,pass,stroke``, or binary PLY when ``filename`` ends in ``.ply``; each
    segment of the path (a new one after a gap of the cloud) is a pass and a stroke."""
    write_toolpath(filename, from_mapping(path), json_sidecar=False)


def write_metrics_json(filename, metrics: dict) -> None:
    """Write a metrics dict as JSON, with non-finite numbers as null."""
    _atomic.write_json(filename, clean_json(metrics))


def path_summary(path) -> dict:
    """Metrics plus the gaps report of a path, ready for JSON."""
    out = dict(path.metrics)
    out["gaps"] = path.gaps
    out["toolpath"] = from_mapping(path).header()
    return clean_json(out)
