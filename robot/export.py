"""Robot-ready outputs: Cartesian poses (CSV, JSON), joint trajectory (CSV), 6-axis G-code.

All files are written atomically (:mod:`jaxplan._atomic`). Positions are the
planned waypoints in the robot base frame (mm); orientations are the TCP
orientations the IK achieved (nozzle axis = TCP z, inside the cone; roll about
it chosen by the IK). Waypoints that are not reachable only appear when the
caller allows them, and are then marked (``reachable`` = 0 in the CSVs, a
``reason`` in the JSON, skipped and commented in the G-code).

G-code flavour (``G1 X Y Z A B C F E``, as used by robotic bioprinters):

* ``X Y Z``: TCP position, base frame, mm (absolute, ``G90``);
* ``A B C``: TCP orientation as KUKA-style Euler angles in degrees,
  ``R = Rz(A) Ry(B) Rx(C)`` (A about z, B about the new y, C about the newest x);
* ``F``: feed rate, mm/min (the printing speed for ``G1``; the travel speed for ``G0``);
* ``E``: extrusion for that segment, relative (``M83``): the filament volume
  ``flow * pi/4 * d^2 * segment_length`` in mm^3, or, when a syringe inner
  diameter ``D`` is given, the plunger travel ``volume / (pi/4 * D^2)`` in mm.
* ``G0 X Y Z A B C F`` (no ``E``): only in the blocks below, never between two
  waypoints of one stroke.

Blocks (what a test can count): every printed segment (the segment into a
waypoint of the same stroke as its predecessor, :attr:`ToolPath.printed`) is
one ``G1 ... E`` line, E for that segment's length. Every stroke starts with a
comment ``; stroke S (layer L, pass P)``. A **travel move** is one block that
starts with a comment line ``; travel k: stroke A -> B`` followed by exactly
three ``G0`` lines: lift ``clearance`` mm along the normal above the last
waypoint of stroke A (its orientation), across to ``clearance`` above the first
waypoint of B (B's orientation), descend onto it. A path of S strokes, all
reachable, has exactly S - 1 travel blocks. The program opens with
``; approach`` (G0 above the first waypoint, G0 onto it) and closes with
``; retract`` (G0 lift). With ``--allow-unreachable`` a skipped waypoint inside
a stroke is a ``; SKIPPED`` comment and the nozzle leaves the stroke the same
way, in a ``; resume`` block (lift, across, descend; no E). The travel moves, the approach and the
retract are sampled and IK-checked by :mod:`jaxplan.robot.travel` (``export_toolpath``).

Multi-layer paths (``jaxplan fill``): a travel move between strokes of different layers is lifted
``clearance + layer_lift`` mm (``layer_lift``: the path's layer height, from its ``meta`` or JSON
sidecar, so the nozzle clears the layer just deposited). A path with a ``bead_height`` column (``jaxplan
fill``: the flow follows the remaining depth) extrudes each segment's bead volume ``flow * W * bead_height *
length`` (mm^3, or plunger mm with a syringe diameter; ``W``: the path's bead width from its meta or JSON
sidecar, else the filament diameter) instead of the filament cross-section, the material the fill's
deposition model predicts the repair from. Multi-material paths (a ``material`` column):
the program selects ``T<m>`` of the first stroke before the approach, and where the material changes
the travel block holds, between its lift and its move across, a ``; tool change`` comment, ``T<n>`` and
a purge ``G1 E<purge>`` (``purge_mm3``, in the same E units) while lifted. A waypoint's material is that of
the segment into it (as its ``bead_height``): where it changes inside a stroke, between waypoints ``i - 1`` and
``i``, the nozzle leaves the stroke at ``i - 1`` in a ``; tool change inside stroke`` block (``G0`` lift
``clearance``, ``T<n>``, the purge, ``G0`` back onto ``i - 1``) and prints on into ``i`` with the new tool; the
block is not a travel move (no ``; travel`` comment, no move across). So every material change of the
printed waypoints is one ``T`` line.
"""

from __future__ import annotations

import io
import math

import numpy as np

from jaxplan._atomic import write_json, write_text

from .config import DEFAULT
from .frames import matrix_to_quaternion, matrix_to_zyx_deg


def _fmt(v, nd=4) -> str:
    s = f"{float(v):.{nd}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def pose_rows(t, points, R):
    """``(N, 8)`` rows ``t, x, y, z, qw, qx, qy, qz``."""
    return np.c_[t, points, matrix_to_quaternion(R)]


