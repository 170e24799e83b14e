"""The robot export's rounds (:func:`~jaxplan.robot.api.export_toolpath`): the resampled path solved once
(stand-off, beads, the clearing tilt, the path IK), then, while the joints jump inside a stroke, the segments
there halved (:func:`refine_segments`) and solved again from the earlier solution (:func:`refined_rounds`).

A refined round carries the earlier round's nozzle axes (the clearing tilt's among them) onto the refined path.
Carried onto new waypoints (a midpoint, a new stand-off) such a direction can collide where the first round's
cleared: each refined round checks the carried directions' tool clearance (the scan, the beads) on the strokes
it solves again and, where one collides, runs the clearing tilt there from the carried directions
(:func:`~jaxplan.robot.tilt.clearing_tilt`, its ``rows``), holding what it tilts in the IK as the first round does.
Where every carried direction clears, the round is as before.

The IK holds a tilted waypoint's direction, or, where that fails, falls back inside the whole cone, where the
tilt's clearance no longer holds. After each round the waypoints so left (the reached axis more than
:data:`~jaxplan.robot.ik.HOLD_RAD` off the tilt's direction) are checked; where the reached tool collides, their
strokes are solved again from the round's joints along its reached axes, re-tilted there
(:func:`_unheld_cleared`). Millimetres, degrees.
"""

from __future__ import annotations

import numpy as np

from jaxplan.toolpath import ToolPath

from .config import RobotConfig

#: Rounds of halving the segments where the joints jump (at most; the round with the fewest jumps is kept).
REFINE_ROUNDS = 4
#: Segments on each side of a jump halved with it (a fast motion, the wrist passing near its singularity,
#: spans several waypoints).
REFINE_SPAN = 2


def refined_rounds(s, config, tool, base, cloud, margin_mm, clear_tilt):
    """:func:`~jaxplan.robot.api.export_toolpath`'s rounds: ``base`` solved (:func:`_solved`), then, while the
    joints jump inside a stroke, the segments there halved and solved again from the earlier solution (up to
    :data:`REFINE_ROUNDS`); ``(the round with the fewest unreachable waypoints, then jumps, the clear_tilt
    summary, the seconds of each round, the first round's tilt seconds)``. The summary is the first round's, with
    ``retilt`` (each refined round's re-tilt of its carried directions, :func:`_retilted`, and each round's
    re-solve of the waypoints the IK did not hold, ``"unheld": true``, :func:`_unheld_cleared`) and ``n_retilted``
    (the waypoints re-tilted by the rounds up to the one kept, summed; 0 where the first is kept)."""
    import time

    best, warm, tilt0, secs, t_tilt0, retilt = None, None, None, [], 0.0, []
    for r in range(REFINE_ROUNDS + 1):  # a jump that is fast but continuous motion shrinks when sampled finer
        t0 = time.perf_counter()
        solved = _solved(s, config, tool, base, cloud, margin_mm, clear_tilt, warm)
        if r == 0:
            tilt0, t_tilt0 = solved[7], solved[8]
        elif solved[7] is not None:
            retilt.append({"round": r, **solved[7]})
        solved, unheld = _unheld_cleared(s, config, tool, base, cloud, margin_mm, clear_tilt, solved)
        if unheld is not None:
            retilt.append({"round": r, "unheld": True, **unheld})
        secs.append(time.perf_counter() - t0)
        n_jumps = int(solved[5].jumps.sum())
        key = (int((~solved[5].reachable).sum()), n_jumps)  # fewest unreachable waypoints, then fewest jumps
        if best is None or key < best[0]:
            best = (key, solved, r)
        if not n_jumps or r == REFINE_ROUNDS:
            break
        lo, hi = _refined_rows(base, _around(np.flatnonzero(solved[5].jumps), base.stroke))
        jumped = np.unique(base.stroke[solved[5].jumps])
        base = refine_segments(base, _around(np.flatnonzero(solved[5].jumps), base.stroke))
        warm = _continued(solved[5], lo, hi, ~np.isin(base.stroke, jumped))
    if tilt0 is not None:
        n = sum(t["n_retilted"] for t in retilt if t["round"] <= best[2])
        tilt0 = {**tilt0, "retilt": retilt, "n_retilted": n}
    return best[1], tilt0, secs, t_tilt0


