"""Figures of mapped paths on their clouds (matplotlib, Agg backend; mm axes)."""

from __future__ import annotations

import numpy as np

from . import _atomic


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _cloud_sample(cloud, max_points=6000, seed=0):
    pts = cloud.points
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    return pts


def _draw_path(ax, path, color, label, three_d):
    first = True
    for s in np.unique(path.segment):
        p = path.points[path.segment == s]
        kw = dict(color=color, lw=1.2, label=label if first else None)
        if three_d:
            ax.plot(p[:, 0], p[:, 1], p[:, 2], **kw)
        else:
            ax.plot(p[:, 0], p[:, 1], **kw)
        first = False


def _save(plt, fig, filename, title, dpi: int) -> None:
    """Title (if any), lay out and write ``fig`` atomically as PNG, then close it."""
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with _atomic.atomic_path(filename) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)


def plot_paths(filename, cloud, paths, labels=None, title=None) -> None:
    """Top view and 3-D view of ``paths`` over ``cloud``, written atomically as PNG.

    Args:
      filename: output ``.png``.
      cloud: the :class:`jaxplan.cloud.PointCloud`.
      paths: one :class:`jaxplan.planner.Path` or a list.
      labels: legend entries (default: each path's method).
      title: figure title.
    """
    plt = _plt()
    paths = paths if isinstance(paths, (list, tuple)) else [paths]
    labels = labels or [p.method for p in paths]
    colors = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple"]
    pts = _cloud_sample(cloud)
    fig = plt.figure(figsize=(11, 5))
    ax1 = fig.add_subplot(1, 2, 1)
    ax1.scatter(pts[:, 0], pts[:, 1], s=0.3, c=pts[:, 2], cmap="Greys", alpha=0.4)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    ax2.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=0.2, c="0.7", alpha=0.25)
    for i, (p, lab) in enumerate(zip(paths, labels)):
        _draw_path(ax1, p, colors[i % len(colors)], lab, False)
        _draw_path(ax2, p, colors[i % len(colors)], lab, True)
    ax1.set_aspect("equal")
    ax1.set_xlabel("x (mm)")
    ax1.set_ylabel("y (mm)")
    ax1.set_title("top view")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("y (mm)")
    ax2.set_zlabel("z (mm)")
    ax2.set_title("3-D view")
    _save(plt, fig, filename, title, dpi=130)


def plot_comparison(filename, cloud, rows, title=None) -> None:
    """A grid: one column per pattern, conformal over projection, top views coloured by height.

    Args:
      rows: list of ``(pattern_name, conformal_path, projection_path)``.
    """
    plt = _plt()
    pts = _cloud_sample(cloud, 4000)
    fig, axes = plt.subplots(2, len(rows), figsize=(4.2 * len(rows), 8), squeeze=False)
    for j, (name, conf, proj) in enumerate(rows):
        for i, (p, color) in enumerate(((conf, "tab:red"), (proj, "tab:blue"))):
            ax = axes[i, j]
            ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c=pts[:, 2], cmap="Greys", alpha=0.35)
            _draw_path(ax, p, color, p.method, False)
            m = p.metrics
            corner = m.get("min_corner_angle_deg")
            sub = f"{name} — {p.method}\nJ={m['J']:.4f}" + (f", min corner {corner:.1f}°" if corner else "")
            ax.set_title(sub, fontsize=9)
            ax.set_aspect("equal")
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
    _save(plt, fig, filename, title, dpi=120)