def write_poses_csv(path, t, tp, R, reachable) -> None:
    """CSV ``t,x,y,z,qw,qx,qy,qz,layer,pass,stroke,reachable`` (s, mm, unit quaternion w-first, base
    frame) of the tool path ``tp`` (base frame)."""
    rows = pose_rows(t, tp.points, R)
    buf = io.StringIO()
    buf.write("t,x,y,z,qw,qx,qy,qz,layer,pass,stroke,reachable\n")
    for r, la, p, s, ok in zip(rows, tp.layer, tp.pass_id, tp.stroke, reachable):
        buf.write(",".join([_fmt(r[0], 6)] + [_fmt(v, 4) for v in r[1:4]] + [_fmt(v, 8) for v in r[4:8]]
                           + [str(int(la)), str(int(p)), str(int(s)), str(int(bool(ok)))]) + "\n")
    write_text(path, buf.getvalue())


def write_poses_json(path, t, tp, R, reachable, reasons, meta: dict) -> None:
    """JSON ``{"frame", "units", ..., "poses": [{"t", "position_mm", "quaternion_wxyz", "layer", "pass",
    "stroke", "printed", "reachable"}]}`` (``printed``: the move into the pose extrudes)."""
    quat = matrix_to_quaternion(R)
    poses = []
    printed = tp.printed
    for i in range(len(t)):
        d = {"t": round(float(t[i]), 6), "position_mm": [round(float(v), 4) for v in tp.points[i]],
             "quaternion_wxyz": [round(float(v), 8) for v in quat[i]], "layer": int(tp.layer[i]),
             "pass": int(tp.pass_id[i]), "stroke": int(tp.stroke[i]), "printed": bool(printed[i]),
             "reachable": bool(reachable[i])}
        if not reachable[i]:
            d["reason"] = reasons[i]
        poses.append(d)
    obj = {"frame": "robot base", "units": {"t": "s", "position": "mm"},
           "orientation": "TCP frame, z axis = nozzle direction (into the tissue)", **meta, "poses": poses}
    write_json(path, obj)


def write_joints_csv(path, t, q, joint_names, reachable) -> None:
    """CSV ``t,q1..qn,reachable`` (s, joint angles in radians as in the URDF)."""
    n = q.shape[1]
    buf = io.StringIO()
    buf.write("# joints: " + " ".join(joint_names) + " (radians)\n")
    buf.write("t," + ",".join(f"q{k + 1}" for k in range(n)) + ",reachable\n")
    for ti, row, ok in zip(t, q, reachable):
        buf.write(_fmt(ti, 6) + "," + ",".join(_fmt(v, 8) for v in row) + f",{int(bool(ok))}\n")
    write_text(path, buf.getvalue())


def extrusion_per_mm(filament_diameter_mm: float, flow: float, syringe_diameter_mm: float | None) -> float:
    """E units per mm of printed path: mm^3/mm, or plunger mm/mm with a syringe diameter."""
    vol = flow * math.pi / 4 * filament_diameter_mm ** 2
    if syringe_diameter_mm:
        return vol / (math.pi / 4 * syringe_diameter_mm ** 2)
    return vol


