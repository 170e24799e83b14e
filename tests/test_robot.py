"""Kinematics, IK, checks, trajectory and placement of jaxplan.robot (small batches: fast)."""

import math

import numpy as np
import pytest

from jaxplan.errors import JaxplanError
from jaxplan.robot.arm import load_arm
from jaxplan.robot.check import check_path
from jaxplan.robot.frames import (
    check_rigid,
    matrix_to_quaternion,
    matrix_to_zyx_deg,
    quaternion_to_matrix,
    rpy_to_matrix,
    zyx_deg_to_matrix,
)
from jaxplan.robot.ik import solve_ik
from jaxplan.robot.place import MarginProblem, margin_gradient, optimise_placement
from jaxplan.robot.placement import Placement, default_placement, place_path
from jaxplan.robot.tcp import default_tcp, load_tcp
from jaxplan.robot.trajectory import continuity, resample_uniform, timestamps
from jaxplan.toolpath import make_toolpath as make_path

import clouds as canon  # the canonical clouds and scenes the tests share (tests/clouds.py)

ARM = load_arm()
TCP = default_tcp()

# published iiwa 14 R820 DH table (d in mm, alpha in rad), hand-built below without pytorch-kinematics
DH = [(360, -np.pi / 2), (0, np.pi / 2), (420, np.pi / 2), (0, -np.pi / 2), (400, -np.pi / 2), (0, np.pi / 2),
      (126, 0.0)]


def dh_fk(q):
    T = np.eye(4)
    for (d, al), th in zip(DH, q):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, 0], [st, ct * ca, -ct * sa, 0], [0, sa, ca, d], [0, 0, 0, 1]])
    return T


def cap_zigzag(R=70.0, half=10.0, line=5.0, step=2.0):
    """Zigzag on a sphere cap (mm), analytic outward normals, one pass per line."""
    P, N, S = [], [], []
    for j, y in enumerate(np.arange(-half, half + 1e-9, line)):
        xs = np.arange(-half, half + 1e-9, step)
        for x in (xs[::-1] if j % 2 else xs):
            z = math.sqrt(R * R - x * x - y * y)
            P.append([x, y, z - R])
            N.append([x / R, y / R, z / R])
            S.append(j)
    return make_path(P, N, S)


def test_fk_known_poses():
    T0 = ARM.flange(np.zeros(7))[0]
    np.testing.assert_allclose(T0[:3, 3], [0, 0, 1306], atol=1e-3)  # straight up: 360 + 420 + 400 + 126
    np.testing.assert_allclose(T0[:3, :3], np.eye(3), atol=1e-6)
    T2 = ARM.flange([0, np.pi / 2, 0, 0, 0, 0, 0])[0]  # shoulder at 90 deg: arm horizontal along +x
    np.testing.assert_allclose(T2[:3, 3], [946, 0, 360], atol=1e-3)
    np.testing.assert_allclose(T2[:3, 2], [1, 0, 0], atol=1e-6)
    T4 = ARM.flange([0, 0, 0, np.pi / 2, 0, 0, 0])[0]  # elbow at 90 deg: forearm horizontal along -x
    np.testing.assert_allclose(T4[:3, 3], [-526, 0, 780], atol=1e-3)
    rng = np.random.default_rng(1)
    for q in ARM.lower + (ARM.upper - ARM.lower) * rng.random((5, 7)):
        np.testing.assert_allclose(ARM.flange(q)[0], dh_fk(q), atol=1e-4)


def test_joint_limits_and_metadata():
    np.testing.assert_allclose(np.degrees(ARM.upper), [170, 120, 170, 120, 170, 120, 175], atol=1e-6)
    np.testing.assert_allclose(ARM.lower, -ARM.upper)
    np.testing.assert_allclose(np.degrees(ARM.velocity), [85, 85, 100, 75, 130, 135, 135], atol=1e-6)
    assert ARM.n_dof == 7


def test_ik_round_trip_random_poses():
    rng = np.random.default_rng(0)
    q_true = ARM.lower + (ARM.upper - ARM.lower) * (0.2 + 0.6 * rng.random((24, 7)))
    T = ARM.flange(q_true) @ TCP
    res = solve_ik(ARM, TCP, T[:, :3, 3], T[:, :3, 2], q_true + rng.normal(0, 0.2, q_true.shape), max_iter=200)
    assert res.converged.all()
    assert res.position_error_mm.max() < 0.05
    z = res.tcp[:, :3, 2]
    assert np.degrees(np.arccos(np.clip(np.sum(z * T[:, :3, 2], 1), -1, 1))).max() < 0.05
    T_back = ARM.flange(res.q) @ TCP  # FK of the solution lands on the target
    np.testing.assert_allclose(T_back[:, :3, 3], T[:, :3, 3], atol=0.05)


