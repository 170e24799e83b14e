"""Kind ``scale``: wounds planned per second against the number of wounds, serial and on a local Ray.

One case plans ``n_wounds`` wounds of the murine-back model (copies drawn with seeds ``seed``,
``seed + 1``, ... four wounds each) at filament ``width``: ``workers = 1`` in this process with one
batched ``plan_wounds`` call, ``workers > 1`` as that many Ray actors (a local Ray on this machine's
cores unless one is running), each planning its share in one batched call and keeping its compiled
kernels from round to round. The time is the wall time of a second, warm round (the first compiles
the kernels in every process), without the coverage metrics: ``wounds_per_s = n_wounds / time``. The
kind times Ray itself, so it always runs in the driver.
"""

from __future__ import annotations

import atexit
import functools
import os
import time

import numpy as np
from pydantic import Field

from ..report import md_table, saver
from ..schema import CaseParams, PaperRef, fixed

DISTRIBUTE = False


class Params(CaseParams):
    n_wounds: int = Field(4, ge=1, description="wounds planned together")
    workers: int = Field(1, ge=1, description="1: this process; more: that many local Ray actors")
    density: float = Field(6.0, gt=0, description="points per mm² of the murine-back model")
    width: float = Field(0.5, gt=0, description="filament width, mm")
    reps: int = fixed(1, "timed warm rounds (the median is kept)", ge=1)


class Paper(PaperRef):
    pass


@functools.lru_cache(maxsize=8)
def _wounds(density: float, seed: int, n: int) -> tuple:
    from ... import surfaces
    from ...fill.select import select_wounds

    out = []
    k = 0
    while len(out) < n:
        cloud = surfaces.make_surface("murine-back", density=density, seed=seed + k)
        out += select_wounds(cloud)[0]
        k += 1
    return tuple(out[:n])


def plan_share(density: float, seed: int, n: int, lo: int, hi: int, width: float) -> float:
    """Plan wounds ``lo:hi`` of the ``n`` of :func:`_wounds` in one call; returns the planning time (s)."""
    from ...aot import enable_compile_cache
    from ...fill.plan import plan_wounds

    enable_compile_cache()
    w = list(_wounds(density, seed, n)[lo:hi])
    t0 = time.perf_counter()
    plan_wounds(w, width=width, metrics=False, progress=False)
    return time.perf_counter() - t0


class ShareWorker:
    """A Ray actor planning one share ``lo:hi`` of the wounds: its wounds and compiled kernels stay between rounds."""

    def __init__(self, density: float, seed: int, n: int, lo: int, hi: int, width: float):
        self.args = (density, seed, n, lo, hi, width)

    def plan(self) -> float:
        return plan_share(*self.args)


_RAY = {"started": False}


def _ray():
    import warnings

    import ray

    # Ray starts its processes with fork + exec (no shared state): JAX's warning about forking does not apply
    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
    if not ray.is_initialized():
        env = {k: os.environ[k] for k in ("JAXPLAN_CACHE_DIR",) if k in os.environ}
        os.environ.setdefault("RAY_worker_niceness", "0")  # Ray's default (nice 15) would time Ray at low priority
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR", runtime_env={"env_vars": env} if env else None)
        _RAY["started"] = True
        atexit.register(ray.shutdown)
    return ray


def run(cases: list[Params]) -> list[dict]:
    try:
        return _run(cases)
    except BaseException:  # Ctrl-C: the command may end with os._exit, so do not leave a Ray started here
        if _RAY["started"]:
            import ray

            ray.shutdown()
            _RAY["started"] = False
        raise


