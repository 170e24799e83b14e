"""Volumetric wounds (issue 13): the layers of one wound planned as one batch against one by one, side by side in
one process; with ``--full`` also the skin rebuild and all layers of the murine-back model, per wound and in total.

    .venv/bin/python benchmarks/bench_layers.py [--wound 1] [--density 3] [--repeat 3] [--full] [--out FILE]

The batch comparison times only the stage batching changes, the single-layer fill of every layer
(:func:`jaxplan.fill.plan.plan_wounds`): the layers' fill inputs are prepared once, then planned ``repeat``
times as one call (all layers of the wound in one batched step kernel) and as one call per layer, alternating,
and the fastest run of each is reported (both warm: compiled in the first round). Default: wound 1 (five
layers at h = W = 1 mm), about a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import datetime, timezone

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _report import machine, publish, table  # noqa: E402


def batch_vs_layers(cloud, wound_index: int, repeat: int):
    """``(n_layers, n_waypoints, best one-batch s, best one-by-one s)`` for the layers of wound ``wound_index``."""
    from jaxplan.fill.plan import plan_wounds
    from jaxplan.layers.config import LayersConfig
    from jaxplan.layers.depth import labelled_wounds
    from jaxplan.layers.plan import _fill_wounds, fill_config
    from jaxplan.layers.stack import layer_clouds

    cfg = LayersConfig()
    fcfg = fill_config(cfg)
    cloud = cloud.with_normals()
    w = [x for x in labelled_wounds(cloud, None, cfg) if x.label == wound_index][0]
    lcs = layer_clouds(cloud.points, w, cfg, support=cloud.points[w.skin.rim_index])
    jobs = [fw for _, _, fw in _fill_wounds(cloud, [w], [lcs], cfg, fcfg)]
    best = {"batch": float("inf"), "layers": float("inf")}
    n_wp = {}
    for _ in range(repeat):
        t = time.perf_counter()
        plans = plan_wounds(jobs, config=fcfg, progress=False)
        best["batch"] = min(best["batch"], time.perf_counter() - t)
        n_wp["batch"] = sum(len(p.points) for p in plans if p.skipped is None)
        t = time.perf_counter()
        one = [plan_wounds([j], config=fcfg, progress=False)[0] for j in jobs]
        best["layers"] = min(best["layers"], time.perf_counter() - t)
        n_wp["layers"] = sum(len(p.points) for p in one if p.skipped is None)
    return len(lcs), n_wp, best["batch"], best["layers"]


def full_table(cloud, density: float) -> list[str]:
    """The skin rebuild and all layers of the murine back (one batch), per wound and in total."""
    import numpy as np

    from jaxplan.layers.config import LayersConfig
    from jaxplan.layers.depth import labelled_wounds
    from jaxplan.layers.plan import plan_layers
    from jaxplan.murine import skin_z

    cfg = LayersConfig()
    t = time.perf_counter()
    ws = labelled_wounds(cloud, None, cfg)
    t_skin = time.perf_counter() - t
    rows_skin = []
    for w in ws:
        uv = w.skin.to_frame(cloud.points[w.idx])[:, :2]
        s = w.skin.surface(uv)
        err = (s[:, 2] - skin_z(s[:, 0], s[:, 1])) * w.skin.normals(uv)[:, 2]
        rows_skin.append([str(w.index), f"{w.skin.n_rim}", f"{w.skin.noise:.4f}", f"{np.sqrt(np.mean(err**2)):.4f}",
                          f"{np.abs(err).max():.4f}", f"{w.volume_mm3:.1f}"])
    t = time.perf_counter()
    r = plan_layers(cloud, config=cfg, progress=False)
    total = time.perf_counter() - t
    rows = []
    for wl in r.wounds:
        m = wl.metrics
        td, rb = m["top_deviation_mm"], m["deposition"]["rigid_beads"]
        rows.append([str(m["wound"]), str(m["n_layers"]), f"{m['volume_mm3']:.1f}",
                     f"{100 * m['filled_fraction']:.1f}", f"{100 * m['overfill_fraction']:.2f}",
                     f"{td['mean']:.3f} ± {td['std']:.3f}", f"{td['max']:.2f}",
                     f"{100 * m['deposition']['deposited_fraction']:.1f}",
                     f"{100 * rb['filled_fraction']:.1f} / {100 * rb['overfill_fraction']:.1f} / "
                     f"{rb['top_deviation_mm']['mean']:.2f} / {rb['top_deviation_mm']['max']:.2f}",
                     f"{m['time_s']:.2f}"])
    lines = [f"skin rebuild of the 4 wounds (labels): {t_skin:.2f} s", ""]
    lines += table(["wound", "rim points", "noise est. mm", "skin RMS err mm", "skin max err mm", "volume mm³"],
                   "rrrrrr", rows_skin)
    lines += ["", f"all layers, one batch: {total:.2f} s in total (skin {r.timing['skin_s']:.2f} s, layer clouds "
              f"{r.timing['layer_clouds_s']:.2f} s, fill {r.timing['plan_s']:.2f} s)", ""]
    lines += table(["wound", "layers", "volume mm³", "filled %", "overfill %", "deviation mm", "max mm",
                    "extruded % of cavity", "rigid beads: filled % / overfill % / mean / max", "time s"],
                   "rrrrrrrrrr", rows)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--wound", type=int, default=1, help="murine wound whose layers are batched (1: five layers)")
    ap.add_argument("--density", type=float, default=3.0, help="points per mm² of the murine back")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--full", action="store_true", help="also the skin rebuild and all layers of all wounds")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    from jaxplan.murine import murine_back

    cloud, _ = murine_back(density=a.density, noise=0.02)
    load0 = os.getloadavg()[0]
    n_layers, n_wp, tb, tl = batch_vs_layers(cloud, a.wound, a.repeat)
    load1 = os.getloadavg()[0]
    lines = [f"# bench_layers ({datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC)", machine(),
             f"murine back, density {a.density:g} points/mm², noise 0.02 mm, h = W = 1 mm; "
             f"load average {load0:.1f} -> {load1:.1f}", "",
             f"wound {a.wound}: {n_layers} layers, the single-layer fill of every layer (best of {a.repeat}, warm):",
             ""]
    lines += table(["mode", "fill s", "waypoints", "vs one batch"], "lrrr",
                   [["all layers in one batched call", f"{tb:.2f}", str(n_wp["batch"]), "1.00x"],
                    ["one call per layer", f"{tl:.2f}", str(n_wp["layers"]), f"{tl / tb:.2f}x"]])
    if a.full:
        lines += [""] + full_table(cloud, a.density)
    publish("\n".join(lines), a.out)


if __name__ == "__main__":
    main()