def test_unreachable_waypoints_are_flagged_with_reasons():
    P = np.array([[600, 0, 200], [602, 0, 200], [250, 0, 114], [1800, 0, 200]], float)
    r = check_path(ARM, TCP, make_path(P, np.tile([0, 0, 1.0], (4, 1)), [0, 0, 1, 2]), cone_deg=5)
    assert r.reachable.tolist() == [True, True, False, False]
    assert r.reasons[3] == "out_of_reach"  # beyond the arm's reach
    assert r.reasons[2] == "joint_limit" and "iiwa_joint_4" in r.details[2]  # elbow would need > 120 deg
    s = r.summary()
    assert s["reachable_fraction"] == 0.5
    assert [u["index"] for u in s["unreachable"]] == [2, 3]


def test_orientation_outside_cone_is_flagged():
    # 1000 mm out at shoulder height: reachable with a horizontal nozzle, not with one pointing down
    P = np.array([[1000, 0, 360.0]])
    r = check_path(ARM, TCP, make_path(P, [[0, 0, 1.0]]), cone_deg=5)
    assert not r.reachable[0]
    assert r.reasons[0] == "orientation_outside_cone"


def test_check_reachable_path_nozzle_in_cone():
    path = cap_zigzag()
    pb = place_path(path, default_placement(path))
    r = check_path(ARM, TCP, pb, cone_deg=10)
    assert r.all_reachable
    assert r.nozzle_angle_deg.max() <= 10
    assert r.position_error_mm.max() < 0.1
    assert r.joint_margin_deg.min() > 0
    assert not r.jumps.any()


def test_resampled_spacing_constant_and_timing():
    path = cap_zigzag(half=12, line=6, step=1.7)
    rs = resample_uniform(path, 0.8)
    for sl in rs.stroke_slices():
        d = np.linalg.norm(np.diff(rs.points[sl], axis=0), axis=1)
        assert np.ptp(d) / d.mean() < 0.01
        assert abs(d.mean() - 0.8) / 0.8 < 0.05
        np.testing.assert_allclose(rs.points[sl][[0, -1]], path.points[path.stroke == rs.stroke[sl][0]][[0, -1]])
    t = timestamps(rs, 4.0)
    same = np.diff(rs.stroke) == 0
    speed = np.linalg.norm(np.diff(rs.points, axis=0), axis=1)[same] / np.diff(t)[same]
    np.testing.assert_allclose(speed, 4.0, rtol=1e-9)


def test_continuity_flags_jumps():
    q = np.zeros((5, 7))
    q[3:, 0] = np.radians(30)
    c = continuity(q, np.arange(5.0), np.zeros(5, int), np.full(7, 0.1), bound_deg=10)
    assert c.jumps.tolist() == [3]
    assert c.too_fast.tolist() == [3]


def test_placement_optimiser_makes_path_reachable():
    path = cap_zigzag(half=8, line=8, step=4)
    T0 = np.eye(4)
    T0[:3, 3] = [890, 0, 150]  # partly beyond the reach
    start = Placement(T0, "test")
    before = check_path(ARM, TCP, place_path(path, start), cone_deg=10)
    assert 0 < before.reachable.mean() < 1
    res = optimise_placement(ARM, TCP, path, start, cone_deg=10, steps=60, check_every=5)
    assert res.succeeded and res.check.all_reachable
    assert res.optimiser == "torch.optim.Adam"


def test_margin_gradient_matches_finite_differences():
    path = cap_zigzag(half=6, line=6, step=3)
    T0 = np.eye(4)
    T0[:3, 3] = [900, 0, 150]
    pb = path.transformed(T0)
    q = check_path(ARM, TCP, pb, cone_deg=10).q
    prob = MarginProblem(ARM, TCP, pb, None, pb.points.mean(0), math.radians(10))
    p = np.array([1.0, 0.5, -0.5, 0.01, -0.02, 0.01])
    L, g = margin_gradient(prob, p, q)
    assert L > 0 and g[0] > 0  # the loss grows away from the arm (+x): moving towards it lowers it
    for k, h in [(0, 1e-4), (2, 1e-4), (4, 1e-6)]:
        e = np.zeros(6)
        e[k] = h
        fd = (margin_gradient(prob, p + e, q)[0] - margin_gradient(prob, p - e, q)[0]) / (2 * h)
        assert fd == pytest.approx(g[k], rel=1e-3, abs=1e-6)


