"""Time-optimal parametrisation of the joint path (toppra): joint speed and acceleration limits met.

The export's nominal time stamps (:func:`jaxplan.robot.trajectory.timestamps`) move the TCP at one
constant speed, as the G-code's feed rate asks; nothing there bounds a joint's acceleration. Here the
joint path the IK solved is timed by TOPP-RA (Pham & Pham 2018, the ``toppra`` package):

* **path**: each run of printed waypoints (a stroke, or its pieces between skipped waypoints) is one
  path, parametrised by the TCP's arc length ``s`` (mm, the chords between waypoints), the joints a
  cubic spline ``q(s)`` through the IK solutions (``toppra.SplineInterpolator``, not-a-knot), with
  ``s`` itself as one more coordinate so that the TCP speed ``ds/dt`` can be bounded;
* **constraints**: ``|dq_j/dt| <= v_j`` (the URDF's joint speed limits), ``|d2q_j/dt2| <= a_j`` (the
  URDF's ``<limit acceleration=...>`` where it has one, else ``RobotConfig.joint_accel_deg_s2``:
  standard URDF has no acceleration limit, KUKA publishes none for the iiwa), and ``ds/dt <=`` the
  requested printing speed; from rest at the run's first waypoint to rest at its last;
* **gridpoints**: every waypoint and the middle of every segment; the limits are imposed at
  :data:`SAFETY` of their value, then checked at :data:`CHECKS` points inside every interval
  (:func:`_inside_ratio`), and an interval where one breaks is split and the profile computed again
  (up to :data:`REFINE_ROUNDS` rounds), so that the timed path keeps its limits between gridpoints too;
* **between runs** (travel moves, skipped waypoints): the longer of the nominal time (the Cartesian
  length at the travel speed) and the rest-to-rest joint move's time at the joint limits (trapezoidal
  speed profile of the joint that needs longest, the others synchronised).

The G-code's feeds (:func:`gcode_feeds`): the requested printing speed, lowered over the pieces of a stroke whose
joints cannot keep it (each piece one constant feed); a lifted posture change between strokes
(:func:`posture_feeds`): each of its ``G0`` lines at the time the joint-space move takes at the joints' limits.

``feasible_speed_mm_s`` is the largest *constant* printing speed at which every joint keeps both its
limits along every run (``v <= v_j / |q_j'(s)|`` and ``v <= sqrt(a_j / |q_j''(s)|)`` at every gridpoint);
``binding`` names the joint, the limit and the waypoint that set it. Where the requested speed exceeds
it, the time-optimal profile slows down there (and the export is refused unless allowed:
:func:`jaxplan.robot.api.refusal`). Units: mm, s, rad inside; degrees in the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Fraction of each limit the time-optimal profile is allowed to use (the spline between gridpoints).
SAFETY = 0.98
#: Stand-in for "no limit" (a joint speed of inf in the URDF, the TCP coordinate's acceleration).
NO_LIMIT = 1e9


@dataclass(frozen=True)
class Timing:
    """The time-optimal parametrisation of an exported joint path (module doc).

    Attributes:
      t: ``(M,)`` time of every waypoint on the time-optimal profile, s.
      speed_mm_s: ``(M,)`` TCP speed at every waypoint on it (0 at the start and end of every run), mm/s.
      print_time_s: ``t[-1]``.
      requested_speed_mm_s: the printing speed asked for.
      feasible_speed_mm_s: the largest constant printing speed meeting every joint's speed and
        acceleration limit along every run (``inf`` when nothing bounds it).
      binding: the limit that sets ``feasible_speed_mm_s`` ("" when none).
      velocity_ratio, accel_ratio: ``(M,)`` largest ``|dq/dt| / v_j`` and ``|d2q/dt2| / a_j`` at each
        waypoint when it is printed at the requested constant speed (0 off the runs).
      too_fast: waypoints where one of these exceeds 1 (the requested speed is not feasible there).
      accel_limits: ``(dof,)`` the joint acceleration limits used, rad/s^2; ``accel_source`` where from.
      limit_check_ratio: the largest joint speed or acceleration ratio to its limit found on the timed
        path (at the gridpoints' intervals' check points, :func:`_inside_ratio`): at most 1.
      profiles: per run ``(t0, gridpoints, path speed there, spline, dof)`` (:meth:`sample`).
      run_feasible_mm_s: ``(M,)`` the feasible constant speed of the run each waypoint belongs to (``inf``
        off the runs).
      segment_feasible_mm_s: ``(M,)`` the feasible constant speed on the segment into each waypoint (the
        bound at its ends and middle; ``inf`` off the runs): :func:`gcode_feeds`' pieces.
    """

    t: np.ndarray
    speed_mm_s: np.ndarray
    print_time_s: float
    requested_speed_mm_s: float
    feasible_speed_mm_s: float
    binding: str
    velocity_ratio: np.ndarray
    accel_ratio: np.ndarray
    too_fast: np.ndarray
    accel_limits: np.ndarray
    accel_source: str
    limit_check_ratio: float = 0.0
    profiles: tuple = ()
    run_feasible_mm_s: np.ndarray | None = None
    segment_feasible_mm_s: np.ndarray | None = None

    def sample(self, dt: float) -> list:
        """The timed joint path of every run sampled every ``dt`` s: a list of ``(t (K,), q (K, dof))``
        (the spline ``q(s)`` at the arc length ``s(t)`` of the time-optimal profile: constant path
        acceleration between gridpoints)."""
        out = []
        for t0, grid, sd, spline, dof in self.profiles:
            ds = np.diff(grid)
            dtk = 2.0 * ds / np.maximum(sd[1:] + sd[:-1], 1e-300)
            tg = np.r_[0.0, np.cumsum(dtk)]
            tt = np.arange(0.0, tg[-1], dt)
            k = np.clip(np.searchsorted(tg, tt, side="right") - 1, 0, len(ds) - 1)
            acc = (sd[k + 1] ** 2 - sd[k] ** 2) / (2.0 * ds[k])
            tau = tt - tg[k]
            sv = np.minimum(grid[k] + sd[k] * tau + 0.5 * acc * tau * tau, grid[k + 1])
            out.append((t0 + tt, spline(sv)[:, :dof]))
        return out

    def summary(self) -> dict:
        """JSON-ready (degrees, s, mm/s)."""
        f = self.feasible_speed_mm_s
        return {"method": "toppra (time-optimal: joint speed and acceleration limits, TCP speed <= requested, "
                          "from rest to rest on every printed run)",
                "print_time_s": round(self.print_time_s, 4),
                "requested_speed_mm_s": self.requested_speed_mm_s,
                "feasible_speed_mm_s": round(f, 4) if math.isfinite(f) else None,
                "binding_limit": self.binding,
                "max_joint_speed_ratio": round(float(self.velocity_ratio.max(initial=0.0)), 4),
                "max_joint_accel_ratio": round(float(self.accel_ratio.max(initial=0.0)), 4),
                "too_fast": [int(i) for i in self.too_fast],
                "limit_check_ratio": round(self.limit_check_ratio, 4),
                "joint_accel_limits_deg_s2": [round(math.degrees(a), 3) for a in self.accel_limits],
                "joint_accel_source": self.accel_source}


def runs(printed: np.ndarray, reachable: np.ndarray) -> list:
    """``(first, last)`` (inclusive) of every maximal run of waypoints joined by printed segments
    between reachable waypoints (a single waypoint is no run)."""
    join = printed[1:] & reachable[1:] & reachable[:-1]
    out, a = [], None
    for i, j in enumerate(join):
        if j and a is None:
            a = i
        elif not j and a is not None:
            out.append((a, i))
            a = None
    if a is not None:
        out.append((a, len(printed) - 1))
    return out


def ptp_time(dq: np.ndarray, vlim: np.ndarray, alim: np.ndarray) -> float:
    """Shortest time (s) of a rest-to-rest joint move ``dq`` (rad) with every joint at most ``vlim``
    (rad/s) and ``alim`` (rad/s^2): the slowest joint's trapezoidal (or triangular) profile."""
    d = np.abs(dq)
    tri = d <= vlim * vlim / alim  # never reaches its top speed
    t = np.where(tri, 2.0 * np.sqrt(d / alim), d / vlim + vlim / alim)
    return float(t.max(initial=0.0))


