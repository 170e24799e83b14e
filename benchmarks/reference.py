"""A faithful per-step reference of the paper's conformal solver (Section 2.1), scipy + float64.

The JAX planner (:mod:`jaxplan.kernels.walk`) solves each step's Eq. (4)
problem by a heading search that places candidates exactly at chord ``stp``.
This module solves the *same* per-step problem the way the paper does: a
general constrained optimizer (``scipy.optimize.minimize(method="trust-constr")``,
the closest scipy relative of MATLAB ``fmincon``'s interior-point algorithm)
started from the paper's initial guess, one waypoint at a time.

Everything that is not the solver is shared with the JAX walk, so the two
can be compared waypoint by waypoint:

* the same resampled planar path (:func:`jaxplan.patterns.resample`), start
  (:func:`jaxplan.planner.project_vertical` of the first planar waypoint over
  the cloud) and start direction (the planar one, made tangent);
* the same ROI and quadric: :func:`jaxplan.kernels.step.roi_fit` is called
  (under ``jax.jit``) for every step with the reference's own current state;
* the same state update as :func:`jaxplan.kernels.step.walk_step`: next normal =
  quadric normal at the solution, next direction = chord made tangent there,
  previous = current.

Per step, in the ROI's local frame ``(d, n x d, n)`` and step units (local mm
divided by the step's chord ``stp``, so the target chord is 1)::

    minimize   J(X) = | |X| - 1 |  +  | cos(angle at 0 between P and X) - cos(theta) | / 2
    subject to X_z - f(X_x, X_y) = 0          (the step's quadric, Eq. 1)

with ``P`` the previous waypoint, ``cos(theta) = -cos(turn)`` and ``theta =
pi - |turn|`` the planar angle. Initial guess (paper): the ROI point whose
distance from the current waypoint is closest to ``stp`` (1 in step units).

First step of a path. With only the chord term the minimizers form a whole
circle (every heading at chord 1), so the result would depend on the initial
guess only. The default ``first_step="direction"`` resolves it as the paper
defines the first angle (against the start direction ``v_0``): the angle
term uses the virtual previous point ``SP_0 - sv_0`` with target angle pi
(this is also the JAX walk's initial ``previous``); ``first_step="chord"``
is the strict chord-only variant.

The walk stops at the first step whose ROI is not ok (no restart after gaps).
Units: mm; turns in radians.
"""

from __future__ import annotations

import time
import warnings
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import NonlinearConstraint, minimize

from jaxplan import patterns, planner
from jaxplan.kernels import step as step_kernel

#: Default trust-constr options. Tight: on straight runs the angle term is second order in the
#: heading error, so an objective tolerance eps leaves a heading error ~ sqrt(eps), which the
#: walk then carries along; a small initial barrier parameter saves most of the iterations.
OPTIONS = dict(xtol=1e-14, gtol=1e-14, barrier_tol=1e-14, initial_barrier_parameter=1e-3, maxiter=1000)


@partial(jax.jit, static_argnames=("cap",))
def _roi_fit(grid, cap, point, direction, normal, turn, stp):
    return step_kernel.roi_fit(grid, cap, point, direction, normal, turn, stp)


# ------------------------------------------------------------- quadric, float64 mirror of kernels.quadric
class Quad:
    """float64 copy of a :class:`jaxplan.kernels.quadric.Quadric` (same parameterization)."""

    def __init__(self, q):
        self.c = np.asarray(q.coef, np.float64)
        self.mu = np.asarray(q.mu, np.float64)
        self.sd = np.asarray(q.sd, np.float64)
        c, sd = self.c, self.sd
        self.hess = np.array([
            [2.0 * c[0] / sd[0] ** 2, c[2] / (sd[0] * sd[1]), 0.0],
            [c[2] / (sd[0] * sd[1]), 2.0 * c[1] / sd[1] ** 2, 0.0],
            [0.0, 0.0, 0.0],
        ])

    def height(self, x, y):
        u, v = (x - self.mu[0]) / self.sd[0], (y - self.mu[1]) / self.sd[1]
        c = self.c
        return c[0] * u * u + c[1] * v * v + c[2] * u * v + c[3] * u + c[4] * v + c[5]

    def gradient(self, x, y):
        u, v = (x - self.mu[0]) / self.sd[0], (y - self.mu[1]) / self.sd[1]
        c = self.c
        return (2.0 * c[0] * u + c[2] * v + c[3]) / self.sd[0], (2.0 * c[1] * v + c[2] * u + c[4]) / self.sd[1]

    def normal(self, x, y):
        fx, fy = self.gradient(x, y)
        n = np.array([-fx, -fy, 1.0])
        return n / np.linalg.norm(n)