def test_frames_round_trips():
    rng = np.random.default_rng(3)
    for _ in range(10):
        R = rpy_to_matrix(*rng.uniform(-3, 3, 3))
        np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-12)
        np.testing.assert_allclose(zyx_deg_to_matrix(matrix_to_zyx_deg(R)), R, atol=1e-12)


def test_tcp_formats(tmp_path):
    (tmp_path / "a.txt").write_text("10 0 150 0 0 90\n")
    T = load_tcp(tmp_path / "a.txt")
    np.testing.assert_allclose(T[:3, 3], [10, 0, 150])
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)
    (tmp_path / "b.json").write_text('{"xyz": [0, 0, 100], "rpy": [0, 0, 0]}')
    np.testing.assert_allclose(load_tcp(tmp_path / "b.json")[2, 3], 100)
    (tmp_path / "c.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 120\n0 0 0 1\n")
    np.testing.assert_allclose(load_tcp(tmp_path / "c.txt"), TCP)
    (tmp_path / "bad.txt").write_text("2 0 0 0\n0 1 0 0\n0 0 1 120\n0 0 0 1\n")
    with pytest.raises(JaxplanError, match="not rigid"):
        load_tcp(tmp_path / "bad.txt")
    with pytest.raises(JaxplanError, match="reflection"):
        check_rigid(np.diag([1.0, 1, -1, 1]))


def test_bad_inputs(tmp_path):
    with pytest.raises(JaxplanError, match="zero-length normal"):
        make_path([[0, 0, 0], [1, 0, 0]], [[0, 0, 1], [0, 0, 0]])
    (tmp_path / "bad.urdf").write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(JaxplanError, match="malformed URDF"):
        load_arm(tmp_path / "bad.urdf")
    with pytest.raises(JaxplanError, match="does not exist"):
        load_arm(None, "no_such_link")
    path = cap_zigzag()
    T = np.eye(4)
    T[:3, 3] = [0, 0, 200]
    with pytest.raises(JaxplanError, match="inside the robot base"):
        place_path(path, Placement(T, "test"))


def test_custom_urdf_works(tmp_path):
    urdf = """<robot name="planar2"><link name="base"/><link name="l1"/><link name="tool"/>
    <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
      <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    <joint name="j2" type="revolute"><parent link="l1"/><child link="tool"/><origin xyz="0.5 0 0"/>
      <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint></robot>"""
    (tmp_path / "p.urdf").write_text(urdf)
    arm = load_arm(tmp_path / "p.urdf")
    assert arm.ee_link == "tool" and arm.n_dof == 2
    np.testing.assert_allclose(arm.flange([np.pi / 2, 0])[0][:3, 3], [0, 500, 0], atol=1e-3)


def test_export_api_refuses_what_the_command_refuses():
    """export_toolpath raises one line on unreachable waypoints, jumps and speed-limit violations."""
    from jaxplan.robot import RobotConfig, export_toolpath
    from jaxplan.robot.api import RefusedError

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    far = make_path(np.r_[path.points, [[1500.0, 0, 0]]], np.r_[path.normals, [[0, 0, 1.0]]],
                    np.r_[path.stroke, [9]])
    pl = Placement(np.array([[1, 0, 0, 600], [0, 1, 0, 0], [0, 0, 1, 200], [0, 0, 0, 1.0]]), "test")
    with pytest.raises(RefusedError, match="unreachable.*allow_unreachable=True") as e:
        export_toolpath(far, placement=pl)
    assert "\n" not in str(e.value) and isinstance(e.value, JaxplanError)
    ex = export_toolpath(far, placement=pl, allow_unreachable=True)
    assert not ex.check.reachable[-1] and ex.check.reachable[:-1].all()
    tight = RobotConfig(jump_bound_deg=0.01)  # every joint step above 0.01 deg counts as a jump
    with pytest.raises(RefusedError, match="jumps.*allow_jumps=True"):
        export_toolpath(path, tight)
    ex = export_toolpath(path, tight, allow_jumps=True)
    assert ex.continuity.steps_deg.max() > 0.01
    fast = RobotConfig(speed_mm_s=5000.0, lower_feed=False)  # asked for one fixed printing speed
    with pytest.raises(RefusedError, match="faster than its speed limit") as e:
        export_toolpath(path, fast)
    ex = export_toolpath(path, fast, allow_jumps=True)
    ratio = ex.continuity.velocity_ratio[ex.path.printed].max()
    assert ratio > 1
    feasible = float(str(e.value).split("printing speed of ")[1].split(" mm/s")[0])
    assert feasible == pytest.approx(5000.0 / ratio, rel=1e-2)  # the speed at which the worst joint is at its limit
    ok = export_toolpath(path, RobotConfig(speed_mm_s=4.0))  # the same path at a sane speed passes
    assert ok.check.all_reachable and not len(ok.continuity.jumps) and not len(ok.continuity.too_fast)