def _run_profile(s, Q, vlim, alim, speed):
    """Time-optimal profile of one run: ``(t at the waypoints, TCP speed there, v*, (j, kind, k))``."""
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    toppra.setup_logging("WARNING")
    n, dof = Q.shape
    X = np.c_[Q, s]  # the TCP arc length as one more coordinate: its speed is the TCP speed
    path = toppra.SplineInterpolator(s, X)
    grid0 = grid = np.unique(np.r_[s, 0.5 * (s[1:] + s[:-1])])
    d1 = path(grid, 1)[:, :dof]
    d2 = path(grid, 2)[:, :dof]
    with np.errstate(divide="ignore", over="ignore"):  # a joint still to a subnormal derivative: no bound (inf)
        vstar_v = np.where(np.abs(d1) > 0, vlim / np.abs(d1), np.inf)
        vstar_a = np.where(np.abs(d2) > 0, np.sqrt(alim / np.abs(d2)), np.inf)
    vs = np.minimum(vstar_v, vstar_a)
    rv = np.max(np.abs(d1) * speed / vlim, axis=1)
    ra = np.max(np.abs(d2) * speed * speed / alim, axis=1)
    k, j = np.unravel_index(int(np.argmin(vs)), vs.shape)
    vstar = float(vs[k, j])
    kind = "speed" if vstar_v[k, j] <= vstar_a[k, j] else "acceleration"
    wp = int(np.argmin(np.abs(s - grid[k])))
    vl = np.r_[np.minimum(vlim, NO_LIMIT), speed] * SAFETY
    al = np.r_[np.minimum(alim, NO_LIMIT), NO_LIMIT] * SAFETY
    cons = [constraint.JointVelocityConstraint(np.c_[-vl, vl]),
            constraint.JointAccelerationConstraint(np.c_[-al, al])]
    for r in range(REFINE_ROUNDS):
        inst = algo.TOPPRA(cons, path, gridpoints=grid, solver_wrapper="seidel")
        sd = inst.compute_parameterization(0.0, 0.0)[1]
        if sd is None or not np.all(np.isfinite(sd)):
            raise RuntimeError("toppra found no parametrisation")
        sd = np.maximum(sd, 0.0)
        inside = _inside_ratio(path, grid, sd, vlim, alim, dof)
        bad = inside > 1.0
        if not bad.any() or r == REFINE_ROUNDS - 1:
            break
        grid = np.unique(np.r_[grid, 0.5 * (grid[1:] + grid[:-1])[bad]])  # split where the limits break between
    dt = 2.0 * np.diff(grid) / np.maximum(sd[1:] + sd[:-1], 1e-300)
    tg = np.r_[0.0, np.cumsum(dt)]
    at = np.searchsorted(grid, s)
    # a waypoint's ratios at the constant requested speed: at it and at the middle of the segment into it
    at0 = np.searchsorted(grid0, s)
    before = np.r_[at0[0], at0[1:] - 1]
    vmin = vs.min(axis=1)  # the constant-speed bound at each gridpoint; a segment's: at its ends and middle
    seg_v = np.minimum(np.minimum(vmin[at0[:-1]], vmin[at0[1:]]), vmin[np.minimum(at0[:-1] + 1, len(vmin) - 1)])
    return (tg[at], sd[at], vstar, (j, kind, wp), np.maximum(rv[at0], rv[before]), np.maximum(ra[at0], ra[before]),
            (grid, sd, path), float(inside.max(initial=0.0)), seg_v)


