"""Issue 34 (stop 40): the program as written takes as long as the arm's limits need: a stroke's feed lowered
only over the pieces that need it, and a lifted posture change timed by the joints' limits, not the travel speed."""

import math

import numpy as np
import pytest

from jaxplan.robot.arm import load_arm
from jaxplan.robot.timing import SAFETY, Timing, gcode_feeds, linear_move_times, ptp_time
from jaxplan.toolpath import ToolPath

import clouds as canon  # tests/clouds.py: the two-stroke scene

ARM = load_arm()


def _line_stroke(n=41, dip=(20, 23)):
    """One stroke of ``n`` waypoints 1 mm apart along x, joints turning slowly (no chord bound near 5 mm/s), and a
    :class:`Timing` whose constant-speed bound is 6 mm/s on every segment but 0.2 mm/s on the segments into
    waypoints ``dip[0]..dip[1] - 1`` (a wrist singularity's few millimetres)."""
    P = np.c_[np.arange(float(n)), np.zeros(n), np.zeros(n)]
    N = np.tile([0.0, 0.0, 1.0], (n, 1))
    z = np.zeros(n, int)
    tp = ToolPath(P, N, z, z, z)
    q = np.zeros((n, ARM.n_dof))
    q[:, 0] = np.radians(0.01) * np.arange(n)
    seg = np.full(n, 6.0)
    seg[0] = np.inf
    seg[dip[0]:dip[1]] = 0.2
    zero = np.zeros(n)
    tm = Timing(t=zero, speed_mm_s=zero, print_time_s=0.0, requested_speed_mm_s=5.0, feasible_speed_mm_s=0.2,
                binding="", velocity_ratio=zero, accel_ratio=zero, too_fast=np.zeros(0, int),
                accel_limits=np.ones(ARM.n_dof), accel_source="", run_feasible_mm_s=np.full(n, 0.2),
                segment_feasible_mm_s=seg)
    return tp, q, tm


def test_a_stroke_slowed_at_one_region_changes_its_feed_only_there():
    """A 40 mm stroke whose joints keep 5 mm/s everywhere but over 3 mm near the middle (bound 0.2 mm/s there):
    the feed is 5 mm/s (the requested speed, never above) on the stroke but for one slower piece of one
    constant feed, at most 0.98 of the least bound inside it, covering the slow segments and
    FEED_MARGIN_SEGMENTS more on each side, so the feed changes twice; the stroke prints in well under the
    time of the whole stroke at the slow feed (the stop-39 rule, kept by ``one_per_stroke``: every segment at
    0.98 x 0.2 mm/s)."""
    from jaxplan.robot.timing import FEED_MARGIN_SEGMENTS as m

    tp, q, tm = _line_stroke()
    f = gcode_feeds(tm, q, tp, np.ones(len(tp), bool), ARM.velocity)
    seg = f[1:]
    assert seg.max() <= 5.0 and (seg[:20 - 1 - m] == 5.0).all() and (seg[23 + m - 1:] == 5.0).all()
    slow = np.flatnonzero(seg < 5.0) + 1  # waypoints whose segment is slowed
    assert slow.tolist() == list(range(20 - m, 23 + m))
    assert np.unique(f[slow]).size == 1 and f[slow[0]] <= SAFETY * 0.2 + 1e-12
    assert int((np.diff(seg) != 0).sum()) == 2
    t_new = float(np.sum(1.0 / seg))
    old = gcode_feeds(tm, q, tp, np.ones(len(tp), bool), ARM.velocity, one_per_stroke=True)
    assert np.allclose(old[1:], SAFETY * 0.2)
    assert t_new < 0.25 * float(np.sum(1.0 / old[1:]))


def test_a_stroke_slowing_by_degrees_is_cut_into_pieces_one_level_each():
    """The bound falling 6 -> 2 -> 0.5 mm/s and back along a stroke: each piece one constant feed at or under every
    bound inside it (x 0.98), the feed never above 5 mm/s, and it changes only between pieces whose feeds differ
    by at least a factor FEED_LEVEL_RATIO between levels (here 4 changes)."""
    tp, q, tm = _line_stroke(61, dip=(0, 0))
    seg = tm.segment_feasible_mm_s.copy()
    seg[15:45] = 2.0
    seg[28:32] = 0.5
    tm = Timing(**{**tm.__dict__, "segment_feasible_mm_s": seg})
    f = gcode_feeds(tm, q, tp, np.ones(len(tp), bool), ARM.velocity)
    assert (f[1:] <= np.minimum(5.0, SAFETY * seg[1:]) + 1e-12).all()
    changes = np.flatnonzero(np.diff(f[1:]) != 0)
    assert len(changes) == 4
    assert sorted(np.unique(f[1:]).tolist()) == [SAFETY * 0.5, SAFETY * 2.0, 5.0]


