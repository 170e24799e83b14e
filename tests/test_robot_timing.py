"""Issue 34: joints that never flip (nozzle axes evened out, normals oriented and smoothed at the scale
the cones can follow) and the time-optimal parametrisation (toppra) that keeps the joint limits."""

import math

import numpy as np
import pytest

from jaxplan.robot.arm import load_arm
from jaxplan.robot.orientation import angle_deg, nozzle_directions, orient_normals, smoothed_normals
from jaxplan.robot.timing import ptp_time, runs, time_optimal
from jaxplan.robot.trajectory import timestamps
from jaxplan.toolpath import make_toolpath

ARM = load_arm()


def roof(theta_deg=14.0, half=15.0, step=1.0):
    """One stroke along x over a roof ridge at x = 0 (mm): the normal tilts from -theta to +theta about
    y across the ridge within one segment, the true normal on each face known."""
    x = np.arange(-half, half + 1e-9, step)
    t = np.radians(theta_deg) * np.sign(x + 1e-9)
    P = np.c_[x, np.zeros_like(x), -np.abs(x) * np.tan(np.radians(theta_deg))]
    N = np.c_[np.sin(t), np.zeros_like(x), np.cos(t)]
    return make_toolpath(P, N, np.zeros(len(x), int))


def test_nozzle_turn_at_a_crease_is_spread_inside_the_cones():
    """A ridge whose normal turns 28 deg in one step: each cone lets the nozzle lean 9 deg towards the
    other face, so the nozzle must turn 10 deg in all; it turns it over the waypoints around the ridge
    (at most the unavoidable 10 deg in one step), every axis inside its 0.9-cone."""
    path = roof(14.0)
    D = nozzle_directions(path, cone_deg=10.0, smooth_mm=3.0)
    assert angle_deg(D, -path.normals).max() <= 9.0 + 1e-6
    step = angle_deg(D[1:], D[:-1])
    need = 28.0 - 2 * 9.0  # the turn the two cones at the ridge leave to the nozzle
    assert step.max() <= need + 0.5
    # and the nozzle leans into the turn before the ridge (not clamped there at the last moment)
    assert step[np.abs(path.points[1:, 0]) < 3].sum() >= need - 1e-6


def test_nozzle_follows_the_surface_not_the_noise_of_its_normals():
    """A cylinder (R 40 mm: its normal turns 1.4 deg per mm) with 8 deg noisy normals smoothed over
    1 mm: the cone axis still turns up to 8-12 deg between waypoints; the evened-out nozzle turns at
    most 2.5 deg per waypoint, inside every 0.9-cone."""
    from jaxplan.robot.orientation import smooth_normals

    for seed in range(3):
        p, _ = cylinder_stroke(n=80, noise_deg=8.0, seed=seed)
        sm = smooth_normals(p.points, p.normals, 1.0)
        path = make_toolpath(p.points, sm, np.zeros(len(sm), int))
        D = nozzle_directions(path, cone_deg=10.0, smooth_mm=3.0)
        assert angle_deg(sm[1:], sm[:-1]).max() > 8.0
        assert angle_deg(D, -sm).max() <= 9.0 + 1e-6
        assert angle_deg(D[1:], D[:-1]).max() < 2.5


def test_flipped_normals_are_turned_round():
    """A plane's normals with a few flipped (a scan's sign heuristic failing): after orient_normals and
    the smoothing, every normal is within 1 deg of the true one; without the orientation the smoothed
    normals there are off by tens of degrees."""
    x = np.arange(0.0, 40.0, 1.0)
    P = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    N = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    N[[7, 8, 20, 31]] *= -1
    path = make_toolpath(P, N, np.zeros(len(x), int))
    assert angle_deg(orient_normals(P, N), np.array([0.0, 0.0, 1.0])).max() < 1e-9
    sm = smoothed_normals(path, 1.0, cone_deg=10.0)
    assert angle_deg(sm, np.array([0.0, 0.0, 1.0])).max() < 1.0
    from jaxplan.robot.orientation import smooth_normals

    assert angle_deg(smooth_normals(P, N, 1.0), np.array([0.0, 0.0, 1.0])).max() > 30.0