#: Rounds of gridpoint refinement (each splits the intervals where a limit breaks between gridpoints).
REFINE_ROUNDS = 12
#: Points inside every interval where :func:`_inside_ratio` checks the limits.
CHECKS = 8


def _inside_ratio(path, grid, sd, vlim, alim, dof) -> np.ndarray:
    """``(len(grid) - 1,)`` the largest joint speed or acceleration ratio to its limit at :data:`CHECKS`
    points inside each interval of the profile (constant path acceleration between gridpoints; the
    spline's own derivatives there): toppra imposes the limits at the gridpoints only."""
    ds = np.diff(grid)
    u = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
    f = (np.arange(CHECKS) + 0.5) / CHECKS
    ss = grid[:-1, None] + f[None, :] * ds[:, None]
    x = np.maximum(sd[:-1, None] ** 2 + 2.0 * u[:, None] * (ss - grid[:-1, None]), 0.0)
    d1 = path(ss.ravel(), 1)[:, :dof].reshape(len(ds), CHECKS, dof)
    d2 = path(ss.ravel(), 2)[:, :dof].reshape(len(ds), CHECKS, dof)
    vel = np.abs(d1) * np.sqrt(x)[..., None] / vlim
    acc = np.abs(d2 * x[..., None] + d1 * u[:, None, None]) / alim
    return np.maximum(vel, acc).max(axis=(1, 2))