def test_fast_kinematics_matches_pytorch_kinematics():
    """robot.kin (the IK's fast path) gives pytorch-kinematics' TCP pose and geometric Jacobian."""
    import torch

    from jaxplan.robot.ik import as_tensor as _t
    from jaxplan.robot.kin import for_arm

    tcp = _t(TCP).clone()
    tcp[:3, 3] /= 1000.0
    q = _t(ARM.lower + (ARM.upper - ARM.lower) * np.random.default_rng(3).random((50, 7)))
    all_T = ARM.fk_all(q)
    T_ee = all_T[ARM.chain._serial_eef_frame_idx]
    T_ref = T_ee @ tcp
    J = ARM.chain.jacobian_tensor(q, all_transforms=all_T)
    d = (T_ref[:, :3, 3] - T_ee[:, :3, 3]).unsqueeze(-1).expand(-1, -1, 7)
    J_ref = torch.cat([J[:, :3] + torch.cross(J[:, 3:], d, dim=1), J[:, 3:]], dim=1)
    T, Jf = for_arm(ARM).pose_and_jacobian(q, tcp)
    np.testing.assert_allclose(T.numpy(), T_ref.numpy(), atol=1e-12)
    np.testing.assert_allclose(Jf.numpy(), J_ref.numpy(), atol=1e-12)


def test_planning_graph_picks_the_sequence_without_a_flip():
    """Viterbi over IK samples: a sample family that flips inside a stroke loses to one that does not;
    across a travel move the arm may reconfigure."""
    from jaxplan.robot.redundancy import viterbi

    N, bound = 8, math.radians(10)
    smooth = np.linspace(0, 0.5, N)[:, None] * np.ones(7)  # 0.5 rad over 7 steps: 4.1 deg per step
    flip = smooth.copy()
    flip[4:] += 1.5  # a configuration flip between waypoints 3 and 4
    Q = np.stack([flip, smooth + 0.02], axis=1)  # family 0 is closer at the start, but flips
    pick = viterbi(Q, np.ones((N, 2), bool), np.zeros(N, int), bound)
    q = Q[np.arange(N), pick]
    assert np.degrees(np.abs(np.diff(q, axis=0)).max()) < 10
    # an unreachable sample is avoided even where it would be smoother
    ok = np.ones((N, 2), bool)
    ok[2, 1] = False
    pick = viterbi(Q, ok, np.zeros(N, int), bound)
    assert ok[np.arange(N), pick].all()
    # a flip between two strokes (a travel move) is allowed where every sample flips
    stroke = np.r_[np.zeros(4, int), np.ones(4, int)]
    Q2 = np.stack([flip, flip + 0.3], axis=1)
    q = Q2[np.arange(N), viterbi(Q2, np.ones((N, 2), bool), stroke, bound)]
    steps = np.degrees(np.abs(np.diff(q, axis=0)).max(axis=1))
    assert steps[3] > 10 and np.delete(steps, 3).max() < 10


def test_nozzle_directions_smooth_at_corners_and_inside_the_cone():
    """A zigzag's U-turns and a noisy normal field: the planned nozzle turns a few degrees per
    waypoint, never leaving the cone around its (smoothed) normal."""
    from jaxplan.robot.orientation import angle_deg, nozzle_directions, smoothed_normals

    rng = np.random.default_rng(0)
    P, S = [], []
    for j in range(4):
        xs = np.arange(0.0, 10.01, 0.5)
        for x in (xs[::-1] if j % 2 else xs):
            P.append([x, 0.5 * j, 0.0])
            S.append(0)
    P = np.array(P)
    N = np.array([[0.0, 0.0, 1.0]]) + rng.normal(0, 0.15, P.shape)  # neighbours up to 40 deg apart
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    path = make_path(P, N, S)
    ns = smoothed_normals(path, 0.5)
    D = nozzle_directions(make_path(P, ns, S), cone_deg=10.0)
    assert angle_deg(D, -ns).max() <= 9.0 + 1e-6  # 0.9 of the cone
    raw_step = angle_deg(N[1:], N[:-1]).max()
    step = angle_deg(D[1:], D[:-1]).max()
    assert raw_step > 20 and step < 6.0


