"""Volumetric wounds (issue 13): skin rebuild and all layers of the murine-back model, per wound and in total;
the layers planned as one batch against one call per wound and one call per layer.

    .venv/bin/python benchmarks/bench_layers.py [--density 3] [--repeat 2] [--out FILE]

Each batching mode is run ``repeat`` times in this process and its last (warm: compiled) run is reported, so
the modes are compared side by side in one run on one machine. Defaults take about a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import datetime, timezone

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _report import machine, publish, table  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--density", type=float, default=3.0, help="points per mm² of the murine back")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    import numpy as np

    from jaxplan.layers.config import LayersConfig
    from jaxplan.layers.depth import labelled_wounds
    from jaxplan.layers.plan import plan_layers
    from jaxplan.murine import murine_back, skin_z

    cloud, _ = murine_back(density=a.density, noise=0.02)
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
    res = {}
    for mode in ("all", "wound", "layer"):
        for _ in range(a.repeat):
            t = time.perf_counter()
            r = plan_layers(cloud, config=cfg, progress=False, batch=mode)
            res[mode] = (time.perf_counter() - t, r)
    base = res["all"][0]
    r = res["all"][1]
    rows = []
    for wl in r.wounds:
        m = wl.metrics
        td = m["top_deviation_mm"]
        rows.append([str(m["wound"]), str(m["n_layers"]), f"{m['volume_mm3']:.1f}", f"{100 * m['filled_fraction']:.1f}",
                     f"{100 * m['overfill_fraction']:.2f}", f"{td['mean']:.3f} ± {td['std']:.3f}", f"{td['max']:.3f}",
                     f"{m['time_s']:.2f}"])
    lines = [f"# bench_layers ({datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC)", machine(),
             f"murine back, density {a.density:g} points/mm², noise 0.02 mm, h = W = 1 mm", "",
             f"skin rebuild of the 4 wounds (labels): {t_skin:.2f} s", ""]
    lines += table(["wound", "rim points", "noise est. mm", "skin RMS err mm", "skin max err mm", "volume mm³"],
                   "rrrrrr", rows_skin)
    lines += ["", f"all layers, one batch: {base:.2f} s in total (skin {r.timing['skin_s']:.2f} s, layer clouds "
              f"{r.timing['layer_clouds_s']:.2f} s, fill {r.timing['plan_s']:.2f} s)", ""]
    lines += table(["wound", "layers", "volume mm³", "filled %", "overfill %", "deviation mm", "max mm", "time s"],
                   "rrrrrrrr", rows)
    lines += ["", "batching (warm, last of %d runs each):" % a.repeat, ""]
    lines += table(["mode", "total s", "fill s", "vs one batch"], "lrrr",
                   [[m, f"{res[m][0]:.2f}", f"{res[m][1].timing['plan_s']:.2f}", f"{res[m][0] / base:.2f}x"]
                    for m in ("all", "wound", "layer")])
    publish("\n".join(lines), a.out)


if __name__ == "__main__":
    main()