def _around(idx, stroke) -> np.ndarray:
    """The waypoints ``idx`` and up to :data:`REFINE_SPAN` on each side of each, in the same stroke."""
    out = [j for i in idx for j in range(i - REFINE_SPAN, i + REFINE_SPAN + 1)
           if 0 < j < len(stroke) and stroke[j] == stroke[i]]
    return np.unique(np.asarray(out, np.int64))


def _solved(s, config, tool, base, cloud, margin_mm, clear_tilt, warm=None):
    """Stand-off, beads, clearing tilt and the path IK on the placed, resampled print surface ``base``:
    ``(surface, tip path, tip path with the cone's normals, beads, stand-off, CheckResult, directions, tilt
    summary, tilt s)``. ``warm``: ``(q (M, dof) rad, nozzle axes (M, 3), cone axes (M, 3), settings, fixed (M,),
    held (M,) or None)`` of an earlier solution continued onto ``base`` (:func:`_continued`): solved from those
    joints along those nozzle axes, the cones around the earlier (smoothed) normals, no new planning graph; the
    carried directions re-tilted only where they collide (:func:`_retilted`; the summary is its)."""
    import dataclasses

    from .check import check_path

    surf, pb, pn, beads, off = _placed(s, config, tool, base)
    smooth, cone_path, axes = config.normal_smooth_mm, pb, None
    if warm is None:
        D, axes, tilt, t_tilt, held = _clearing_directions(cloud, pn, beads, config, tool, margin_mm, clear_tilt)
    else:  # the cones as they were (a new smoothing of the refined path would move them by degrees)
        smooth, cone_path = 0.0, dataclasses.replace(pb, normals=warm[2])
        D, axes, tilt, t_tilt, held = _retilted(cloud, cone_path, beads, config, tool, margin_mm, clear_tilt, warm)
    chk = check_path(s.arm, s.tcp_mm, cone_path, cone_deg=config.cone_deg, pos_tol_mm=config.pos_tol_mm,
                     jump_bound_deg=config.jump_bound_deg, smooth_mm=config.smooth_mm,
                     normal_smooth_mm=smooth, directions=D, q_init=None if warm is None else warm[0],
                     q_fixed=None if warm is None else warm[4], cone_axes=axes, held=held)
    if warm is not None:  # the report as the first round's: the angle to the file's normals, its smoothing
        from .orientation import angle_deg

        chk = dataclasses.replace(chk, raw_nozzle_angle_deg=angle_deg(chk.ik.result.tcp[:, :3, 2], -pb.normals),
                                  settings=warm[3])
    return surf, pb, pn, beads, off, chk, D, tilt, t_tilt


def _retilted(cloud, cone_path, beads, config, tool, margin_mm, clear_tilt, warm):
    """A refined round's directions: the carried nozzle axes ``warm[1]``, re-tilted where one collides on the
    strokes solved again (not ``warm[4]``, the fixed rows): the clearing tilt from the carried directions about
    the carried cones' axes (``cone_path``'s normals), its ``rows`` those strokes. ``(directions, cone axes (None:
    the carried ones), summary (None: not run), seconds, held)``: where nothing collides, the carried
    directions and held rows unchanged; else the re-tilted waypoints held too."""
    import time

    from .tilt import clearing_tilt

    D, held = warm[1], warm[5]
    if (cloud is None and beads is None) or not clear_tilt:
        return D, None, None, 0.0, held
    t0 = time.perf_counter()
    ct = clearing_tilt(cloud, cone_path, D, config.cone_deg, tool, margin_mm, beads=beads,
                       wide_deg=config.clear_cone_deg, rows=~np.asarray(warm[4], bool))
    s = ct.summary()
    summary = {"n_colliding_carried": s["n_colliding_planned"], "n_retilted": s["n_tilted"],
               "n_uncleared": s["n_uncleared"], "max_retilt_deg": s["max_tilt_deg"],
               "n_beyond_cone": s["n_beyond_cone"], "min_clearance_mm": s["min_clearance_mm"]}
    if not ct.tilted.any():
        return D, None, summary, time.perf_counter() - t0, held
    held = ct.tilted if held is None else held | ct.tilted
    return (ct.directions, ct.axes if ct.beyond.any() else None, summary, time.perf_counter() - t0, held)