def _tangent(v, n):
    t = v - np.dot(v, n) * n
    return t / max(np.linalg.norm(t), 1e-20)


# ------------------------------------------------------------- one step
def step_objective(x, prev, cos_target, use_angle):
    """Eq. (4) for one waypoint in step units, and its gradient (piecewise smooth)."""
    r = np.linalg.norm(x)
    r = max(r, 1e-30)
    jd = abs(r - 1.0)
    g = np.sign(r - 1.0) * x / r
    if use_angle:
        npv = max(np.linalg.norm(prev), 1e-30)
        px = float(prev @ x)
        c = px / (npv * r)
        ja = abs(c - cos_target) / 2.0
        dc = prev / (npv * r) - px * x / (npv * r ** 3)
        return jd + ja, g + 0.5 * np.sign(c - cos_target) * dc
    return jd, g


def _chord_terms(x):
    """``r = |x|`` with gradient and Hessian."""
    r = max(float(np.linalg.norm(x)), 1e-30)
    return r, x / r, (np.eye(3) - np.outer(x, x) / r ** 2) / r


def _cos_terms(x, prev):
    """Cosine of the angle at 0 between ``prev`` and ``x``, with gradient and Hessian in ``x``."""
    a = prev / max(float(np.linalg.norm(prev)), 1e-30)
    r = max(float(np.linalg.norm(x)), 1e-30)
    ax = float(a @ x)
    c = ax / r
    g = a / r - ax * x / r ** 3
    h = -(np.outer(a, x) + np.outer(x, a)) / r ** 3 - ax * np.eye(3) / r ** 3 + 3.0 * ax * np.outer(x, x) / r ** 5
    return c, g, h