def test_noisy_normals_export_without_jumps():
    """Export of a path whose normals are noisy: no joint step above the jump bound inside a stroke,
    joints inside their speed limits, every waypoint reachable."""
    from jaxplan.robot import RobotConfig, export_toolpath

    path = cap_zigzag(half=6.0, line=3.0, step=1.0)
    rng = np.random.default_rng(1)
    N = path.normals + rng.normal(0, 0.2, path.normals.shape)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    noisy = make_path(path.points, N, np.zeros(len(path), int))
    ex = export_toolpath(noisy, RobotConfig(speed_mm_s=4.0))  # raises on a jump or a speed violation
    assert ex.check.all_reachable
    assert ex.continuity.steps_deg[ex.path.printed].max() <= RobotConfig().jump_bound_deg
    assert ex.continuity.velocity_ratio.max() <= 1.0


def _skin_with_rim(wall_x, h=0.25):
    """A flat skin (z = 0, 40 x 40 mm, grid h) and a raised rim: a wall x = wall_x, 0 < z < 50 mm."""
    g = np.arange(-20, 20 + 1e-9, h)
    X, Y = np.meshgrid(g, g)
    skin = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    zz = np.arange(h, 50 + 1e-9, h)
    Yw, Zw = np.meshgrid(g, zz)
    wall = np.c_[np.full(Yw.size, wall_x), Yw.ravel(), Zw.ravel()]
    return np.r_[skin, wall]


def test_tool_clearance_against_a_raised_rim():
    """Needle straight down at the skin, a wall beside it: the barrel (radius 8 mm) hits a wall 6 mm from
    the axis (clearance -2 mm), clears one 10 mm away (+2 mm); the needle's own bead is ignored."""
    from jaxplan.robot.collision import DEFAULT_TOOL, TIP_EXCLUDE_MM, tool_clearance

    tip, axis = np.zeros((1, 3)), np.array([[0.0, 0.0, -1.0]])  # the nozzle points into the skin (-z)
    names = [t[0] for t in DEFAULT_TOOL]
    hit = tool_clearance(_skin_with_rim(6.0), tip, axis)
    assert hit.names[hit.part[0]] == "barrel"
    assert hit.clearance_mm[0] == pytest.approx(6.0 - 8.0, abs=0.05)
    cols = hit.collisions()
    assert cols and cols[0]["link"] == "barrel" and cols[0]["clearance_mm"] < 0
    ok = tool_clearance(_skin_with_rim(10.0), tip, axis)
    assert not ok.collisions()
    assert ok.per_part[0, names.index("barrel")] == pytest.approx(2.0, abs=0.05)
    # the needle at the skin: only points beyond the tip exclusion count (the bead's own are ignored)
    assert ok.per_part[0, names.index("needle")] == pytest.approx(TIP_EXCLUDE_MM - 0.36, abs=0.26)
    # tilting the nozzle away from the wall by 10 deg gains clearance at the barrel
    a = np.radians(10.0)
    tilted = tool_clearance(_skin_with_rim(10.0), tip, np.array([[np.sin(a), 0.0, -np.cos(a)]]))
    assert tilted.per_part[0, names.index("barrel")] > ok.per_part[0, names.index("barrel")] + 2.0


def test_clearing_tilt_unit():
    """robot.tilt.clearing_tilt on a rim beside a straight stroke (mm): every colliding waypoint is
    tilted away from the rim, inside the cone, the result clears and is deterministic; a rim far away
    leaves the planned directions exactly as they were; a rim the cone cannot clear is reported uncleared."""
    from jaxplan.robot.collision import tool_clearance
    from jaxplan.robot.tilt import clearing_tilt
    from jaxplan.toolpath import ToolPath

    y = np.arange(-5, 5.01, 1.0)
    n = len(y)
    path = ToolPath(np.c_[np.zeros(n), y, np.zeros(n)], np.tile([0.0, 0, 1], (n, 1)), np.zeros(n, int),
                    np.zeros(n, int), np.zeros(n, int))
    D = np.tile([0.0, 0, -1], (n, 1))
    g = np.arange(-15, 15 + 1e-9, 0.5)
    X, Y = np.meshgrid(g, g)
    Yw, Zw = np.meshgrid(g, np.arange(0.5, 40 + 1e-9, 0.5))

    def scan(wx):
        return np.r_[np.c_[X.ravel(), Y.ravel(), 0 * X.ravel()], np.c_[np.full(Yw.size, wx), Yw.ravel(), Zw.ravel()]]

    cloud = scan(6.0)
    assert (tool_clearance(cloud, path.points, D).clearance_mm < 0).all()
    ct = clearing_tilt(cloud, path, D, 10.0)
    assert ct.needed.all() and ct.tilted.all() and not ct.uncleared.any()
    again = tool_clearance(cloud, path.points, ct.directions)
    assert (again.clearance_mm > 0).all() and np.allclose(again.clearance_mm, ct.clearance_mm)
    ang = np.degrees(np.arccos(np.clip(-ct.directions[:, 2], -1, 1)))
    assert (ang <= 9.0 + 1e-9).all() and (ang > 5.0).all()
    assert (ct.directions[:, 0] > 0).all()  # the tool (behind the tip, along -direction) leans away from the rim at +x
    assert np.array_equal(ct.directions, clearing_tilt(cloud, path, D, 10.0).directions)
    far = clearing_tilt(scan(12.0), path, D, 10.0)
    assert not far.tilted.any() and np.array_equal(far.directions, D)
    near = clearing_tilt(scan(3.0), path, D, 10.0)
    assert near.uncleared.all() and (near.clearance_mm < 0).all()