def time_optimal(q: np.ndarray, path, reachable: np.ndarray, speed_mm_s: float, vlim: np.ndarray,
                 alim: np.ndarray, t_nominal: np.ndarray, joint_names=None,
                 accel_source: str = "") -> Timing:
    """The :class:`Timing` of joints ``q`` (M, dof, rad) along ``path`` (the resampled tool path, mm)
    at ``speed_mm_s`` (module doc). ``vlim``, ``alim``: per joint, rad/s and rad/s^2; ``t_nominal``: the
    nominal time stamps (their differences time the moves between runs)."""
    q = np.asarray(q, np.float64)
    M, dof = q.shape
    names = joint_names or [f"joint {k + 1}" for k in range(dof)]
    vlim = np.where(np.isfinite(vlim), vlim, NO_LIMIT)
    alim = np.where(np.isfinite(alim), alim, NO_LIMIT)
    t = np.zeros(M)
    sp = np.zeros(M)
    vr, ar = np.zeros(M), np.zeros(M)
    run_v = np.full(M, math.inf)
    seg_feas = np.full(M, math.inf)
    best, why = math.inf, ""
    prev_end = None
    profiles = []
    worst_inside = 0.0
    for a, b in runs(path.printed, reachable):
        seg = np.linalg.norm(np.diff(path.points[a:b + 1], axis=0), axis=1)
        keep = np.r_[True, seg > 1e-9]  # a repeated waypoint shares its predecessor's time
        idx = np.arange(a, b + 1)[keep]
        s = np.r_[0.0, np.cumsum(seg[seg > 1e-9])]
        if prev_end is None:
            t0 = t_nominal[a] - t_nominal[0]
        else:
            t0 = t[prev_end] + _gap(q, prev_end, a, reachable, t_nominal, vlim, alim)
        _fill_gap(t, prev_end, a, t0, t_nominal)
        if len(idx) < 2:
            t[a:b + 1] = t0
            prev_end = b
            continue
        tr, sdr, vstar, (j, kind, wp), vr_i, ar_i, prof, ins, seg_v = _run_profile(s, q[idx], vlim, alim, speed_mm_s)
        seg_feas[idx[1:]] = seg_v
        for k in range(b, a, -1):  # a repeated waypoint: its (empty) segment takes the next one's bound
            if not math.isfinite(seg_feas[k]) and k < b:
                seg_feas[k] = seg_feas[k + 1]
        profiles.append((t0, *prof, dof))
        worst_inside = max(worst_inside, ins)
        full = np.interp(np.arange(a, b + 1), idx, tr)
        t[a:b + 1] = t0 + full
        sp[idx] = sdr
        run_v[a:b + 1] = vstar
        if vstar < best:
            best, why = vstar, (f"{names[j]} {kind} limit at waypoint #{idx[wp]}" if math.isfinite(vstar) else "")
        vr[idx], ar[idx] = vr_i, ar_i
        prev_end = b
    _fill_gap(t, prev_end, M, None, t_nominal)
    too = np.flatnonzero((vr > 1.0 + 1e-9) | (ar > 1.0 + 1e-9))
    return Timing(t=t, speed_mm_s=sp, print_time_s=float(t[-1]) if M else 0.0, requested_speed_mm_s=speed_mm_s,
                  feasible_speed_mm_s=best, binding=why, velocity_ratio=vr, accel_ratio=ar, too_fast=too,
                  accel_limits=alim, accel_source=accel_source, limit_check_ratio=worst_inside,
                  profiles=tuple(profiles), run_feasible_mm_s=run_v, segment_feasible_mm_s=seg_feas)


#: Segments on each side by which a stroke's slower piece reaches beyond the segments that need it
#: (:func:`gcode_feeds`): the feed changes a waypoint or two before the joints need it lower.
FEED_MARGIN_SEGMENTS = 2
#: The ratio between the feed levels of a stroke's pieces (:func:`gcode_feeds`): a piece's feed is the requested
#: speed, or its slowest segment's feasible speed, which is at most this far under the next level down.
FEED_LEVEL_RATIO = 2.0


