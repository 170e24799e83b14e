"""Collision checks of the export (issue 34 item 3): the arm's links against the scan, the deposited beads of
a multi-layer path, and the travel moves (mm)."""

import numpy as np
import pytest

pytest.importorskip("torch")

from jaxplan.toolpath import ToolPath  # noqa: E402

import clouds as canon  # noqa: E402  (tests/clouds.py: the wall scene)


def _stroke(x0, y0, x1, y1, z=0.0, n=11):
    t = np.linspace(0, 1, n)
    return np.c_[x0 + t * (x1 - x0), y0 + t * (y1 - y0), np.full(n, z)]


def _path(strokes, layers, beads, width=1.0):
    """A ToolPath of straight strokes (mm, normals +z) with per-stroke layer and bead height (0 at each start)."""
    P = np.vstack(strokes)
    st = np.concatenate([np.full(len(s), k) for k, s in enumerate(strokes)])
    lay = np.concatenate([np.full(len(s), la) for s, la in zip(strokes, layers)])
    b = np.concatenate([np.r_[0.0, np.full(len(s) - 1, h)] for s, h in zip(strokes, beads)])
    return ToolPath(P, np.tile([0.0, 0.0, 1.0], (len(P), 1)), lay, st.copy(), st, {"bead_width": width}, None, b)


