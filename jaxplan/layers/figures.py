"""Figures of a multi-layer fill (matplotlib, Agg backend; mm).

Per wound: the layers stacked in 3-D (coloured by layer), a cross-section through the wound's centre
across its principal direction (bed, rebuilt skin, the beads as W x bead-height boxes, the predicted repair), and
the predicted deviation of the repaired surface from the rebuilt skin (paper Fig. 13f) as a heatmap
over the wound. :func:`plot_compare` draws ``jaxplan compare``'s deviation map.
"""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_layers(wl, path, width: float, h: float) -> None:
    """Write the figure of ``wl`` (a :class:`~jaxplan.layers.plan.WoundLayers`) to ``path`` (PNG)."""
    from .._atomic import atomic_path

    plt = _plt()
    tp, dep, skin = wl.toolpath, wl.deposit, wl.wound.skin
    fig = plt.figure(figsize=(19, 5.8))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    cmap = plt.get_cmap("viridis")
    nl = int(tp.layer.max())
    for s in tp.stroke_slices():
        k = int(tp.layer[s.start])
        p = tp.points[s]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", lw=0.7, color=cmap((k - 1) / max(nl - 1, 1)))
    for k in range(1, nl + 1):
        ax.plot([], [], "-", color=cmap((k - 1) / max(nl - 1, 1)), label=f"layer {k}")
    ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)"), ax.set_zlabel("z (mm)")
    ax.set_title(f"wound {wl.wound.index}: {nl} layer(s) of {h:g} mm")
    ax.legend(fontsize=7, loc="upper left")
    # cross-section across the principal direction through the middle of the raster
    ax = fig.add_subplot(1, 3, 2)
    iu = len(dep.u) // 2
    v = dep.v
    ax.plot(v, dep.skin[iu], "g-", lw=1.2, label="rebuilt skin")
    bed = dep.bed[iu]
    ax.plot(v, bed, "k-", lw=1.2, label="wound bed")
    ax.plot(v, dep.top[iu], "r-", lw=0.8, label="predicted repair")
    f = skin.to_frame(tp.points)
    near = np.abs(f[:, 0] - dep.u[iu]) < width / 2
    from matplotlib.patches import Rectangle

    bead = tp.bead_height if tp.bead_height is not None else np.full(len(tp), h)
    for k in range(1, nl + 1):
        sel = near & (tp.layer == k) & tp.printed
        for vv, hh, t in zip(f[sel, 1], f[sel, 2], bead[sel]):
            ax.add_patch(Rectangle((vv - width / 2, hh), width, t, fc=cmap((k - 1) / max(nl - 1, 1)), ec="none",
                                   alpha=0.35))
    ax.set_xlabel("v across the wound (mm)"), ax.set_ylabel("height along the skin normal (mm)")
    ax.set_title(f"cross-section at u = {dep.u[iu]:.1f} mm (beads W = {width:g}, h = {h:g} mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 3, 3)
    dev = dep.top - dep.skin
    lim = max(float(np.nanmax(np.abs(dev))) if np.isfinite(dev).any() else 1.0, 1e-3)
    im = ax.imshow(dev.T, origin="lower", cmap="coolwarm", vmin=-lim, vmax=lim,
                   extent=(dep.u[0] - dep.cell / 2, dep.u[-1] + dep.cell / 2, dep.v[0] - dep.cell / 2,
                           dep.v[-1] + dep.cell / 2))
    fig.colorbar(im, ax=ax, label="repair - skin (mm)")
    t = dep.metrics["top_deviation_mm"]
    ax.set_title(f"predicted deviation {t['mean']:.2f} ± {t['std']:.2f} mm (max {t['max']:.2f}); "
                 f"filled {100 * (dep.metrics['filled_fraction'] or 0):.1f} %")
    ax.set_xlabel("u (mm)"), ax.set_ylabel("v (mm)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_skin_truth(rows, path) -> None:
    """Bar chart of the skin rebuild's RMS and maximum error per wound against the truth (``rows``: dicts
    with ``wound``, ``rms_mm``, ``max_mm``)."""
    from .._atomic import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    k = np.arange(len(rows))
    ax.bar(k - 0.2, [r["rms_mm"] for r in rows], 0.4, label="RMS")
    ax.bar(k + 0.2, [r["max_mm"] for r in rows], 0.4, label="max")
    ax.axhline(0.1, color="C0", ls="--", lw=0.8), ax.axhline(0.3, color="C1", ls="--", lw=0.8)
    ax.set_xticks(k, [f"wound {r['wound']}" for r in rows])
    ax.set_ylabel("rebuilt skin - true skin (mm)")
    ax.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_compare(points, dev, path, title: str) -> None:
    """Top view of ``points`` coloured by their deviation ``dev`` (mm)."""
    from .._atomic import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 6))
    lim = max(float(np.percentile(np.abs(dev), 99)), 1e-3)
    sc = ax.scatter(points[:, 0], points[:, 1], c=dev, s=1.5, lw=0, cmap="coolwarm", vmin=-lim, vmax=lim)
    fig.colorbar(sc, ax=ax, label="deviation from the reference (mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)"), ax.set_title(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_replan(pw, wr, path) -> None:
    """``jaxplan replan``'s figure of one wound: the measured deviation from the plan's prediction after layer K
    beside the predicted final deviation from the rebuilt skin with the re-plan and as planned (heatmaps over the
    skin frame, mm)."""
    from .._atomic import atomic_path

    plt = _plt()
    g = pw.grid
    shape = g.bed.shape
    mask = ~g.inside
    ext = [g.gu[0], g.gu[-1], g.gv[0], g.gv[-1]]
    panels = [((wr.measured - wr.predicted).reshape(shape),
               f"after layer {wr.metrics['after_layer']}: measured - predicted (mm)")]
    m = wr.metrics.get("predicted_final_deviation_mm")
    if wr.final is not None and m:
        panels.append(((wr.final.reshape(shape) - g.skin), f"predicted final - skin, re-planned (max "
                       f"{m['replanned']['max']:.2f} mm)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 5.2), squeeze=False)
    for ax, (A, title) in zip(axes[0], panels):
        A = np.ma.masked_where(mask, A)
        lim = max(float(np.abs(A).max()) if A.count() else 0.0, 0.1)
        im = ax.imshow(A.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("u (mm)"), ax.set_ylabel("v (mm)")
        fig.colorbar(im, ax=ax, shrink=0.85)
    fig.suptitle(f"wound {wr.index}: re-plan after layer {wr.metrics['after_layer']}")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
