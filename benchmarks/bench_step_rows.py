"""Cost of the wound planner's step-kernel calls against their row count, on all cores and on one.

    .venv/bin/python benchmarks/bench_step_rows.py [--wounds 64] [--out benchmarks/results/step_rows.md]

Every conformal step of the wound planner (dot-array walk, pass march) goes
through ``jaxplan.fill.batch.step_batch``: one jit-compiled, vmapped call of the
planner's step kernel (ROI gather, quadric fit, Eq. (4) solve) for a set of
rows, padded to ``fill.batch.row_bucket(rows)``. This script

1. plans ``--wounds`` benchmark bowls of ``bench_wounds.py`` as one batch
   and one by one, recording every call's row count: real rows and padded
   rows per wound;
2. takes real rows from that batch and times the compiled kernel alone at
   8 ... 4,096 rows per call (warm, best of 5), in a child process on all of
   the machine's cores and in one pinned to a single core.

3. times, side by side in one process (each after a warm-up), the batch of
   ``--wounds`` bowls and the loop over the first ``--loop`` of them with
   ``FillConfig.step_min_rows`` at its default (128) and at 8.

What it shows: the time per row at 8 rows is the time per row at 4,096 on one
core (the kernel has no fixed cost to amortize), and a large call is faster
per row only by spreading its rows over the cores. So batching the kernel can
gain at most the core count over a loop that pads no rows. The rest of a
batch's lead over the loop is the loop's padding of small calls (which the
default keeps, so that a fresh process traces and loads fewer shapes) and
per-call overhead.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _report  # noqa: E402

SIZES = (8, 64, 512, 4096)


def _capture(n, loop=True):
    """Plan ``n`` bowls as a batch and one by one; return the batch's step rows and per-call row counts."""
    import bench_wounds

    from jaxplan import fill as W
    from jaxplan.fill import batch as B
    from jaxplan.fill import passes as PS

    pool = bench_wounds.make_wounds(n)
    calls, keep = [], {}
    orig = B.step_batch

    def spy(index, *args):
        calls.append(len(args[0]))
        if len(args[0]) > len(keep.get("rows", ((),))[0]):
            keep["index"], keep["rows"] = index, args[:7]
        return orig(index, *args)

    B.step_batch = PS.step_batch = spy  # a spy on the two callers, not a setting
    try:
        W.plan_wounds(pool, width=0.5, metrics=False, progress=False)
        batch = list(calls)
        calls.clear()
        for w in pool if loop else ():
            W.plan_wounds([w], width=0.5, metrics=False, progress=False)
        loop = list(calls)
    finally:
        B.step_batch = PS.step_batch = orig
    return keep["index"], keep["rows"], batch, loop


def _child(n):
    """Time the compiled kernel at each size of SIZES; print JSON (ms per call)."""
    import jax
    import jax.numpy as jnp

    from jaxplan.fill import batch as B

    index, rows, _, _ = _capture(n, loop=False)
    P, D, N, prev, hp, turn, stp = rows
    fn = lambda grid, *a: B._step_rows(grid, index.cap, np.float32(B._roi_min(index)), *a)  # noqa: E731
    o = index.origin
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    out = {}
    for b in SIZES:
        i = np.arange(b) % len(P)
        args = [f32(P[i] - o), f32(D[i]), f32(N[i]), f32(prev[i] - o), jnp.asarray(hp[i]), f32(turn[i]), f32(stp[i])]
        jax.block_until_ready(fn(index.grid, *args))  # compile this shape
        best = np.inf
        for _ in range(5):
            t = time.perf_counter()
            jax.block_until_ready(fn(index.grid, *args))
            best = min(best, time.perf_counter() - t)
        out[b] = best * 1e3
    print(json.dumps(out))


def _run_child(n, cpu=None):
    cmd = [sys.executable, __file__, "--child", "--wounds", str(n)] + ([] if cpu is None else ["--cpu", str(cpu)])
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return {int(k): v for k, v in json.loads(r.stdout.strip().splitlines()[-1]).items()}