def gcode_text(path, R, reachable, speed_mm_s: float, travel_speed_mm_s: float, filament_diameter_mm: float,
               flow: float, syringe_diameter_mm: float | None, clearance_mm: float = DEFAULT.travel_clearance_mm,
               header: list | None = None, reasons=None, purge_mm3: float = 2.0,
               layer_lift_mm: float | None = None) -> str:
    """The G-code program (flavour and blocks in the module doc) as a string.

    Args:
      path: the :class:`~jaxplan.toolpath.ToolPath` in the robot base frame (mm); its strokes decide
        what is printed.
      R: ``(M, 3, 3)`` TCP orientations the IK reached.  reachable: ``(M,)`` bool.
      clearance_mm: nozzle lift along the normal for a travel move.
      purge_mm3: bioink purged after a tool change (multi-material paths).
      layer_lift_mm: extra lift of a travel move between layers (default: the path's layer height from
        its meta, or 0).
    """
    P, Nrm = path.points, path.normals
    abc = matrix_to_zyx_deg(R)
    e_per_mm = extrusion_per_mm(filament_diameter_mm, flow, syringe_diameter_mm)
    bead = path.bead_height
    meta = path.meta or {}
    bead_w = meta.get("bead_width") or (meta.get("metrics") or {}).get("width") or filament_diameter_mm
    e_per_mm3 = e_per_mm / (math.pi / 4 * filament_diameter_mm ** 2)  # E units per mm^3 of bead
    f_print = f"F{_fmt(speed_mm_s * 60.0, 1)}"
    f_travel = f"F{_fmt(travel_speed_mm_s * 60.0, 1)}"
    out = ["; jaxplan robot export: 6-axis G-code (X Y Z mm, A B C deg = Rz(A) Ry(B) Rx(C), F mm/min, E relative)"]
    out += [f"; {h}" for h in (header or [])]
    e_unit = "mm plunger travel" if syringe_diameter_mm else "mm^3 of bioink"
    if bead is not None:
        out += [f"; E = {e_per_mm3:.6g} {e_unit} per mm^3 of bead: W x bead_height x segment length "
                f"(W = {float(bead_w):g} mm, bead height per segment from the path, flow = {flow:g}"
                + (f", syringe D = {syringe_diameter_mm:g} mm)" if syringe_diameter_mm else ")")]
    else:
        out += [f"; E = {e_per_mm:.6g} {e_unit} per mm of path (filament d = {filament_diameter_mm:g} mm, "
                f"flow = {flow:g}" + (f", syringe D = {syringe_diameter_mm:g} mm)" if syringe_diameter_mm else ")")]
    out += [f"; {path.n_strokes} stroke(s): G1 with E inside a stroke only; between strokes one '; travel' "
            f"block (lift {clearance_mm:g} mm along the normal, G0 across, descend; no E)",
            "G21 ; millimetres", "G90 ; absolute positions", "M83 ; relative extrusion"]

    def pose(i, lift=0.0):
        x, y, z = P[i] + lift * Nrm[i]
        a, b, c = abc[i]
        return f"X{_fmt(x)} Y{_fmt(y)} Z{_fmt(z)} A{_fmt(a)} B{_fmt(b)} C{_fmt(c)}"

    if layer_lift_mm is None:
        layer_lift_mm = meta.get("layer_height") or (meta.get("metrics") or {}).get("layer_height") or 0.0
    layer_lift_mm = float(layer_lift_mm)
    mat = path.material
    purge_e = purge_mm3 * (e_per_mm / (flow * math.pi / 4 * filament_diameter_mm ** 2)) if flow > 0 else 0.0
    total_e = 0.0
    last = None  # the last waypoint the nozzle reached
    n_travel = 0
    printed = path.printed
    for i in range(len(P)):
        if not reachable[i]:
            why = reasons[i] if reasons is not None else "unreachable"
            out.append(f"; SKIPPED waypoint {i} (unreachable: {why}) {pose(i)}")
            continue
        new_stroke = not printed[i]
        if new_stroke:
            out.append(f"; stroke {int(path.stroke[i])} (layer {int(path.layer[i])}, pass {int(path.pass_id[i])})")
        if last is None:
            if mat is not None:
                out.append(f"T{int(mat[i])} ; material {int(mat[i])}")
            out += ["; approach", f"G0 {pose(i, clearance_mm)} {f_travel}", f"G0 {pose(i)} {f_travel}"]
        elif printed[i] and last == i - 1:
            if mat is not None and mat[i] != mat[last]:  # inside a stroke: off the stroke, change, back onto it
                out += [f"; tool change inside stroke {int(path.stroke[i])} at waypoint {last}: material "
                        f"{int(mat[last])} -> {int(mat[i])}", f"G0 {pose(last, clearance_mm)} {f_travel}",
                        f"T{int(mat[i])}", f"G1 E{purge_e:.9g} {f_print} ; purge {purge_mm3:g} mm^3",
                        f"G0 {pose(last)} {f_travel}"]
                total_e += purge_e
            e = float(np.linalg.norm(P[i] - P[i - 1])) * (e_per_mm if bead is None
                                                          else e_per_mm3 * float(bead_w) * float(bead[i]))
            total_e += e
            out.append(f"G1 {pose(i)} {f_print} E{e:.9g}")
        else:
            lift = clearance_mm
            if path.layer[i] != path.layer[last]:
                lift = clearance_mm + layer_lift_mm  # clear of the layer just deposited
            if path.stroke[i] != path.stroke[last]:
                n_travel += 1
                out.append(f"; travel {n_travel}: stroke {int(path.stroke[last])} -> {int(path.stroke[i])}"
                           + (f" (layer {int(path.layer[last])} -> {int(path.layer[i])})"
                              if path.layer[i] != path.layer[last] else ""))
            else:
                out.append(f"; resume after skipped waypoint(s) {last + 1}..{i - 1}")
            out.append(f"G0 {pose(last, lift)} {f_travel}")
            if mat is not None and mat[i] != mat[last]:
                out += [f"; tool change: material {int(mat[last])} -> {int(mat[i])}", f"T{int(mat[i])}",
                        f"G1 E{purge_e:.9g} {f_print} ; purge {purge_mm3:g} mm^3"]
                total_e += purge_e
            out += [f"G0 {pose(i, lift)} {f_travel}", f"G0 {pose(i)} {f_travel}"]
        last = i
    if last is not None:
        out += ["; retract", f"G0 {pose(last, clearance_mm)} {f_travel}"]
    out.append(f"; total E = {total_e:.4f} {e_unit}")
    out.append("M2 ; end of program")
    return "\n".join(out) + "\n"


def write_gcode(path, *args, **kwargs) -> None:
    """Write :func:`gcode_text` atomically."""
    write_text(path, gcode_text(*args, **kwargs))