def gcode_feeds(timing: Timing, q: np.ndarray, path, reachable: np.ndarray, vlim: np.ndarray,
                one_per_stroke: bool = False) -> np.ndarray:
    """``(M,)`` the printing speed (mm/s) of the G-code's move into each waypoint: the requested speed where the
    joints keep it, never above. Each segment's feasible constant speed is :data:`SAFETY` times the lesser of
    toppra's constant-speed bound at its ends and middle (``timing.segment_feasible_mm_s``: joint speed and
    acceleration limits on the joints' spline) and its chord's (``v_j ds / |dq_j|``: the joint speeds the
    G-code's F implies between its waypoints). On a run (a stroke, or its piece between skipped waypoints) where
    a segment cannot take the requested speed, the run is cut into pieces of one constant feed each: every
    segment's bound taken as the least within :data:`FEED_MARGIN_SEGMENTS` of it (the slower piece starts and
    ends that far beyond where it is needed), its level the requested speed divided by the least power of
    :data:`FEED_LEVEL_RATIO` at or under that bound, a piece a maximal stretch of one level, at the least bound
    inside it; so the feed changes only where the joints' bound does, by at least that ratio. The E per mm
    (:mod:`jaxplan.robot.export`) is the segment's whatever its feed. ``one_per_stroke``: the whole run at its
    slowest segment's feed (a pneumatic extruder, whose bead follows the speed: one speed per stroke)."""
    M = len(q)
    v0 = float(timing.requested_speed_mm_s)
    feed = np.full(M, v0)
    rv = timing.run_feasible_mm_s if timing.run_feasible_mm_s is not None else np.full(M, math.inf)
    sv = timing.segment_feasible_mm_s if timing.segment_feasible_mm_s is not None else rv
    vl = np.where(np.isfinite(vlim), vlim, NO_LIMIT)
    for a, b in runs(path.printed, np.asarray(reachable, bool)):
        ds = np.linalg.norm(np.diff(path.points[a:b + 1], axis=0), axis=1)
        dq = np.abs(np.diff(q[a:b + 1], axis=0))
        with np.errstate(divide="ignore", invalid="ignore"):
            chord = np.where(dq > 0, vl[None, :] * ds[:, None] / dq, math.inf).min(axis=1)
        w = np.minimum(np.minimum(chord, sv[a + 1:b + 1]), float(rv[a]) if one_per_stroke else math.inf)
        if not (w < v0).any():
            continue
        if one_per_stroke:
            feed[a + 1:b + 1] = SAFETY * float(w.min())
            continue
        feed[a + 1:b + 1] = _pieces(np.minimum(SAFETY * w, v0), v0)
    return feed


def _pieces(c: np.ndarray, v0: float) -> np.ndarray:
    """The piecewise-constant feeds of one run from its segments' bounds ``c`` (at most ``v0``) (:func:`gcode_feeds`)."""
    m = FEED_MARGIN_SEGMENTS
    pad = np.r_[np.full(m, np.inf), c, np.full(m, np.inf)]
    e = np.min(np.stack([pad[k:k + len(c)] for k in range(2 * m + 1)]), axis=0)  # the least within m segments
    with np.errstate(divide="ignore", over="ignore"):
        level = np.where(e >= v0, 0, np.ceil(np.log(v0 / e) / math.log(FEED_LEVEL_RATIO) - 1e-12))
    out = np.empty(len(c))
    cut = np.flatnonzero(np.diff(level) != 0) + 1
    for lo, hi in zip(np.r_[0, cut], np.r_[cut, len(c)]):
        out[lo:hi] = v0 if level[lo] == 0 else float(e[lo:hi].min())
    return out