def _throughput(n, n_loop):
    """Waypoints/s of the batch and of the loop at step_min_rows 128 (default) and 8, side by side."""
    import bench_wounds

    from jaxplan import fill as W
    from jaxplan.config import FillConfig

    pool = bench_wounds.make_wounds(n)
    default = FillConfig().step_min_rows

    def rate(groups, cfg):
        for g in groups:  # warm-up: compile every shape these calls use
            W.plan_wounds(g, width=0.5, metrics=False, progress=False, config=cfg)
        t = time.perf_counter()
        wp = sum(len(p.points) for g in groups
                 for p in W.plan_wounds(g, width=0.5, metrics=False, progress=False, config=cfg))
        return wp / (time.perf_counter() - t)

    out = {}
    for rows in (default, 8):
        cfg = FillConfig(step_min_rows=rows)
        out[f"batch of {n}, step_min_rows {rows}"] = rate([pool], cfg)
        out[f"loop over {n_loop}, step_min_rows {rows}"] = rate([[w] for w in pool[:n_loop]], cfg)
    return out


def run(n, n_loop):
    from jaxplan.config import FillConfig
    from jaxplan.fill.batch import row_bucket

    cfg = FillConfig()
    _, _, batch, loop = _capture(n)
    pad = lambda cs: sum(row_bucket(c, cfg) for c in cs)
    cores = sorted(os.sched_getaffinity(0))
    t_all = _run_child(n)
    t_one = _run_child(n, cores[0]) if len(cores) > 1 else t_all
    lines = [
        f"{_report.machine()}; {n} benchmark bowls (width 0.5 mm), rows padded by `fill.batch.row_bucket` "
        f"(up to {cfg.step_min_rows} rows one call of {cfg.step_min_rows}, more in calls of {cfg.step_chunk_rows})",
        "",
        *_report.table(["planning", "calls per wound", "step rows per wound", "padded rows per wound"], "lrrr",
                       [[f"batch of {n}", f"{len(batch) / n:.2f}", f"{sum(batch) / n:.1f}", f"{pad(batch) / n:.1f}"],
                        ["loop, one wound per call", f"{len(loop) / n:.2f}", f"{sum(loop) / n:.1f}",
                         f"{pad(loop) / n:.1f}"]]),
        "",
        *_report.table(["rows per call", f"ms per call, {len(cores)} cores", f"µs per row, {len(cores)} cores",
                        "ms per call, 1 core", "µs per row, 1 core"], "rrrrr",
                       [[f"{b}", f"{t_all[b]:.2f}", f"{t_all[b] / b * 1e3:.1f}", f"{t_one[b]:.2f}",
                         f"{t_one[b] / b * 1e3:.1f}"] for b in SIZES]),
    ]
    best = min(t_all[b] / b for b in SIZES)
    small = t_one[SIZES[0]] / SIZES[0]
    lines += [
        "",
        f"Kernel time per wound: batch ≥ {sum(batch) / n * best:.1f} ms (its real rows at the best rate), "
        f"loop ≈ {pad(loop) / n * small:.1f} ms (its padded rows at the {SIZES[0]}-row rate on one core). "
        f"Per row, the best rate is {small / best:.1f}x the {SIZES[0]}-row rate on one core: the most that "
        "batching can gain on the kernel over a loop that pads nothing.",
    ]
    rates = _throughput(n, n_loop)
    ref = rates[f"loop over {n_loop}, step_min_rows {cfg.step_min_rows}"]
    lines += [""] + _report.table(["planning (side by side, one process)", "waypoints/s", "/ loop at the default"],
                                  "lrr", [[k, f"{v:.0f}", f"{v / ref:.2f}x"] for k, v in rates.items()])
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wounds", type=int, default=64)
    ap.add_argument("--loop", type=int, default=16)
    ap.add_argument("--out", default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cpu", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.cpu is not None:  # before JAX starts its thread pool
        os.sched_setaffinity(0, {a.cpu})
    if a.child:
        _child(a.wounds)
        return
    _report.publish(run(a.wounds, a.loop), a.out)


if __name__ == "__main__":
    main()
