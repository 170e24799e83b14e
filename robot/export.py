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
* ``F``: feed rate, mm/min (the TCP speed of the pass; travel speed for ``G0``);
* ``E``: extrusion for that segment, relative (``M83``): the filament volume
  ``flow * pi/4 * d^2 * segment_length`` in mm^3, or, when a syringe inner
  diameter ``D`` is given, the plunger travel ``volume / (pi/4 * D^2)`` in mm.
* travel between passes and to/around skipped waypoints: ``G0 X Y Z A B C F``
  without ``E``.
"""

from __future__ import annotations

import io
import math

import numpy as np

from jaxplan._atomic import write_json, write_text

from .frames import matrix_to_quaternion, matrix_to_zyx_deg


def _fmt(v, nd=4) -> str:
    s = f"{float(v):.{nd}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def pose_rows(t, points, R):
    """``(N, 8)`` rows ``t, x, y, z, qw, qx, qy, qz``."""
    return np.c_[t, points, matrix_to_quaternion(R)]


def write_poses_csv(path, t, points, R, passes, reachable) -> None:
    """CSV ``t,x,y,z,qw,qx,qy,qz,pass,reachable`` (s, mm, unit quaternion w-first, base frame)."""
    rows = pose_rows(t, points, R)
    buf = io.StringIO()
    buf.write("t,x,y,z,qw,qx,qy,qz,pass,reachable\n")
    for r, p, ok in zip(rows, passes, reachable):
        buf.write(",".join([_fmt(r[0], 6)] + [_fmt(v, 4) for v in r[1:4]] + [_fmt(v, 8) for v in r[4:8]]
                           + [str(int(p)), str(int(bool(ok)))]) + "\n")
    write_text(path, buf.getvalue())


def write_poses_json(path, t, points, R, passes, reachable, reasons, meta: dict) -> None:
    """JSON ``{"frame", "units", ..., "poses": [{"t", "position_mm", "quaternion_wxyz", "pass", "reachable"}]}``."""
    quat = matrix_to_quaternion(R)
    poses = []
    for i in range(len(t)):
        d = {"t": round(float(t[i]), 6), "position_mm": [round(float(v), 4) for v in points[i]],
             "quaternion_wxyz": [round(float(v), 8) for v in quat[i]], "pass": int(passes[i]),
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


def gcode_text(points, R, passes, reachable, speed_mm_s: float, travel_speed_mm_s: float,
               filament_diameter_mm: float, flow: float, syringe_diameter_mm: float | None,
               header: list | None = None, reasons=None) -> str:
    """The G-code program (flavour in the module doc) as a string."""
    abc = matrix_to_zyx_deg(R)
    e_per_mm = extrusion_per_mm(filament_diameter_mm, flow, syringe_diameter_mm)
    f_print = speed_mm_s * 60.0
    f_travel = travel_speed_mm_s * 60.0
    out = ["; jaxplan robot export: 6-axis G-code (X Y Z mm, A B C deg = Rz(A) Ry(B) Rx(C), F mm/min, E relative)"]
    out += [f"; {h}" for h in (header or [])]
    e_unit = "mm plunger travel" if syringe_diameter_mm else "mm^3 of bioink"
    out += [f"; E = {e_per_mm:.6g} {e_unit} per mm of path (filament d = {filament_diameter_mm:g} mm, "
            f"flow = {flow:g}" + (f", syringe D = {syringe_diameter_mm:g} mm)" if syringe_diameter_mm else ")"),
            "G21 ; millimetres", "G90 ; absolute positions", "M83 ; relative extrusion"]
    total_e = 0.0
    prev_ok = False
    for i in range(len(points)):
        x, y, z = points[i]
        a, b, c = abc[i]
        pose = f"X{_fmt(x)} Y{_fmt(y)} Z{_fmt(z)} A{_fmt(a)} B{_fmt(b)} C{_fmt(c)}"
        if not reachable[i]:
            why = reasons[i] if reasons is not None else "unreachable"
            out.append(f"; SKIPPED waypoint {i} (unreachable: {why}) {pose}")
            prev_ok = False
            continue
        new_pass = i == 0 or passes[i] != passes[i - 1]
        if new_pass:
            out.append(f"; pass {int(passes[i])}")
        if new_pass or not prev_ok:
            out.append(f"G0 {pose} F{_fmt(f_travel, 1)}")
        else:
            seg = float(np.linalg.norm(points[i] - points[i - 1]))
            e = seg * e_per_mm
            total_e += e
            out.append(f"G1 {pose} F{_fmt(f_print, 1)} E{e:.5f}")
        prev_ok = True
    out.append(f"; total E = {total_e:.4f} {e_unit}")
    out.append("M2 ; end of program")
    return "\n".join(out) + "\n"


def write_gcode(path, *args, **kwargs) -> None:
    """Write :func:`gcode_text` atomically."""
    write_text(path, gcode_text(*args, **kwargs))