def travel_feeds(path, q: np.ndarray, reachable: np.ndarray, travel_speed_mm_s: float, lengths_mm: np.ndarray,
                 vlim: np.ndarray, alim: np.ndarray, travel=None, posture: dict | None = None) -> np.ndarray:
    """``(M,)`` the feed (mm/s) of the G-code's travel block (its three ``G0``) into each stroke start: the
    travel speed, or, where the joints cannot keep it, :data:`SAFETY` times the least of (a) the speed at which
    the block's length ``lengths_mm[i]`` (:func:`jaxplan.robot.trajectory.travel_lengths`) takes the
    rest-to-rest joint move's time :func:`ptp_time` from the last waypoint reached to ``i`` (so the time stamps
    of ``poses.csv``/``joints.csv`` and the speed check's joint speeds keep the limits), and of the
    posture change where its two chains meet, and (b) with ``travel`` (:class:`~jaxplan.robot.travel.Travel`)
    the time its joints take at their speed limits along its IK-checked samples and its posture change
    (``moves[m]["joint_time_s"]``: the slowest joint's time over each step, summed). With ``posture``
    (:func:`posture_feeds`), a block's posture change runs at its own feeds: the travel feed is that of the
    rest of the block (its length and the time it needs, less the posture change's). The travel speed
    elsewhere (printed waypoints: no travel block)."""
    M = len(q)
    v0 = float(travel_speed_mm_s)
    feed = np.full(M, v0)
    vl = np.where(np.isfinite(vlim), vlim, NO_LIMIT)
    al = np.where(np.isfinite(alim), alim, NO_LIMIT)
    by_to = {int(m["to"]): m for m in (travel.moves if travel is not None else []) if m["kind"] == "travel"}
    ok = np.asarray(reachable, bool)
    last = None
    for i in range(M):
        if not ok[i]:
            continue
        if last is not None and not path.printed[i]:  # a stroke start: the travel block into it
            mo = by_to.get(i, {})
            pc = (posture or {}).get(i)
            if pc is None:
                t_need = max(ptp_time(q[i] - q[last], vl, al), ptp_time(np.asarray(mo.get("meet_dq", 0.0)), vl, al),
                             float(mo.get("joint_time_s", 0.0)))
                length = float(lengths_mm[i])
            else:  # the rest of the block: its own samples' time; the whole block at least the rest-to-rest move's
                t_need = max(ptp_time(q[i] - q[last], vl, al) - pc[2],
                             float(mo.get("joint_time_s", 0.0)) - float(mo.get("posture_joint_time_s", 0.0)))
                length = float(lengths_mm[i]) - pc[1]
            v = length / t_need if t_need > 0 else math.inf
            if v < v0:
                feed[i] = SAFETY * v
        last = i
    return feed


def linear_move_times(dq: np.ndarray, u: np.ndarray, vlim: np.ndarray, alim: np.ndarray) -> np.ndarray:
    """``(len(u),)`` the times (s) at which the time-optimal rest-to-rest joint move ``q(σ) = q0 + σ dq`` (rad,
    linear in the joints, every joint at most ``vlim`` rad/s and ``alim`` rad/s^2) passes the fractions ``u`` of
    it: ``dσ/dt <= min_j vlim_j / |dq_j|`` and ``|d²σ/dt²| <= min_j alim_j / |dq_j|``, a trapezoidal (or triangular)
    profile of ``σ``, its end time :func:`ptp_time`'s where one joint sets both bounds."""
    d = np.abs(np.asarray(dq, np.float64))
    u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
    if not (d > 0).any():
        return np.zeros(len(u))
    with np.errstate(divide="ignore", over="ignore"):  # as in _run_profile: a subnormal move bounds nothing
        sv = float(np.min(np.where(d > 0, vlim / d, np.inf)))
        sa = float(np.min(np.where(d > 0, alim / d, np.inf)))
    s1 = min(0.5, sv * sv / (2.0 * sa))  # the fraction where the top speed is reached (half way: triangular)
    v1 = math.sqrt(2.0 * sa * s1)
    t1 = v1 / sa
    T = 2.0 * t1 + (1.0 - 2.0 * s1) / v1
    w = np.minimum(u, 1.0 - u)
    tw = np.where(w <= s1, np.sqrt(2.0 * w / sa), t1 + (w - s1) / v1)
    return np.where(u <= 0.5, tw, T - tw)


def _posture_times(m: dict, vlim: np.ndarray, alim: np.ndarray) -> np.ndarray:
    """The times (s, from its start) at which a travel move ``m``'s posture change passes its ``G0`` poses (its
    start first): one joint-space move (``posture_dq``, ``posture_u``), or joint moves one after another
    (``posture_pieces``, :mod:`jaxplan.robot.posture`), each rest-to-rest (:func:`linear_move_times`)."""
    out, t0 = [np.zeros(1)], 0.0
    for pc in m.get("posture_pieces") or [{"dq": m["posture_dq"], "u": m["posture_u"]}]:
        tu = linear_move_times(np.asarray(pc["dq"]), np.r_[0.0, pc["u"]], vlim, alim)
        out.append(t0 + tu[1:])
        t0 += float(tu[-1])
    return np.concatenate(out)


