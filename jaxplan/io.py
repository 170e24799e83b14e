"""Point cloud and mesh files in, point cloud files out, mm.

:func:`load_cloud` reads

* point clouds: ``.ply`` through :mod:`plyfile` and ``.pcd`` through open3d's
  tensor API after a strict header/data-size check (:func:`jaxplan.strict_files.check_pcd`),
  keeping positions, normals, colours and every extra per-point attribute
  (e.g. ``label``, ``curvature``) as :attr:`PointCloud.fields`. A PLY or PCD
  file whose data do not match its header (fewer or more rows or bytes than
  declared, a row with the wrong number of values) is refused, naming the
  file and the line: open3d alone would read a truncated ASCII file as
  points made of uninitialised memory; ``.xyz``, ``.xyzn``,
  ``.xyzrgb`` and ``.pts`` through open3d's legacy reader; ``.csv`` and
  ``.txt`` (``x y z [nx ny nz]`` rows, comma or whitespace separated, optional
  header naming the columns) through numpy;
* meshes: ``.stl``, ``.obj`` and ``.ply`` files with faces (polygons fanned into triangles), sampled
  area-uniformly with :func:`jaxplan.surfaces.sample_mesh`.

:func:`save_cloud` writes ``.ply``, ``.pcd``, ``.xyz``, ``.xyzn``, ``.csv`` and
``.txt``, atomically. Coordinates are taken to be millimetres; no unit
conversion is done. Integer colours (uint8/uint16) become floats in [0, 1].
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_path
from .cloud import PointCloud
from .errors import JaxplanError
from .strict_files import check_pcd as _check_pcd
from .strict_files import read_ply as _read_ply

#: Default sampling density for meshes, points per mm².
DEFAULT_MESH_DENSITY = 20.0

CLOUD_EXTENSIONS = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".csv", ".txt")
MESH_EXTENSIONS = (".stl", ".obj")
LOAD_EXTENSIONS = CLOUD_EXTENSIONS + MESH_EXTENSIONS
SAVE_EXTENSIONS = (".ply", ".pcd", ".xyz", ".xyzn", ".csv", ".txt")

#: Column names recognised in a csv/txt header (lower-cased).
_CSV_NORMALS = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_CSV_COLORS = (("r", "g", "b"), ("red", "green", "blue"))
#: Names that cannot be used for fields when saving (they clash with the standard attributes).
_RESERVED = {"x", "y", "z", "nx", "ny", "nz", "r", "g", "b", "red", "green", "blue", "rgb", "rgba",
             "positions", "normals", "colors", "normal_x", "normal_y", "normal_z"}


@contextlib.contextmanager
def _quiet_open3d():
    import open3d as o3d

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        yield


# ------------------------------------------------------------------ loading
def load_cloud(path, mesh_density=None, up=(0.0, 0.0, 1.0)) -> PointCloud:
    """Read a point cloud, or sample a mesh, from ``path`` (coordinates in mm).

    Args:
      path: file to read; the format follows the extension (see the module doc).
      mesh_density: points per mm² for mesh files (default 20); ignored for
        point cloud files.
      up: orientation hint passed to :class:`PointCloud` (normals are turned
        to the side most of them face, or towards ``up`` when ambiguous).

    Returns:
      A :class:`PointCloud`; colours in [0, 1], extra attributes in ``fields``.

    Raises:
      JaxplanError: missing file, unsupported extension, unparsable file or
      one without points, wrong column count, non-finite values.
    """
    p = Path(os.fspath(path))
    if not p.exists():
        raise JaxplanError(f"no such file: {p}")
    if not p.is_file():
        raise JaxplanError(f"not a file: {p}")
    ext = p.suffix.lower()
    if ext not in LOAD_EXTENSIONS:
        raise JaxplanError(
            f"unsupported file type {ext or '(none)'!r} for {p.name}; supported: {', '.join(LOAD_EXTENSIONS)}"
        )
    if mesh_density is not None:
        try:
            md = float(mesh_density)
        except (TypeError, ValueError):
            md = float("nan")
        if not math.isfinite(md) or md <= 0:
            raise JaxplanError(f"mesh_density must be a finite positive number of points/mm², got {mesh_density!r}")
    density = DEFAULT_MESH_DENSITY if mesh_density is None else float(mesh_density)
    try:
        if ext == ".ply":
            return _load_ply(p, density, up)
        if ext in MESH_EXTENSIONS:
            return _load_mesh(p, density, up)
        if ext == ".pcd":
            return _load_tensor(p, up)
        if ext in (".csv", ".txt"):
            return _load_text(p, up)
        return _load_legacy(p, up)
    except JaxplanError as exc:  # a message about the points (too few, ...) names the file it came from
        if p.name in str(exc):
            raise
        raise JaxplanError(f"{p}: {exc}") from None


def _load_ply(p: Path, mesh_density: float, up) -> PointCloud:
    """A PLY point cloud (every vertex property kept) or, when it has faces, a sampled mesh."""
    ply = _read_ply(p)
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise JaxplanError(f"{p.name}: PLY file has no 'vertex' element")
    vert = ply["vertex"]
    props = [q.name for q in vert.properties]
    missing = [c for c in ("x", "y", "z") if c not in props]
    if missing:
        raise JaxplanError(f"{p.name}: PLY vertices have no {', '.join(missing)} "
                           f"propert{'y' if len(missing) == 1 else 'ies'}")
    data = vert.data
    if len(data) == 0:
        raise JaxplanError(f"{p.name}: no points could be read (the PLY file declares 0 vertices)")
    points = np.column_stack([np.asarray(data[c], dtype=np.float64) for c in ("x", "y", "z")])
    normals = None
    if all(c in props for c in ("nx", "ny", "nz")):
        normals = np.column_stack([np.asarray(data[c], dtype=np.float64) for c in ("nx", "ny", "nz")])
    faces = ply["face"] if "face" in names else None
    if faces is not None and faces.count > 0:
        from .surfaces import sample_mesh

        key = next((q.name for q in faces.properties if q.name in ("vertex_indices", "vertex_index")), None)
        if key is None:
            raise JaxplanError(f"{p.name}: PLY faces have no vertex_indices property")
        tris: list[tuple] = []
        for f in faces.data[key]:
            f = np.asarray(f, dtype=np.int64)
            tris.extend((f[0], f[i], f[i + 1]) for i in range(1, len(f) - 1))  # fan triangulation
        t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
        if len(t) == 0:
            raise JaxplanError(f"{p.name}: no triangles could be read (faces with fewer than 3 vertices)")
        if t.min() < 0 or t.max() >= len(points):
            bad = int(t.max() if t.max() >= len(points) else t.min())
            raise JaxplanError(f"{p.name}: a face refers to vertex {bad} of {len(points)}")
        if not np.all(np.isfinite(points)):
            raise JaxplanError(f"{p.name}: mesh has NaN or infinite vertex coordinates")
        vn = normals if normals is not None and np.all(np.isfinite(normals)) else None
        cloud = sample_mesh(points, t, mesh_density, seed=0, vertex_normals=vn)
        return PointCloud(cloud.points, normals=cloud.normals, up=up)
    colors = None
    if all(c in props for c in ("red", "green", "blue")):
        colors = _colors_to_unit(np.column_stack([np.asarray(data[c]) for c in ("red", "green", "blue")]), p.name)
    fields = {}
    for q in vert.properties:
        if q.name in ("x", "y", "z") or (normals is not None and q.name in ("nx", "ny", "nz")) \
                or (colors is not None and q.name in ("red", "green", "blue")):
            continue
        if hasattr(q, "len_dtype"):  # a list property per vertex: not a per-point scalar
            continue
        arr = np.asarray(data[q.name])
        if np.issubdtype(arr.dtype, np.floating):
            arr = arr.astype(np.float64)
        fields[q.name] = arr.copy()
    return PointCloud(points, normals=normals, colors=colors, fields=fields, up=up)


def _colors_to_unit(c: np.ndarray, name: str) -> np.ndarray:
    if np.issubdtype(c.dtype, np.integer):
        return c.astype(np.float64) / float(np.iinfo(c.dtype).max)
    c = c.astype(np.float64)
    if c.size and np.all(np.isfinite(c)) and c.max() > 1.0 and c.max() <= 255.0:
        c = c / 255.0  # float colours written on a 0..255 scale
    return c


def _load_tensor(p: Path, up) -> PointCloud:
    import open3d as o3d

    if p.suffix.lower() == ".pcd":
        _check_pcd(p)
    try:
        with _quiet_open3d():
            tpc = o3d.t.io.read_point_cloud(_o3d_path(p))
    except RuntimeError as exc:
        raise JaxplanError(f"open3d cannot read {p.name}: {str(exc).splitlines()[0]}") from None
    keys = list(tpc.point)
    if "positions" not in keys or tpc.point.positions.shape[0] == 0:
        raise JaxplanError(f"{p.name}: no points could be read (corrupt or empty {p.suffix.lower()[1:].upper()} file)")
    points = tpc.point.positions.numpy().astype(np.float64)
    normals = tpc.point.normals.numpy().astype(np.float64) if "normals" in keys else None
    colors = _colors_to_unit(tpc.point.colors.numpy(), p.name) if "colors" in keys else None
    fields = {}
    for key in keys:
        if key in ("positions", "normals", "colors"):
            continue
        arr = tpc.point[key].numpy()
        if arr.ndim == 2 and arr.shape[1] == 1:
            arr = arr[:, 0]
        if np.issubdtype(arr.dtype, np.floating):
            arr = arr.astype(np.float64)
        fields[key] = arr.copy()
    return PointCloud(points, normals=normals, colors=colors, fields=fields, up=up)


def _load_legacy(p: Path, up) -> PointCloud:
    import open3d as o3d

    fmt = p.suffix.lower()[1:]
    try:
        with _quiet_open3d():
            pcd = o3d.io.read_point_cloud(_o3d_path(p), format=fmt)
    except RuntimeError as exc:
        raise JaxplanError(f"open3d cannot read {p.name}: {str(exc).splitlines()[0]}") from None
    if len(pcd.points) == 0:
        raise JaxplanError(f"{p.name}: no points could be read (corrupt or empty .{fmt} file)")
    points = np.asarray(pcd.points, dtype=np.float64).copy()
    normals = np.asarray(pcd.normals, dtype=np.float64).copy() if pcd.has_normals() else None
    colors = np.asarray(pcd.colors, dtype=np.float64).copy() if pcd.has_colors() else None
    return PointCloud(points, normals=normals, colors=colors, up=up)


def _find_triple(names: list[str], options) -> list[int] | None:
    for triple in options:
        if all(t in names for t in triple):
            return [names.index(t) for t in triple]
    return None


def _load_text(p: Path, up) -> PointCloud:
    try:
        with open(p, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise JaxplanError(f"cannot read {p}: {exc.__class__.__name__}: {exc}") from None
    rows = [(i, ln.split("#", 1)[0].strip()) for i, ln in enumerate(lines, 1)]
    rows = [(i, ln) for i, ln in rows if ln]
    if not rows:
        raise JaxplanError(f"{p.name}: no points could be read (empty file)")
    comma = "," in rows[0][1]
    split = (lambda s: [t.strip() for t in s.split(",")]) if comma else (lambda s: s.split())
    names = None
    first = split(rows[0][1])
    try:
        [float(t) for t in first]
    except ValueError:
        names = [t.strip().strip('"').strip("'").lower() for t in first]
        rows = rows[1:]
    if not rows:
        raise JaxplanError(f"{p.name}: no points could be read (header only)")
    ncol = len(names) if names is not None else len(split(rows[0][1]))
    try:
        data = np.loadtxt([ln for _, ln in rows], delimiter="," if comma else None, ndmin=2, dtype=np.float64)
        if data.shape[1] != ncol:
            raise ValueError
    except ValueError:
        data = None
    if data is None:  # find the offending row for a precise message
        data = np.empty((len(rows), ncol))
        for r, (lineno, ln) in enumerate(rows):
            tokens = split(ln)
            if len(tokens) != ncol:
                raise JaxplanError(f"{p.name}:{lineno}: expected {ncol} columns, got {len(tokens)}")
            try:
                data[r] = [float(t) for t in tokens]
            except ValueError:
                raise JaxplanError(f"{p.name}:{lineno}: not a number in row {ln!r}") from None
    normals = colors = None
    fields = {}
    if names is None:
        if ncol not in (3, 6):
            raise JaxplanError(
                f"{p.name}: expected 3 (x y z) or 6 (x y z nx ny nz) columns, got {ncol}; "
                "add a header line to name other columns"
            )
        points = data[:, :3]
        if ncol == 6:
            normals = data[:, 3:6]
    else:
        if len(set(names)) != len(names):
            raise JaxplanError(f"{p.name}: header has repeated column names")
        xyz = _find_triple(names, [("x", "y", "z")])
        if xyz is None:
            raise JaxplanError(f"{p.name}: header must name columns x, y and z, got {', '.join(names)}")
        used = set(xyz)
        points = data[:, xyz]
        ni = _find_triple(names, _CSV_NORMALS)
        if ni is not None:
            normals = data[:, ni]
            used |= set(ni)
        ci = _find_triple(names, _CSV_COLORS)
        if ci is not None:
            colors = _colors_to_unit(data[:, ci], p.name)
            used |= set(ci)
        for j, name in enumerate(names):
            if j in used:
                continue
            col = data[:, j]
            if np.all(np.isfinite(col)) and np.all(col == np.round(col)) and np.all(np.abs(col) < 2**53):
                col = col.astype(np.int64)
            fields[name] = col
    return PointCloud(points, normals=normals, colors=colors, fields=fields, up=up)


def _load_mesh(p: Path, density: float, up) -> PointCloud:
    import open3d as o3d

    from .surfaces import sample_mesh

    try:
        with _quiet_open3d():
            mesh = o3d.io.read_triangle_mesh(_o3d_path(p))
    except RuntimeError as exc:
        raise JaxplanError(f"open3d cannot read {p.name}: {str(exc).splitlines()[0]}") from None
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    if len(v) == 0 or len(t) == 0:
        raise JaxplanError(f"{p.name}: no triangles could be read (corrupt or empty mesh file)")
    vn = np.asarray(mesh.vertex_normals, dtype=np.float64) if mesh.has_vertex_normals() else None
    if vn is not None and not np.all(np.isfinite(vn)):
        vn = None
    cloud = sample_mesh(v, t, density, seed=0, vertex_normals=vn)
    return PointCloud(cloud.points, normals=cloud.normals, up=up)


# ------------------------------------------------------------------ saving
def _field_columns(cloud: PointCloud) -> dict[str, np.ndarray]:
    out = {}
    for name, val in cloud.fields.items():
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
            raise JaxplanError(f"field name {name!r} cannot be saved: use letters, digits and _")
        if name.lower() in _RESERVED:
            raise JaxplanError(f"field name {name!r} clashes with a standard point attribute")
        arr = np.asarray(val)
        if arr.ndim != 1:
            raise JaxplanError(f"field {name!r} has shape {arr.shape}; only one value per point can be saved")
        if arr.dtype == bool:
            arr = arr.astype(np.uint8)
        if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
            raise JaxplanError(f"field {name!r} has non-numeric dtype {arr.dtype}")
        out[name] = arr
    return out


def _ply_dtype(arr: np.ndarray) -> np.ndarray:
    """Cast to a dtype open3d's PLY writer supports (uint8, uint16, int32, float32, float64)."""
    if arr.dtype in (np.uint8, np.uint16, np.int32, np.float32, np.float64):
        return arr
    if np.issubdtype(arr.dtype, np.integer):
        if arr.size == 0 or (arr.min() >= np.iinfo(np.int32).min and arr.max() <= np.iinfo(np.int32).max):
            return arr.astype(np.int32)
        return arr.astype(np.float64)
    return arr.astype(np.float64)


