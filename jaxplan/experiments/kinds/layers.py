"""Kind ``layers``: the multi-layer fill of the murine-back model (``jaxplan.plan_layers``), mm, mm³.

One case plans every wound of one murine-back model (``density`` points/mm², ``noise`` mm, ``seed``)
up to the rebuilt skin with layer height ``layer_height`` and bead width ``width``, the wounds taken
from the model's labels (``labels = "label"``) or found by their depth below the rebuilt skin
(``labels = "depth"``). The row holds per wound: the layer count against the model's analytic depth
(``ceil(depth / h)`` is what the paper's Fig. 12 counts), the cavity volume against the analytic volume,
the deposition model's filled fraction and overfill, and the predicted deviation of the repaired top
from the rebuilt skin (mean, std, max: the paper's Fig. 13f measured it on the print).

``report``: the paper's Fig. 12 (layers per wound) and Fig. 13e-f (deviations) beside ours.
"""

from __future__ import annotations

import functools
import math
import time
from typing import Literal

import numpy as np
from pydantic import Field

from ..report import fmt, md_table, saver
from ..schema import CaseParams, PaperRef, fixed

DISTRIBUTE = True


class Params(CaseParams):
    density: float = Field(6.0, gt=0, description="points per mm² of the murine-back model")
    noise: float = Field(0.02, ge=0, description="scanner noise of the model, mm")
    labels: Literal["label", "depth"] = Field("label", description="wounds from the model's labels or found by depth")
    layer_height: float = Field(1.0, gt=0, description="layer height h, mm")
    width: float = Field(1.0, gt=0, description="bead width W, mm")
    alternate: bool = Field(True, description="rotate the raster direction by 90 degrees between layers")
    report: Literal["repair"] = fixed("repair", "the analysis drawn")


class Paper(PaperRef):
    layers: dict[str, int] = Field(default_factory=dict, description="layers per wound (Fig. 12), by wound label")
    deviation_mm: list[tuple[float, float]] = Field(default_factory=list,
                                                    description="printed deviations mean, std per wound (Fig. 13e)")
    deviation_max_mm: float | None = Field(None, description="largest printed deviation (Fig. 13f)")


def group(p: Params):
    return (p.density, p.noise, p.seed)


@functools.lru_cache(maxsize=2)
def _model(density, noise, seed):
    from ...murine import murine_back

    return murine_back(density=density, noise=noise, seed=seed)


def truth_volume(w, cell: float = 0.05) -> float:
    """The analytic cavity volume (mm³) of a murine wound: its depression integrated over the plane."""
    from ...murine import wall_profile as _wall

    r = max(w.a, w.b) * 1.3
    g = np.arange(-r, r, cell) + cell / 2
    X, Y = np.meshgrid(g + w.cx, g + w.cy)
    return float(np.sum(w.depth * _wall(w.rho(X, Y))) * cell * cell)


def run(cases: list[Params]) -> list[dict]:
    from ...layers.plan import plan_layers
    from ...murine import WOUNDS

    truth = {w.label: w for w in WOUNDS}
    out = []
    for p in cases:
        cloud, _ = _model(p.density, p.noise, p.seed)
        t0 = time.perf_counter()
        res = plan_layers(cloud, labels="depth" if p.labels == "depth" else None, progress=False,
                          layer_height=p.layer_height, width=p.width, alternate=p.alternate)
        total = time.perf_counter() - t0
        wounds = []
        for wl in res.wounds:
            m = wl.metrics
            lab = _truth_label(cloud.points[wl.wound.idx], truth)
            w = truth.get(lab)
            dev = m.get("top_deviation_mm") or {}
            wounds.append(dict(
                wound=lab, n_layers=m.get("n_layers"),
                truth_layers=None if w is None else int(round(w.depth / p.layer_height)),
                depth_max_mm=m.get("depth_max_mm"), truth_depth_mm=None if w is None else w.depth,
                volume_mm3=m.get("volume_mm3"), truth_volume_mm3=None if w is None else truth_volume(w),
                filled_fraction=m.get("filled_fraction"), overfill_fraction=m.get("overfill_fraction"),
                overfill_volume_mm3=m.get("overfill_volume_mm3"), deviation_mean_mm=dev.get("mean"),
                deviation_std_mm=dev.get("std"), deviation_max_mm=dev.get("max"),
                n_waypoints=m.get("n_waypoints"), skipped=wl.skipped,
                max_above_skin_mm=m.get("max_above_skin_mm"), max_below_bed_mm=m.get("max_below_bed_mm")))
        wounds.sort(key=lambda w: w["wound"])
        out.append(dict(wounds=wounds, n_wounds=len(wounds), time_s=total,
                        skin_s=res.timing.get("skin_s"), plan_s=res.timing.get("plan_s")))
    return out


def _truth_label(pts, truth) -> int:
    """The model wound nearest to the planned wound's centroid (``pts``: its points; wounds found by depth are
    numbered in the order found, not by the model's labels)."""
    c = np.asarray(pts)[:, :2].mean(axis=0)
    return min(truth, key=lambda k: math.hypot(truth[k].cx - c[0], truth[k].cy - c[1]))