def _unheld_cleared(s, config, tool, base, cloud, margin_mm, clear_tilt, solved):
    """A round's solution where the IK did not hold a tilted waypoint's direction (its reached nozzle axis more
    than :data:`~jaxplan.robot.ik.HOLD_RAD` off it: the IK fell back to the whole cone) and the reached tool
    collides there: those waypoints' strokes solved again from the round's own joints along its reached axes,
    re-tilted where they collide (:func:`_continued` with no new rows, :func:`_solved`), the other strokes kept.
    ``(solution, its re-tilt summary)``; the round as it is and None where no such waypoint collides, or where
    solving again reaches fewer waypoints or jumps more."""
    from .collision import tool_clearance
    from .ik import HOLD_RAD

    chk, D = solved[5], solved[6]
    held = chk.ik.held
    if D is None or held is None or not held.any() or not clear_tilt:
        return solved, None
    Z = chk.ik.result.tcp[:, :3, 2]
    off = held & (np.sum(Z * D, axis=1) < np.cos(HOLD_RAD) - 1e-9)
    rows = np.flatnonzero(off)
    if not len(rows):
        return solved, None
    beads = solved[3]
    cl = tool_clearance(cloud, chk.path.points[rows], Z[rows], tool, beads=beads,
                        deposit_mm=None if beads is None else beads.G[rows]).clearance_mm
    bad = rows[cl < margin_mm]
    if not len(bad):
        return solved, None
    all_rows = np.arange(len(base))
    warm = _continued(chk, all_rows, all_rows, ~np.isin(base.stroke, np.unique(base.stroke[bad])))
    again = _solved(s, config, tool, base, cloud, margin_mm, clear_tilt, warm)
    c2 = again[5]
    if (int((~c2.reachable).sum()), int(c2.jumps.sum())) > (int((~chk.reachable).sum()), int(chk.jumps.sum())):
        return solved, None
    return (*again[:6], D if again[6] is None else again[6], solved[7], solved[8]), {
        **(again[7] or {}), "n_unheld_colliding": int(len(bad))}


def _continued(chk, lo, hi, fixed):
    """An earlier solution ``chk`` carried onto the path refined with rows ``(lo, hi)`` (:func:`_refined_rows`):
    the joints (rad), the nozzle axes the IK reached and the cones' axes (the smoothed normals), a new midpoint
    the mean of its two ends' (axes normalised). Solving from them keeps the earlier branch: near the wrist's singularity a small change of
    the nozzle axis moves the wrist joints far, so the axes are the ones already reached, not re-planned.
    ``fixed`` (``(M,)`` bool): the rows of the strokes that kept the bound, kept as they are (not solved
    again: the IK's null-space term would move them and could make such a stroke jump). The waypoints whose
    direction the IK held (the clearing tilt's) are held on the refined path too, a new midpoint where either end was."""
    q = chk.ik.result.q
    Z = chk.ik.result.tcp[:, :3, 2]
    D = Z[lo] + Z[hi]
    C = chk.path.normals[lo] + chk.path.normals[hi]
    return (0.5 * (q[lo] + q[hi]), D / np.linalg.norm(D, axis=1, keepdims=True),
            C / np.linalg.norm(C, axis=1, keepdims=True), chk.settings, np.asarray(fixed, bool),
            None if chk.ik.held is None else chk.ik.held[lo] | chk.ik.held[hi])


def _refined_rows(path: ToolPath, idx):
    """``(lo, hi)``: each row of ``path`` refined at ``idx`` (:func:`refine_segments`) is the middle of old rows
    ``lo`` and ``hi`` (equal for a kept waypoint)."""
    idx = np.asarray([i for i in np.unique(idx) if 0 < i < len(path) and path.printed[i]], np.int64)
    src = np.sort(np.r_[np.arange(len(path)), idx - 0.5])  # the new rows, in order (x.5: a midpoint)
    lo = np.floor(src).astype(np.int64)
    return lo, np.where(src != lo, lo + 1, lo)