def test_clearing_tilt_beyond_the_cone_where_the_cone_cannot_clear():
    """A wall 3 mm beside the stroke, which no direction inside the 10 deg cone clears (the unit test above):
    with ``wide_deg`` the tilt goes beyond the cone, only as far as it must, away from the wall; every waypoint
    clears (the clearance recomputed from scratch), the cone's axis turns with the nozzle so the nozzle stays
    the usable cone (9 deg) inside it; a wall the cone clears (6 mm) is cleared inside it as before, axes as
    the normals (mm, deg)."""
    from jaxplan.robot.collision import tool_clearance
    from jaxplan.robot.tilt import clearing_tilt

    path, cloud = canon.wall_stroke(3.0)
    D = np.tile([0.0, 0, -1], (len(path), 1))
    inside = clearing_tilt(cloud, path, D, 10.0)
    assert inside.uncleared.all() and not inside.beyond.any()
    ct = clearing_tilt(cloud, path, D, 10.0, wide_deg=40.0)
    assert not ct.uncleared.any() and ct.beyond.all()
    again = tool_clearance(cloud, path.points, ct.directions).clearance_mm
    assert (again > 0).all() and np.allclose(again, ct.clearance_mm)
    ang = np.degrees(np.arccos(np.clip(-ct.directions[:, 2], -1, 1)))
    assert (ang > 10.0).all() and (ang <= 40.0 + 1e-9).all()
    assert (ct.directions[:, 0] > 0).all()  # the tool leans away from the wall at +x
    to_axis = np.degrees(np.arccos(np.clip(np.sum(-ct.directions * ct.axes, axis=1), -1, 1)))
    np.testing.assert_allclose(to_axis, 9.0, atol=1e-6)
    # the least tilt beyond the usable cone that clears: one step (2.5 deg) less does not, at any azimuth
    for i in range(len(path)):
        t = np.radians(ang[i] - 2.5)
        phi = np.radians(np.arange(0, 360, 5.0))
        C = -np.c_[np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.full(len(phi), np.cos(t))]
        assert (tool_clearance(cloud, np.repeat(path.points[i:i + 1], len(C), 0), C).clearance_mm < 0).all()
    path6, cloud6 = canon.wall_stroke(6.0)
    ct6 = clearing_tilt(cloud6, path6, D, 10.0, wide_deg=40.0)
    assert not ct6.uncleared.any() and not ct6.beyond.any() and np.array_equal(ct6.axes, path6.normals)
    assert np.array_equal(ct6.directions, clearing_tilt(cloud6, path6, D, 10.0).directions)


def test_the_ik_holds_the_clearing_tilt_where_the_exact_direction_fails_first():
    """The wall 3 mm beside the stroke, placed in the base frame: the clearing tilt turns the nozzle beyond the
    cone, clear of the wall. The IK started far from the solution (every joint 0.6 rad off) with 4 iterations
    a pass does not reach the tilted direction exactly, so it solves again with the axis relaxed. Unheld (the
    cone's whole 9.8 deg around its axis) the reached nozzle stops inside the cone several degrees off the tilt
    and the tool comes into the wall; ``held`` (the tilted waypoints) keeps the reached nozzle within
    :data:`~jaxplan.robot.ik.HOLD_RAD` of the tilt and the tool clear of the wall at every waypoint, all
    converged (mm, deg)."""
    from jaxplan.robot import api
    from jaxplan.robot.collision import tool_clearance
    from jaxplan.robot.ik import HOLD_RAD, solve_path
    from jaxplan.robot.placement import place_path
    from jaxplan.robot.tilt import clearing_tilt

    path, cloud = canon.wall_stroke(3.0)
    s = api.setup(path)
    M = s.placement.matrix
    pb, cl = place_path(path, s.placement), cloud @ M[:3, :3].T + M[:3, 3]
    ct = clearing_tilt(cl, pb, -pb.normals, 10.0, wide_deg=40.0)
    assert ct.tilted.all() and ct.beyond.all() and not ct.uncleared.any()
    kw = dict(normals=ct.axes, stroke=pb.stroke)
    exact = solve_path(s.arm, s.tcp_mm, pb.points, ct.directions, np.radians(10.0), **kw)
    assert exact.result.converged.all()
    for held in (None, ct.tilted):
        r = solve_path(s.arm, s.tcp_mm, pb.points, ct.directions, np.radians(10.0), q_init=exact.result.q + 0.6,
                       max_iter=4, held=held, **kw).result
        z = r.tcp[:, :3, 2]
        off = np.degrees(np.arccos(np.clip(np.sum(z * ct.directions, axis=1), -1, 1)))
        c = tool_clearance(cl, pb.points, z).clearance_mm
        assert r.converged.all()
        if held is None:  # the old behaviour: the whole cone, the tool in the wall
            assert off.max() > 3.0 and (c < 0).any()
        else:
            assert off.max() <= np.degrees(HOLD_RAD) + 0.05 and (c > 0).all()


