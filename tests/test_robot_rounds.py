"""The export's rounds (robot/rounds.py, issue 34): a refined round re-tilts a carried nozzle axis that collides,
and a round whose IK did not hold a tilted waypoint's direction is solved again there (mm)."""

import numpy as np
import pytest

pytest.importorskip("torch")

from jaxplan.toolpath import ToolPath  # noqa: E402


def _stroke(x0, y0, x1, y1, z=0.0, n=11):
    t = np.linspace(0, 1, n)
    return np.c_[x0 + t * (x1 - x0), y0 + t * (y1 - y0), np.full(n, z)]


def _post_scene(post_xy):
    """A straight stroke along x (11 waypoints 1 mm apart, normals +z, placed by default), a floor and a thin post of
    scan points 3-10 mm above the surface at ``post_xy``: ``(setup, base path, solve(cloud, warm, clear_tilt,
    path) -> rounds._solved's tuple, clearance(out, cloud) -> the reached tool's clearance per waypoint, floor,
    floor + post, the stroke's points)`` (mm)."""
    from jaxplan.robot import api, rounds
    from jaxplan.robot.collision import DEFAULT_TOOL, tool_clearance
    from jaxplan.robot.config import RobotConfig
    from jaxplan.robot.placement import place_path
    from jaxplan.robot.trajectory import resample_uniform

    cfg = RobotConfig()
    P = _stroke(-5.0, 0.0, 5.0, 0.0)
    z0 = np.zeros(len(P), int)
    s = api.setup(ToolPath(P, np.tile([0.0, 0.0, 1.0], (len(P), 1)), z0, z0, z0))
    base = place_path(resample_uniform(s.path, cfg.spacing_mm, cfg.corner_deg), s.placement)
    assert len(base) == len(P)
    g = np.arange(-8.0, 8.01, 0.5)
    floor = np.c_[np.repeat(g, len(g)), np.tile(g, len(g)), np.zeros(len(g) ** 2)]
    post = np.c_[np.full(36, post_xy[0]), np.full(36, post_xy[1]), np.linspace(3.0, 10.0, 36)]
    M = s.placement.matrix

    def solve(cloud, warm=None, clear_tilt=True, path=base):
        return rounds._solved(s, cfg, DEFAULT_TOOL, path, cloud @ M[:3, :3].T + M[:3, 3], 0.0, clear_tilt, warm)

    def clearance(out, cloud):
        chk = out[5]
        return tool_clearance(cloud @ M[:3, :3].T + M[:3, 3], chk.path.points, chk.ik.result.tcp[:, :3, 2],
                              DEFAULT_TOOL).clearance_mm

    return s, base, solve, clearance, floor, np.r_[floor, post], P


def test_a_refined_round_re_tilts_a_carried_direction_that_collides():
    """A straight stroke (1 mm waypoints, normals +z) and a thin post of scan points 3-10 mm above the surface,
    0.2 mm beside the middle of one segment: the upright needle (0.36 mm) clears it at both ends of the segment
    (0.54 mm from its axis), so the first round needs no tilt. Refined there (a midpoint inserted, as where the
    joints jump), the carried direction at the midpoint (the mean of its ends' reached axes) runs the needle into
    the post (issue 34: arm wound 1's 3589/3590, the first round's 6 deg carried where 9 deg clears). The refined
    round re-tilts it: every waypoint reached, no jump, the reached tool clear of the scan at every waypoint,
    ``n_retilted`` in its summary; without the re-tilt (``clear_tilt`` off: the carried directions as they are)
    the midpoint collides. A path whose carried directions clear is solved as without the re-tilt, to the bit."""
    from jaxplan.robot import rounds

    s, base, solve, clearance, floor, cloud, P = _post_scene((0.5, 0.2))
    first = solve(cloud)
    assert first[5].reachable.all() and first[7]["n_colliding_planned"] == 0 and first[6] is None
    assert clearance(first, cloud).min() > 0.1
    k = int(np.flatnonzero(np.isclose(P[:, 0], 1.0))[0])  # the segment into x = 1 mm is halved at the post
    lo, hi = rounds._refined_rows(base, [k])
    fine = rounds.refine_segments(base, [k])
    assert len(fine) == len(base) + 1
    warm = rounds._continued(first[5], lo, hi, np.zeros(len(fine), bool))
    carried = solve(cloud, warm, clear_tilt=False, path=fine)  # the refined round without the re-tilt
    assert clearance(carried, cloud)[k] < -0.1  # the midpoint (row k of the refined path) collides
    out = solve(cloud, warm, path=fine)
    assert out[5].reachable.all() and not out[5].jumps.any()
    c = clearance(out, cloud)
    assert c.min() > 0.0, c
    assert out[7]["n_colliding_carried"] >= 1 and out[7]["n_retilted"] >= 1 and out[7]["n_uncleared"] == 0
    # no post: the carried directions clear, and the round is the round without the re-tilt
    same, plain = solve(floor, warm, path=fine), solve(floor, warm, clear_tilt=False, path=fine)
    assert same[7]["n_retilted"] == 0 and same[6] is warm[1]
    np.testing.assert_array_equal(same[5].ik.result.q, plain[5].ik.result.q)


def test_a_tilted_waypoint_the_ik_did_not_hold_is_solved_again_where_it_collides():
    """The post 0.2 mm beside a waypoint: the upright needle hits it, the clearing tilt clears it and the IK holds
    the tilt. Where the IK falls back off a held direction (arm wound 1's 3589/3590 in the export's first round:
    9 deg asked, 6 deg reached, the needle -0.06 / -0.29 mm in the scan; here the round as if the IK had reached the
    upright axis), ``rounds._unheld_cleared`` solves that stroke again from its joints, re-tilting the reached
    axis: every waypoint reached, no jump, the reached tool clear. A round whose IK held every direction is kept
    as it is (the same object)."""
    import dataclasses

    from jaxplan.robot import rounds
    from jaxplan.robot.collision import DEFAULT_TOOL
    from jaxplan.robot.config import RobotConfig

    s, base, solve, clearance, floor, cloud, P = _post_scene((0.0, 0.2))
    k = int(np.flatnonzero(np.isclose(P[:, 0], 0.0))[0])
    tilted, upright = solve(cloud), solve(cloud, clear_tilt=False)
    assert tilted[7]["n_colliding_planned"] >= 1 and tilted[5].ik.held[k]
    assert clearance(tilted, cloud).min() > 0.0 and clearance(upright, cloud)[k] < -0.1
    M = s.placement.matrix
    cb = cloud @ M[:3, :3].T + M[:3, 3]
    kept, none = rounds._unheld_cleared(s, RobotConfig(), DEFAULT_TOOL, base, cb, 0.0, True, tilted)
    assert kept is tilted and none is None  # held: nothing to do
    chk = dataclasses.replace(upright[5], ik=dataclasses.replace(upright[5].ik, held=tilted[5].ik.held))
    unheld = (*tilted[:5], chk, tilted[6], tilted[7], tilted[8])  # the tilt asked for, the upright axis reached
    out, summ = rounds._unheld_cleared(s, RobotConfig(), DEFAULT_TOOL, base, cb, 0.0, True, unheld)
    assert summ["n_unheld_colliding"] >= 1 and summ["n_retilted"] >= 1 and summ["n_uncleared"] == 0
    assert out[5].reachable.all() and not out[5].jumps.any()
    assert clearance(out, cloud).min() > 0.0
    assert out[7] is tilted[7]  # the round's own tilt summary kept