def _run(cases: list[Params]) -> list[dict]:
    out = []
    for p in cases:
        times = []
        if p.workers == 1:
            _wounds(p.density, p.seed, p.n_wounds)
            plan_share(p.density, p.seed, p.n_wounds, 0, p.n_wounds, p.width)  # compile
            for _ in range(p.reps):
                t0 = time.perf_counter()
                plan_share(p.density, p.seed, p.n_wounds, 0, p.n_wounds, p.width)
                times.append(time.perf_counter() - t0)
        else:
            ray = _ray()
            cuts = np.linspace(0, p.n_wounds, min(p.workers, p.n_wounds) + 1).round().astype(int)
            shares = [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
            # one actor per share: a long-lived process that keeps its wounds and compiled kernels between rounds
            Share = ray.remote(num_cpus=1, max_restarts=0)(ShareWorker)
            actors = [Share.remote(p.density, p.seed, p.n_wounds, a, b, p.width) for a, b in shares]
            try:
                ray.get([a.plan.remote() for a in actors])  # round 0 compiles in every actor
                for _ in range(p.reps):
                    t0 = time.perf_counter()
                    ray.get([a.plan.remote() for a in actors])
                    times.append(time.perf_counter() - t0)
            finally:
                for a in actors:
                    ray.kill(a)
        t = float(np.median(times))
        out.append({"time_s": t, "wounds_per_s": p.n_wounds / t, "tasks": 1 if p.workers == 1 else len(shares),
                    "cpus": os.cpu_count(), "backend": "serial" if p.workers == 1 else "actors"})
    return out


def _backend(p: dict, m: dict) -> str:
    """How a row ran: "serial", or "Ray, N actors" / "Ray, N tasks" (rows before the actors carry no backend)."""
    return "serial" if p["workers"] == 1 else f"Ray, {p['workers']} {m.get('backend', 'tasks')}"


def _ratio_sentence(ratio_rows: list[list[str]], labels: dict) -> str:
    """One sentence of what the ratio table says, made from its rows (wounds, workers, ratio)."""
    parts = [f"{ratio} at {n} wounds" for n, _, ratio in ratio_rows]
    kinds = sorted({labels[int(w)].removeprefix("Ray, ") for _, w, _ in ratio_rows})
    text = (f"In these rows, Ray with {' and '.join(kinds)} planned {' and '.join(parts)} the wounds per second of "
            "one serial batched call (above 1x: faster than serial).")
    if any(k.endswith("tasks") for k in kinds):
        text += (" These rows were timed with Ray tasks, before the workers became actors (the text below describes "
                 "the actors): rerun the config to time them.")
    return text


def report(config, rows):
    tab, series, labels = [], {}, {}
    for r in sorted(rows, key=lambda r: (r["params"]["workers"], r["params"]["n_wounds"])):
        p, m = r["params"], r["metrics"]
        series.setdefault(p["workers"], []).append((p["n_wounds"], m["wounds_per_s"]))
        labels[p["workers"]] = _backend(p, m)
        tab.append([str(p["n_wounds"]), _backend(p, m), f"{m['time_s']:.2f}", f"{m['wounds_per_s']:.2f}"])
    base = dict(series.get(1, []))
    ratio_rows = []
    for w, pts in series.items():
        if w == 1:
            continue
        for n, v in pts:
            if n in base:
                ratio_rows.append([str(n), f"{w}", f"{v / base[n]:.2f}x"])
    out = ["## Scale: wounds per second against the number of wounds", "",
           f"murine-back wounds, warm (second round), without the coverage metrics; {rows[0]['metrics']['cpus']} "
           "CPU cores.", "", md_table(["wounds", "back-end", "time (s)", "wounds/s"], tab)]
    if ratio_rows:
        out += ["Ray against serial (same number of wounds, same run):", "",
                md_table(["wounds", "Ray workers", "speed-up"], ratio_rows), _ratio_sentence(ratio_rows, labels), ""]
    out += ["The paper reports no throughput figure (one wound at a time).", ""]
    if config.paper.why:
        out += [config.paper.why, ""]

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1)
        for w, pts in sorted(series.items()):
            pts = sorted(pts)
            ax.plot([a for a, _ in pts], [b for _, b in pts], "o-", label=labels[w])
        ax.set_xscale("log", base=2)
        ax.set_xlabel("wounds planned together")
        ax.set_ylabel("wounds per second")
        ax.legend()

    return "\n".join(out), {"scale.png": saver(draw, (6, 4))}


