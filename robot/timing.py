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
    with np.errstate(divide="ignore"):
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
    return (tg[at], sd[at], vstar, (j, kind, wp), np.maximum(rv[at0], rv[before]), np.maximum(ra[at0], ra[before]),
            (grid, sd, path), float(inside.max(initial=0.0)))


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
        tr, sdr, vstar, (j, kind, wp), vr_i, ar_i, prof, ins = _run_profile(s, q[idx], vlim, alim, speed_mm_s)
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
                  profiles=tuple(profiles), run_feasible_mm_s=run_v)


def gcode_feeds(timing: Timing, q: np.ndarray, path, reachable: np.ndarray, vlim: np.ndarray) -> np.ndarray:
    """``(M,)`` the printing speed (mm/s) of the G-code's move into each waypoint: the requested speed, or,
    on a run (a stroke, or its piece between skipped waypoints) where it is not feasible, the run's
    feasible constant speed: :data:`SAFETY` times the lesser of toppra's (``timing.run_feasible_mm_s``:
    joint speed and acceleration limits on the joints' spline) and the chords' (``v_j ds / |dq_j|`` over the
    run's segments: the joint speeds the G-code's F implies between its waypoints). Constant along each run
    (a change of F inside a stroke would ask for an acceleration the constant-speed bound does not cover)."""
    M = len(q)
    v0 = float(timing.requested_speed_mm_s)
    feed = np.full(M, v0)
    rv = timing.run_feasible_mm_s if timing.run_feasible_mm_s is not None else np.full(M, math.inf)
    vl = np.where(np.isfinite(vlim), vlim, NO_LIMIT)
    for a, b in runs(path.printed, np.asarray(reachable, bool)):
        ds = np.linalg.norm(np.diff(path.points[a:b + 1], axis=0), axis=1)
        dq = np.abs(np.diff(q[a:b + 1], axis=0))
        with np.errstate(divide="ignore", invalid="ignore"):
            chord = np.where(dq > 0, vl[None, :] * ds[:, None] / dq, math.inf)
        v = min(float(rv[a]), float(chord.min(initial=math.inf)))
        if v < v0:
            feed[a + 1:b + 1] = SAFETY * v
    return feed


def travel_feeds(path, q: np.ndarray, reachable: np.ndarray, travel_speed_mm_s: float, lengths_mm: np.ndarray,
                 vlim: np.ndarray, alim: np.ndarray, travel=None) -> np.ndarray:
    """``(M,)`` the feed (mm/s) of the G-code's travel block (its three ``G0``) into each stroke start: the
    travel speed, or, where the joints cannot keep it, :data:`SAFETY` times the least of (a) the speed at which
    the block's length ``lengths_mm[i]`` (:func:`jaxplan.robot.trajectory.travel_lengths`) takes the
    rest-to-rest joint move's time :func:`ptp_time` from the last waypoint reached to ``i`` (so the time stamps
    of ``poses.csv``/``joints.csv`` and the speed check's joint speeds keep the limits), and of the
    posture change where its two chains meet, and (b) with ``travel`` (:class:`~jaxplan.robot.travel.Travel`)
    the time its joints take at their speed limits along its IK-checked samples and its posture change
    (``moves[m]["joint_time_s"]``: the slowest joint's time over each step, summed). The travel speed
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
            t_need = max(ptp_time(q[i] - q[last], vl, al), ptp_time(np.asarray(mo.get("meet_dq", 0.0)), vl, al),
                         float(mo.get("joint_time_s", 0.0)))
            v = float(lengths_mm[i]) / t_need if t_need > 0 else math.inf
            if v < v0:
                feed[i] = SAFETY * v
        last = i
    return feed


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