def cylinder_stroke(R=40.0, n=120, noise_deg=12.0, seed=3):
    """One stroke around a cylinder of radius R (axis y, mm), 1 mm apart, normals with Gaussian noise
    of ``noise_deg`` (a scan's estimated normals); the true normals returned too."""
    rng = np.random.default_rng(seed)
    phi = (np.arange(n) - n / 2) / R
    P = np.c_[R * np.sin(phi), np.zeros(n), R * np.cos(phi) - R]
    T = np.c_[np.sin(phi), np.zeros(n), np.cos(phi)]
    N = T + rng.normal(0, math.radians(noise_deg), T.shape)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return make_toolpath(P, N, np.zeros(n, int)), T


def test_noisy_scan_normals_get_the_scale_the_cones_can_follow():
    """Normals 12 deg noisy (neighbours up to 50 deg apart): at 1 mm the smoothed field still turns more
    than the two cones absorb (18 deg); the ladder picks a longer length, the field then turns at most
    18 deg per step, and it is nearer the true cylinder normal than the noisy one (median error halved)."""
    path, T = cylinder_stroke()
    lim = 2 * 0.9 * 10.0
    from jaxplan.robot.orientation import smooth_normals

    assert angle_deg(smooth_normals(path.points, path.normals, 1.0)[1:],
                     smooth_normals(path.points, path.normals, 1.0)[:-1]).max() > lim
    scales = []
    sm = smoothed_normals(path, 1.0, cone_deg=10.0, scales=scales)
    assert scales[0] > 1.0
    assert angle_deg(sm[1:], sm[:-1]).max() <= lim
    err, raw = angle_deg(sm, T), angle_deg(path.normals, T)
    assert np.median(err) < 0.5 * np.median(raw) and err.max() < raw.max()  # nearer the truth, not just smoother


def test_export_of_a_noisy_cylinder_has_no_jump():
    """The noisy cylinder stroke (the arm phantom's case) through export_toolpath with no flag: every
    waypoint reachable, no joint step above the bound inside the stroke, joints within their speed
    limits; the timing keeps the acceleration limits."""
    from jaxplan.robot import RobotConfig, export_toolpath

    path, _ = cylinder_stroke(n=60)
    ex = export_toolpath(path, RobotConfig(speed_mm_s=4.0))  # raises on a jump or a speed violation
    assert ex.check.all_reachable
    assert ex.continuity.steps_deg[ex.path.printed].max() <= RobotConfig().jump_bound_deg
    assert ex.timing.limit_check_ratio <= 1.0


def timed_limits(tm, dt=1e-3):
    """Largest |dq/dt| / v_j and |d2q/dt2| / a_j of the timed joint path by finite differences."""
    vr = ar = 0.0
    for t, q in tm.sample(dt):
        if len(t) < 3:
            continue
        v = np.abs(np.diff(q, axis=0)) / dt
        a = np.abs(np.diff(q, 2, axis=0)) / dt ** 2
        vr = max(vr, float((v / ARM.velocity).max()))
        ar = max(ar, float((a / tm.accel_limits).max()))
    return vr, ar


@pytest.mark.parametrize("speed", [4.0, 60.0])
def test_time_optimal_keeps_every_joint_limit(speed):
    """toppra's profile of a real IK joint path, sampled every millisecond: every joint within its speed
    and acceleration limit (finite differences, 1 % for the differencing), the TCP never faster than
    asked; at 4 mm/s the requested speed is feasible, at 60 mm/s it is not and the profile slows (the
    feasible speed and the binding joint named, the print time longer than the nominal one)."""
    from jaxplan.robot import RobotConfig, export_toolpath

    path, _ = cylinder_stroke(n=40, noise_deg=0.0)
    ex = export_toolpath(path, RobotConfig(speed_mm_s=4.0, joint_accel_rad_s2=0.5))
    tm = time_optimal(ex.check.q, ex.path, ex.check.reachable, speed, ARM.velocity, np.full(7, 0.5),
                      timestamps(ex.path, speed), ARM.joint_names)
    vr, ar = timed_limits(tm)
    assert vr <= 1.0 + 1e-2 and ar <= 1.0 + 1e-2
    assert tm.limit_check_ratio <= 1.0
    assert tm.speed_mm_s.max() <= speed * (1 + 1e-9)
    assert tm.print_time_s > timestamps(ex.path, speed)[-1]  # ramps from and to rest
    if speed == 4.0:
        assert len(tm.too_fast) == 0 and tm.feasible_speed_mm_s > 4.0
        assert tm.print_time_s < 1.05 * timestamps(ex.path, speed)[-1]
    else:
        assert len(tm.too_fast) and tm.feasible_speed_mm_s < 60.0 and "iiwa_joint" in tm.binding
        # printed at the feasible constant speed, no limit would break (the profile's slow-downs are real)
        tv = time_optimal(ex.check.q, ex.path, ex.check.reachable, 0.99 * tm.feasible_speed_mm_s, ARM.velocity,
                          np.full(7, 0.5), timestamps(ex.path, 0.99 * tm.feasible_speed_mm_s), ARM.joint_names)
        assert len(tv.too_fast) == 0


