"""``jaxplan fill``'s outputs (mm): per wound k ``wound_k.csv`` (the tool path, layer 1 the bed first),
``wound_k.ply`` (the same path for CloudCompare/MeshLab: a ``layer`` property, edges on the printed segments
only), ``wound_k.json``, ``wound_k.png``; ``skin.ply`` (the rebuilt skin, with normals) and ``summary.json``."""

from __future__ import annotations

from pathlib import Path

from .._atomic import write_json
from ..results import metrics_json
from ..toolpath import clean_json


def write_outputs(result, out_dir, figures: bool = True, extra: dict | None = None) -> dict:
    """Write every file of ``result`` (a :class:`~jaxplan.layers.plan.LayersResult`) into ``out_dir``."""
    from ..io import save_cloud
    from ..toolpath import write_toolpath, write_toolpath_ply

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = result.config
    for wl in result.wounds:
        k = wl.wound.index
        m = dict(wl.metrics)
        if wl.skipped is None:
            write_toolpath(out / f"wound_{k}.csv", wl.toolpath, json_sidecar=False)
            write_toolpath_ply(out / f"wound_{k}.ply", wl.toolpath)
            m.update(csv=f"wound_{k}.csv", ply=f"wound_{k}.ply", toolpath=wl.toolpath.header())
            if figures:
                from .figures import plot_layers

                plot_layers(wl, out / f"wound_{k}.png", float(cfg.width), float(cfg.layer_height))
                m["figure"] = f"wound_{k}.png"
        write_json(out / f"wound_{k}.json", metrics_json(m))
    save_cloud(out / "skin.ply", result.skin)
    summary = result.summary()
    summary["skin"] = "skin.ply"
    if extra:
        summary.update(extra)
    write_json(out / "summary.json", clean_json(summary))
    return summary


def table(result) -> str:
    """A printable table of a :class:`~jaxplan.layers.plan.LayersResult`."""
    lines = [f"{'wound':>5} {'layers':>6} {'depth mm':>8} {'vol mm3':>8} {'filled':>7} {'overfill':>8} "
             f"{'dev mean':>8} {'dev max':>7} {'waypts':>6}"]
    for wl in result.wounds:
        m = wl.metrics
        if wl.skipped:
            lines.append(f"{m['wound']:>5} skipped: {wl.skipped}")
            continue
        t = m["top_deviation_mm"]
        lines.append(f"{m['wound']:>5} {m['n_layers']:>6} {m['depth_max_mm']:8.2f} {m['volume_mm3']:8.1f} "
                     f"{100 * m['filled_fraction']:6.1f}% {100 * m['overfill_fraction']:7.2f}% {t['mean']:8.3f} "
                     f"{t['max']:7.3f} {m['n_waypoints']:6d}")
    return "\n".join(lines)


def demo_layers(out_dir, density: float = 2.0, seed: int = 0, progress=None) -> str:
    """``jaxplan demo``'s multi-layer part: every wound of the murine-back model filled layer by layer up to
    its rebuilt skin at h = W = 1 mm (the wounds from the model's labels), the outputs of ``jaxplan fill``
    under ``out_dir``; returns the per-wound layer table (wound 1 five layers, wound 3 one)."""
    from ..murine import murine_back
    from .plan import plan_layers

    cloud, _ = murine_back(density=density, noise=0.02, seed=seed)
    result = plan_layers(cloud, progress=progress)
    write_outputs(result, out_dir, extra=dict(model="murine-back", density=density, noise=0.02))
    return (f"murine-back wounds, multi-layer fill up to the rebuilt skin (h = W = 1 mm, density {density:g} "
            f"points/mm²):\n" + table(result))
