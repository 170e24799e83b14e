"""The one tool-path record that flows from the planners to the robot, its reader and writers (mm).

A :class:`ToolPath` is a sequence of waypoints in print order:

* ``points (M, 3)``: positions, mm;
* ``normals (M, 3)``: unit surface normals pointing away from the tissue (the nozzle axis is ``-n``);
* per waypoint, integer ``layer``, ``pass_id`` and ``stroke``.

A **stroke** is a run of consecutive waypoints with the same ``stroke`` value: it is deposited in
one go, nozzle down. The segment *into* waypoint ``i`` is **printed** when waypoints ``i - 1`` and
``i`` belong to the same stroke (:attr:`ToolPath.printed`); at the first waypoint of every stroke it
is a **travel** move (nozzle lifted, no extrusion). ``pass_id`` is the planner's pass index (a
wound fill's turn between two passes carries the pass it leaves; ``-1`` is its perimeter loop, ``-2``
a ``jaxplan fill`` touch-up stroke); it never decides what is printed. ``layer`` is the layer of a
multi-layer print (0 for one layer).

Files (one reader, :func:`read_toolpath`; one writer, :func:`write_toolpath`):

* **CSV**, header ``x,y,z,nx,ny,nz,layer,pass,stroke``, one row per waypoint (mm, unit normals,
  integers). The reader also takes the files written before this record: a mapping CSV
  ``x,y,z,nx,ny,nz[,pass]`` and a wound CSV ``x,y,z,nx,ny,nz,pass,stroke``. Missing columns
  default as follows: ``layer`` 0; ``pass`` 0; ``stroke`` = ``pass`` (in a mapping CSV a new pass
  is the path resuming after a gap of the cloud, so it starts a new stroke: travel across the gap).
  Column order is free, ``#`` lines and blank lines are skipped, extra columns are ignored.
* **PLY** (``.ply``, binary little-endian, :func:`write_toolpath_ply`): element ``vertex`` with
  ``x y z`` (double), ``nx ny nz`` (float) and ``layer pass stroke`` (int), and element ``edge``
  (``vertex1 vertex2``, int) with one edge per **printed** segment, none across a travel move. It
  opens in CloudCompare and MeshLab beside the scan (the same coordinates, mm). The reader takes it
  back (edges are not needed: strokes come from the ``stroke`` property).
* **JSON sidecar** (same name, ``.json``): the path's metrics at the top level (as the planners
  have always written them) and under ``"toolpath"`` the format, columns, units, counts (waypoints,
  strokes, travel moves, printed length) and the source.

A multi-material path (``jaxplan fill --materials``) has one more, last column / vertex property
``material`` (int, the tool index); a path without materials is written exactly as before.
A path whose bead height varies (``jaxplan fill``: the layers' last beads follow the remaining depth up
to the rebuilt skin) has one more, last column / vertex property ``bead_height`` (float, mm: the
thickness of the bead laid along the normal on the segment into that waypoint; 0 at a stroke's first
waypoint); the G-code's extrusion follows it (``robot/export.py``). A path without it is written exactly as before.

NaN or infinite values are refused on writing and on reading, with one line naming the file and the
row; so are zero-length normals (normals are normalised on reading).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np

from . import _atomic
from .errors import JaxplanError, read_user_text

#: CSV header the writer emits.
COLUMNS = ("x", "y", "z", "nx", "ny", "nz", "layer", "pass", "stroke")
_XYZN = COLUMNS[:6]
FORMAT = "jaxplan toolpath 1"


@dataclass(frozen=True, eq=False)
class ToolPath:
    """Waypoints in print order (see the module doc); build one with :func:`make_toolpath`.

    Attributes:
      points: ``(M, 3)`` mm.  normals: ``(M, 3)`` unit, away from the tissue.
      layer, pass_id, stroke: ``(M,)`` int64.
      meta: units, source, metrics (JSON-ready dict).
      material: optional ``(M,)`` int64 material (tool) index per waypoint (``jaxplan fill --materials``);
        written as a last ``material`` column / property only when present, so that files without
        materials are unchanged.
      bead_height: optional ``(M,)`` float64 bead thickness (mm, along the normal) of the segment into
        each waypoint (``jaxplan fill``; 0 at a stroke's first waypoint); written as the last
        ``bead_height`` column / property only when present.
    """

    points: np.ndarray
    normals: np.ndarray
    layer: np.ndarray
    pass_id: np.ndarray
    stroke: np.ndarray
    meta: dict = field(default_factory=dict)
    material: np.ndarray | None = None
    bead_height: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    @property
    def printed(self) -> np.ndarray:
        """``(M,)`` bool: the segment into waypoint ``i`` is deposited (False at every stroke start)."""
        return np.r_[False, np.diff(self.stroke) == 0] if len(self) else np.zeros(0, bool)

    @property
    def stroke_starts(self) -> np.ndarray:
        """Indices of the first waypoint of each stroke."""
        return np.flatnonzero(~self.printed)

    @property
    def n_strokes(self) -> int:
        return int(len(self.stroke_starts))

    def stroke_slices(self) -> list[slice]:
        """``[slice, ...]``: one per stroke, in print order."""
        edges = np.r_[self.stroke_starts, len(self)]
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]

    def strokes(self) -> list[np.ndarray]:
        """The stroke polylines ``(k, 3)`` (mm), in print order."""
        return [self.points[s] for s in self.stroke_slices()]

    def segment_lengths(self) -> np.ndarray:
        """``(M,)`` length (mm) of the segment into each waypoint (0 at waypoint 0)."""
        return np.r_[0.0, np.linalg.norm(np.diff(self.points, axis=0), axis=1)] if len(self) else np.zeros(0)

    def printed_length_mm(self) -> float:
        return float(self.segment_lengths()[self.printed].sum())

    def transformed(self, T: np.ndarray) -> ToolPath:
        """The path moved by the rigid 4x4 ``T`` (mm): points moved, normals rotated; fields kept."""
        R, t = np.asarray(T, float)[:3, :3], np.asarray(T, float)[:3, 3]
        return ToolPath(self.points @ R.T + t, self.normals @ R.T, self.layer.copy(), self.pass_id.copy(),
                        self.stroke.copy(), dict(self.meta),
                        None if self.material is None else self.material.copy(),
                        None if self.bead_height is None else self.bead_height.copy())

    def with_meta(self, **meta) -> ToolPath:
        return ToolPath(self.points, self.normals, self.layer, self.pass_id, self.stroke, {**self.meta, **meta},
                        self.material, self.bead_height)

    def extra_columns(self) -> list[str]:
        """The optional columns this path has, in file order (``material``, ``bead_height``)."""
        return [c for c in ("material", "bead_height") if getattr(self, c) is not None]

    def bead_volume_mm3(self, width: float) -> float:
        """Volume (mm³) of the beads of width ``width`` mm along the printed segments: each segment
        ``width * bead_height * length`` (the G-code's extrusion); needs ``bead_height``."""
        if self.bead_height is None:
            raise JaxplanError("this tool path has no bead_height column")
        return float(width * (self.bead_height * self.segment_lengths())[self.printed].sum())

    def header(self) -> dict:
        """The ``"toolpath"`` block of the JSON sidecar."""
        return {"format": FORMAT, "columns": list(COLUMNS) + self.extra_columns(),
                "units": {"position": "mm", "normal": "unit, away from the tissue (nozzle axis = -n)"},
                "n_waypoints": len(self), "n_strokes": self.n_strokes,
                "n_travel_moves": max(self.n_strokes - 1, 0),
                "printed_length_mm": round(self.printed_length_mm(), 6),
                "source": self.meta.get("source")}


def make_toolpath(points, normals, pass_id=None, stroke=None, layer=None, meta: dict | None = None,
                  where: str = "path", material=None, bead_height=None) -> ToolPath:
    """Validate arrays into a :class:`ToolPath` (normals normalised; defaults as in the module doc).

    ``where`` names the data in error messages (a file name). Raises :class:`JaxplanError` for
    shapes that disagree, no waypoints, NaN/inf values or zero-length normals.
    """
    P = np.asarray(points, dtype=np.float64)
    N = np.asarray(normals, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or N.shape != P.shape:
        raise JaxplanError(f"{where}: points and normals must both be (M, 3), got {P.shape} and {N.shape}")
    if len(P) == 0:
        raise JaxplanError(f"{where} has no waypoints")
    bad = np.flatnonzero(~np.all(np.isfinite(np.c_[P, N]), axis=1))
    if len(bad):
        raise JaxplanError(f"{where}: waypoint {bad[0]} has NaN or infinite values ({len(bad)} such row(s))")
    norm = np.linalg.norm(N, axis=1)
    zero = np.flatnonzero(norm < 1e-9)
    if len(zero):
        raise JaxplanError(f"{where}: waypoint {zero[0]} has a zero-length normal ({len(zero)} such row(s))")

    def ints(v, name, default):
        if v is None:
            return np.full(len(P), default, np.int64) if np.ndim(default) == 0 else np.asarray(default, np.int64)
        a = np.asarray(v)
        if a.shape != (len(P),):
            raise JaxplanError(f"{where}: the {name} column must have one value per waypoint")
        if a.dtype.kind == "f" and (not np.all(np.isfinite(a)) or np.any(a != np.round(a))):
            raise JaxplanError(f"{where}: the {name} column must hold integers")
        return a.astype(np.int64)

    pas = ints(pass_id, "pass", 0)
    st = ints(stroke, "stroke", pas)
    lay = ints(layer, "layer", 0)
    mat = None if material is None else ints(material, "material", 0)
    if mat is not None and np.any(mat < 0):
        bad = np.flatnonzero(mat < 0)
        raise JaxplanError(f"{where}: waypoint {bad[0]} has material {mat[bad[0]]}: a tool number must be >= 0 "
                           f"({len(bad)} such waypoint(s))")
    bead = None
    if bead_height is not None:
        bead = np.asarray(bead_height, np.float64)
        if bead.shape != (len(P),):
            raise JaxplanError(f"{where}: the bead_height column must have one value per waypoint")
        bad = np.flatnonzero(~np.isfinite(bead) | (bead < 0))
        if len(bad):
            raise JaxplanError(f"{where}: waypoint {bad[0]} has a bead_height that is not a finite number "
                               f">= 0 mm ({len(bad)} such row(s))")
    return ToolPath(P, N / norm[:, None], lay, pas, st, dict(meta or {}), mat, bead)


# ---------------------------------------------------------------------------- conversions
def from_mapping(path, source: str = "jaxplan map") -> ToolPath:
    """A :class:`jaxplan.planner.Path` as a tool path: ``pass`` = ``stroke`` = its segment (a new
    segment is the path resuming after a gap, so it is travelled to), layer 0."""
    seg = np.asarray(path.segment)
    return make_toolpath(path.points, path.normals, seg, seg, None,
                         {"source": source, "method": getattr(path, "method", None),
                          "metrics": dict(path.metrics)})


def from_wound_plan(plan, source: str = "jaxplan wound") -> ToolPath:
    """A :class:`jaxplan.fill.WoundPlan` as a tool path (its ``pass_id`` and ``stroke``, layer 0)."""
    if getattr(plan, "skipped", None) is not None:
        raise JaxplanError(f"wound {plan.wound.index} has no path ({plan.skipped})")
    return make_toolpath(plan.points, plan.normals, plan.pass_id, plan.stroke, None,
                         {"source": f"{source}, wound {plan.wound.index}", "metrics": dict(plan.metrics)})


def mapping_summary(path) -> dict:
    """The metrics of a mapped :class:`jaxplan.planner.Path`, its gaps report and its ``"toolpath"`` header
    (:meth:`ToolPath.header`), ready for JSON (:func:`clean_json`): what ``jaxplan map`` writes beside the path."""
    out = dict(path.metrics)
    out["gaps"] = path.gaps
    out["toolpath"] = from_mapping(path).header()
    return clean_json(out)


def as_toolpath(obj) -> ToolPath:
    """A :class:`ToolPath` from a ToolPath, a file name, or a planner's result (its ``toolpath``: a mapped
    ``Path``, a ``WoundPlan``, a multi-layer ``WoundLayers``)."""
    if isinstance(obj, ToolPath):
        return obj
    if isinstance(obj, (str, FsPath)):
        return read_toolpath(obj)
    tp = getattr(obj, "toolpath", None)
    if isinstance(tp, ToolPath):
        return tp
    raise JaxplanError(f"cannot make a tool path from a {type(obj).__name__}"
                       + (" (it has no path)" if hasattr(type(obj), "toolpath") or hasattr(obj, "toolpath") else ""))


# ---------------------------------------------------------------------------- writing
def clean_json(obj):
    """JSON-ready copy: numpy scalars/arrays to Python, non-finite numbers to ``None``."""
    if isinstance(obj, Mapping):  # a dict, or a result's metrics (jaxplan.results.Metrics)
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


def _refuse_nonfinite(tp: ToolPath, where) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(np.c_[tp.points, tp.normals]), axis=1))
    if len(bad):
        raise JaxplanError(f"refusing to write {where}: waypoint {bad[0]} has NaN or infinite values "
                           f"({len(bad)} such row(s))")


def toolpath_csv(tp: ToolPath) -> str:
    """The CSV text (header :data:`COLUMNS`; points to 1 nm, normals to 1e-7)."""
    _refuse_nonfinite(tp, "a tool path")
    buf = io.StringIO()
    extra = tp.extra_columns()
    if extra:  # the optional last columns
        buf.write(",".join(list(COLUMNS) + extra) + "\n")
        cols: list = [tp.material if c == "material" else tp.bead_height for c in extra]
        fmts = ["{}" if c == "material" else "{:.6f}" for c in extra]
        for i, (p, n, la, pa, s) in enumerate(zip(tp.points, tp.normals, tp.layer, tp.pass_id, tp.stroke)):
            tail = ",".join(f.format(c[i]) for f, c in zip(fmts, cols))
            buf.write(f"{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{n[0]:.7f},{n[1]:.7f},{n[2]:.7f},{la},{pa},{s},{tail}\n")
        return buf.getvalue()
    buf.write(",".join(COLUMNS) + "\n")
    for p, n, la, pa, s in zip(tp.points, tp.normals, tp.layer, tp.pass_id, tp.stroke):
        buf.write(f"{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{n[0]:.7f},{n[1]:.7f},{n[2]:.7f},{la},{pa},{s}\n")
    return buf.getvalue()


def sidecar(tp: ToolPath, extra: dict | None = None) -> dict:
    """The JSON sidecar object: the metrics (and ``extra``) at the top level, ``"toolpath"`` block."""
    return clean_json({**dict(tp.meta.get("metrics") or {}), **(extra or {}), "toolpath": tp.header()})


def write_toolpath(filename, tp: ToolPath, json_sidecar: bool = True, extra: dict | None = None) -> None:
    """Write ``tp`` as CSV (or PLY when ``filename`` ends in ``.ply``) and its JSON sidecar, atomically.

    ``extra``: more top-level keys for the sidecar. NaN/inf are refused before anything is written.
    """
    f = FsPath(filename)
    _refuse_nonfinite(tp, f)
    if f.suffix.lower() == ".ply":
        write_toolpath_ply(f, tp)
    else:
        _atomic.write_text(f, toolpath_csv(tp))
    if json_sidecar:
        _atomic.write_json(f.with_suffix(".json"), sidecar(tp, extra))


def write_toolpath_ply(filename, tp: ToolPath) -> None:
    """Binary little-endian PLY: vertices with normals and layer/pass/stroke, edges on printed segments."""
    from plyfile import PlyData, PlyElement

    _refuse_nonfinite(tp, filename)
    v = np.empty(len(tp), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("nx", "f4"), ("ny", "f4"),
                                 ("nz", "f4"), ("layer", "i4"), ("pass", "i4"), ("stroke", "i4")]
                 + ([("material", "i4")] if tp.material is not None else [])
                 + ([("bead_height", "f4")] if tp.bead_height is not None else []))
    for k, name in enumerate(_XYZN):
        v[name] = (tp.points if k < 3 else tp.normals)[:, k % 3]
    v["layer"], v["pass"], v["stroke"] = tp.layer, tp.pass_id, tp.stroke
    if tp.material is not None:
        v["material"] = tp.material
    if tp.bead_height is not None:
        v["bead_height"] = tp.bead_height
    i = np.flatnonzero(tp.printed)
    e = np.empty(len(i), dtype=[("vertex1", "i4"), ("vertex2", "i4")])
    e["vertex1"], e["vertex2"] = i - 1, i
    ply = PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(e, "edge")], text=False,
                  byte_order="<", comments=[f"{FORMAT}; mm; normals away from the tissue; "
                                            "edges = printed segments"])
    _atomic.write_with(filename, lambda tmp: ply.write(str(tmp)))