def test_a_joint_still_to_a_subnormal_derivative_bounds_nothing_and_warns_nothing():
    """A joint that stays at 0 rad up to subnormal wiggles (1e-310 rad, as a spline through a still joint gives
    on a real scan) bounds nothing: the profile is the still joint's (that joint set to exactly 0), and no
    "overflow encountered in divide" RuntimeWarning reaches the user (it did on arm wound 1 at the defaults)."""
    import warnings

    from jaxplan.robot import RobotConfig, export_toolpath

    path, _ = cylinder_stroke(n=40, noise_deg=0.0)
    ex = export_toolpath(path, RobotConfig(speed_mm_s=4.0, joint_accel_rad_s2=0.5))
    still = np.array(ex.check.q, np.float64)
    still[:, 6] = 0.0
    wiggle = still.copy()
    wiggle[:, 6] = 1e-310 * (-1.0) ** np.arange(len(wiggle))
    args = (ex.path, ex.check.reachable, 4.0, ARM.velocity, np.full(7, 0.5), timestamps(ex.path, 4.0), ARM.joint_names)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tw = time_optimal(wiggle, *args)
    ts = time_optimal(still, *args)
    assert np.isfinite(tw.print_time_s) and tw.print_time_s == pytest.approx(ts.print_time_s, rel=1e-9)


def test_ptp_time_and_runs():
    """The rest-to-rest joint move: triangular below the top speed, trapezoidal above (exact formulas);
    runs split at travel moves and unreachable waypoints."""
    v, a = np.array([1.0, 2.0]), np.array([1.0, 1.0])
    assert ptp_time(np.array([0.25, 0.0]), v, a) == pytest.approx(2 * math.sqrt(0.25))  # triangle
    assert ptp_time(np.array([3.0, 0.0]), v, a) == pytest.approx(3.0 / 1.0 + 1.0 / 1.0)  # trapezoid
    printed = np.array([False, True, True, False, True, True, True])
    ok = np.array([True, True, True, True, True, False, True])
    assert runs(printed, ok) == [(0, 2), (3, 4)]


def test_report_json_has_the_time_optimal_timing(tmp_path):
    """`robot export` writes the time-optimal print time, the feasible speed and the binding limit."""
    import json

    from jaxplan.cli.main import main
    from jaxplan.toolpath import write_toolpath

    path, _ = cylinder_stroke(n=30, noise_deg=0.0)
    f = tmp_path / "p.csv"
    write_toolpath(f, path)
    d = tmp_path / "out"
    assert main(["robot", "export", str(f), "--out-dir", str(d), "--speed", "4", "--joint-accel", "2"]) == 0
    rep = json.loads((d / "report.json").read_text())
    tm = rep["timing"]
    assert tm["print_time_s"] >= rep["print_time_s"] and tm["requested_speed_mm_s"] == 4
    assert tm["feasible_speed_mm_s"] > 4 and "limit at waypoint" in tm["binding_limit"]
    assert tm["joint_accel_limits_deg_s2"] == [pytest.approx(math.degrees(2.0), abs=1e-3)] * 7


def _gcode_moves(text):
    """``(xyz (K, 3) mm, F mm/min (K,))`` of the G1 lines with a position, in order."""
    P, F = [], []
    for ln in text.splitlines():
        if ln.startswith("G1 X"):
            tok = {t[0]: float(t[1:]) for t in ln.split(";")[0].split()[1:]}
            P.append([tok["X"], tok["Y"], tok["Z"]])
            F.append(tok["F"])
    return np.array(P), np.array(F)