def refine_segments(path: ToolPath, idx) -> ToolPath:
    """``path`` with the segments into waypoints ``idx`` (printed ones) halved: a waypoint inserted at the
    chord's middle (normal the normalised mean, the segment's layer, pass, stroke, material and bead height;
    the extrusion of the two halves is the segment's). Millimetres."""
    from jaxplan.toolpath import make_toolpath

    lo, hi = _refined_rows(path, idx)
    if len(lo) == len(path):
        return path
    P = 0.5 * (path.points[lo] + path.points[hi])
    N = path.normals[lo] + path.normals[hi]
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    take = hi  # a midpoint belongs to the segment into hi
    return make_toolpath(P, N, path.pass_id[take], path.stroke[take], path.layer[take], meta=path.meta,
                         material=None if path.material is None else path.material[take],
                         bead_height=None if path.bead_height is None else path.bead_height[take])


def _placed(s, config: RobotConfig, tool, surf=None):
    """The path resampled and placed in the base frame: ``(surface, tip path, tip path with the cone's
    normals, beads or None, stand-off (M,) mm)``. The beads lie on the print surface (oriented by the cone's
    normals, as :func:`~jaxplan.robot.check.check_path` smooths them); the tip stands off it along the
    surface normal (:func:`~jaxplan.robot.collision.tip_standoff`; a given ``config.standoff_mm`` as it is)."""
    import dataclasses

    from .collision import Beads, bead_model, bead_width_mm, standoff_mm, tip_standoff
    from .orientation import smoothed_normals
    from .placement import place_path
    from .trajectory import resample_uniform

    def coned(p):
        return p if config.normal_smooth_mm <= 0 else dataclasses.replace(
            p, normals=smoothed_normals(p, config.normal_smooth_mm, config.cone_deg))

    if surf is None:
        surf = place_path(resample_uniform(s.path, config.spacing_mm, config.corner_deg), s.placement)
    beads = None
    if surf.bead_height is not None:
        beads = Beads(coned(surf), bead_width_mm(surf, config.filament_diameter_mm), model=bead_model(surf))
    base = standoff_mm(surf, config.standoff_mm)
    off = np.full(len(surf), base) if config.standoff_mm is not None else tip_standoff(
        surf, surf.normals, beads, base, _needle_radius(tool))
    pb = surf if not off.any() else dataclasses.replace(surf, points=surf.points + off[:, None] * surf.normals)
    return surf, pb, coned(pb), beads, off


def _needle_radius(tool) -> float:
    """The radius (mm) the stand-off keeps clear under the tip: the tool's parts at the tip (its needle),
    0.1 mm more."""
    return max((max(ra, rb) for _, a, _, ra, rb in tool if a <= 0.0), default=0.0) + 0.1


def _clearing_directions(cloud, pn, beads, config, tool, margin_mm, clear_tilt):
    """The clearing tilt's nozzle directions (None: as planned), the cones' axes (None: the smoothed normals;
    else moved where the tilt went beyond the cone, ``config.clear_cone_deg``), its summary (None: not run),
    seconds, the tilted waypoints (None: none; the IK holds their directions)."""
    import time

    from .orientation import nozzle_directions
    from .tilt import clearing_tilt

    if (cloud is None and beads is None) or not clear_tilt:
        return None, None, None, 0.0, None
    t0 = time.perf_counter()
    ct = clearing_tilt(cloud, pn, nozzle_directions(pn, config.cone_deg, config.smooth_mm), config.cone_deg,
                       tool, margin_mm, beads=beads, wide_deg=config.clear_cone_deg)
    return ((ct.directions if ct.tilted.any() else None), (ct.axes if ct.beyond.any() else None), ct.summary(),
            time.perf_counter() - t0, (ct.tilted if ct.tilted.any() else None))