def test_plain_kinematics_is_the_general_loop_bit_for_bit():
    """The iiwa's kinematics on separate batch vectors (joints about z, fixed transforms signed permutations)
    give the general loop's TCP poses and Jacobians bit for bit, and pytorch-kinematics' to 1e-12."""
    import torch

    from jaxplan.robot.ik import as_tensor as _t
    from jaxplan.robot.kin import PLAIN_MIN_BATCH, SerialKinematics, for_arm

    fast = for_arm(ARM)
    assert fast.plain  # the shipped iiwa takes the fast path (from PLAIN_MIN_BATCH targets on)
    general = SerialKinematics(ARM)
    general.plain, general.about_z = False, [False] * general.n
    general.cols, general.shift = [None] * general.n, [None] * general.n
    tcp = _t(TCP).clone()
    tcp[:3, 3] /= 1000.0
    q = _t(ARM.lower + (ARM.upper - ARM.lower) * np.random.default_rng(4).random((PLAIN_MIN_BATCH + 3, 7)))
    T, J = fast.pose_and_jacobian(q, tcp)
    Tg, Jg = general.pose_and_jacobian(q, tcp)
    assert torch.equal(T, Tg) and torch.equal(J, Jg)
    assert fast.pose_and_jacobian(q, tcp, need_jacobian=False)[1] is None


def test_dls_step_is_the_pseudo_inverse_step():
    """The DLS step (an unrolled Cholesky solve, no pseudo-inverse formed) is ``J^+ e + (I - J^+ J) g`` with
    ``J^+ = J^T (J J^T + lambda^2 I)^-1`` to rounding, and spd_solve is torch's solve."""
    import torch

    from jaxplan.robot.dls import SOLVE_MIN_BATCH, spd_solve
    from jaxplan.robot.ik import _dls_step

    g = torch.Generator().manual_seed(5)
    B, dt = SOLVE_MIN_BATCH + 11, torch.float64
    q = (torch.rand((B, 7), generator=g, dtype=dt) - 0.5) * 3
    Jt = torch.randn((B, 5, 7), generator=g, dtype=dt) * 0.3
    e = torch.randn((B, 5), generator=g, dtype=dt) * 1e-2
    qr = q + 0.05 * torch.randn((B, 7), generator=g, dtype=dt)
    lo, hi = torch.as_tensor(ARM.lower), torch.as_tensor(ARM.upper)
    zone, damping, lm, null_gain, limit_gain, max_step = 0.2, 1e-3, 0.1, 0.3, 0.5, 0.3
    lam2 = damping ** 2 + lm * (e * e).sum(1)
    A = Jt @ Jt.transpose(1, 2) + lam2.view(B, 1, 1) * torch.eye(5, dtype=dt)
    Jp = Jt.transpose(1, 2) @ torch.linalg.inv(A)
    gv = -null_gain * (q - qr) + limit_gain * (torch.clamp(zone - (q - lo), min=0)
                                                - torch.clamp(zone - (hi - q), min=0)) / zone
    dq = (Jp @ e.unsqueeze(-1)).squeeze(-1) + ((torch.eye(7, dtype=dt) - Jp @ Jt) @ gv.unsqueeze(-1)).squeeze(-1)
    ref = torch.minimum(torch.maximum(q + dq / torch.clamp(dq.abs().amax(1, keepdim=True) / max_step, min=1.0), lo), hi)
    new = _dls_step(q, Jt, e, qr, lo, hi, zone, damping, lm, null_gain, limit_gain, max_step)
    np.testing.assert_allclose(new.numpy(), ref.numpy(), rtol=0, atol=1e-12)
    small = _dls_step(q[:9], Jt[:9], e[:9], qr[:9], lo, hi, zone, damping, lm, null_gain, limit_gain, max_step)
    assert torch.equal(small, ref[:9])  # a small batch: the formula as it reads, bit for bit
    b = torch.randn((5, B), generator=g, dtype=dt)
    y = spd_solve(Jt.permute(1, 2, 0).contiguous(), lam2, b)
    np.testing.assert_allclose(y.T.numpy(), torch.linalg.solve(A, b.T).numpy(), rtol=1e-10, atol=1e-12)