def solve_step(quad: Quad, local, mask, prev, cos_target, use_angle, options=None, formulation="epigraph"):
    """Solve one step's problem with trust-constr from the paper's initial guess.

    ``formulation="epigraph"`` (default) writes the same minimization smoothly:
    variables ``(X, t_d, t_a)``, minimize ``t_d + t_a / 2`` subject to
    ``t_d >= +-(|X| - 1)``, ``t_a >= +-(cos - cos_target)`` and the quadric
    equality; with these inequalities trust-constr runs its interior-point
    (barrier) algorithm, as fmincon does. Its minimizers are exactly those of
    Eq. (4) in ``X``. ``formulation="direct"`` hands the nonsmooth objective of
    ``X`` alone to trust-constr (BFGS Hessian); it stalls at the kinks of the
    absolute values (kept for comparison).

    Args:
      quad: the step's quadric (local frame, step units).
      local: ``(K, 3)`` ROI candidate points (local frame, step units).
      mask: ``(K,)`` which candidates form the ROI.
      prev: ``(3,)`` previous waypoint (local, step units).
      cos_target: cosine of the target angle at the current waypoint.
      use_angle: whether the angle term is active.
    Returns:
      ``(X (3,), scipy OptimizeResult, x0 (3,))``.
    """
    opts = dict(OPTIONS)
    opts.update(options or {})
    cand = local[mask]
    x0 = cand[np.argmin(np.abs(np.linalg.norm(cand, axis=1) - 1.0))].copy()

    def surf(v):
        return np.array([v[2] - quad.height(v[0], v[1])])

    def surf_jac(v):
        fx, fy = quad.gradient(v[0], v[1])
        row = np.zeros(len(v))
        row[:3] = (-fx, -fy, 1.0)
        return row[None, :]

    def surf_hess(v, lam):
        h = np.zeros((len(v), len(v)))
        h[:3, :3] = -lam[0] * quad.hess
        return h

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if formulation == "direct":
            con = NonlinearConstraint(surf, 0.0, 0.0, jac=surf_jac, hess=surf_hess)
            res = minimize(lambda x: step_objective(x, prev, cos_target, use_angle), x0, jac=True,
                           method="trust-constr", constraints=[con], options=opts)
            return np.asarray(res.x, np.float64), res, x0
        if formulation != "epigraph":
            raise ValueError(f"unknown formulation {formulation!r}")
        na = 2 if use_angle else 1
        nv = 3 + na

        def ineq(v):
            x = v[:3]
            r = _chord_terms(x)[0]
            out = [v[3] - (r - 1.0), v[3] + (r - 1.0)]
            if use_angle:
                c = _cos_terms(x, prev)[0]
                out += [v[4] - (c - cos_target), v[4] + (c - cos_target)]
            return np.array(out)

        def ineq_jac(v):
            x = v[:3]
            _, gr, _ = _chord_terms(x)
            rows = np.zeros((2 * na, nv))
            rows[0, :3], rows[0, 3] = -gr, 1.0
            rows[1, :3], rows[1, 3] = gr, 1.0
            if use_angle:
                _, gc, _ = _cos_terms(x, prev)
                rows[2, :3], rows[2, 4] = -gc, 1.0
                rows[3, :3], rows[3, 4] = gc, 1.0
            return rows

        def ineq_hess(v, lam):
            x = v[:3]
            h = np.zeros((nv, nv))
            hr = _chord_terms(x)[2]
            h[:3, :3] += (lam[1] - lam[0]) * hr
            if use_angle:
                hc = _cos_terms(x, prev)[2]
                h[:3, :3] += (lam[3] - lam[2]) * hc
            return h

        w = np.array([1.0, 0.5])[:na]
        r0 = _chord_terms(x0)[0]
        t0 = [abs(r0 - 1.0) + 1e-3]
        if use_angle:
            t0.append(abs(_cos_terms(x0, prev)[0] - cos_target) + 1e-3)
        v0 = np.r_[x0, t0]
        cons = [NonlinearConstraint(surf, 0.0, 0.0, jac=surf_jac, hess=surf_hess),
                NonlinearConstraint(ineq, 0.0, np.inf, jac=ineq_jac, hess=ineq_hess)]
        res = minimize(lambda v: (float(w @ v[3:]), np.r_[np.zeros(3), w]), v0, jac=True,
                       hess=lambda v: np.zeros((nv, nv)), method="trust-constr", constraints=cons, options=opts)
    return np.asarray(res.x[:3], np.float64), res, x0