# ---------------------------------------------------------------------------- reading
def read_toolpath(filename) -> ToolPath:
    """Read a tool-path CSV (today's or the earlier mapping/wound layouts) or PLY (module doc).

    The JSON sidecar, when present beside the file, supplies ``meta["metrics"]``.
    """
    f = FsPath(filename)
    if not f.exists():
        raise JaxplanError(f"tool path {f} does not exist")
    tp = _read_ply(f) if f.suffix.lower() == ".ply" else _read_csv(f)
    side = f.with_suffix(".json")
    meta: dict = {"source": f"file {f}"}
    if side.is_file():
        try:
            obj = json.loads(side.read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            obj = None
        if isinstance(obj, dict):
            meta["metrics"] = {k: v for k, v in obj.items() if k != "toolpath"}
    return tp.with_meta(**meta)


#: The integer columns of a tool-path file; ``material`` is a tool number, so >= 0.
INTEGER_COLUMNS = ("layer", "pass", "stroke", "material")


def _integer_problem(column: str, value: float) -> str | None:
    """What is wrong with ``value`` in an integer ``column`` (None: nothing)."""
    if not (math.isfinite(value) and value == round(value)):
        return f"the {column} column must hold integers" + (" (tool numbers >= 0)" if column == "material" else "")
    if column == "material" and value < 0:
        return "the material column must hold tool numbers >= 0"
    return None


def _read_csv(f: FsPath) -> ToolPath:
    lines = read_user_text(f, "tool path", "is not a text CSV file").splitlines()
    rows = [(k, ln) for k, ln in enumerate(lines, start=1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise JaxplanError(f"tool path {f} is empty")
    header = [h.strip().lower() for h in rows[0][1].split(",")]
    missing = [c for c in _XYZN if c not in header]
    if missing:
        raise JaxplanError(f"tool path {f} lacks column(s) {', '.join(missing)} "
                           f"(header: {','.join(COLUMNS)}; layer, pass and stroke are optional)")
    names = list(_XYZN) + [c for c in ("layer", "pass", "stroke", "material", "bead_height") if c in header]
    cols = [header.index(c) for c in names]
    A = np.empty((len(rows) - 1, len(names)))
    ints = [(i, c) for i, c in enumerate(names) if c in INTEGER_COLUMNS]
    for r, (k, ln) in enumerate(rows[1:]):
        fields = ln.split(",")
        if len(fields) < len(header):
            raise JaxplanError(f"tool path {f} line {k}: expected {len(header)} values, got {len(fields)}")
        try:
            A[r] = [float(fields[c]) for c in cols]
        except ValueError:
            raise JaxplanError(f"tool path {f} line {k}: non-numeric value") from None
        if not np.all(np.isfinite(A[r])):
            raise JaxplanError(f"tool path {f} line {k}: NaN or infinite value")
        for i, c in ints:
            why = _integer_problem(c, A[r, i])
            if why:
                raise JaxplanError(f"tool path {f} line {k}: {why}, got {fields[cols[i]].strip()}")
    if len(A) == 0:
        raise JaxplanError(f"tool path {f} has a header but no waypoints")
    col = {c: A[:, i] for i, c in enumerate(names)}
    return make_toolpath(A[:, :3], A[:, 3:6], col.get("pass"), col.get("stroke"), col.get("layer"), where=str(f),
                         material=col.get("material"), bead_height=col.get("bead_height"))


def _read_ply(f: FsPath) -> ToolPath:
    from plyfile import PlyData, PlyParseError

    try:
        ply = PlyData.read(str(f))
        v = ply["vertex"].data
    except (OSError, ValueError, KeyError, IndexError, TypeError, PlyParseError) as exc:
        raise JaxplanError(f"tool path {f} is not a readable PLY with a vertex element ({exc})") from None
    names = v.dtype.names or ()
    missing = [c for c in _XYZN if c not in names]
    if missing:
        raise JaxplanError(f"tool path {f} lacks vertex propert(ies) {', '.join(missing)}")
    A = np.c_[[np.asarray(v[c], np.float64) for c in _XYZN]].T
    bad = np.flatnonzero(~np.all(np.isfinite(A), axis=1))
    if len(bad):
        raise JaxplanError(f"tool path {f} vertex {bad[0]}: NaN or infinite value")
    get = {c: np.asarray(v[c]) for c in ("layer", "pass", "stroke", "material", "bead_height") if c in names}
    for c in INTEGER_COLUMNS:
        if c in get:
            vals = get[c].astype(np.float64)
            odd = [j for j, x in enumerate(vals) if _integer_problem(c, x)]
            if odd:
                raise JaxplanError(f"tool path {f} vertex {odd[0]}: {_integer_problem(c, vals[odd[0]])}, got "
                                   f"{vals[odd[0]]:g} ({len(odd)} such vertex(es))")
    bead = get.get("bead_height")
    if bead is not None and not np.all(np.isfinite(bead.astype(np.float64))):
        raise JaxplanError(f"tool path {f}: NaN or infinite bead_height")
    return make_toolpath(A[:, :3], A[:, 3:], get.get("pass"), get.get("stroke"), get.get("layer"), where=str(f),
                         material=get.get("material"), bead_height=None if bead is None else bead.astype(np.float64))