def test_linear_move_times_is_the_time_optimal_trapezoid():
    """One joint, 3 rad at 1 rad/s and 1 rad/s^2: accelerates for 1 s (0.5 rad), cruises 2 s, decelerates 1 s;
    the times at the fractions follow; with two joints the move takes the slower one's time
    (``ptp_time``), and a short move is triangular."""
    v, a = np.array([1.0]), np.array([1.0])
    u = np.array([0.0, 0.5 / 3, 0.5, 2.5 / 3, 1.0])
    np.testing.assert_allclose(linear_move_times(np.array([3.0]), u, v, a), [0.0, 1.0, 2.0, 3.0, 4.0])
    end = linear_move_times(np.array([3.0]), np.array([1.0]), v, a)[0]
    assert end == pytest.approx(ptp_time(np.array([3.0]), v, a))
    dq = np.array([3.0, 0.5])
    vv, aa = np.array([1.0, 2.0]), np.array([1.0, 2.0])
    assert linear_move_times(dq, np.array([1.0]), vv, aa)[0] == pytest.approx(ptp_time(dq, vv, aa))
    assert linear_move_times(np.array([0.5]), np.array([0.5, 1.0]), v, a) == pytest.approx([1.0 / math.sqrt(2),
                                                                                              math.sqrt(2)])


def test_a_posture_change_is_timed_by_the_joints_limits_not_the_travel_speed():
    """The two strokes of ``test_a_posture_change_between_strokes_is_a_checked_timed_joint_space_move`` (the second
    solved from a swung elbow: a lifted posture change between them), travel speed 5 mm/s: the G-code writes the
    posture change's G0 lines at their own F, and the time they take as written (length / F) is at least the
    joint-space move's time-optimal time at the joints' speed and acceleration limits (``ptp_time``) and at most
    that at 0.98 of them or the length at the TCP cap (100 mm/s), whichever is longer, plus the 0.1 mm/min the
    F is written to; the block's time stamp difference is that time plus the rest of the block at the travel
    feed, and the speed check holds at it. The stop-39 code wrote them at the 5 mm/s travel speed (their length
    / 5 mm/s: several times longer)."""
    from jaxplan.robot import travel as TR
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import solve_path
    from jaxplan.robot.tcp import default_tcp
    from jaxplan.robot.timing import accel_limits, posture_feeds, travel_feeds
    from jaxplan.robot.trajectory import continuity, timestamps, travel_lengths

    TCP = default_tcp()
    P, N, st, tp = canon.two_strokes()
    pik = solve_path(ARM, TCP, P, -N, math.radians(10), stroke=st, normals=N)
    q, R = pik.result.q.copy(), pik.result.tcp[:, :3, :3]
    seed = np.clip(q[4] + np.radians([40.0, 0, -60.0, 0, 40.0, 0, 0]), ARM.lower, ARM.upper)
    cq, cp, cr = TR.solve_chains(ARM, TCP, seed[None], [(P[5:], R[5:])], iters=200)
    assert (cp[0] < 0.05).all() and (cr[0] < 0.05).all()
    q[5:] = cq[0]
    ok = np.ones(10, bool)
    tr = TR.travel_moves(ARM, TCP, tp, q, R, ok, 5.0, 0.1, posture_change_deg=10.0)
    m = [m for m in tr.moves if m["kind"] == "travel"][0]
    assert m.get("posture_change_samples", 0) > 10
    vlim, alim = np.asarray(ARM.velocity, np.float64), accel_limits(ARM, 1.0)[0]
    pf = posture_feeds(tr, tp, vlim, alim, 100.0)
    L = travel_lengths(tp, 5.0)
    L[5] = tr.block_lengths(tp)[5]
    tf = travel_feeds(tp, q, ok, 5.0, L, vlim, alim, tr, pf)
    g = gcode_text(tp, R, ok, 5.0, 5.0, 0.41, 1.0, None, 5.0, travel_blocks=tr.blocks, travel_feed_mm_s=tf,
                   travel_line_feeds={i: v[0] for i, v in pf.items()})
    block = g.split("; travel 1")[1].split("G1")[0]
    g0 = [ln for ln in block.splitlines() if ln.startswith("G0")]
    xyz = np.array([[float(t[1:]) for t in ln.split()[1:4]] for ln in g0])
    F = np.array([float(ln.split()[-1][1:]) / 60.0 for ln in g0])
    seg = np.linalg.norm(np.diff(np.r_[P[4][None], xyz], axis=0), axis=1)
    k0, k1 = m["posture_lines"]
    t_pc = float(np.sum(seg[k0:k1] / F[k0:k1]))  # the posture change as written
    dq = np.asarray(m["posture_dq"])
    t_joint = ptp_time(dq, vlim, alim)
    assert t_pc >= t_joint * (1 - 1e-9)
    slack = float(np.sum(seg[k0:k1] / np.maximum(F[k0:k1] - 0.1 / 60.0, 1e-9)) - t_pc)
    assert t_pc <= max(ptp_time(dq, SAFETY * vlim, SAFETY * alim), seg[k0:k1].sum() / 100.0) + slack + 1e-6
    assert t_pc < 0.5 * seg[k0:k1].sum() / 5.0  # not its length at the travel speed
    assert (F[:k0] == 5.0).all() and (F[k1:] == 5.0).all()  # the rest of the block at the travel speed
    ttime = np.full(10, np.nan)
    ttime[5] = (L[5] - pf[5][1]) / tf[5] + pf[5][2]
    t = timestamps(tp, 5.0, 5.0, 5.0, travel_feed_mm_s=tf, travel_mm=L, travel_time_s=ttime)
    assert t[5] - t[4] == pytest.approx(float(np.sum(seg / F)), rel=1e-6)
    assert not len(continuity(q, t, st, ARM.velocity, 10.0).too_fast)
