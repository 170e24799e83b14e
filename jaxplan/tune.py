"""The step size tuned by gradient: minimise ``F(stp) = J(stp) + W * L / stp`` with optax.

``J`` is Eq. (4)'s path objective of the conformal mapping (:func:`jaxplan.diff.mapping_objective`,
continuous in ``stp`` and differentiable), ``L`` the planar path length (mm), so ``L / stp`` is the
number of steps, the paper's proxy for computing cost, and ``W`` its price in units of J.

The minimisation has two phases within one budget of ``iterations`` evaluations of F:

1. **bracket**: F at ``bracket`` log-spaced stp across the bounds, vmapped (:data:`VMAP_BATCH` per call; counted as
   ``bracket`` evaluations). J is smooth in stp on smooth surfaces but not on a folded one: on the
   paper's origami the walk crosses creases, and its path and J can change by a large factor within a
   small fraction of stp (BENCHMARKS.md, issue 14), so a gradient followed from one start walks into
   whichever local piece it starts on. The bracket finds the basin;
2. **refinement**: an ``optax.adam`` optimizer on ``log stp`` (scale-free steps, positivity for
   free) from each of the bracket's :data:`BASINS` lowest local minima in turn (the remaining budget
   split between them), projected after every update onto the bracket cells either side of its
   start, its first step half a cell, decaying tenfold; each iteration is one value-and-derivative
   evaluation (forward mode: the walk once, its derivative in ``log stp`` carried along). Two basins,
   because on a folded surface the bracket's lowest value need not sit in the lowest basin (the
   origami at its default density: BENCHMARKS.md, issue 14).

The best point evaluated in either phase is returned. ``bracket=0`` is the plain Adam from Eq. 5's
step over the whole bounds.

Default ``W`` (:data:`DEFAULT_WEIGHT`): chosen so that on the paper's semi-ellipsoid (density 20
points/mm², the default ``jaxplan map`` zigzag, 98.5 mm) ``dF/dstp = 0`` near Eq. (5)'s step
(1.41 mm): ``W = J'(stp_5) stp_5^2 / L`` with the measured ``J'``. Units: mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import diff
from .config import ConfigBase, option, resolve
from .errors import JaxplanError
from .planner import SurfaceQuery, auto_stp

#: Price of one step in units of J (see the module doc).
DEFAULT_WEIGHT = 5e-5


@dataclass(frozen=True)
class TuneConfig(ConfigBase):
    """Settings of ``jaxplan tune`` / :func:`tune_stp` (lengths in mm)."""

    weight: float = option(DEFAULT_WEIGHT, "", "price W of one step in units of J: F = J + W * L / stp", cli=True, gt=0)
    solver: str = option("exact", "", "step solver: exact (multisection) or al (augmented Lagrangian)", cli=True,
                         choices=diff.SOLVERS)
    method: str = option("conformal", "", "walking method", cli=True, choices=diff.METHODS)
    min_stp: float | None = option(None, "mm", "lower bound of stp (default half Eq. 5's)", cli=True, gt=0)
    max_stp: float | None = option(None, "mm", "upper bound of stp (default twice Eq. 5's)", cli=True, gt=0)
    iterations: int = option(30, "", "evaluations of F at most, the bracket's included", cli=True, ge=1, le=10_000)
    bracket: int = option(12, "", "log-spaced stp evaluated first in one vmapped call (counted as evaluations); "
                          "0: Adam from Eq. 5's stp only", cli=True, ge=0)
    learning_rate: float = option(0.2, "", "Adam's first step on log stp without a bracket (decays tenfold over "
                                  "the run; with one: half a bracket cell)", cli=True, gt=0)
    sweep: int = option(0, "", "also evaluate F at N log-spaced stp in the bounds (one vmapped sweep)", cli=True,
                        ge=0, le=10_000)

    def check_together(self) -> None:
        if not (self.bracket == 0 or 3 <= self.bracket < self.iterations):
            raise JaxplanError(f"bracket (--bracket) must be 0 or an integer in 3..iterations-1 "
                               f"({self.iterations - 1}), got {self.bracket!r}")
        if self.min_stp is not None and self.max_stp is not None and self.min_stp >= self.max_stp:
            raise JaxplanError(f"min_stp {self.min_stp:g} mm must be below max_stp {self.max_stp:g} mm")


@dataclass(frozen=True)
class TuneResult:
    """Result of :func:`tune_stp` (lengths in mm)."""

    stp: float
    objective: float
    J: float
    n_steps: float
    iterations: int
    weight: float
    planar_length: float
    bounds: tuple
    eq5_stp: float
    history: list = field(default_factory=list)  # [{stp, objective, J}] of every evaluation
    sweep: list = field(default_factory=list)  # [{stp, objective, J}] of the sweep

    def as_dict(self) -> dict:
        """JSON-ready: an evaluation whose walk left the cloud (F infinite in :attr:`history`) is written with
        ``"failed": true`` and ``null`` for its non-finite values (JSON has no infinity)."""
        finite = lambda v: v if v is not None and math.isfinite(v) else None
        history = [h if math.isfinite(h["objective"]) else
                   {"stp": h["stp"], "objective": None, "J": finite(h["J"]), "failed": True} for h in self.history]
        return {"stp": self.stp, "objective": self.objective, "J": self.J, "n_steps": self.n_steps,
                "iterations": self.iterations, "weight": self.weight, "planar_length_mm": self.planar_length,
                "bounds_mm": list(self.bounds), "eq5_stp": self.eq5_stp, "history": history,
                "sweep": self.sweep}


def _check(cloud, pattern, cfg: TuneConfig):
    """The bounds ``(lo, hi)`` of stp (mm), Eq. 5's stp and the pattern's length, checked against the cloud and
    the pattern (the settings check themselves: :class:`TuneConfig`)."""
    eq5 = auto_stp(SurfaceQuery.of(cloud).density)
    lo = 0.5 * eq5 if cfg.min_stp is None else cfg.min_stp
    hi = 2.0 * eq5 if cfg.max_stp is None else cfg.max_stp
    if lo >= hi:
        raise JaxplanError(f"min_stp {lo:g} mm must be below max_stp {hi:g} mm")
    length = diff.planar_length(pattern)
    if length < hi:
        raise JaxplanError(f"pattern is shorter ({length:.4g} mm) than one step at max_stp {hi:.4g} mm")
    return float(lo), float(hi), eq5, length


@partial(jax.jit, static_argnames=("slots", "method", "solver"))
def _value_and_grad(surf, uv, log_s, weight, length, slots: int, method: str, solver: str):
    """``(F, (J, n_failed, n_steps)), dF/dlog stp`` (compiled once per surface shape).

    Forward mode (``jax.jvp``, one tangent: the parameter is the scalar ``log stp``): the walk is run once
    with its derivative carried along, where reverse mode (``jax.value_and_grad``) stored every step's
    residuals and ran the walk's transpose after it. The same derivative to float32 rounding, in less time
    per evaluation (BENCHMARKS.md, issue 17, ``tune-fwd``).
    """

    def objective(x):
        s = jnp.exp(x)
        j, d = diff.mapping_objective(surf, uv, s, max_steps=slots, method=method, solver=solver, aux=True)
        return j + weight * length / s, (j, d["n_failed"], d["n_steps"])

    f, df, aux = jax.jvp(objective, (log_s,), (jnp.ones_like(log_s),), has_aux=True)
    return (f, aux), df


#: Basins of the bracket refined by Adam (its lowest local minima), the budget split between them.
BASINS = 2
#: Values of stp per vmapped walk: a bracket or sweep of N values runs as ceil(N / VMAP_BATCH)
#: calls of one compiled walk (the last batch padded with copies of its last value, whose results
#: are dropped and not counted as evaluations), so brackets and sweeps of any size share one compile.
VMAP_BATCH = 12


@partial(jax.jit, static_argnames=("slots", "method", "solver"))
def _values_batch(surf, uv, stps, slots: int, method: str, solver: str):
    """``(J, n_failed)`` at every stp (one vmapped walk)."""

    def one(s):
        j, d = diff.mapping_objective(surf, uv, s, max_steps=slots, method=method, solver=solver, aux=True)
        return j, d["n_failed"]

    return jax.vmap(one)(stps)


def _values(surf, uv, stps, slots: int, method: str, solver: str):
    """``(J, n_failed)`` (numpy) at every stp of ``stps``, in batches of :data:`VMAP_BATCH`."""
    stps = np.asarray(stps)
    n = len(stps)
    padded = np.concatenate([stps, np.repeat(stps[-1:], -n % VMAP_BATCH)])
    js, failed = [], []
    for i in range(0, len(padded), VMAP_BATCH):
        j, f = _values_batch(surf, uv, jnp.asarray(padded[i:i + VMAP_BATCH], uv.dtype), slots=slots, method=method,
                             solver=solver)
        js.append(np.asarray(j))
        failed.append(np.asarray(f))
    return np.concatenate(js)[:n], np.concatenate(failed)[:n]


def tune_stp(cloud, pattern, config: TuneConfig | None = None, *, surface=None, max_steps: int | None = None,
             **overrides) -> TuneResult:
    """The ``stp`` (mm) minimising ``F = J + W L / stp`` on ``cloud`` for ``pattern`` (see the module doc).

    Args:
      cloud: a :class:`jaxplan.PointCloud`.
      pattern: ``(N, 2)`` planar polyline of corners, mm.
      config: a :class:`TuneConfig`; ``overrides`` (its fields by name) replace its fields (``config.replace``).
      surface: optionally ``cloud`` already prepared (:func:`jaxplan.diff.prepare` for steps up to the
        upper bound; surfaces of equal shapes share compiled code, :func:`jaxplan.diff.same_shapes`).
      max_steps: step slots of the walk (default: enough for the lower bound).
    Returns:
      :class:`TuneResult`. Raises :class:`JaxplanError` for a non-positive weight or bound, a
      pattern shorter than one step, or a walk that leaves the cloud.
    """
    cfg = resolve(TuneConfig, config, overrides)
    pattern = diff.check_pattern(pattern)
    lo, hi, eq5, length = _check(cloud, pattern, cfg)
    diff.check_solver(cfg.solver)  # says what is missing (without a walk: one compile fewer)
    surf = surface if surface is not None else diff.prepare(cloud, hi)
    if surf.max_step < hi * (1 - 1e-6):
        raise JaxplanError(f"the prepared surface supports steps up to {surf.max_step:.4g} mm, below max_stp {hi:.4g}")
    slots = int(max_steps) if max_steps else diff.slots_for(pattern, lo)
    if slots < diff.steps_for(pattern, lo):
        raise JaxplanError(f"max_steps {slots} is too few for min_stp {lo:.4g} mm")
    w = float(cfg.weight)
    uv = jnp.asarray(pattern, surf.grid.points.dtype)
    vg = lambda x: _value_and_grad(surf, uv, x, w, length, slots=slots, method=cfg.method, solver=cfg.solver)
    search = _Search(length)
    if cfg.bracket:
        starts, lr = _bracket(search, surf, uv, lo, hi, cfg, slots)
    else:
        x = math.log(min(max(eq5, lo), hi))
        starts, lr = [(x, math.log(lo), math.log(hi))], cfg.learning_rate
    _refine(search, vg, starts, lr, cfg.iterations - cfg.bracket, uv.dtype)
    history, best = search.history, search.best
    assert best is not None  # _check: at least one evaluation; _bracket and _refine raise while none is finite
    sweep = []
    if cfg.sweep:
        sweep = sweep_objective(surf, pattern, np.geomspace(lo, hi, cfg.sweep), w, method=cfg.method,
                                solver=cfg.solver, max_steps=slots)
    s, f, j, n = best
    return TuneResult(stp=s, objective=f, J=j, n_steps=n, iterations=len(history), weight=w, planar_length=length,
                      bounds=(lo, hi), eq5_stp=eq5, history=history, sweep=sweep)


class _Search:
    """The evaluations of ``F`` of :func:`tune_stp` so far (``history``) and the best finite one (``best``:
    ``(stp, F, J, L / stp)``)."""

    def __init__(self, length: float):
        self.length = length
        self.history: list[dict] = []
        self.best: tuple | None = None

    def record(self, s: float, f: float, j: float) -> None:
        self.history.append({"stp": s, "objective": f, "J": j})
        if math.isfinite(f) and (self.best is None or f < self.best[1]):
            self.best = (s, f, j, self.length / s)  # steps: L / stp, the continuous count


def _bracket(search: _Search, surf, uv, lo: float, hi: float, cfg: TuneConfig, slots: int):
    """Evaluate ``F`` at ``cfg.bracket`` log-spaced stp in ``[lo, hi]`` (mm) in one vmapped call; returns the
    starts of the refinement, ``(log stp, log lower, log upper)`` about the lowest local minima, and Adam's
    first step (half a bracket cell)."""
    w, length = float(cfg.weight), search.length
    grid = np.geomspace(lo, hi, cfg.bracket)
    js, failed = _values(surf, uv, jnp.asarray(grid, uv.dtype), slots=slots, method=cfg.method,
                         solver=cfg.solver)
    for s, j, n in zip(grid, np.asarray(js, np.float64), np.asarray(failed)):
        search.record(float(s), float(j + w * length / s) if not n else math.inf, float(j))
    if search.best is None:
        raise JaxplanError(f"the walk leaves the cloud at every stp in {lo:.4g}..{hi:.4g} mm: keep the "
                           "pattern on the cloud")
    fs = np.array([h["objective"] for h in search.history])
    # the bracket's local minima (ends included), lowest first: the starts of the refinement
    minima = [i for i in range(len(grid)) if math.isfinite(fs[i]) and (i == 0 or fs[i] <= fs[i - 1])
              and (i == len(grid) - 1 or fs[i] <= fs[i + 1])]
    minima = sorted(minima, key=lambda i: fs[i])[:BASINS]
    lr = 0.5 * math.log(grid[1] / grid[0])
    starts = [(math.log(grid[i]), math.log(grid[max(i - 1, 0)]), math.log(grid[min(i + 1, len(grid) - 1)]))
              for i in minima]
    return starts, lr


def _refine(search: _Search, vg, starts, lr: float, steps: int, dtype) -> None:
    """Adam on log stp from each start within its bounds, ``steps`` evaluations of ``vg`` shared among them
    (the learning rate ``lr`` decays tenfold over each start's share); a failed walk steps back towards its
    start."""
    import optax

    share = [steps // len(starts) + (k < steps % len(starts)) for k in range(len(starts))]
    for (x, x_lo, x_hi), n_it in zip(starts, share):
        opt = optax.adam(optax.exponential_decay(lr, max(n_it, 1), 0.1))
        x = jnp.asarray(x, dtype)
        x0 = float(x)
        state = opt.init(x)
        for _it in range(n_it):
            (f, (j, failed, n)), g = vg(x)
            s = float(jnp.exp(x))
            if int(failed) or not (math.isfinite(float(f)) and math.isfinite(float(g))):
                if search.best is None:
                    raise JaxplanError(f"the walk leaves the cloud at stp {s:.4g} mm: keep the pattern on the cloud"
                                       if int(failed) else f"objective is not finite at stp {s:.4g} mm")
                search.record(s, math.inf, float(j))
                x = jnp.asarray(0.5 * (float(x) + x0), dtype)  # back towards this start
                continue
            search.record(s, float(f), float(j))
            upd, state = opt.update(g, state, x)
            x = jnp.clip(optax.apply_updates(x, upd), x_lo, x_hi)


def sweep_objective(cloud, pattern, stps, weight: float, method: str = "conformal", solver: str = "exact",
                    max_steps: int | None = None) -> list:
    """``[{stp, objective, J, n_failed}]`` of ``F = J + W L / stp`` at every ``stp`` (mm), one vmapped
    evaluation (``cloud``: a cloud, or a :class:`jaxplan.diff.DiffSurface` supporting the largest
    ``stp``). ``n_failed`` > 0: the walk parted there (its J counts the steps it did not make at the
    worst per-step values, :func:`jaxplan.diff.mapping_objective`; :func:`tune_stp` never returns such a stp)."""
    pattern = diff.check_pattern(pattern)
    stps = np.asarray(stps, np.float64)
    if stps.ndim != 1 or len(stps) == 0 or not np.all(np.isfinite(stps) & (stps > 0)):
        raise JaxplanError("sweep stp values must be finite positive lengths in mm")
    length = diff.planar_length(pattern)
    surf = diff.prepare(cloud, float(stps.max()))
    slots = int(max_steps) if max_steps else diff.slots_for(pattern, float(stps.min()))
    uv = jnp.asarray(pattern, surf.grid.points.dtype)
    js, failed = _values(surf, uv, jnp.asarray(stps, uv.dtype), slots=slots, method=method, solver=solver)
    return [{"stp": float(s), "objective": float(j + weight * length / s), "J": float(j), "n_failed": int(n)}
            for s, j, n in zip(stps, np.asarray(js, np.float64), np.asarray(failed))]


def plot_tune(path, result: TuneResult, title: str = "") -> None:
    """F, J and the step term ``W L / stp`` against stp (from the sweep), with the tuned point and Eq. 5's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = sorted(result.sweep or result.history, key=lambda r: r["stp"])
    s = np.array([r["stp"] for r in pts])
    f = np.array([r["objective"] for r in pts])
    j = np.array([r["J"] for r in pts])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(s, f, "-", color="k", label="F = J + W L / stp")
    ax.plot(s, j, "--", color="tab:blue", label="J (Eq. 4)")
    ax.plot(s, result.weight * result.planar_length / s, ":", color="tab:orange", label="W L / stp (steps)")
    ax.plot([result.stp], [result.objective], "o", color="tab:red", label=f"tuned {result.stp:.3g} mm")
    ax.axvline(result.eq5_stp, color="tab:green", lw=1, label=f"Eq. 5 {result.eq5_stp:.3g} mm")
    ax.set_xlabel("stp (mm)")
    ax.set_ylabel("objective")
    ax.set_title(title or "step size tuned by gradient")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


__all__ = ["DEFAULT_WEIGHT", "TuneConfig", "TuneResult", "tune_stp", "sweep_objective", "plot_tune"]
