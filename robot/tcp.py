"""The tool: a Ruhr (blunt dispensing) needle as a fixed flange -> TCP transform.

The tool centre point (TCP) is the needle tip. Its frame's **z axis is the
nozzle axis, pointing out of the needle towards the tissue**; x and y are
free (the needle is axisymmetric, so the roll about z is left to the IK).

Calibration file (``--tcp``), translations in **millimetres**:

* a 4x4 matrix: four whitespace-separated rows, or JSON ``{"matrix": [[...], ...]}``;
* or JSON ``{"xyz": [x, y, z], "rpy": [roll, pitch, yaw]}`` with angles in
  **degrees** (URDF convention ``R = Rz(yaw) Ry(pitch) Rx(roll)``);
* or a text file with one line ``x y z roll pitch yaw`` (mm, degrees).

Default (:data:`DEFAULT_TCP_MM`): the needle tip 120 mm straight out of the
flange along the flange z axis (syringe holder plus needle), no rotation.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError, read_user_text

from .frames import check_rigid, read_matrix_file, xyz_rpy_to_transform

#: Default flange -> needle-tip offset along the flange z axis, mm.
DEFAULT_TCP_LENGTH_MM = 120.0
#: Default flange -> TCP transform, millimetres.
DEFAULT_TCP_MM = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, DEFAULT_TCP_LENGTH_MM], [0, 0, 0, 1.0]])


def default_tcp() -> np.ndarray:
    """The default flange -> TCP transform (mm)."""
    return DEFAULT_TCP_MM.copy()


def load_tcp(path: str | Path | None) -> np.ndarray:
    """Read a TCP calibration file (formats in the module doc) -> rigid 4x4, mm.

    ``None`` gives :func:`default_tcp`. Raises :class:`JaxplanError` for an
    unreadable file, a wrong shape or a non-rigid matrix.
    """
    if path is None:
        return default_tcp()
    p = Path(path)
    text = read_user_text(p, "TCP file", "is not a text file (binary bytes); see --help for its formats").strip()
    if text.startswith("{"):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise JaxplanError(f"TCP file {p} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
        if isinstance(obj, dict) and "matrix" not in obj and "xyz" in obj:
            return _from_xyz_rpy(obj.get("xyz"), obj.get("rpy", [0, 0, 0]), p)
        return check_rigid(read_matrix_file(p, "TCP"), f"TCP matrix in {p}")
    rows = [ln.split("#", 1)[0].replace(",", " ").split() for ln in text.splitlines()]
    rows = [r for r in rows if r]
    if len(rows) == 1 and len(rows[0]) == 6:
        return _from_xyz_rpy(rows[0][:3], rows[0][3:], p)
    return check_rigid(read_matrix_file(p, "TCP"), f"TCP matrix in {p}")


def _from_xyz_rpy(xyz, rpy, p) -> np.ndarray:
    try:
        xyz = np.array([float(v) for v in xyz])
        rpy = np.array([float(v) for v in rpy])
    except (TypeError, ValueError):
        raise JaxplanError(f"TCP file {p}: xyz and rpy must be numbers") from None
    if xyz.shape != (3,) or rpy.shape != (3,) or not np.all(np.isfinite(np.r_[xyz, rpy])):
        raise JaxplanError(f"TCP file {p}: xyz and rpy must be three finite numbers each")
    return xyz_rpy_to_transform(xyz, np.radians(rpy))