# ------------------------------------------------------------- the walk
def reference_map(cloud_or_index, uv, stp, first_step: str = "direction", options=None, max_steps=None,
                  formulation: str = "epigraph") -> dict:
    """Map the planar polyline ``uv`` with the scipy per-step reference solver.

    Args:
      cloud_or_index: a :class:`jaxplan.PointCloud` or :class:`jaxplan.SurfaceIndex`.
      uv: ``(N, 2)`` planar polyline, mm.
      stp: step, mm (a number, or ``"auto"`` for Eq. 5).
      first_step: ``"direction"`` (default) or ``"chord"``; see the module doc.
      options: overrides of :data:`OPTIONS` for ``trust-constr``.
      max_steps: optional cap on the number of steps (for quick checks).
      formulation: ``"epigraph"`` (default) or ``"direct"``; see :func:`solve_step`.
    Returns:
      dict with ``points (M, 3)``, ``normals (M, 3)`` (start included), ``steps``
      (planar step chords, mm, of the walked steps), ``turns`` (planar turns of
      the walked waypoints, length M), ``source`` (planar index of each
      waypoint), ``planar``, ``planar_steps``, ``planar_turns`` (the whole
      resampled path), ``n_iter (M - 1,)``, ``objective`` (final per-step J),
      ``constraint`` (final ``|z - f|``), ``status``, ``nearest`` (squared
      distance of each solution to the nearest ROI candidate, step units, as in
      the JAX step's validity check), ``roi_count``, ``stopped`` (planar index
      where the walk stopped or None), ``stp``, ``time_s`` (whole walk) and
      ``solver_time_s`` (trust-constr calls only).
    """
    if first_step not in ("direction", "chord"):
        raise ValueError(f"first_step must be 'direction' or 'chord', got {first_step!r}")
    t_all = time.perf_counter()
    cloud = cloud_or_index.cloud if isinstance(cloud_or_index, planner.SurfaceIndex) else cloud_or_index
    stp = planner.resolve_stp(cloud, stp)
    index = planner.as_index(cloud_or_index, stp)
    pts2, steps, turns = patterns.resample(uv, stp)
    p3, n3, ok = planner.project_vertical(index, pts2)
    if not ok.any():
        raise ValueError("the planar path lies outside the cloud")
    first = int(np.argmax(ok))
    o = index.origin
    d2 = np.diff(pts2, axis=0)
    point = p3[first] - o
    normal = n3[first] / np.linalg.norm(n3[first])
    direction = np.r_[d2[first], 0.0]
    previous = point - direction  # the JAX walk's initial state
    has_previous = False
    tl = turns[first:-1].copy()
    tl[0] = 0.0
    sl = steps[first:]
    if max_steps is not None:
        tl, sl = tl[:max_steps], sl[:max_steps]

    out_p, out_n = [point + o], [normal]
    n_iter, objv, cons, status, nearest, counts = [], [], [], [], [], []
    solver_time = 0.0
    stopped = None
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    for j, (turn, s) in enumerate(zip(tl, sl)):
        roi = _roi_fit(index.grid, index.cap, f32(point), f32(direction), f32(normal), f32(turn), f32(s))
        if not bool(roi.ok):
            stopped = first + j
            break
        rot = np.asarray(roi.rot, np.float64)
        quad = Quad(roi.quad)
        local = np.asarray(roi.local, np.float64)
        mask = np.asarray(roi.mask, bool)
        valid = np.asarray(roi.valid, bool)
        prev_loc = ((previous - point) @ rot.T) / s
        use_angle = has_previous or first_step == "direction"
        cos_target = -np.cos(turn)
        t0 = time.perf_counter()
        x, res, _ = solve_step(quad, local, mask, prev_loc, cos_target, use_angle, options, formulation)
        solver_time += time.perf_counter() - t0
        if not np.all(np.isfinite(x)):
            stopped = first + j
            break
        n_loc = quad.normal(x[0], x[1])
        nxt = point + s * (x @ rot)
        nrm = n_loc @ rot
        nrm /= np.linalg.norm(nrm)
        n_iter.append(int(res.niter))
        objv.append(float(step_objective(x, prev_loc, cos_target, use_angle)[0]))
        cons.append(float(abs(x[2] - quad.height(x[0], x[1]))))
        status.append(int(res.status))
        nearest.append(float(np.min(np.where(valid, np.sum((local - x) ** 2, axis=1), np.inf))))
        counts.append(int(mask.sum()))
        # state update of kernels.step.walk_step
        direction = _tangent(nxt - point, nrm)
        previous, point, normal, has_previous = point, nxt, nrm, True
        out_p.append(point + o)
        out_n.append(normal)

    m = len(out_p)
    src = np.arange(first, first + m)
    return dict(
        points=np.array(out_p),
        normals=np.array(out_n),
        steps=steps[first:first + m - 1],
        turns=turns[first:first + m],
        source=src,
        planar=pts2,
        planar_steps=steps,
        planar_turns=turns,
        n_iter=np.array(n_iter, np.int64),
        objective=np.array(objv),
        constraint=np.array(cons),
        status=np.array(status, np.int64),
        nearest=np.array(nearest),
        roi_count=np.array(counts, np.int64),
        stopped=stopped,
        stp=float(stp),
        time_s=time.perf_counter() - t_all,
        solver_time_s=solver_time,
    )


def as_path(ref: dict, cloud=None) -> planner.Path:
    """The reference result as a :class:`jaxplan.planner.Path` with :func:`jaxplan.metrics.path_metrics`."""
    from jaxplan import metrics

    path = planner.Path(
        points=ref["points"], normals=ref["normals"], segment=np.zeros(len(ref["points"]), np.int64),
        source=ref["source"], planar=ref["planar"], steps=ref["planar_steps"], turns=ref["planar_turns"],
        method="conformal-reference", stp=ref["stp"],
    )
    return path.with_metrics(**metrics.path_metrics(path, planner.distance_to_surface(path.points, cloud)
                                                     if cloud is not None else None))
