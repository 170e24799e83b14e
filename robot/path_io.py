"""Reading the toolpath CSV the mapping core writes.

Header ``x,y,z,nx,ny,nz`` plus optionally ``pass``; one row per waypoint;
millimetres; normals are surface normals pointing away from the tissue
(towards the nozzle). Normals are normalised on reading; a zero-length or
non-finite one is an error. Without a ``pass`` column all rows are pass 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError

REQUIRED = ("x", "y", "z", "nx", "ny", "nz")


@dataclass
class ToolPath:
    """Waypoints (mm) with unit normals and the pass each belongs to.

    Attributes:
      points: ``(N, 3)`` mm.  normals: ``(N, 3)`` unit.  passes: ``(N,)`` int.
    """

    points: np.ndarray
    normals: np.ndarray
    passes: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def transformed(self, T: np.ndarray) -> "ToolPath":
        """The path mapped by the rigid 4x4 ``T`` (mm): points moved, normals rotated."""
        R, t = T[:3, :3], T[:3, 3]
        return ToolPath(self.points @ R.T + t, self.normals @ R.T, self.passes.copy())

    def pass_slices(self) -> list:
        """``[slice, ...]`` of consecutive rows sharing a pass number."""
        if len(self.passes) == 0:
            return []
        cut = np.flatnonzero(np.diff(self.passes) != 0) + 1
        edges = np.r_[0, cut, len(self.passes)]
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def make_path(points, normals, passes=None) -> ToolPath:
    """Validate arrays into a :class:`ToolPath` (normals normalised)."""
    P = np.asarray(points, dtype=np.float64)
    N = np.asarray(normals, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or N.shape != P.shape:
        raise JaxplanError(f"path points and normals must both be (N, 3), got {P.shape} and {N.shape}")
    if len(P) == 0:
        raise JaxplanError("path has no waypoints")
    bad = np.flatnonzero(~np.all(np.isfinite(np.c_[P, N]), axis=1))
    if len(bad):
        raise JaxplanError(f"path waypoint {bad[0]} has NaN or infinite values ({len(bad)} such row(s))")
    norm = np.linalg.norm(N, axis=1)
    zero = np.flatnonzero(norm < 1e-9)
    if len(zero):
        raise JaxplanError(f"path waypoint {zero[0]} has a zero-length normal ({len(zero)} such row(s))")
    if passes is None:
        passes = np.zeros(len(P), dtype=np.int64)
    passes = np.asarray(passes)
    if passes.shape != (len(P),):
        raise JaxplanError("path pass column must have one value per waypoint")
    return ToolPath(P, N / norm[:, None], passes.astype(np.int64))


def read_path_csv(path: str | Path) -> ToolPath:
    """Read a path CSV (format in the module doc) -> :class:`ToolPath`."""
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        raise JaxplanError(f"cannot read path {p}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise JaxplanError(f"path {p} is not a text CSV file") from None
    lines = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise JaxplanError(f"path {p} is empty")
    header = [h.strip().lower() for h in lines[0].split(",")]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise JaxplanError(f"path {p} lacks column(s) {', '.join(missing)} (header must be x,y,z,nx,ny,nz[,pass])")
    cols = [header.index(c) for c in REQUIRED]
    pcol = header.index("pass") if "pass" in header else None
    rows = []
    for k, ln in enumerate(lines[1:], start=2):
        fields = ln.split(",")
        if len(fields) < len(header):
            raise JaxplanError(f"path {p} line {k}: expected {len(header)} values, got {len(fields)}")
        try:
            rows.append([float(fields[c]) for c in cols] + ([float(fields[pcol])] if pcol is not None else []))
        except ValueError:
            raise JaxplanError(f"path {p} line {k}: non-numeric value") from None
    if not rows:
        raise JaxplanError(f"path {p} has a header but no waypoints")
    A = np.array(rows)
    passes = None
    if pcol is not None:
        if np.any(A[:, 6] != np.round(A[:, 6])):
            raise JaxplanError(f"path {p}: the pass column must hold integers")
        passes = A[:, 6].astype(np.int64)
    return make_path(A[:, :3], A[:, 3:6], passes)