# ------------------------------------------------------------------------------------- reports
def report(config, rows):
    paper = config.paper
    tab, lines = [], []
    for r in rows:
        p, m = r["params"], r["metrics"]
        for w in m["wounds"]:
            ref_layers = paper.layers.get(str(w["wound"]))
            vol_err = (None if not w["truth_volume_mm3"] or w["volume_mm3"] is None
                       else 100 * (w["volume_mm3"] / w["truth_volume_mm3"] - 1))
            tab.append([p["labels"], f"{p['layer_height']:g} / {p['width']:g}", str(w["wound"]),
                        fmt(w["truth_depth_mm"], ".2g"), fmt(w["depth_max_mm"], ".2f"), fmt(w["n_layers"]),
                        fmt(w["truth_layers"]), fmt(ref_layers), fmt(w["volume_mm3"], ".0f"),
                        fmt(vol_err, "+.1f"), fmt(_pct(w["filled_fraction"]), ".1f"),
                        fmt(_pct(w["overfill_fraction"]), ".1f"),
                        "-" if w["deviation_mean_mm"] is None else
                        f"{w['deviation_mean_mm']:.2f} ± {w['deviation_std_mm']:.2f}",
                        fmt(w["deviation_max_mm"], ".2f")])
        lines.append(f"- {p['labels']}, h {p['layer_height']:g} mm, W {p['width']:g} mm: {m['n_wounds']} wounds in "
                     f"{m['time_s']:.1f} s (skin {fmt(m['skin_s'], '.1f')} s, planning {fmt(m['plan_s'], '.1f')} s)")
    dev = ", ".join(f"{a:.2f} ± {b:.2f}" for a, b in paper.deviation_mm) or "-"
    out = ["## Fig. 12 and Fig. 13e-f: the murine-back model filled layer by layer", "",
           "Per wound: the analytic depth and layer count `round(depth / h)` beside ours and the paper's, the cavity "
           "volume (and its error against the analytic volume), the bead model's filled fraction and overfill (share "
           "of the cavity volume), and the predicted deviation of the repaired top from the rebuilt skin.", "",
           md_table(["wounds", "h / W (mm)", "wound", "depth (mm)", "depth found (mm)", "layers", "round(d/h)",
                     "paper layers", "volume (mm³)", "vs analytic (%)", "filled (%)", "overfill (%)",
                     "deviation (mm)", "max (mm)"], tab),
           f"Paper (Fig. 13e-f, printed and scanned, three wounds): deviations {dev} mm, max "
           f"{fmt(paper.deviation_max_mm, '.2f')} mm.", "", *lines, ""]
    if paper.why:
        out += [f"**Where we differ:** {paper.why}", ""]
    figs = {"fig12_layers.png": saver(lambda fig: _draw(fig, rows, paper), figsize=(10, 3.8))}
    return "\n".join(out), figs


def _pct(x):
    return None if x is None else 100.0 * x


def _draw(fig, rows, paper):
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    n = len(rows)
    for k, r in enumerate(rows):
        ws = r["metrics"]["wounds"]
        x = np.arange(len(ws)) + (k - (n - 1) / 2) * 0.8 / max(n, 1)
        lab = f"{r['params']['labels']}, h {r['params']['layer_height']:g}"
        ax1.bar(x, [w["n_layers"] or 0 for w in ws], width=0.8 / max(n, 1), label=lab)
        ax2.errorbar(x, [w["deviation_mean_mm"] or 0 for w in ws], yerr=[w["deviation_std_mm"] or 0 for w in ws],
                     fmt="o", capsize=3, label=f"{lab} (mean ± std)")
        ax2.plot(x, [w["deviation_max_mm"] or 0 for w in ws], "v", color="0.3")
    ws = rows[0]["metrics"]["wounds"]
    ticks = np.arange(len(ws))
    if paper.layers:
        ax1.plot(ticks, [paper.layers.get(str(w["wound"]), np.nan) for w in ws], "k_", ms=22, mew=2, label="paper")
    ax1.set_xticks(ticks, [f"wound {w['wound']}" for w in ws])
    ax1.set_ylabel("layers")
    ax1.legend(fontsize=7)
    ax1.set_title("Fig. 12: layers per wound")
    px = len(ws) + np.arange(len(paper.deviation_mm))
    if len(px):
        ax2.errorbar(px, [mu for mu, _ in paper.deviation_mm], yerr=[sd for _, sd in paper.deviation_mm], fmt="s",
                     color="0.4", capsize=3, label="paper, printed (mean ± std)")
    if paper.deviation_max_mm:
        ax2.axhline(paper.deviation_max_mm, color="k", ls=":", lw=0.8, label="paper max")
    ax2.set_xticks(np.r_[ticks, px], [f"wound {w['wound']}" for w in ws] + [f"paper {j + 1}" for j in range(len(px))],
                   fontsize=8)
    ax2.set_ylabel("deviation from the rebuilt skin (mm)")
    ax2.legend(fontsize=7)
    ax2.set_title("Fig. 13f: predicted top deviation (▼ max)")