def posture_feeds(travel, path, vlim: np.ndarray, alim: np.ndarray, cap_mm_s: float) -> dict:
    """The ``G0`` feeds of the lifted posture changes (:func:`jaxplan.robot.travel.posture_change`): ``{i:
    (feeds (n,) mm/s, length mm, time s)}`` per travel block onto waypoint ``i`` that holds one, ``feeds`` per
    ``G0`` line of the block (``nan``: the block's travel feed; the posture change's lines: their own), its
    posture change's TCP length and its time at those feeds. Each ``G0`` line of the posture change takes the time
    the joint-space move's time-optimal profile at the joints' speed and acceleration limits (:func:`linear_move_times`,
    at :data:`SAFETY` of them; joint moves one after another each rest-to-rest, :func:`_posture_times`) takes
    between its poses, its TCP speed at most ``cap_mm_s``; the feeds are floored to the 0.1 mm/min the G-code
    writes, and the time is the one they give."""
    out: dict = {}
    if travel is None or not travel.blocks:
        return out
    vl = np.where(np.isfinite(vlim), vlim, NO_LIMIT) * SAFETY
    al = np.where(np.isfinite(alim), alim, NO_LIMIT) * SAFETY
    for m in travel.moves:
        if m["kind"] != "travel" or "posture_lines" not in m or int(m["to"]) not in travel.blocks:
            continue
        i = int(m["to"])
        X = np.r_[path.points[int(m["from"])][None], travel.blocks[i][0]]
        L = np.linalg.norm(np.diff(X, axis=0), axis=1)  # the length of the G0 line into each pose
        k0, k1 = m["posture_lines"]
        tu = _posture_times(m, vl, al)
        f = np.full(len(L), np.nan)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.minimum(np.where(np.diff(tu) > 0, L[k0:k1] / np.diff(tu), cap_mm_s), cap_mm_s)
        f[k0:k1] = np.maximum(np.floor(v * 600.0) / 600.0, 0.1 / 60.0)  # as written: 0.1 mm/min
        out[i] = (f, float(L[k0:k1].sum()), float(np.sum(L[k0:k1] / f[k0:k1])))
    return out


def _gap(q, i, j, reachable, t_nominal, vlim, alim) -> float:
    """Time from waypoint ``i`` (end of a run) to ``j`` (start of the next): the nominal time, at
    least the rest-to-rest joint move's (both reachable)."""
    dt = float(t_nominal[j] - t_nominal[i])
    if reachable[i] and reachable[j]:
        dt = max(dt, ptp_time(q[j] - q[i], vlim, alim))
    return dt


def _fill_gap(t, prev_end, a, t_a, t_nominal) -> None:
    """Waypoints strictly between ``prev_end`` and ``a`` (skipped or lone ones) get their nominal times
    shifted to join the profile (``t_a``: the time at ``a``; None at the end of the path)."""
    lo = 0 if prev_end is None else prev_end + 1
    if lo >= a:
        return
    base = 0.0 if prev_end is None else t[prev_end] - t_nominal[prev_end]
    t[lo:a] = t_nominal[lo:a] + base
    if t_a is not None:
        t[lo:a] = np.minimum(t[lo:a], t_a)


def accel_limits(arm, default_rad_s2: float) -> tuple[np.ndarray, str]:
    """``(limits (dof,) rad/s^2, source)``: the URDF's acceleration limits where it has them, else
    ``default_rad_s2`` (``RobotConfig.joint_accel_rad_s2``)."""
    acc = getattr(arm, "acceleration", None)
    acc = np.full(arm.n_dof, np.nan) if acc is None else np.asarray(acc, np.float64)
    have = np.isfinite(acc)
    out = np.where(have, acc, float(default_rad_s2))
    if have.all():
        return out, "URDF"
    src = f"default {default_rad_s2:g} rad/s^2 (RobotConfig.joint_accel_rad_s2)"
    return out, src if not have.any() else f"URDF where given, else {src}"


