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
* ``F``: feed rate, mm/min (the printing speed for ``G1``, lowered over the pieces of a stroke where the joints
  need it, :func:`jaxplan.robot.timing.gcode_feeds`; the travel speed for ``G0``);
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
three ``G0`` lines: lift ``clearance`` mm back along the nozzle axis above the last
waypoint of stroke A (its orientation), across to ``clearance`` above the first
waypoint of B (B's orientation), descend onto it, all three at the travel speed's
``F`` or, where the joints need longer for that move, at its own lower ``F``
(:func:`jaxplan.robot.timing.travel_feeds`); a block with a lifted posture change (``; posture change``,
its joint-space move's ``G0`` poses between the lift and the descent) writes those poses at their own ``F``,
set by the joints' speed and acceleration limits (:func:`jaxplan.robot.timing.posture_feeds`). A path of S strokes, all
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
from .travel import lift_axes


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
               layer_lift_mm: float | None = None, feed_mm_s=None, deposit_lengths=None,
               travel_lift_mm: dict | None = None, travel_feed_mm_s=None, travel_blocks: dict | None = None,
               travel_line_feeds: dict | None = None, travel_via_mm: dict | None = None) -> str:
    """The G-code program (flavour and blocks in the module doc) as a string.

    Args:
      path: the :class:`~jaxplan.toolpath.ToolPath` of the nozzle tip in the robot base frame (mm); its
        strokes decide what is printed.
      R: ``(M, 3, 3)`` TCP orientations the IK reached.  reachable: ``(M,)`` bool.
      clearance_mm: nozzle lift back along its axis for a travel move.
      purge_mm3: bioink purged after a tool change (multi-material paths).
      layer_lift_mm: extra lift of a travel move between layers (default: the path's layer height from
        its meta, or 0).
      feed_mm_s: ``(M,)`` the printing speed of the ``G1`` into each waypoint (mm/s; default
        ``speed_mm_s`` everywhere): the export lowers it where the joints cannot keep up
        (:func:`jaxplan.robot.timing.gcode_feeds`).
      deposit_lengths: ``(M,)`` the length (mm) of the print-surface segment into each waypoint that the
        extrusion is computed from (default: the tip path's own segments; the export passes the print
        surface's when the tip stands off it).
      travel_lift_mm: ``{i: lift}``, mm: the lift of the travel move onto waypoint ``i`` where it is not the
        default (:mod:`jaxplan.robot.travel` lifts a move the arm cannot reach at it otherwise).
      travel_blocks: ``{i: (positions (n, 3) mm, orientations (n, 3, 3))}``: the ``G0`` poses of the travel
        block onto waypoint ``i`` where given (:attr:`jaxplan.robot.travel.Travel.blocks`: with a lifted posture
        change, its joint-space move's poses between the lift and the descent); else lift, across, descend.
      travel_feed_mm_s: ``(M,)`` the feed (mm/s) of the travel block into each stroke start (default
        ``travel_speed_mm_s``): the export lowers it where the joints need longer
        (:func:`jaxplan.robot.timing.travel_feeds`).
      travel_line_feeds: ``{i: (n,) mm/s}``: per ``G0`` line of the travel block onto waypoint ``i`` (its
        ``travel_blocks`` poses) its own feed where finite (a lifted posture change's lines,
        :func:`jaxplan.robot.timing.posture_feeds`), else the block's travel feed.
      travel_via_mm: ``{i: mm}``: the travel moves onto waypoint ``i`` routed through a via pose that high
        (:mod:`jaxplan.robot.via`; their ``travel_blocks`` poses: lift, via, above ``i``, onto it).
    """
    g = _Program(path, R, reachable, reasons, clearance_mm, purge_mm3, layer_lift_mm, feed_mm_s, deposit_lengths,
                 speed_mm_s, travel_speed_mm_s, filament_diameter_mm, flow, syringe_diameter_mm)
    g.lifts = dict(travel_lift_mm or {})
    g.travel_feed = None if travel_feed_mm_s is None else np.asarray(travel_feed_mm_s, np.float64)
    g.blocks = dict(travel_blocks or {})
    g.line_feeds = dict(travel_line_feeds or {})
    g.via = dict(travel_via_mm or {})
    g.header(header)
    printed = path.printed
    for i in range(len(path)):
        if not reachable[i]:
            g.skipped(i)
        elif g.last is None:
            g.approach(i)
        elif printed[i] and g.last == i - 1:
            g.segment(i)
        else:
            g.travel(i)
    return g.finish()


class _Program:
    """The G-code of :func:`gcode_text`, block by block (the module doc's blocks)."""

    def __init__(self, path, R, reachable, reasons, clearance_mm, purge_mm3, layer_lift_mm, feed_mm_s,
                 deposit_lengths, speed_mm_s, travel_speed_mm_s, filament_diameter_mm, flow, syringe_diameter_mm):
        self.path, self.P, self.abc = path, path.points, matrix_to_zyx_deg(R)
        self.N = lift_axes(R)  # the lift directions, as the travel check's
        self.reasons, self.clearance, self.purge_mm3 = reasons, clearance_mm, purge_mm3
        self.e_per_mm = extrusion_per_mm(filament_diameter_mm, flow, syringe_diameter_mm)
        self.d, self.flow, self.syringe = filament_diameter_mm, flow, syringe_diameter_mm
        meta = path.meta or {}
        self.bead_w = float(meta.get("bead_width") or (meta.get("metrics") or {}).get("width") or filament_diameter_mm)
        self.e_per_mm3 = self.e_per_mm / (math.pi / 4 * filament_diameter_mm ** 2)  # E units per mm^3 of bead
        if layer_lift_mm is None:
            layer_lift_mm = meta.get("layer_height") or (meta.get("metrics") or {}).get("layer_height") or 0.0
        self.layer_lift = float(layer_lift_mm)
        self.lifts: dict = {}  # travel moves lifted otherwise than the default: {waypoint: lift mm}
        self.speed = float(speed_mm_s)
        self.feed = np.full(len(path), self.speed) if feed_mm_s is None else np.asarray(feed_mm_s, np.float64)
        self.lengths = (path.segment_lengths() if deposit_lengths is None
                        else np.asarray(deposit_lengths, np.float64))
        self.f_print = f"F{_fmt(self.speed * 60.0, 1)}"
        self.f_travel = f"F{_fmt(travel_speed_mm_s * 60.0, 1)}"
        self.purge_e = purge_mm3 * self.e_per_mm3 / flow if flow > 0 else 0.0  # E units per mm^3 of bioink
        self.out, self.total_e, self.last, self.n_travel = [], 0.0, None, 0
        self.travel_speed = float(travel_speed_mm_s)
        self.travel_feed = None  # (M,) the travel block's feed into each stroke start where it is lowered
        self.blocks: dict = {}  # {waypoint: (positions, orientations)} of a travel block's G0 poses
        self.line_feeds: dict = {}  # {waypoint: (n,) mm/s} a travel block's G0 lines' own feeds (nan: the block's)
        self.via: dict = {}  # {waypoint: mm} the travel moves routed through a via pose that high

    def pose(self, i, lift=0.0) -> str:
        x, y, z = self.P[i] + lift * self.N[i]
        a, b, c = self.abc[i]
        return f"X{_fmt(x)} Y{_fmt(y)} Z{_fmt(z)} A{_fmt(a)} B{_fmt(b)} C{_fmt(c)}"

    def header(self, header) -> None:
        path, d, flow, syr = self.path, self.d, self.flow, self.syringe
        e_unit = "mm plunger travel" if syr else "mm^3 of bioink"
        self.e_unit = e_unit
        out = ["; jaxplan robot export: 6-axis G-code (X Y Z mm, A B C deg = Rz(A) Ry(B) Rx(C), F mm/min, "
               "E relative)"]
        out += [f"; {h}" for h in (header or [])]
        syr_txt = f", syringe D = {syr:g} mm)" if syr else ")"
        if path.bead_height is not None:
            out += [f"; E = {self.e_per_mm3:.6g} {e_unit} per mm^3 of bead: W x bead_height x segment length "
                    f"(W = {self.bead_w:g} mm, bead height per segment from the path, flow = {flow:g}" + syr_txt]
        else:
            out += [f"; E = {self.e_per_mm:.6g} {e_unit} per mm of path (filament d = {d:g} mm, "
                    f"flow = {flow:g}" + syr_txt]
        slow = self.feed[path.printed] < self.speed
        if slow.any():
            out += [f"; F lowered below {self.speed:g} mm/s on {int(slow.sum())} printed segment(s) (down to "
                    f"{float(self.feed[path.printed].min()):.4g} mm/s) where the joints' speed and acceleration "
                    "limits need it (E per mm of path unchanged)"]
        out += [f"; {path.n_strokes} stroke(s): G1 with E inside a stroke only; between strokes one '; travel' "
                f"block (lift {self.clearance:g} mm back along the nozzle axis, G0 across, descend; no E)",
                "G21 ; millimetres", "G90 ; absolute positions", "M83 ; relative extrusion"]
        self.out += out

    def skipped(self, i) -> None:
        why = self.reasons[i] if self.reasons is not None else "unreachable"
        self.out.append(f"; SKIPPED waypoint {i} (unreachable: {why}) {self.pose(i)}")

    def _stroke_comment(self, i) -> None:
        p = self.path
        if not p.printed[i]:
            self.out.append(f"; stroke {int(p.stroke[i])} (layer {int(p.layer[i])}, pass {int(p.pass_id[i])})")

    def approach(self, i) -> None:
        self._stroke_comment(i)
        mat = self.path.material
        if mat is not None:
            self.out.append(f"T{int(mat[i])} ; material {int(mat[i])}")
        self.out += ["; approach", f"G0 {self.pose(i, self.clearance)} {self.f_travel}",
                     f"G0 {self.pose(i)} {self.f_travel}"]
        self.last = i

    def _purge(self) -> str:
        self.total_e += self.purge_e
        return f"G1 E{self.purge_e:.9g} {self.f_print} ; purge {self.purge_mm3:g} mm^3"

    def segment(self, i) -> None:
        """A printed segment into ``i`` (a tool change inside the stroke first where the material changes)."""
        p, last, mat = self.path, self.last, self.path.material
        if mat is not None and mat[i] != mat[last]:  # inside a stroke: off the stroke, change, back onto it
            self.out += [f"; tool change inside stroke {int(p.stroke[i])} at waypoint {last}: material "
                         f"{int(mat[last])} -> {int(mat[i])}", f"G0 {self.pose(last, self.clearance)} {self.f_travel}",
                         f"T{int(mat[i])}", self._purge(), f"G0 {self.pose(last)} {self.f_travel}"]
        L = float(self.lengths[i])
        e = L * (self.e_per_mm if p.bead_height is None else self.e_per_mm3 * self.bead_w * float(p.bead_height[i]))
        self.total_e += e
        f = self.feed[i]
        fs = self.f_print if f >= self.speed else f"F{_fmt(math.floor(f * 600.0) / 10.0, 1)}"
        self.out.append(f"G1 {self.pose(i)} {fs} E{e:.9g}")
        self.last = i

    def travel(self, i) -> None:
        """Off the stroke at the last waypoint reached, across, onto ``i`` (a travel move or a resume)."""
        p, last, mat = self.path, self.last, self.path.material
        self._stroke_comment(i)
        lift = self.lifts.get(int(i), self.clearance + (self.layer_lift if p.layer[i] != p.layer[last] else 0.0))
        if p.stroke[i] != p.stroke[last]:
            self.n_travel += 1
            self.out.append(f"; travel {self.n_travel}: stroke {int(p.stroke[last])} -> {int(p.stroke[i])}"
                            + (f" (layer {int(p.layer[last])} -> {int(p.layer[i])})" if p.layer[i] != p.layer[last]
                               else ""))
        else:
            self.out.append(f"; resume after skipped waypoint(s) {last + 1}..{i - 1}")
        ft = self.f_travel
        if self.travel_feed is not None and self.travel_feed[i] < self.travel_speed:
            ft = f"F{_fmt(math.floor(self.travel_feed[i] * 600.0) / 10.0, 1)}"  # lowered: the joints need it
        blk = self.blocks.get(int(i))
        if blk is not None and len(blk[0]) > 3:  # a lifted posture change: its joint-space move's poses
            abc = matrix_to_zyx_deg(blk[1])
            lf = self.line_feeds.get(int(i), np.full(len(blk[0]), np.nan))
            fs = [ft if not np.isfinite(v) else f"F{_fmt(round(v * 60.0, 1), 1)}" for v in lf]
            g0 = [f"G0 X{_fmt(x)} Y{_fmt(y)} Z{_fmt(z)} A{_fmt(a)} B{_fmt(b)} C{_fmt(c)} {f}"
                  for (x, y, z), (a, b, c), f in zip(blk[0], abc, fs)]
            h = self.via.get(int(i))
            g0.insert(1, f"; posture change (a joint-space move, lifted): {len(g0) - 3} G0 pose(s) along it" if h is None
                      else f"; via pose {_fmt(h)} mm above the two waypoints, over what the move across would hit"
                      + (f"; a lifted posture change of {len(g0) - 4} G0 pose(s)" if len(g0) > 4 else ""))
        else:
            g0 = [f"G0 {self.pose(last, lift)} {ft}", f"G0 {self.pose(i, lift)} {ft}", f"G0 {self.pose(i)} {ft}"]
        self.out.append(g0[0])
        if mat is not None and mat[i] != mat[last]:
            self.out += [f"; tool change: material {int(mat[last])} -> {int(mat[i])}", f"T{int(mat[i])}", self._purge()]
        self.out += g0[1:]
        self.last = i

    def finish(self) -> str:
        if self.last is not None:
            self.out += ["; retract", f"G0 {self.pose(self.last, self.clearance)} {self.f_travel}"]
        self.out += [f"; total E = {self.total_e:.4f} {self.e_unit}", "M2 ; end of program"]
        return "\n".join(self.out) + "\n"


def write_gcode(path, *args, **kwargs) -> None:
    """Write :func:`gcode_text` atomically."""
    write_text(path, gcode_text(*args, **kwargs))