def test_export_reports_its_stage_times():
    """report.json's check_time_s: the export's stages in seconds, summing to its wall time."""
    import time

    from jaxplan.robot import RobotConfig, export_toolpath

    path = cap_zigzag(half=4.0, line=4.0, step=2.0)
    t0 = time.perf_counter()
    ex = export_toolpath(path, RobotConfig(speed_mm_s=4.0))
    wall = time.perf_counter() - t0
    st = ex.meta["check_time_s"]
    parts = ("resample", "tilt", "ik", "travel_ik", "clearance", "timing", "other")
    assert set(parts) | {"collision", "refine_rounds", "total"} <= set(st)
    assert all(st[k] >= 0 for k in parts) and isinstance(st["refine_rounds"], list)
    assert st["collision"] == pytest.approx(st["tilt"] + st["clearance"], abs=2e-3)
    assert sum(st[k] for k in parts) + sum(st["refine_rounds"]) == pytest.approx(st["total"], abs=0.01)
    assert st["total"] == pytest.approx(wall, rel=0.05, abs=0.05)
    assert st["ik"] + st["timing"] > 0.5 * st["total"]  # the path IK and toppra: most of a small export's time


def test_the_kinematics_run_on_one_torch_thread_and_restore_the_count(monkeypatch):
    """The robot's torch work (TCP poses and Jacobians, the travel chains' DLS, the link capsules' placement) runs
    on one intra-op thread whatever the caller's count (two busy threads make its small products many times slower
    on a loaded machine), and the caller's count is restored after."""
    import torch

    from jaxplan.robot import links, travel
    from jaxplan.robot.kin import SerialKinematics

    seen = []
    pose = SerialKinematics.pose_and_jacobian
    fk_all = type(ARM).fk_all
    monkeypatch.setattr(SerialKinematics, "pose_and_jacobian",
                        lambda self, *a, **k: seen.append(torch.get_num_threads()) or pose(self, *a, **k))
    monkeypatch.setattr(type(ARM), "fk_all", lambda self, q: seen.append(torch.get_num_threads()) or fk_all(self, q))
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        q = ARM.mid()[None]
        T = travel.tcp_poses(ARM, TCP, q)
        travel.solve_chains(ARM, TCP, q, [(T[:, :3, 3] + [1.0, 0.0, 0.0], T[:, :3, :3])], iters=2)
        links.capsules_at(ARM, q)
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(n)
    assert seen and set(seen) == {1} and after == 2


@pytest.mark.parametrize("limit_gain", [0.0, 0.02])
def test_the_small_batch_travel_chains_are_the_torch_paths_bits(monkeypatch, limit_gain):
    """The travel chains of a few moves (:mod:`jaxplan.robot.smallkin`: floats and numpy in torch's order of
    operations) give the joints and errors of the torch path bit for bit, with and without the self-motion off the
    limits: chains that converge, one that cannot (out of reach), one starting near a joint limit."""
    from jaxplan.robot import smallkin, travel

    rng = np.random.default_rng(5)
    q0 = np.stack([ARM.mid(), ARM.mid() + 0.3, np.minimum(ARM.mid() + 1.0, ARM.upper - 0.05)])
    T = travel.tcp_poses(ARM, TCP, q0)
    targets = []
    for b, n in enumerate((6, 4, 5)):
        P = T[b, :3, 3] + np.cumsum(rng.normal(0.0, 0.8, (n, 3)), axis=0)
        if b == 1:
            P[-1] += 5000.0  # out of reach: all 40 iterations, unconverged
        targets.append((P, np.repeat(T[b, None, :3, :3], n, axis=0)))
    small = travel.solve_chains(ARM, TCP, q0, targets, limit_gain=limit_gain)
    monkeypatch.setattr(smallkin, "SMALL_MAX_BATCH", 0)
    big = travel.solve_chains(ARM, TCP, q0, targets, limit_gain=limit_gain)
    assert [np.array_equal(a, b) for x, y in zip(small, big) for a, b in zip(x, y)] == [True] * 9
    assert small[1][1][-1] > 1000.0 and small[1][0][0] < 1e-3  # the far target unreached, the first reached