def time_export(arm, path, q, reachable, speed_mm_s: float, t_nominal, default_accel_rad_s2: float) -> Timing:
    """:func:`time_optimal` with the arm's speed limits and :func:`accel_limits`."""
    alim, src = accel_limits(arm, default_accel_rad_s2)
    return time_optimal(q, path, np.asarray(reachable, bool), speed_mm_s, np.asarray(arm.velocity, np.float64), alim,
                        np.asarray(t_nominal, np.float64), arm.joint_names, src)


def program_timing(arm, pb, chk, config, travel=None):
    """The written program's time stamps, its continuity, the time-optimal
    :class:`Timing`, the G-code's printing feed per waypoint (mm/s), its travel
    feed into each stroke start (mm/s; :func:`travel_feeds`, along ``travel``'s samples)
    and the feeds of the lifted posture changes (:func:`posture_feeds`: each ``G0``
    of one at the time its joint-space move takes at the joints' limits, the TCP at most at
    ``config.posture_speed_mm_s``): ``(t, continuity, timing, feed, travel feed, posture feeds)``.

    The feed is the requested speed, lowered where a stroke's joints cannot keep it
    (:func:`gcode_feeds`; ``config.lower_feed`` False: never lowered); the time
    stamps and the joint speeds of the continuity check are those of the program at these feeds (the G-code
    as written), so a stroke printed slower is judged at its own speed."""
    from .trajectory import continuity, timestamps, travel_lengths

    t_nom = timestamps(pb, config.speed_mm_s, config.travel_speed, config.travel_clearance_mm)
    tm = time_export(arm, pb, chk.q, chk.reachable, config.speed_mm_s, t_nom, config.joint_accel_rad_s2)
    if config.lower_feed:
        feed = gcode_feeds(tm, chk.q, chk.path, chk.reachable, np.asarray(arm.velocity, np.float64),
                           config.one_feed_per_stroke)
    else:
        feed = np.full(len(pb), float(config.speed_mm_s))
    vlim = np.asarray(arm.velocity, np.float64)
    alim = accel_limits(arm, config.joint_accel_rad_s2)[0]
    lengths = travel_lengths(pb, config.travel_clearance_mm)
    for i, L in ({} if travel is None else travel.block_lengths(pb)).items():
        lengths[i] = L  # the travel block as written (its lift, a posture change's poses)
    pfeed = posture_feeds(travel, pb, vlim, alim, config.posture_speed_mm_s)
    if config.lower_feed:
        tfeed = travel_feeds(pb, chk.q, chk.reachable, config.travel_speed, lengths, vlim, alim, travel, pfeed)
    else:
        tfeed = np.full(len(pb), float(config.travel_speed))
    ttime = np.full(len(pb), np.nan)
    for i, (_f, L_pc, T_pc) in pfeed.items():  # the block: its posture change at its own feeds, the rest at tfeed
        ttime[i] = (lengths[i] - L_pc) / tfeed[i] + T_pc
    t = timestamps(pb, config.speed_mm_s, config.travel_speed, config.travel_clearance_mm, feed_mm_s=feed,
                   travel_feed_mm_s=tfeed, travel_mm=lengths, travel_time_s=ttime)
    cont = continuity(chk.q, t, pb.stroke, arm.velocity, config.jump_bound_deg)
    return t, cont, tm, feed, tfeed, pfeed


def posture_summary(pfeed: dict, config) -> dict:
    """``report.json``'s ``posture_change_feed``: the lifted posture changes' G0 feeds and times."""
    f = [float(np.nanmin(v[0])) for v in pfeed.values()] + [float(np.nanmax(v[0])) for v in pfeed.values()]
    return {"cap_mm_s": config.posture_speed_mm_s, "n_moves": len(pfeed),
            "length_mm": round(sum(v[1] for v in pfeed.values()), 3),
            "time_s": round(sum(v[2] for v in pfeed.values()), 4),
            "min_mm_s": round(min(f), 4) if f else None, "max_mm_s": round(max(f), 4) if f else None,
            "rule": "each G0 of a lifted posture change (a joint-space move) takes the time of the move's time-optimal "
                    "profile at 0.98 of the joints' speed and acceleration limits between its poses, the TCP at most "
                    "at cap_mm_s (--posture-speed)"}