def _seg_dist(p, a, b):
    """Exact distances (P,) from points p to the segment a-b."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def test_a_tall_obstacle_beside_the_forearm_names_the_link():
    """A pillar of scan points standing 15 mm inside the forearm's capsule, far from the tool: the export
    refuses naming the arm link; with collisions allowed the reported link and clearance are the exact
    capsule distances of the pillar (point-to-segment minus radius), the tool is clear."""
    from jaxplan.robot import api
    from jaxplan.robot.arm import load_arm
    from jaxplan.robot.links import capsules_at, link_capsules

    arm = load_arm()
    path = ToolPath(_stroke(0, -5, 0, 5), np.tile([0.0, 0, 1], (11, 1)), np.zeros(11, int), np.zeros(11, int),
                    np.zeros(11, int))
    floor = np.c_[np.meshgrid(np.arange(-10, 10.1, 1.0), np.arange(-10, 10.1, 1.0))[0].ravel(),
                  np.meshgrid(np.arange(-10, 10.1, 1.0), np.arange(-10, 10.1, 1.0))[1].ravel(), np.zeros(441)]
    ex0 = api.export_toolpath(path, arm=arm, cloud_points=floor)
    assert ex0.clearance["collisions"] == [] and (ex0.clearance["clearance"]["links_mm"] or np.inf) > 20
    caps = link_capsules(arm)
    c5 = caps.link.index("iiwa_link_5")
    M = ex0.setup.placement.matrix
    a, b = capsules_at(arm, ex0.check.q[5:6])
    a5, b5 = a[0, c5], b[0, c5]
    mid = 0.5 * (a5 + b5)
    u = np.cross(b5 - a5, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)  # horizontal, perpendicular to the forearm
    foot = mid + (caps.radius[c5] - 15.0) * u
    col = np.c_[np.full(200, foot[0]), np.full(200, foot[1]), foot[2] + np.linspace(-40, 40, 200)]  # base frame
    cloud = np.r_[floor, (col - M[:3, 3]) @ M[:3, :3]]  # into path coordinates
    with pytest.raises(api.RefusedError, match=r"the arm hits the scan .*iiwa_link_5"):
        api.export_toolpath(path, arm=arm, cloud_points=cloud)
    ex = api.export_toolpath(path, arm=arm, cloud_points=cloud, allow_collisions=True)
    cols = [c for c in ex.clearance["collisions"] if not c["lifted"]]
    assert cols and {c["link"] for c in cols} == {"iiwa_link_5"} and all(c["obstacle"] == "scan" for c in cols)
    a, b = capsules_at(arm, ex.check.q)
    for c in cols:
        i = c["index"]
        truth = _seg_dist(col, a[i, c5], b[i, c5]).min() - caps.radius[c5]
        assert truth < 0 and c["clearance_mm"] == pytest.approx(truth, abs=0.2)
    assert ex.clearance["clearance"]["tool_mm"] > 0  # the tool itself is clear of the floor


def test_second_layer_over_the_first_and_a_planted_bead():
    """Layer 2 crosses over layer 1's bead: the tip may touch it, the needle beyond its tip and the barrel
    clear it (the closest obstacle at the crossing is the bead, within the tip exclusion's reach), no
    collision, every travel move reached without a jump. A tall bead planted in layer 1 3 mm beside layer
    2's stroke is in the barrel's way: with the tilt kept inside the cone (``clear_cone_deg`` 0; at the default
    the tilt beyond the cone clears the waypoints there) refused as a collision with the deposited beads; the
    same bead printed after layer 2 is not there yet when layer 2 passes: no collision at layer 2."""
    from jaxplan.robot import api
    from jaxplan.robot.collision import TIP_EXCLUDE_MM
    from jaxplan.robot.config import RobotConfig

    l1 = _stroke(0, -5, 0, 5, 0.0)
    l2 = _stroke(-5, 0, 5, 0, 1.0)  # on top of layer 1's bead (h = 1 mm)
    ex = api.export_toolpath(_path([l1, l2], [1, 2], [1.0, 1.0]))
    cl = ex.clearance
    assert cl["collisions"] == [] and cl["min_clearance_mm"] > 0
    assert cl["obstacles"]["bead_points"] > 0 and cl["obstacles"]["scan_points"] == 0
    # at the crossing (layer 2's middle waypoint) the closest obstacle is layer 1's bead, just beyond the tip
    from jaxplan.robot.collision import tool_clearance

    pb, R = ex.path, ex.rotations
    i = int(np.argmin(np.linalg.norm(pb.points - pb.points[pb.layer == 2].mean(axis=0), axis=1)))
    from jaxplan.robot.collision import Beads

    beads = Beads(pb, 1.0)
    c = tool_clearance(None, pb.points[i:i + 1], R[i:i + 1, :, 2], beads=beads, deposit_mm=beads.G[i:i + 1])
    assert c.obstacle[0] == "bead" and 0 < c.clearance_mm[0] < TIP_EXCLUDE_MM
    assert c.per_part[0, list(c.names).index("barrel")] > 10  # the barrel far above the bead
    tr = ex.travel.summary(ex.config.jump_bound_deg)
    assert tr["n_moves"] == 3 and tr["n_unreached"] == 0 and tr["n_jumps"] == 0  # approach, 1 travel, retract
    # a bead wall 40 mm high, 3 mm beside layer 2's stroke, printed in layer 1
    wall = _stroke(-5, 3, 5, 3, 0.0)
    inside = RobotConfig(clear_cone_deg=0.0)
    with pytest.raises(api.RefusedError, match=r"hits the deposited beads .*(barrel|hub)"):
        api.export_toolpath(_path([l1, wall, l2], [1, 1, 2], [1.0, 40.0, 1.0]), inside)
    ex2 = api.export_toolpath(_path([l1, wall, l2], [1, 1, 2], [1.0, 40.0, 1.0]), inside, allow_collisions=True)
    cols = [c for c in ex2.clearance["collisions"] if not c["lifted"]]
    assert cols and all(c["obstacle"] == "bead" and c["clearance_mm"] < 0 for c in cols)
    on2 = [c for c in cols if ex2.path.layer[c["index"]] == 2]
    assert on2 and {c["link"] for c in on2} <= {"barrel", "hub", "holder"}
    assert all(ex2.path.stroke[c["index"]] == 1 for c in cols if c not in on2)  # else only the tall bead's own
    # stroke, over its earlier part (beyond its own bead)
    # the same wall printed after layer 2: not deposited when layer 2 passes
    ex3 = api.export_toolpath(_path([l1, l2, wall], [1, 2, 3], [1.0, 1.0, 40.0]), inside, allow_collisions=True)
    assert not [c for c in ex3.clearance["collisions"] if not c["lifted"] and ex3.path.layer[c["index"]] == 2]


def test_a_post_between_two_strokes_is_hit_by_the_travel_move(monkeypatch):
    """Two strokes 20 mm apart and a post between them: the waypoints clear it. A post 20 mm high: the travel move
    (lifted 5 mm, straight across; tried again at 10 and 15 mm) runs into it, so it is routed over the post through
    a via pose (:mod:`jaxplan.robot.via`), which clears it (the G-code's block says so). A post 100 mm high, above
    every via height: the move is planned in the joints round it (:mod:`jaxplan.robot.jointroute`), which clears
    it; where no joint route is found either, the move is reported as hit and the export refused. A post 8 mm high
    is cleared by the move lifted 10 mm (the G-code lifts it so)."""
    from jaxplan.robot import api

    s1, s2 = _stroke(-10, -5, -10, 5), _stroke(10, 5, 10, -5)
    path = ToolPath(np.r_[s1, s2], np.tile([0.0, 0, 1], (22, 1)), np.zeros(22, int), np.r_[np.zeros(11, int),
                    np.ones(11, int)], np.r_[np.zeros(11, int), np.ones(11, int)])
    g = np.arange(-20, 20.1, 0.5)
    X, Y = np.meshgrid(g, g)
    floor = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]

    def post(h):
        zz = np.arange(0.25, h + 0.01, 0.25)
        return np.c_[np.zeros(len(zz) * 21), np.repeat(np.linspace(-5, 5, 21), len(zz)), np.tile(zz, 21)]

    assert api.export_toolpath(path, cloud_points=floor).clearance["collisions"] == []
    ex = api.export_toolpath(path, cloud_points=np.r_[floor, post(20.0)])
    m = [m for m in ex.travel.moves if m["kind"] == "travel"][0]
    assert ex.clearance["collisions"] == [] and m.get("via_mm") is not None and m["via_mm"] > 20.0 - 5.0
    assert ex.clearance["min_clearance_mm"] > 0 and "; via pose" in ex.gcode().split("; travel 1")[1]
    ex = api.export_toolpath(path, cloud_points=np.r_[floor, post(100.0)])  # no via height clears: round it
    m = [m for m in ex.travel.moves if m["kind"] == "travel"][0]
    assert ex.clearance["collisions"] == [] and m["solved"] == "joint route" and m.get("via_mm") is None
    assert ex.clearance["min_clearance_mm"] > 0 and "; posture change" in ex.gcode().split("; travel 1")[1]
    from jaxplan.robot import jointroute

    with monkeypatch.context() as mp:  # no route in the joints either: the move stays hit, the export refused
        mp.setattr(jointroute, "joint_path", lambda *a, **k: None)
        with pytest.raises(api.RefusedError, match=r"travel 1 from waypoint #10"):
            api.export_toolpath(path, cloud_points=np.r_[floor, post(100.0)])
    low = np.r_[floor, post(8.0)]
    ex = api.export_toolpath(path, cloud_points=low)
    m = [m for m in ex.travel.moves if m["kind"] == "travel"][0]
    assert ex.clearance["collisions"] == [] and m["lift_mm"] == pytest.approx(10.0) and m["reached"]
    assert m.get("via_mm") is None
    z = [float(t[1:]) for ln in ex.gcode().split("; travel 1")[1].splitlines()[1:3] for t in ln.split() if t[0] == "Z"]
    np.testing.assert_allclose(z, ex.path.points[10, 2] + 10.0, atol=1e-3)


def test_a_travel_move_out_of_reach_at_its_lift_is_lifted_less():
    """Two strokes at the edge of the iiwa's reach (the wrist 819.68 mm from the shoulder, the elbow almost
    straight, the nozzle down): lifted 5 mm (the travel clearance) the wrist would be beyond reach, so the travel
    move is solved again at a lower lift (:data:`~jaxplan.robot.travel.OTHER_LIFTS`): every sample of it is
    reached (the TCP within 0.1 mm and 0.05 deg), its lift is recorded, and the G-code's travel block lifts by
    exactly that; a move that the arm reaches at its lift keeps it (and the G-code is the default one)."""
    import math

    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import load_arm
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import solve_path
    from jaxplan.robot.tcp import default_tcp

    ARM, TCP = load_arm(), default_tcp()

    def run(x):
        y = np.array([-2.0, -1.5, -1.0, 1.0, 1.5, 2.0])
        P = np.c_[np.full(6, x), y, np.full(6, 134.0)]
        N = np.tile([0, 0, 1.0], (6, 1))
        st = np.r_[0, 0, 0, 1, 1, 1]
        tp = ToolPath(P, N, np.zeros(6, int), st, st)
        pik = solve_path(ARM, TCP, P, -N, math.radians(10), stroke=st, normals=N)
        assert pik.result.converged.all()
        R = pik.result.tcp[:, :3, :3]
        return tp, R, TR.travel_moves(ARM, TCP, tp, pik.result.q, R, pik.result.converged, 5.0, 0.1)

    def travel_z(g):
        block = g.split("; travel 1")[1].split("G1")[0]
        return [float(t[1:]) for ln in block.splitlines() if ln.startswith("G0") for t in ln.split() if t[0] == "Z"]

    tp, R, tr = run(819.68)
    m = [m for m in tr.moves if m["kind"] == "travel"][0]
    assert m["reached"] and m["lift_mm"] < 5.0 and m["lift_changed"]
    assert tr.reached[tr.move == tr.moves.index(m)].all()
    z = travel_z(gcode_text(tp, R, np.ones(6, bool), 5.0, 5.0, 0.41, 1.0, None, 5.0, travel_lift_mm=tr.lifts()))
    np.testing.assert_allclose(z[:2], 134.0 + m["lift_mm"], atol=1e-3)  # lifted, across; then down onto the stroke
    tp, R, tr = run(819.55)
    m = [m for m in tr.moves if m["kind"] == "travel"][0]
    assert m["reached"] and m["lift_mm"] == 5.0 and not tr.lifts()
    np.testing.assert_allclose(travel_z(gcode_text(tp, R, np.ones(6, bool), 5.0, 5.0, 0.41, 1.0, None, 5.0))[:2],
                               139.0, atol=1e-3)


def test_bead_queries_equal_brute_force():
    """Beads.nearest (the dyadic blocks of the deposited prefix, the partial block filtered) equals the brute-force
    nearest bead deposited before each query's own bead, tip exclusion included, on a 4-layer zigzag."""
    from jaxplan.robot.collision import Beads

    strokes, layers, beads = [], [], []
    for la in range(4):
        for k in range(6):
            y = -5 + 2 * k
            strokes.append(_stroke(-8, y, 8, y + 1, la * 0.8, n=17) if k % 2 == 0
                           else _stroke(8, y, -8, y + 1, la * 0.8, n=17))
            layers.append(la + 1)
            beads.append(0.8)
    path = _path(strokes, layers, beads, width=1.0)
    Bd = Beads(path, 1.0, sub_block=64)  # small blocks: many levels of the decomposition run
    rng = np.random.default_rng(3)
    w = rng.integers(0, len(path), 300)
    tips = path.points[w]
    Q = tips + rng.normal(0, 1.5, (300, 3)) + [0, 0, 1.0]
    got = Bd.nearest(Q, Bd.G[w], tips, 1.0, bound=np.inf)
    ok = Bd.g[None, :] <= (Bd.G[w] - Bd.own_mm)[:, None]
    ok &= np.linalg.norm(Bd.points[None] - tips[:, None], axis=2) >= 1.0
    d = np.where(ok, np.linalg.norm(Bd.points[None] - Q[:, None], axis=2), np.inf).min(axis=1)
    assert len(Bd) > 64 * Bd.sub_block and np.isfinite(d).sum() > 200
    np.testing.assert_allclose(got, d, rtol=0, atol=1e-9)


def test_the_tip_rides_at_the_top_of_its_bead_and_over_a_ring_closing_on_itself():
    """A closed square ring (10 mm sides, waypoints 1 mm apart, one stroke, layer height 1 mm in its meta)
    whose first segment lays a 2 mm bead and the rest 1 mm: the tip stands 1 mm (the layer height) off the print
    surface along the normal, in the G-code too, and where the ring closes over its start it rides over the start
    bead (a plan for parabolic beads, its sidecar's ``deposition.bead_model``: 1.5 x 2 mm high at its middle)
    plus its own: no collision, with or without the clearing tilt. With the tip held at 1 mm there too
    (``standoff_mm=1``) and the nozzle upright (no clearing tilt) the needle runs into the start bead: refused
    as a collision with the deposited beads."""
    from jaxplan.robot import api
    from jaxplan.robot.config import RobotConfig

    sides = [_stroke(0, 0, 10, 0), _stroke(10, 0, 10, 10)[1:], _stroke(10, 10, 0, 10)[1:], _stroke(0, 10, 0, 0)[1:]]
    P = np.vstack(sides)
    n = len(P)
    bead = np.r_[0.0, 2.0, np.full(n - 2, 1.0)]
    ring = ToolPath(P, np.tile([0.0, 0.0, 1.0], (n, 1)), np.ones(n, int), np.zeros(n, int), np.zeros(n, int),
                    {"bead_width": 1.0, "layer_height": 1.0, "deposition": {"bead_model": "parabolic"}}, None, bead)
    ex = api.export_toolpath(ring, clear_tilt=False)
    assert ex.clearance["collisions"] == [] and ex.clearance["min_clearance_mm"] > 0
    up = ex.path.points - ex.surface.points
    s = np.einsum("ij,ij->i", up, ex.surface.normals)
    np.testing.assert_allclose(np.linalg.norm(up - s[:, None] * ex.surface.normals, axis=1), 0.0, atol=1e-9)
    end = np.flatnonzero(np.linalg.norm(ex.surface.points - ex.surface.points[0], axis=1) < 1e-6)
    assert list(end) == [0, len(ex.path) - 1]
    np.testing.assert_allclose(s[:-1], 1.0, atol=1e-9)
    assert 1.5 * 2.0 * 0.9 + 1.0 <= s[-1] <= 1.5 * 2.0 + 1.0 + 1e-9  # over the start bead's top, plus its own
    assert ex.meta["standoff_mm"] == {"base": 1.0, "max": round(float(s[-1]), 4), "n_raised": 1}
    z = [float(t[1:]) for ln in ex.gcode().splitlines() if ln.startswith("G1 X") for t in ln.split() if t[0] == "Z"]
    np.testing.assert_allclose(z, ex.path.points[1:, 2], atol=1e-4)
    with pytest.raises(api.RefusedError, match=r"the tool hits the deposited beads .*needle"):
        api.export_toolpath(ring, RobotConfig(standoff_mm=1.0), clear_tilt=False)


def test_the_stand_off_follows_the_plans_bead_model():
    """The ring of the test above planned for levelled beads (``jaxplan fill``'s default; the sidecar's
    ``deposition.bead_model``, or none given): the start bead is the rectangle 1 mm x 2 mm (its area the
    parabola's), so where the ring closes the tip rides 2 mm (its top) + 1 mm (its own bead) off the surface, not
    over a 3 mm parabola's crest; every other waypoint at the layer height; no collision. The bead model the
    check used is in the report."""
    from jaxplan.robot import api
    from jaxplan.robot.collision import Beads, bead_section

    sides = [_stroke(0, 0, 10, 0), _stroke(10, 0, 10, 10)[1:], _stroke(10, 10, 0, 10)[1:], _stroke(0, 10, 0, 0)[1:]]
    P = np.vstack(sides)
    n = len(P)
    bead = np.r_[0.0, 2.0, np.full(n - 2, 1.0)]
    for meta in ({"bead_width": 1.0, "layer_height": 1.0, "deposition": {"bead_model": "levelled"}},
                 {"metrics": {"width": 1.0, "layer_height": 1.0}}):
        ring = ToolPath(P, np.tile([0.0, 0.0, 1.0], (n, 1)), np.ones(n, int), np.zeros(n, int), np.zeros(n, int),
                        meta, None, bead)
        ex = api.export_toolpath(ring, clear_tilt=False)
        assert ex.clearance["collisions"] == [] and ex.clearance["obstacles"]["bead_model"] == "levelled"
        s = np.einsum("ij,ij->i", ex.path.points - ex.surface.points, ex.surface.normals)
        np.testing.assert_allclose(s[:-1], 1.0, atol=1e-9)
        assert abs(s[-1] - 3.0) < 0.05  # over the levelled 2 mm start bead (within a 0.25 mm point spacing's sag)
    sec = bead_section(1.0, 2.0, 0.25, "levelled")
    assert sec[:, 1].max() == pytest.approx(2.0) and abs(sec[:, 0]).max() == pytest.approx(0.5)
    par = bead_section(1.0, 2.0, 0.25, "parabolic")
    assert 2.85 <= par[:, 1].max() <= 3.0  # the crest 1.5 h, sampled along the arc
    b = Beads(ring, 1.0, model="levelled")  # the ring lies in z = 0, normals +z
    assert b.points[:, 2].max() == pytest.approx(2.0, abs=1e-9)


def test_refine_segments_halves_where_asked_and_keeps_the_material():
    """rounds.refine_segments (the export's finer sampling where the joints jump): a midpoint on the chord of each
    named printed segment, its normal the mean, stroke/layer/bead height of the segment, the bead volume (what
    the G-code extrudes) unchanged; a stroke's first waypoint (no segment into it) is not split."""
    from jaxplan.robot.rounds import refine_segments

    s1, s2 = _stroke(0, 0, 4, 0, n=5), _stroke(0, 2, 4, 2, n=5)
    tp = _path([s1, s2], [1, 2], [0.5, 1.5])
    r = refine_segments(tp, [2, 5, 7])  # 5: stroke 1's first waypoint
    assert len(r) == len(tp) + 2
    np.testing.assert_allclose(r.points[2], [1.5, 0, 0])
    np.testing.assert_allclose(r.points[r.stroke == 1][1:4], [[1, 2, 0], [1.5, 2, 0], [2, 2, 0]])
    assert r.bead_height[2] == 0.5 and r.layer[r.stroke == 1].tolist() == [2] * 6
    assert r.bead_volume_mm3(1.0) == pytest.approx(tp.bead_volume_mm3(1.0), rel=1e-12)
    assert r.n_strokes == tp.n_strokes and (r.printed == (np.diff(np.r_[-1, r.stroke]) == 0)).all()


def test_a_posture_change_between_strokes_is_a_checked_timed_joint_space_move():
    """Two strokes whose joints are solved in postures far apart (the second stroke's waypoints solved again,
    for the same 6-D TCP poses, from the first stroke's posture with the elbow swung 100 deg about the
    shoulder-wrist line: the iiwa's self-motion): the travel move between them meets with a posture change
    above the jump bound, which is a lifted joint-space move (linear in the joints, every sample within
    1 deg of the next, its TCP poses the forward kinematics of those joints, collision-checked as travel
    samples); the G-code's travel block writes its poses (more than the 3 default G0), the block's time at its
    feed is at least the joints' time along it at their speed limits, and a move with no posture change keeps
    the default 3 G0. The stop-38 code wrote only lift, across and descend here (the posture change untimed,
    unwritten, unchecked)."""
    import math

    import torch

    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import DTYPE, load_arm
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import solve_path, tcp_pose_and_jacobian
    from jaxplan.robot.tcp import default_tcp
    from jaxplan.robot.timing import accel_limits, travel_feeds
    from jaxplan.robot.trajectory import travel_lengths

    ARM, TCP = load_arm(), default_tcp()
    P, N, st, tp = canon.two_strokes()
    pik = solve_path(ARM, TCP, P, -N, math.radians(10), stroke=st, normals=N)
    assert pik.result.converged.all()
    q, T = pik.result.q.copy(), pik.result.tcp
    R = T[:, :3, :3]
    # stroke 1 again, the same TCP poses, from a swung elbow: joints 1, 3, 5 turned (a self-motion seed)
    seed = q[4] + np.radians([40.0, 0, -60.0, 0, 40.0, 0, 0])
    seed = np.clip(seed, ARM.lower, ARM.upper)
    cq, cp, cr = TR.solve_chains(ARM, TCP, seed[None], [(P[5:], R[5:])], iters=200)
    assert (cp[0] < 0.05).all() and (cr[0] < 0.05).all()
    q[5:] = cq[0]
    assert np.degrees(np.abs(q[5] - q[4]).max()) > 30.0
    tr = TR.travel_moves(ARM, TCP, tp, q, R, np.ones(10, bool), 5.0, 0.1, posture_change_deg=10.0)
    m = [m for m in tr.moves if m["kind"] == "travel"][0]
    k = np.flatnonzero(tr.move == tr.moves.index(m))
    assert m["reached"] and m["reconfigure_deg"] > 10.0 and m.get("posture_change_samples", 0) > 10
    pc = k[-m["posture_change_samples"]:]  # the posture change's samples, appended last
    assert tr.reached[pc].all() and tr.step_deg[pc].max() <= TR.STEP_DEG + 1e-9
    d = np.diff(tr.q[pc], axis=0)  # linear in the joints: equal steps
    np.testing.assert_allclose(d, np.repeat(d[:1], len(d), axis=0), atol=1e-9)
    tcp = torch.as_tensor(TCP, dtype=DTYPE).clone()
    tcp[:3, 3] /= 1000.0
    Tf = tcp_pose_and_jacobian(ARM, tcp, torch.as_tensor(tr.q[pc], dtype=DTYPE), need_jacobian=False)[0].numpy()
    np.testing.assert_allclose(tr.points[pc], Tf[:, :3, 3] * 1000.0, atol=1e-6)  # checked where the arm goes
    assert tr.summary(10.0)["n_posture_changes"] == 1
    blk = tr.blocks[5]
    assert len(blk[0]) > 3
    g = gcode_text(tp, R, np.ones(10, bool), 5.0, 5.0, 0.41, 1.0, None, 5.0, travel_blocks=tr.blocks)
    block = g.split("; travel 1")[1].split("G1")[0]
    g0 = [ln for ln in block.splitlines() if ln.startswith("G0")]
    assert len(g0) == len(blk[0]) and "; posture change" in block
    xyz = np.array([[float(t[1:]) for t in ln.split()[1:4]] for ln in g0])
    np.testing.assert_allclose(xyz, blk[0], atol=1e-3)
    L = travel_lengths(tp, 5.0)
    L[5] = tr.block_lengths(tp)[5]
    tf = travel_feeds(tp, q, np.ones(10, bool), 1000.0, L, ARM.velocity, accel_limits(ARM, 1.0)[0], tr)
    assert tf[5] < 1000.0 and L[5] / tf[5] >= m["joint_time_s"]
    q2 = pik.result.q  # the planner's own postures: no posture change, the default block
    tr2 = TR.travel_moves(ARM, TCP, tp, q2, R, np.ones(10, bool), 5.0, 0.1, posture_change_deg=10.0)
    assert len(tr2.blocks[5][0]) == 3 and tr2.summary(10.0)["n_posture_changes"] == 0


def test_the_move_across_the_long_way_round_turns_the_other_way_about_the_same_axis():
    """``travel.line_samples(..., long_way=True)`` (the move across that a meeting inside a travel move tries when the
    short turn drives a wrist joint past its limit): from R0 to R1, 150 deg apart about an axis, it turns
    210 deg about that axis the other way, in steps of at most 1 deg (and 1 mm), ending exactly at R1; the
    short way turns 150 deg. The positions are the same straight line both ways."""
    import math

    from scipy.spatial.transform import Rotation

    from jaxplan.robot import travel as TR

    ax = np.array([0.3, -0.5, 0.81])
    ax /= np.linalg.norm(ax)
    R0 = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    R1 = R0 @ Rotation.from_rotvec(math.radians(150.0) * ax).as_matrix()
    p0, p1 = np.zeros(3), np.array([30.0, 0.0, 0.0])
    for long_way, total in ((False, 150.0), (True, 210.0)):
        P, R = TR.line_samples(p0, p1, R0, R1, False, long_way)
        steps = [TR._angle_deg(a, b) for a, b in zip(np.r_[R0[None], R[:-1]], R)]
        assert max(steps) <= TR.STEP_DEG + 1e-9 and sum(steps) == pytest.approx(total, abs=1e-6)
        np.testing.assert_allclose(R[-1], R1, atol=1e-9)
        np.testing.assert_allclose(P[-1], p1, atol=1e-12)
        rel = Rotation.from_matrix(np.einsum("ji,njk->nik", R0, R)).as_rotvec()
        turn = rel @ ax  # about the same axis, signed: + the short way, - the long way
        if long_way:  # the first third turns the other way (past it the rotation vector wraps round)
            assert turn[: len(turn) // 3].max() < 0
        else:
            assert turn.min() > 0


def test_a_wall_the_cone_cannot_clear_is_cleared_beyond_it_and_exported():
    """A straight stroke on a floor with a wall 3 mm beside it (40 mm high): inside the 10 deg cone every
    direction brings the tool into the wall, so with the tilt kept inside the cone (``clear_cone_deg`` 0) the
    export is refused as a collision with the scan; at the default (``clear_cone_deg`` 40: a nozzle leaning
    beyond the cone, reported, rather than a needle in the tissue) the clearing tilt
    goes beyond the cone (the cone's axis turning with the nozzle): every waypoint reachable, no joint
    jump, no collision, positive minimum clearance, the reached nozzle leaning away from the wall beyond
    10 deg from the floor's normal and inside the cone about its moved axis (mm, deg)."""
    from jaxplan.robot import api
    from jaxplan.robot.config import RobotConfig

    path, cloud = canon.wall_stroke(3.0)
    with pytest.raises(api.RefusedError, match=r"the tool hits the scan"):
        api.export_toolpath(path, RobotConfig(clear_cone_deg=0.0), cloud_points=cloud)
    assert RobotConfig().clear_cone_deg == 40.0
    ex = api.export_toolpath(path, cloud_points=cloud)
    assert ex.check.reachable.all() and not ex.continuity.jumps.any()
    assert ex.clearance["collisions"] == [] and ex.clearance["min_clearance_mm"] > 0
    ct = ex.meta["clear_tilt"]
    assert ct["n_uncleared"] == 0 and ct["n_beyond_cone"] > 0 and 10.0 < ct["max_tilt_deg"] <= 40.0
    z = ex.check.ik.result.tcp[:, :3, 2]  # the nozzle (into the tissue), in the base frame
    floor = ex.surface.normals
    beyond = np.degrees(np.arccos(np.clip(np.sum(-z * floor, axis=1), -1, 1)))
    assert beyond.max() > 10.0 and beyond.max() <= 40.0 + 1.0
    inside = np.degrees(np.arccos(np.clip(np.sum(-z * ex.check.path.normals, axis=1), -1, 1)))
    assert (inside <= 10.0 + 1e-6).all()
    wall = ex.setup.placement.matrix[:3, :3] @ np.array([1.0, 0.0, 0.0])  # towards the wall, base frame
    assert (z[np.asarray(ct["beyond_cone"])] @ wall > 0).all()  # the nozzle's tip side leans to it: the tool away


def test_a_travel_move_off_a_joint_at_its_limit_is_reached_by_the_arms_self_motion():
    """Arm wound 1's travel move 590 -> 591 at the defaults (its joints to 0.1 deg, its normals to 0.001): the
    stroke ends with joint 6 0.3 deg and joint 1 1.6 deg from their limits, and the next stroke starts 1.7 mm away
    with the nozzle turned 158 deg. Lifted along the normal, the chain that pins joint 6 at its limit stops within 15
    samples, at every lift, either way round and meeting inside; the redundant arm's self-motion moves joint 6 off its
    limit and the whole move is reached: every sample's joints inside the limits and their TCP on the sample's pose,
    no joint step above the jump bound, and the G-code's travel block written through them."""
    import torch

    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import DTYPE, load_arm
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import tcp_pose_and_jacobian
    from jaxplan.robot.tcp import default_tcp

    ARM, TCP = load_arm(), default_tcp()
    Q = np.radians([[-168.2, -116.4, 80.2, -30.6, 66.5, 119.3, 72.7],
                    [-168.4, -116.5, 79.9, -30.1, 66.7, 119.7, 72.7],
                    [-165.7, -109.4, -28.7, 96.0, 31.9, 110.0, 131.9],
                    [-165.8, -109.4, -28.7, 96.0, 31.9, 110.0, 131.9]])
    N = np.array([[0.86, 0.286, 0.421], [0.845, 0.333, 0.419], [-0.973, 0.126, -0.193], [-0.976, 0.117, -0.186]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    tcp = torch.as_tensor(TCP, dtype=DTYPE).clone()
    tcp[:3, 3] /= 1000.0

    def fk(q):
        T = tcp_pose_and_jacobian(ARM, tcp, torch.as_tensor(q, dtype=DTYPE), need_jacobian=False)[0].numpy()
        return T[:, :3, 3] * 1000.0, T[:, :3, :3]

    P, R = fk(Q)
    st = np.r_[0, 0, 1, 1]
    tp = ToolPath(P, N, np.zeros(4, int), st, st)
    tr = TR.travel_moves(ARM, TCP, tp, Q, R, np.ones(4, bool), 5.0, 0.1, posture_change_deg=10.0)
    m = [m for m in tr.moves if m["kind"] == "travel"][0]
    k = tr.move == tr.moves.index(m)
    assert m["reached"] and tr.reached[k].all() and m["lift_mm"] >= 5.0
    assert (tr.q[k] >= ARM.lower - 1e-12).all() and (tr.q[k] <= ARM.upper + 1e-12).all()
    Pk, Rk = fk(tr.q[k])
    assert np.linalg.norm(Pk - tr.points[k], axis=1).max() < 0.1
    cos = (np.einsum("kij,kij->k", Rk, tr.rotations[k]) - 1.0) / 2.0
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.1
    assert tr.step_deg[k].max() <= 10.0 and m["max_step_deg"] <= 10.0
    g = gcode_text(tp, R, np.ones(4, bool), 5.0, 5.0, 0.41, 1.0, None, 5.0, travel_lift_mm=tr.lifts(),
                   travel_blocks=tr.blocks)
    g0 = [ln for ln in g.split("; travel 1")[1].split("G1")[0].splitlines() if ln.startswith("G0")]
    assert len(g0) == len(tr.blocks[2][0]) >= 3


def test_a_tilted_nozzle_lifts_back_along_its_own_axis():
    """Two strokes (normals +z) printed with the nozzle tilted 9 deg off the normal (as the clearing tilt leaves
    it beside an overhang) and a column of scan points 3-10 mm above the first stroke's last waypoint, on its
    normal: the waypoint's tool clears the column (its axis 3 sin 9 deg = 0.47 mm from it, more higher up), but a
    lift along the normal would slide the tilted needle through it (issue 34: arm wound 1's travel 40-43). The
    travel move lifts back along the nozzle's axis: every lift sample on that axis, the G-code's lifted G0 on it,
    and no lifted collision with the column."""
    import math

    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import load_arm
    from jaxplan.robot.collision import export_clearance
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import solve_path
    from jaxplan.robot.tcp import default_tcp

    ARM, TCP = load_arm(), default_tcp()
    y = np.array([-4.0, -3.0, -2.0, 2.0, 3.0, 4.0])
    P = np.c_[np.full(6, 600.0), y, np.full(6, 134.0)]
    N = np.tile([0, 0, 1.0], (6, 1))
    a = math.radians(9.0)
    D = np.tile([math.sin(a), 0.0, -math.cos(a)], (6, 1))  # into the tissue, 9 deg off -N
    st = np.r_[0, 0, 0, 1, 1, 1]
    tp = ToolPath(P, N, np.zeros(6, int), st, st)
    pik = solve_path(ARM, TCP, P, D, math.radians(10), stroke=st, normals=N)
    assert pik.result.converged.all()
    R = pik.result.tcp[:, :3, :3]
    ax = R[:, :, 2]
    assert np.degrees(np.arccos(np.clip(-ax @ N[0], -1, 1))).min() > 8.5  # tilted as planned
    column = P[2] + np.linspace(3.0, 10.0, 71)[:, None] * N[2]
    tr = TR.travel_moves(ARM, TCP, tp, pik.result.q, R, pik.result.converged, 5.0, 0.1)
    m = [m for m in tr.moves if m["kind"] == "travel"][0]
    assert m["reached"] and m["lift_mm"] == 5.0
    cl = export_clearance(ARM, tp, pik.result.q, R, pik.result.converged, column, travel=tr)
    assert cl["clearance"]["tool_mm"] > 0 and cl["collisions"] == []  # the waypoints clear it, and so the lift
    k = np.flatnonzero(tr.move == tr.moves.index(m))
    up = k[:5]  # the lift samples (1 mm apart) come first, from waypoint 2
    w = tr.points[up] - P[2]
    np.testing.assert_allclose(np.linalg.norm(np.cross(w, ax[2]), axis=1), 0.0, atol=1e-9)  # on the axis
    np.testing.assert_allclose(-w @ ax[2], np.arange(1.0, 6.0), atol=1e-9)
    g = gcode_text(tp, R, np.ones(6, bool), 5.0, 5.0, 0.41, 1.0, None, 5.0)
    lifted = g.split("; travel 1")[1].splitlines()[1]
    xyz = [float(t[1:]) for t in lifted.split()[1:4]]
    np.testing.assert_allclose(xyz, P[2] - 5.0 * ax[2], atol=1e-3)


def test_a_posture_change_that_swings_a_link_through_the_scan_is_done_joint_by_joint():
    """The two strokes of the posture-change test, the second solved from the first's wrist flipped (joints 5 and 7
    turned 180 deg, joint 6 negated: the same TCP pose), so that the travel move's chains meet with joints 5, 6, 7
    (1-based) about 180 deg apart (issue 34: arm wound 1's travel 14), and one scan point that a link passes
    through half way through the linear posture change, clear of the waypoints, the lift, across and descent,
    and of the change done joint by joint (5, then 6 and 7: 7 alone turns the tool about its own axis, a G0 line of
    no length). The linear change hits it at every lift the export tries; the export's travel stage does the change
    joint by joint instead: no collision, every sample's joints inside the limits, joint 5 moving alone, then 6 and
    7, its TCP the forward kinematics of its joints; the G-code block writes each piece's end pose, and its G0 feeds
    give each piece at least its rest-to-rest time."""
    import math
    from types import SimpleNamespace

    import torch

    from jaxplan.robot import api
    from jaxplan.robot import posture as PO
    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import DTYPE, load_arm
    from jaxplan.robot.collision import DEFAULT_TOOL, export_clearance
    from jaxplan.robot.config import RobotConfig
    from jaxplan.robot.ik import solve_path, tcp_pose_and_jacobian
    from jaxplan.robot.links import capsules_at, link_capsules
    from jaxplan.robot.tcp import default_tcp
    from jaxplan.robot.timing import SAFETY, accel_limits, posture_feeds, ptp_time

    ARM, TCP = load_arm(), default_tcp()
    P, N, st, tp = canon.two_strokes()
    pik = solve_path(ARM, TCP, P, -N, math.radians(10), stroke=st, normals=N)
    q, T = pik.result.q.copy(), pik.result.tcp
    R = T[:, :3, :3]
    seed = q[4] * np.r_[1, 1, 1, 1, 1, -1, 1] - np.pi * np.sign(q[4]) * np.r_[0, 0, 0, 0, 1, 0, 1]  # the wrist flipped
    q[5:] = TR.solve_chains(ARM, TCP, seed[None], [(P[5:], R[5:])], iters=200)[0][0]
    ok = np.ones(10, bool)
    tr = TR.travel_moves(ARM, TCP, tp, q, R, ok, 5.0, 0.1, posture_change_deg=10.0)
    m = tr.moves[1]
    qa, qb = (np.asarray(v) for v in m["posture_q"])
    assert [j for j in range(7) if math.degrees(abs(qb[j] - qa[j])) > PO.SEQUENTIAL_MIN_DEG] == [4, 5, 6]
    rows = np.flatnonzero(tr.move == 1)
    lin = tr.q[rows[-m["posture_change_samples"]:]]
    caps = link_capsules(ARM)

    def gap(X, Q):  # (n,) the least clearance (mm) of the links at joints Q from each point X
        a, b = capsules_at(ARM, Q, caps)
        ab = b - a
        w = X[:, None, None, :] - a[None]
        t = np.clip((w * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)[None], 0, 1)
        return (np.linalg.norm(w - t[..., None] * ab[None], axis=-1) - caps.radius).reshape(len(X), -1).min(axis=1)

    a, b = capsules_at(ARM, lin[len(lin) // 3: 2 * len(lin) // 3: 3], caps)  # the middle third of the change
    A = a[:, :, None, :] + np.linspace(0, 1, 5)[None, None, :, None] * (b - a)[:, :, None, :]
    ax = (b - a) / np.maximum(np.linalg.norm(b - a, axis=-1, keepdims=True), 1e-9)
    e1 = np.cross(ax, [0, 0, 1.0])
    e1 /= np.maximum(np.linalg.norm(e1, axis=-1, keepdims=True), 1e-9)
    e2 = np.cross(ax, e1)
    X = np.concatenate([(A + (f * caps.radius[None, :, None] * (math.cos(t) * e1 + math.sin(t) * e2))[:, :, None])
                        .reshape(-1, 3) for t in np.linspace(0, 2 * math.pi, 12, endpoint=False) for f in (0.6, 0.9)])
    seq = PO.sampled(ARM, TCP, PO.pieces(qa, qb, (4, 5, 6)), TR.STEP_DEG, 5)[0]
    score = np.minimum(gap(X, seq), gap(X, np.r_[q, tr.q[rows[:-len(lin)]]]))
    score[gap(X, lin) > -10.0] = -np.inf  # points the linear change passes 10 mm deep
    scan = X[int(np.argmax(score))][None]
    assert score.max() > 5.0
    assert export_clearance(ARM, tp, q, R, ok, scan, travel=tr)["collisions"]  # the linear change collides
    chk = SimpleNamespace(path=tp, q=q, reachable=ok, ik=SimpleNamespace(result=SimpleNamespace(tcp=T)))
    cfg = RobotConfig(travel_clearance_mm=5.0, pos_tol_mm=0.1, jump_bound_deg=10.0)
    trav, clear, _t, _c = api._travel_and_clearance(ARM, TCP, chk, cfg, scan, DEFAULT_TOOL, None)
    assert clear["collisions"] == [] and clear["min_clearance_mm"] > 0
    m = trav.moves[1]
    assert m["reached"] and m["posture_joints"] == [[5], [6, 7]] and trav.summary(10.0)["n_unreached"] == 0
    Q = trav.q[np.flatnonzero(trav.move == 1)[-m["posture_change_samples"]:]]
    assert (Q >= ARM.lower - 1e-12).all() and (Q <= ARM.upper + 1e-12).all()
    moved = np.abs(np.diff(np.r_[qa[None], Q, qb[None]], axis=0)) > 1e-6
    assert {tuple(np.flatnonzero(r) + 1) for r in moved} == {(5,), (6, 7)}  # 7 alone: a turn the G-code cannot time
    tcp = torch.as_tensor(TCP, dtype=DTYPE).clone()
    tcp[:3, 3] /= 1000.0

    def fk(Q):
        return tcp_pose_and_jacobian(ARM, tcp, torch.as_tensor(Q, dtype=DTYPE), need_jacobian=False)[0].numpy()

    np.testing.assert_allclose(trav.points[np.flatnonzero(trav.move == 1)[-len(Q):]], fk(Q)[:, :3, 3] * 1000.0,
                               atol=1e-6)
    pcs = PO.merged(ARM, TCP, PO.pieces(qa, qb, (4, 5, 6)))
    ends = fk(np.stack([e for _s, e in pcs]))[:, :3, 3] * 1000.0
    assert all(np.linalg.norm(trav.blocks[5][0] - e, axis=1).min() < 1e-6 for e in ends)  # each piece's end a G0
    alim = accel_limits(ARM, cfg.joint_accel_rad_s2)[0]
    need = sum(ptp_time(e - s, SAFETY * np.asarray(ARM.velocity), SAFETY * alim) for s, e in pcs)
    assert posture_feeds(trav, tp, ARM.velocity, alim, 1e9)[5][2] >= need - 1e-6


def _fold_scene(theta_deg=50.0, fin_mm=14.0):
    """Two 3-waypoint strokes 6 mm apart on the two slopes of a tent (base frame, about 600 mm in front of the
    arm), each slope's normal ``theta_deg`` off vertical and facing away from the other, and a thin fin on the
    crest up to ``fin_mm``: a fold whose two walls face apart. ``(tp, P, N, stroke, cloud)``."""
    import math

    t = math.radians(theta_deg)
    y = np.array([-4.0, -3.0, -2.0, 2.0, 3.0, 4.0])
    x = np.r_[np.full(3, -3.0), np.full(3, 3.0)]
    P = np.c_[600.0 + x, y, np.full(6, 134.0)]
    N = np.c_[np.sign(x) * math.sin(t), np.zeros(6), np.full(6, math.cos(t))]
    st = np.r_[0, 0, 0, 1, 1, 1]
    gx, gy = np.meshgrid(np.arange(-8.0, 8.01, 0.25), np.arange(-8.0, 8.01, 0.25))
    tent = np.c_[600.0 + gx.ravel(), gy.ravel(), 134.0 + (3.0 - np.abs(gx.ravel())) * math.tan(t)]
    fz, fy = np.meshgrid(np.arange(3.0 * math.tan(t), fin_mm + 1e-9, 0.25), np.arange(-8.0, 8.01, 0.25))
    fin = np.c_[np.full(fz.size, 600.0), fy.ravel(), 134.0 + fz.ravel()]
    return ToolPath(P, N, np.zeros(6, int), st, st), P, N, st, np.r_[tent, fin]


def test_a_travel_move_over_a_fold_whose_walls_face_apart_goes_through_a_via_pose():
    """Two strokes on the two walls of a fold that face apart (lift axes 100 deg apart) and a fin on its crest: the
    straight move across between the lifted poses cuts the fin at every lift the export asks (5, 10, 15 mm);
    routed through a via pose above the fold (:mod:`jaxplan.robot.via`) every sample is reached and clears, the
    route's samples pass through the via pose, and the G-code's travel block writes its poses (lift, via, above the
    next waypoint, onto it) as checked, and a move that clears keeps its straight route."""
    import math

    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import load_arm
    from jaxplan.robot.collision import DEFAULT_TOOL, export_clearance
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import solve_path
    from jaxplan.robot.tcp import default_tcp
    from jaxplan.robot.via import via_pose, via_travel

    ARM, TCP = load_arm(), default_tcp()
    tp, P, N, st, cloud = _fold_scene()
    pik = solve_path(ARM, TCP, P, -N, math.radians(10), stroke=st, normals=N)
    assert pik.result.converged.all()
    q, R, ok = pik.result.q, pik.result.tcp[:, :3, :3], pik.result.converged
    U = TR.lift_axes(R)
    assert math.degrees(math.acos(U[2] @ U[3])) > 80.0  # the walls face apart
    for lift in (5.0, 10.0, 15.0):  # the straight move across hits the fin at every lift the export tries
        tr = TR.travel_moves(ARM, TCP, tp, q, R, ok, 5.0, 0.1, lift_mm={3: lift})
        cl = export_clearance(ARM, tp, q, R, ok, cloud, travel=tr)
        assert tr.moves[1]["reached"] and [c["move"] for c in cl["collisions"]] == ["travel 1"], lift
    tr2, done = via_travel(ARM, TCP, tp, q, R, tr, cl, cloud, DEFAULT_TOOL, None, 0.1, 10.0)
    m = tr2.moves[1]
    assert done == [1] and m["via_mm"] in (20.0, 40.0, 60.0) and m["reached"] and m["max_step_deg"] <= 10.0
    assert tr2.reached[tr2.move == 1].all() and tr2.summary(10.0)["n_via"] == 1
    cl2 = export_clearance(ARM, tp, q, R, ok, cloud, travel=tr2)
    assert cl2["collisions"] == [] and cl2["clearance"]["travel_mm"] > 0
    V, _ = via_pose(P, U, R, 2, 3, m["via_mm"])
    k = tr2.move == 1
    assert np.linalg.norm(tr2.points[k] - V, axis=1).min() < 1e-9  # the via pose is a checked sample
    X, RX = tr2.blocks[3]
    h = m["lift_mm"]  # the lift the arm reaches the move at (the export asked 15 mm)
    np.testing.assert_allclose(X[[0, 1, -2, -1]], [P[2] + h * U[2], V, P[3] + h * U[3], P[3]], atol=1e-9)
    for x in X:  # every G0 pose of the block is one of the samples checked
        assert np.linalg.norm(tr2.points[k] - x, axis=1).min() < 1e-6 or np.allclose(x, P[3])
    g = gcode_text(tp, R, ok, 5.0, 5.0, 0.41, 1.0, None, 5.0, travel_blocks=tr2.blocks, travel_via_mm=tr2.vias())
    blk = g.split("; travel 1")[1].split("\nG1")[0].splitlines()
    assert any(ln.startswith("; via pose") for ln in blk)
    xyz = np.array([[float(t[1:]) for t in ln.split()[1:4]] for ln in blk if ln.startswith("G0")])
    np.testing.assert_allclose(xyz, X, atol=1e-3)
    tr3, done3 = via_travel(ARM, TCP, tp, q, R, tr2, cl2, cloud, DEFAULT_TOOL, None, 0.1, 10.0)
    assert done3 == [] and tr3 is tr2  # a move that clears is left as it is


def test_the_joint_route_goes_round_a_wall_in_the_joints_that_the_straight_edge_crosses():
    """OMPL's RRT-Connect in the joints (:func:`jaxplan.robot.jointroute.joint_path`) on two joints with a wall
    between the ends (clearance < 0 where joint 1 is within 10 deg of 0 and joint 2 below 40 deg): the straight
    edge crosses it, the path found goes round (over 40 deg in joint 2), every edge sampled as the posture pieces
    are clears, the path starts and ends at the two ends, and the same seed gives the same path."""
    import math

    from jaxplan.robot.jointroute import edge_samples, joint_path

    def check(Q):
        return np.where((np.abs(np.degrees(Q[:, 0])) < 10.0) & (np.degrees(Q[:, 1]) < 40.0), -1.0, 1.0)

    lo, hi = np.radians([-90.0, -90.0]), np.radians([90.0, 90.0])
    qa, qb = np.radians([-30.0, 0.0]), np.radians([30.0, 0.0])
    assert (check(edge_samples(qa, qb, 1.0)) < 0).any()  # the straight edge crosses the wall
    path = joint_path(lo, hi, qa, qb, check, 1.0)
    assert path is not None and len(path) >= 3
    np.testing.assert_array_equal(path[0], qa)
    np.testing.assert_allclose(path[-1], qb, atol=1e-12)
    for a, b in zip(path[:-1], path[1:]):
        assert (check(edge_samples(a, b, 1.0)) >= 0).all()
    assert max(math.degrees(p[1]) for p in path) >= 40.0  # round the wall's end
    assert all((p >= lo).all() and (p <= hi).all() for p in path)
    again = joint_path(lo, hi, qa, qb, check, 1.0)
    assert len(again) == len(path) and all(np.array_equal(u, v) for u, v in zip(again, path))


def test_the_joint_route_is_the_same_on_every_run_and_none_where_no_route_is():
    """OMPL's RRT-Connect seeded before each plan: the wall scene of the test above planned with the seed, then with
    another seed (a different path), then with the seed again, and in a fresh process, gives the same nodes, bit for
    bit; a wall across the whole box between the two ends (no route) gives None, within the state budget."""
    import subprocess
    import sys

    from jaxplan.robot.jointroute import joint_path

    code = (
        "import numpy as np\n"
        "from jaxplan.robot.jointroute import joint_path\n"
        "def check(Q):\n"
        "    return np.where((np.abs(np.degrees(Q[:, 0])) < 10.0) & (np.degrees(Q[:, 1]) < 40.0), -1.0, 1.0)\n"
        "p = joint_path(np.radians([-90.0, -90.0]), np.radians([90.0, 90.0]), np.radians([-30.0, 0.0]),\n"
        "               np.radians([30.0, 0.0]), check, 1.0, **KW)\n"
        "print(repr([[float(v).hex() for v in q] for q in p]))\n")
    ns: dict = {"KW": {}}
    exec(code.replace("print(", "OUT = ("), ns)
    first = ns["OUT"]
    ns2: dict = {"KW": {"seed": 7}}
    exec(code.replace("print(", "OUT = ("), ns2)
    assert ns2["OUT"] != first  # the seed matters
    exec(code.replace("print(", "OUT = ("), ns)
    assert ns["OUT"] == first  # the same nodes after another seed's plan in the same process
    out = subprocess.run([sys.executable, "-c", code.replace("**KW", "")], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == first  # and in a fresh process
    assert "RRTConnect" not in out.stdout + out.stderr  # OMPL's console output silenced

    def across(Q):
        return np.where(np.abs(np.degrees(Q[:, 0])) < 10.0, -1.0, 1.0)

    lo, hi = np.radians([-90.0, -90.0]), np.radians([90.0, 90.0])
    assert joint_path(lo, hi, np.radians([-30.0, 0.0]), np.radians([30.0, 0.0]), across, 1.0) is None


def test_a_travel_move_no_via_pose_clears_is_planned_in_the_joints():
    """The fold of the via test with a roof of scan points 19 mm above it (x, y within 8 mm of the crest): the
    straight move across hits the fin and no via pose (20, 40, 60 mm, above the roof) is reached through the roof,
    so :func:`jaxplan.robot.via.via_travel` plans the lifted move in the joints (:mod:`jaxplan.robot.jointroute`):
    the straight joint edge hits too, RRT-Connect goes round; every sample is reached and clears, the block's
    ``G0`` poses are the lift, the joint route's poses at its samples' joints, the lift above the next waypoint and
    onto it, timed piece by piece, and the G-code writes them. On the code before it the move stays hit."""
    import math

    from jaxplan.robot import travel as TR
    from jaxplan.robot.arm import load_arm
    from jaxplan.robot.collision import DEFAULT_TOOL, export_clearance
    from jaxplan.robot.export import gcode_text
    from jaxplan.robot.ik import solve_path
    from jaxplan.robot.tcp import default_tcp
    from jaxplan.robot.timing import posture_feeds
    from jaxplan.robot.via import via_travel

    ARM, TCP = load_arm(), default_tcp()
    tp, P, N, st, cloud = _fold_scene()
    gx, gy = np.meshgrid(np.arange(-8.0, 8.01, 0.5), np.arange(-8.0, 8.01, 0.5))
    cloud = np.r_[cloud, np.c_[600.0 + gx.ravel(), gy.ravel(), np.full(gx.size, 153.0)]]
    pik = solve_path(ARM, TCP, P, -N, math.radians(10), stroke=st, normals=N)
    q, R, ok = pik.result.q, pik.result.tcp[:, :3, :3], pik.result.converged
    tr = TR.travel_moves(ARM, TCP, tp, q, R, ok, 5.0, 0.1, lift_mm={3: 3.75})
    cl = export_clearance(ARM, tp, q, R, ok, cloud, travel=tr)
    assert tr.moves[1]["reached"] and [c.get("move") for c in cl["collisions"]] == ["travel 1"]
    tr2, done = via_travel(ARM, TCP, tp, q, R, tr, cl, cloud, DEFAULT_TOOL, None, 0.1, 10.0)
    assert done == [1]
    m = tr2.moves[1]
    assert m["solved"] == "joint route" and m.get("via_mm") is None and m["route_nodes"] >= 3  # round, not straight
    assert m["reached"] and tr2.reached[tr2.move == 1].all() and m["max_step_deg"] <= 10.0
    assert tr2.summary(10.0)["n_joint_route"] == 1 and tr2.summary(10.0)["n_via"] == 0
    cl2 = export_clearance(ARM, tp, q, R, ok, cloud, travel=tr2)
    assert cl2["collisions"] == [] and cl2["clearance"]["travel_mm"] > 0
    X, RX = tr2.blocks[3]
    U, h = TR.lift_axes(R), m["lift_mm"]
    np.testing.assert_allclose(X[[0, -2, -1]], [P[2] + h * U[2], P[3] + h * U[3], P[3]], atol=1e-9)
    k = np.flatnonzero(tr2.move == 1)[-m["posture_change_samples"]:]  # the joint route's samples
    T = TR.tcp_poses(ARM, TCP, tr2.q[k])
    for x, r in zip(X[1:-2], RX[1:-2]):  # each of its G0 poses is the TCP at one of its samples' joints
        j = int(np.argmin(np.linalg.norm(T[:, :3, 3] - x, axis=1)))
        assert np.linalg.norm(T[j, :3, 3] - x) < 1e-9 and np.allclose(T[j, :3, :3], r, atol=1e-9)
    assert np.degrees(np.abs(np.diff(tr2.q[k], axis=0))).max() <= 1.0 + 1e-9  # sampled every 1 deg, as checked
    f, length, t = posture_feeds(tr2, tp, np.asarray(ARM.velocity), np.full(ARM.n_dof, 10.0), 50.0)[3]
    assert t > 0 and np.isfinite(f[1:-1]).all() and len(m["posture_pieces"]) == m["route_nodes"] - 1
    g = gcode_text(tp, R, ok, 5.0, 5.0, 0.41, 1.0, None, 5.0, travel_blocks=tr2.blocks)
    blk = g.split("; travel 1")[1].split("\nG1")[0].splitlines()
    assert any(ln.startswith("; posture change") for ln in blk)
    xyz = np.array([[float(t[1:]) for t in ln.split()[1:4]] for ln in blk if ln.startswith("G0")])
    np.testing.assert_allclose(xyz, X, atol=1e-3)
