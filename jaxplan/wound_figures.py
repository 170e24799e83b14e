"""Figures of wound fill paths (matplotlib, Agg backend). Lengths in millimetres.

One figure per wound: left, the view from above (the wound's tangent plane,
looking against its mean normal): wound points, the outline, the indented
outline, the path coloured by pass and the turns in grey; middle, the same in
3-D (world coordinates); right (when coverage was simulated), the coverage
map from above: wound covered by the swept filament, gaps (wound left bare)
and overfill (filament outside the wound).
"""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_wound(plan, path, baseline=None, title: str | None = None) -> None:
    """Write the figure of ``plan`` (a :class:`jaxplan.fill.WoundPlan`) to ``path`` (PNG)."""
    from ._atomic import atomic_path

    plt = _plt()
    w = plan.wound
    reg = w.region
    cmap_ = getattr(plan, "coverage_map", None)
    ncol = 3 if cmap_ is not None else 2
    fig = plt.figure(figsize=(6.5 * ncol, 5.5))
    ax = fig.add_subplot(1, ncol, 1)
    wuv = reg.to_uv(w.points)
    ax.scatter(wuv[:, 0], wuv[:, 1], s=1, c="#e8a0a0", lw=0, label="wound points")
    for k, line in enumerate(reg.outline):
        ax.plot(line[:, 0], line[:, 1], "k-", lw=0.8, label="outline" if k == 0 else None)
    if plan.params is not None:
        import contourpy

        nu, nv = reg.sdf.shape
        gen = contourpy.contour_generator(reg.u0 + reg.cell * np.arange(nu), reg.v0 + reg.cell * np.arange(nv),
                                          reg.sdf.T, line_type="Separate")
        for k, line in enumerate(gen.lines(plan.params.indentation)):
            ax.plot(line[:, 0], line[:, 1], "k--", lw=0.6, label="indented outline" if k == 0 else None)
    cmap = plt.get_cmap("viridis")
    npass = max(int(plan.pass_id.max()) + 1, 1) if len(plan.pass_id) else 1
    puv = reg.to_uv(plan.points) if len(plan.points) else np.zeros((0, 2))
    if len(puv) > 1:
        from matplotlib.collections import LineCollection

        # one segment per pair of consecutive waypoints of a stroke: coloured by pass, turns in grey
        a = np.flatnonzero(plan.stroke[:-1] == plan.stroke[1:])
        b = a + 1
        turn = plan.connector[a] | plan.connector[b] | (plan.pass_id[a] != plan.pass_id[b])
        cols = cmap(plan.pass_id[a] / max(npass - 1, 1))
        cols[turn] = (0.5, 0.5, 0.5, 1.0)
        ax.add_collection(LineCollection(np.stack([puv[a], puv[b]], axis=1), colors=cols, linewidths=0.7))
        ax.autoscale_view()
    if baseline is not None and len(baseline.points):
        buv = reg.to_uv(baseline.points)
        ax.plot(buv[:, 0], buv[:, 1], "r-", lw=0.4, alpha=0.6, label="projection baseline")
    ax.set_aspect("equal")
    ax.set_xlabel("u along principal direction (mm)")
    ax.set_ylabel("v (mm)")
    m = plan.metrics
    cov = m.get("coverage")
    sub = f"coverage {100 * cov:.2f}%  gaps {m.get('gap_area_mm2', 0):.2f} mm²" if cov is not None else ""
    ax.set_title(title or f"wound {w.index}: {m.get('area_mm2', 0):.1f} mm², {m.get('n_passes', 0)} passes\n{sub}",
                 fontsize=9)
    ax.legend(loc="upper right", fontsize=7, markerscale=4)
    ax3 = fig.add_subplot(1, ncol, 2, projection="3d")
    sel = np.random.default_rng(0).permutation(len(w.points))[:6000]
    ax3.scatter(*w.points[sel].T, s=0.5, c="#e8a0a0", alpha=0.5)
    if len(plan.points):
        col = cmap(plan.pass_id / max(npass - 1, 1))
        ax3.scatter(*plan.points.T, s=1.5, c=col)
        for s in np.unique(plan.stroke):
            q = plan.points[plan.stroke == s]
            ax3.plot(*q.T, "-", color="0.3", lw=0.3)
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)")
    lo, hi = w.points.min(axis=0), w.points.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax3.set_xlim(c[0] - r, c[0] + r)
    ax3.set_ylim(c[1] - r, c[1] + r)
    ax3.set_zlim(c[2] - r, c[2] + r)
    ax3.set_title("3-D, coloured by pass", fontsize=9)
    if cmap_ is not None:
        _coverage_panel(fig.add_subplot(1, ncol, 3), plan, cmap_)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _coverage_panel(ax, plan, cm) -> None:
    """The simulated coverage from above: covered wound, gaps and overfill (mm, mm²)."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    ins, cov = cm["grid_inside"], cm["grid_covered"]
    # 0 covered wound, 1 gap, 2 overfill, NaN untouched skin
    img = np.where(ins, np.where(cov, 0.0, 1.0), np.where(cov, 2.0, np.nan))
    u, v, c = cm["grid_u"], cm["grid_v"], cm["cell"]
    colors = ListedColormap(["#b7dfb0", "#d62728", "#ff9f1c"])
    ax.imshow(img.T, origin="lower", cmap=colors, vmin=-0.5, vmax=2.5, interpolation="nearest",
              extent=[u[0] - c / 2, u[-1] + c / 2, v[0] - c / 2, v[-1] + c / 2])
    for line in plan.wound.region.outline:
        ax.plot(line[:, 0], line[:, 1], "k-", lw=0.5)
    m = plan.metrics
    ax.legend(handles=[Patch(color="#b7dfb0", label="covered"),
                       Patch(color="#d62728", label=f"gap {m.get('gap_area_mm2', 0):.2f} mm²"),
                       Patch(color="#ff9f1c", label=f"overfill {m.get('overfill_area_mm2', 0):.2f} mm²")],
              loc="upper right", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("u along principal direction (mm)")
    ax.set_ylabel("v (mm)")
    ax.set_title(f"simulated coverage (filament {plan.params.width:g} mm swept along the path)", fontsize=9)


def plot_comparison(rows, path) -> None:
    """Bar chart of conformal vs projection coverage per case (``rows``: dicts with
    ``case``, ``conformal``, ``projection`` coverages in [0, 1])."""
    from ._atomic import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(rows) + 2), 4))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [100 * r["conformal"] for r in rows], 0.4, label="conformal (direct zigzag)")
    ax.bar(x + 0.2, [100 * r["projection"] for r in rows], 0.4, label="bounding-box zigzag, projected")
    ax.set_xticks(x)
    ax.set_xticklabels([r["case"] for r in rows], rotation=40, ha="right", fontsize=7)
    lo = min([100 * min(r["conformal"], r["projection"]) for r in rows] + [90])
    ax.set_ylim(max(0, lo - 3), 100.5)
    ax.set_ylabel("coverage S_e/S_d (%)")
    ax.axhline(99, color="k", lw=0.5, ls="--")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