def _o3d_path(p) -> Any:
    """``p`` as open3d's readers and writers take it at run time (a str; its type stubs ask for a PathLike)."""
    return str(p)


def _tensor(a: np.ndarray) -> Any:
    """An open3d tensor of the array ``a`` (its dtype and the CPU device: the defaults its stubs leave out)."""
    import open3d.core as o3c

    return o3c.Tensor(a)  # type: ignore[call-overload]


def _tensor_cloud(cloud: PointCloud, ply: bool):
    import open3d as o3d

    tpc = o3d.t.geometry.PointCloud()
    tpc.point.positions = _tensor(np.ascontiguousarray(cloud.points, dtype=np.float64))
    if cloud.normals is not None:
        tpc.point.normals = _tensor(np.ascontiguousarray(cloud.normals, dtype=np.float64))
    if cloud.colors is not None:
        rgb = np.round(np.clip(cloud.colors, 0.0, 1.0) * 255.0).astype(np.uint8)
        tpc.point.colors = _tensor(np.ascontiguousarray(rgb))
    for name, arr in _field_columns(cloud).items():
        arr = _ply_dtype(arr) if ply else arr
        tpc.point[name] = _tensor(np.ascontiguousarray(arr.reshape(-1, 1)))
    return tpc


def save_cloud(path, cloud: PointCloud) -> None:
    """Write ``cloud`` to ``path`` atomically; the format follows the extension.

    * ``.ply`` (binary) and ``.pcd`` (binary): points, normals, colours (stored
      as 8-bit RGB, so they come back within 1/510) and every field as a custom
      scalar attribute (PLY stores integer fields as int32 when they fit,
      booleans as uint8).
    * ``.xyz``: points; ``.xyzn``: points and normals (required).
    * ``.csv`` / ``.txt``: a header ``x,y,z[,nx,ny,nz][,r,g,b][,field...]`` and one
      row per point (full float precision; integer fields as integers).

    Raises:
      JaxplanError: unsupported extension, a field that cannot be stored, or
      a failed write.
    """
    import open3d as o3d

    if not isinstance(cloud, PointCloud):
        raise JaxplanError(f"save_cloud needs a PointCloud, got {type(cloud).__name__}")
    p = Path(os.fspath(path))
    ext = p.suffix.lower()
    if ext not in SAVE_EXTENSIONS:
        raise JaxplanError(
            f"cannot save {ext or '(no extension)'!r} files ({p.name}); supported: {', '.join(SAVE_EXTENSIONS)}"
        )
    if ext in (".ply", ".pcd"):
        tpc = _tensor_cloud(cloud, ply=ext == ".ply")
        with atomic_path(p) as tmp:
            with _quiet_open3d():
                ok = o3d.t.io.write_point_cloud(_o3d_path(tmp), tpc, write_ascii=False)
            if not ok:
                raise JaxplanError(f"open3d failed to write {p}")
        return
    if ext in (".xyz", ".xyzn"):
        if ext == ".xyzn" and cloud.normals is None:
            raise JaxplanError(f"cannot save {p.name}: .xyzn needs normals and the cloud has none")
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
        if ext == ".xyzn":
            pcd.normals = o3d.utility.Vector3dVector(np.asarray(cloud.normals))
        with atomic_path(p) as tmp:
            with _quiet_open3d():
                ok = o3d.io.write_point_cloud(_o3d_path(tmp), pcd, format=ext[1:])
            if not ok:
                raise JaxplanError(f"open3d failed to write {p}")
        return
    # csv / txt
    fields = _field_columns(cloud)
    cols, names, fmts = [cloud.points], ["x", "y", "z"], ["%.17g"] * 3
    if cloud.normals is not None:
        cols.append(cloud.normals)
        names += ["nx", "ny", "nz"]
        fmts += ["%.17g"] * 3
    if cloud.colors is not None:
        cols.append(cloud.colors)
        names += ["r", "g", "b"]
        fmts += ["%.17g"] * 3
    for name, arr in fields.items():
        integer = np.issubdtype(arr.dtype, np.integer)
        if integer and arr.size and np.abs(arr).max() >= 2**53:
            raise JaxplanError(f"field {name!r} has integers too large for a text file")
        cols.append(arr.reshape(-1, 1))
        names.append(name)
        fmts.append("%d" if integer else "%.17g")
    sep = "," if ext == ".csv" else " "
    table = np.column_stack([np.asarray(b, dtype=np.float64).reshape(cloud.n, -1) for b in cols])
    with atomic_path(p) as tmp:
        np.savetxt(tmp, table, fmt=fmts, delimiter=sep, header=sep.join(names), comments="")


__all__ = ["load_cloud", "save_cloud", "LOAD_EXTENSIONS", "SAVE_EXTENSIONS", "DEFAULT_MESH_DENSITY"]