def test_gcode_feed_respects_the_joint_limits():
    """A zigzag asked for at 5000 mm/s (far beyond the iiwa's joint speeds) and exported anyway: every G1's F
    is below the requested speed, and the joint speeds the G-code implies (the IK's joint change over each
    printed segment at its F) stay within the URDF limits; report meta says so. At 4 mm/s nothing is lowered."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_robot import cap_zigzag

    from jaxplan.robot.api import export_toolpath
    from jaxplan.robot.config import RobotConfig

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    ex = export_toolpath(path, RobotConfig(speed_mm_s=5000.0), allow_jumps=True)
    g = ex.gcode()
    P, F = _gcode_moves(g)
    pr = np.flatnonzero(ex.path.printed & ex.check.reachable)
    assert len(F) == len(pr) and (F < 5000.0 * 60).all()
    np.testing.assert_allclose(P, ex.path.points[pr], atol=1e-3)
    q = ex.check.q
    dt = np.linalg.norm(ex.path.points[pr] - ex.path.points[pr - 1], axis=1) / (F / 60.0)
    vel = np.abs(q[pr] - q[pr - 1]) / dt[:, None]
    assert (vel <= ARM.velocity[None, :] * (1 + 1e-3)).all(), (vel / ARM.velocity).max()
    gf = ex.meta["gcode_feed"]
    assert gf["n_slowed_segments"] == len(pr) and gf["min_mm_s"] == pytest.approx(F.min() / 60, rel=1e-3)
    assert "F lowered below 5000 mm/s" in g
    slow = export_toolpath(path, RobotConfig(speed_mm_s=4.0))
    _, F4 = _gcode_moves(slow.gcode())
    assert (F4 == 240.0).all() and slow.meta["gcode_feed"]["n_slowed_segments"] == 0


def test_refusal_judges_the_program_as_written():
    """The speed check judges the G-code that is written: a zigzag asked for at 5000 mm/s (far beyond the
    iiwa's joint speeds) with a 5 mm/s travel exports with no override flag, because its feed is lowered on
    every stroke; the joint speeds the G-code implies (each printed segment at its own F, each travel move at
    the travel speed) are within the URDF limits and the report states the lowered feed and the feasible
    speed. Asked for a fixed speed (``lower_feed=False``) it is refused naming the printing speed that would
    do; with a fixed 5000 mm/s travel it is refused naming the travel speed (with ``lower_feed`` the travel
    block's feed is lowered too: :func:`test_a_travel_move_too_fast_for_the_joints_gets_its_own_feed`)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_robot import cap_zigzag

    from jaxplan.robot.api import RefusedError, export_toolpath
    from jaxplan.robot.config import RobotConfig
    from jaxplan.robot.trajectory import travel_lengths

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    cfg = RobotConfig(speed_mm_s=5000.0, travel_speed_mm_s=5.0)
    ex = export_toolpath(path, cfg)  # the old check refused this (5000 mm/s held everywhere)
    P, F = _gcode_moves(ex.gcode())
    pr = ex.path.printed & ex.check.reachable
    assert len(F) == pr.sum() and (F < 5000.0 * 60).all()
    L = travel_lengths(ex.path, cfg.travel_clearance_mm)
    v = np.full(len(L), cfg.travel_speed)
    v[np.flatnonzero(pr)] = F / 60.0  # the written program: each move at its own feed
    dq = np.abs(np.diff(ex.check.q, axis=0))
    vel = dq / (L[1:] / v[1:])[:, None]
    assert (vel <= ARM.velocity[None, :] * (1 + 1e-3)).all(), (vel / ARM.velocity).max()
    assert ex.continuity.velocity_ratio.max() <= 1.0 and not len(ex.continuity.too_fast)
    assert ex.meta["gcode_feed"]["min_mm_s"] < 5000.0 and ex.meta["timing"]["feasible_speed_mm_s"] < 5000.0
    with pytest.raises(RefusedError, match="printing speed of") as e:
        export_toolpath(path, cfg.replace(lower_feed=False))
    assert "a travel speed of" not in str(e.value)
    with pytest.raises(RefusedError, match="travel speed of") as e:
        export_toolpath(path, RobotConfig(speed_mm_s=5.0, travel_speed_mm_s=5000.0, lower_feed=False))
    assert "a printing speed of" not in str(e.value)


def _travel_blocks(text):
    """Per ``; travel`` block of a G-code: its three ``G0`` lines' ``(xyz (3, 3) mm, F mm/min (3,))``."""
    out, lines = [], text.splitlines()
    for k, ln in enumerate(lines):
        if ln.startswith("; travel "):
            g0 = [t for t in lines[k + 1:k + 8] if t.startswith("G0 ")][:3]
            tok = [{t[0]: float(t[1:]) for t in g.split(";")[0].split()[1:]} for g in g0]
            out.append((np.array([[t["X"], t["Y"], t["Z"]] for t in tok]), np.array([t["F"] for t in tok])))
    return out


def test_a_travel_move_too_fast_for_the_joints_gets_its_own_feed():
    """The zigzag printed at 5 mm/s with a travel speed of 5000 mm/s (the joints cannot turn between the
    strokes in the milliseconds that gives): exported with no override flag, every travel block's three G0 at
    one lowered F, and at that F the block (its lift, across and descent as written) takes at least the
    rest-to-rest joint move's time (``ptp_time``, the URDF's speed limits, the acceleration limit used);
    ``poses.csv``'s time stamps are the written ones, the speed check passes at them, and ``report.json``'s
    ``travel_feed`` says which moves were slowed. The stop-38 code refused this (a travel at the travel speed)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_robot import cap_zigzag

    from jaxplan.robot.api import export_toolpath
    from jaxplan.robot.config import RobotConfig
    from jaxplan.robot.timing import accel_limits

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    cfg = RobotConfig(speed_mm_s=5.0, travel_speed_mm_s=5000.0)
    ex = export_toolpath(path, cfg)
    blocks = _travel_blocks(ex.gcode())
    starts = np.flatnonzero(~ex.path.printed)[1:]
    assert len(blocks) == len(starts) == ex.path.n_strokes - 1 >= 2
    alim = accel_limits(ARM, cfg.joint_accel_rad_s2)[0]
    q, P = ex.check.q, ex.path.points
    for (X, F), i in zip(blocks, starts):
        assert (F == F[0]).all() and F[0] < 5000.0 * 60
        L = np.linalg.norm(np.diff(np.r_[P[i - 1][None], X], axis=0), axis=1).sum()  # the block as written
        assert np.allclose(X[-1], P[i], atol=1e-3)
        assert L / (F[0] / 60.0) >= ptp_time(q[i] - q[i - 1], ARM.velocity, alim) * (1 - 1e-3)
        assert ex.t[i] - ex.t[i - 1] == pytest.approx(L / (F[0] / 60.0), rel=2e-3)
    assert ex.continuity.velocity_ratio.max() <= 1.0 and not len(ex.continuity.too_fast)
    tf = ex.meta["travel_feed"]
    assert tf["n_slowed_moves"] == len(starts) and tf["min_mm_s"] == pytest.approx(
        min(F[0] for _, F in blocks) / 60.0, rel=2e-3)
    assert (ex.path.printed[[s["to"] for s in tf["slowed"]]] == False).all()  # noqa: E712
    slow = export_toolpath(path, RobotConfig(speed_mm_s=5.0, travel_speed_mm_s=5.0))  # fast enough: unchanged
    assert all((F == 300.0).all() for _, F in _travel_blocks(slow.gcode()))
    assert slow.meta["travel_feed"]["n_slowed_moves"] == 0


def test_gcode_feed_lowered_where_the_acceleration_binds():
    """The same zigzag at 10 mm/s, the joints' speeds within their limits but an acceleration limit of
    0.002 rad/s^2 (toppra's feasible constant speed below 10 mm/s): not refused (the speeds keep their
    limits), and the G-code prints every stroke at toppra's feasible speed of its run or below, never above."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_robot import cap_zigzag

    from jaxplan.robot.api import export_toolpath
    from jaxplan.robot.config import RobotConfig
    from jaxplan.robot.timing import runs as timing_runs

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    ex = export_toolpath(path, RobotConfig(speed_mm_s=10.0, joint_accel_rad_s2=0.002, one_feed_per_stroke=True))
    tm = ex.timing
    assert tm.feasible_speed_mm_s < 10.0 and not len(ex.continuity.too_fast)
    _, F = _gcode_moves(ex.gcode())
    pr = np.flatnonzero(ex.path.printed & ex.check.reachable)
    feed = F / 60.0
    for a, b in timing_runs(ex.path.printed, ex.check.reachable):
        k = (pr > a) & (pr <= b)
        assert (feed[k] <= min(10.0, tm.run_feasible_mm_s[a]) + 1e-3).all()
    assert feed.min() < 10.0 and ex.meta["gcode_feed"]["n_slowed_segments"] > 0
    # the default (stop 40): the feed lowered over the pieces that need it, each segment at or under its own bound
    ex2 = export_toolpath(path, RobotConfig(speed_mm_s=10.0, joint_accel_rad_s2=0.002))
    _, F2 = _gcode_moves(ex2.gcode())
    seg = ex2.timing.segment_feasible_mm_s[np.flatnonzero(ex2.path.printed & ex2.check.reachable)]
    assert (F2 / 60.0 <= np.minimum(10.0, seg) + 1e-3).all() and not len(ex2.continuity.too_fast)
    assert ex2.meta["print_time_s"] <= ex.meta["print_time_s"] + 1e-6


def test_a_fast_continuous_motion_is_refined_until_it_keeps_the_bound():
    """A jump bound of a fifth of the zigzag's largest joint step at 1 mm: every printed step "jumps", but the
    motion is continuous, so halving the segments (the refined path solved as a continuation of the earlier
    solution) shrinks the steps with the spacing: after three halvings (an eighth of the spacing) no step inside
    a stroke exceeds the bound, the waypoints of the 1 mm path are all still there and every waypoint is
    reached (two rounds, a quarter of the spacing, would leave steps above it)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_robot import cap_zigzag

    from jaxplan.robot.api import export_toolpath
    from jaxplan.robot.config import RobotConfig

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    ex = export_toolpath(path, RobotConfig(), allow_jumps=True)
    base = ex.continuity.steps_deg[ex.path.printed].max()
    bound = 0.2 * base
    fine = export_toolpath(path, RobotConfig(jump_bound_deg=bound), allow_jumps=True)
    assert fine.meta["refined_segments"] >= 4 * len(ex.path) and fine.check.all_reachable
    assert not len(fine.continuity.jumps)
    assert fine.continuity.steps_deg[fine.path.printed].max() <= bound
    d = np.linalg.norm(fine.path.points[:, None] - ex.path.points[None], axis=2)
    assert d.min(axis=0).max() < 1e-9  # every waypoint of the 1 mm path is a waypoint of the refined one


def test_a_continuation_keeps_the_strokes_that_kept_the_bound():
    """A continuation round (``_continued``, ``check_path(q_init=, q_fixed=)``) solves again only the strokes
    not fixed: every joint of a fixed stroke is the earlier solution's, to the bit, with the same TCP pose
    (re-solving such a stroke let the IK's null-space term move its joints into new jumps: arm phantom
    wound 2, stroke 8); the free stroke is solved again and reached, from the earlier joints."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_robot import cap_zigzag

    from jaxplan.robot.api import export_toolpath
    from jaxplan.robot.check import check_path
    from jaxplan.robot.config import RobotConfig
    from jaxplan.robot.rounds import _continued

    path = cap_zigzag(half=4.0, line=4.0, step=1.0)
    ex = export_toolpath(path, RobotConfig(), allow_jumps=True)
    chk, st = ex.check, ex.path.stroke
    assert len(np.unique(st)) == 3
    rows = np.arange(len(st))
    fixed = st != st[0]  # the first stroke free, the other two kept
    warm = _continued(chk, rows, rows, fixed)
    cfg = ex.config
    cont = check_path(ex.setup.arm, ex.setup.tcp_mm, chk.path, cone_deg=cfg.cone_deg, pos_tol_mm=cfg.pos_tol_mm,
                      jump_bound_deg=cfg.jump_bound_deg, smooth_mm=cfg.smooth_mm, normal_smooth_mm=0.0,
                      directions=warm[1], q_init=warm[0], q_fixed=warm[4])
    q0, q1 = chk.ik.result.q, cont.ik.result.q
    np.testing.assert_array_equal(q1[fixed], q0[fixed])
    np.testing.assert_allclose(cont.ik.result.tcp[fixed], chk.ik.result.tcp[fixed], atol=1e-9)
    assert cont.reachable.all() and cont.ik.result.converged.all()
    free = ~fixed
    assert np.abs(q1[free] - q0[free]).max() > 0.0  # solved again (the DLS moves a solved row a little)
    assert np.degrees(np.abs(q1[free] - q0[free]).max()) < cfg.jump_bound_deg  # on the earlier branch
