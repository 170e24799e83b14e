"""Figure of the arm along the path: joint angles over time and the arm in 3-D.

matplotlib with the Agg backend (no display needed); written atomically.
"""

from __future__ import annotations

import numpy as np

from jaxplan._atomic import atomic_path


def arm_figure(path_out, arm, q, t, points, reachable, cloud_points=None, n_poses: int = 4,
               title: str = "", xlabel: str = "time (s)") -> None:
    """Save a two-panel PNG/PDF/SVG (by suffix) of the configuration along the path.

    Left: every joint angle (degrees) over ``t`` with its limits dashed;
    unreachable waypoints marked. Right: the path (mm, base frame; unreachable
    waypoints red), an optional cloud, and the arm as a stick figure at
    ``n_poses`` waypoints spread over the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qd = np.degrees(q)
    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1)
    colors = plt.cm.tab10(np.arange(arm.n_dof) % 10)
    for j in range(arm.n_dof):
        ax.plot(t, qd[:, j], color=colors[j], lw=1.2, label=f"q{j + 1}")
        for lim in (arm.lower[j], arm.upper[j]):
            if abs(lim) < 2 * np.pi - 1e-9:
                ax.axhline(np.degrees(lim), color=colors[j], lw=0.6, ls="--", alpha=0.5)
    bad = ~np.asarray(reachable, bool)
    if bad.any():
        ax.plot(np.asarray(t)[bad], np.zeros(bad.sum()), "rx", ms=5, label="unreachable")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("joint angle (deg)")
    ax.set_title("joint angles (dashed: limits)")
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.grid(alpha=0.3)

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    if cloud_points is not None and len(cloud_points):
        c = cloud_points[:: max(1, len(cloud_points) // 5000)]
        ax3.scatter(c[:, 0], c[:, 1], c[:, 2], s=0.5, c="0.7", alpha=0.4)
    ax3.plot(points[:, 0], points[:, 1], points[:, 2], color="tab:green", lw=0.8)
    if bad.any():
        ax3.scatter(*points[bad].T, color="red", s=6)
    idx = np.unique(np.linspace(0, len(q) - 1, max(1, n_poses)).round().astype(int))
    origins = arm.joint_origins(q[idx])
    for k, o in enumerate(origins):
        ax3.plot(o[:, 0], o[:, 1], o[:, 2], "-o", color=plt.cm.viridis(k / max(1, len(idx) - 1)), ms=3, lw=2)
    allp = np.vstack([points, origins.reshape(-1, 3), [[0, 0, 0]]])
    mid = 0.5 * (allp.max(0) + allp.min(0))
    r = 0.5 * (allp.max(0) - allp.min(0)).max()
    ax3.set_xlim(mid[0] - r, mid[0] + r)
    ax3.set_ylim(mid[1] - r, mid[1] + r)
    ax3.set_zlim(mid[2] - r, mid[2] + r)
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)")
    ax3.set_title(f"arm at {len(idx)} waypoints (base frame)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path_out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
