"""The healthy skin over a wound, rebuilt from the rim around it (paper Section 2.2.2, RBF hole filling; mm).

:func:`rebuild_skin` takes a scan and the indices of one wound's points. The rim is the healthy skin
within ``rim_width`` mm of the wound. In the rim's local frame (origin at its centroid, ``n0`` the
normal of its best plane, ``e1`` the wound's principal direction) the skin is a height field
``h(u, v)``, fitted with :class:`scipy.interpolate.RBFInterpolator` (thin-plate spline) to the rim
points and continued across the wound. The smoothing is chosen from the scan noise by the
discrepancy principle: the largest smoothing whose residual on the rim stays within the noise level
(the noise is estimated from the rim itself, local quadric residuals, unless given).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from ..errors import JaxplanError

#: Raster cell (mm) of a skin patch's tabulated height (bilinear between RBF values: error cell² κ / 8, 1 µm on the murine back).
GRID_CELL = 0.5


@dataclass(frozen=True, eq=False)
class SkinPatch:
    """The rebuilt skin over one wound (mm).

    ``origin, e1, e2, n0``: the local frame (``n0`` away from the tissue). ``rbf``: ``(u, v) -> h``.
    ``noise``: the noise level (mm) the smoothing was chosen for; ``smoothing``: that smoothing;
    ``rim_rms``: residual RMS on the rim (mm); ``n_rim``: rim points fitted.
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    n0: np.ndarray
    rbf: RBFInterpolator
    noise: float
    smoothing: float
    rim_rms: float
    n_rim: int
    rim_index: np.ndarray
    grid: object = None  # RegularGridInterpolator of the RBF over the rim's box (cell GRID_CELL mm)

    def to_frame(self, points) -> np.ndarray:
        """``(N, 3)`` (u, v, h) of world points."""
        d = np.asarray(points, float) - self.origin
        return np.c_[d @ self.e1, d @ self.e2, d @ self.n0]

    def to_world(self, uvh) -> np.ndarray:
        uvh = np.asarray(uvh, float)
        return self.origin + uvh[:, :1] * self.e1 + uvh[:, 1:2] * self.e2 + uvh[:, 2:3] * self.n0

    def height(self, uv) -> np.ndarray:
        """Skin height (mm along ``n0``) at frame coordinates ``uv (N, 2)``."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        out = np.empty(len(uv))
        todo = np.ones(len(uv), bool)
        if self.grid is not None:  # bilinear on the RBF's raster (error ~ cell² κ / 8 < 1 µm on skin)
            (gu, gv) = self.grid.grid
            todo = ~((uv[:, 0] >= gu[0]) & (uv[:, 0] <= gu[-1]) & (uv[:, 1] >= gv[0]) & (uv[:, 1] <= gv[-1]))
            out[~todo] = self.grid(uv[~todo])
        idx = np.flatnonzero(todo)
        for a in range(0, len(idx), 20000):  # the RBF evaluates (chunk x centres) at once
            out[idx[a:a + 20000]] = self.rbf(uv[idx[a:a + 20000]])
        return out

    def depth(self, points) -> np.ndarray:
        """Depth (mm, along ``n0``) of world points below the rebuilt skin (negative above it)."""
        f = self.to_frame(points)
        return self.height(f[:, :2]) - f[:, 2]

    def surface(self, uv) -> np.ndarray:
        """World points of the skin over ``uv``."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self.to_world(np.c_[uv, self.height(uv)])

    def normals(self, uv, eps: float = 1e-3) -> np.ndarray:
        """Unit world normals (away from the tissue) of the skin at ``uv``."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        du = (self.height(uv + [eps, 0]) - self.height(uv - [eps, 0])) / (2 * eps)
        dv = (self.height(uv + [0, eps]) - self.height(uv - [0, eps])) / (2 * eps)
        n = -du[:, None] * self.e1 - dv[:, None] * self.e2 + self.n0
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def plane_frame(rim, wound, up):
    """``(origin, e1, e2, normal)`` of the plane fitted to the ``rim`` points (mm): the normal on ``up``'s side,
    ``e1`` along the ``wound`` points' longest extent in that plane."""
    o = rim.mean(axis=0)
    x = rim - o
    _, vec = np.linalg.eigh(x.T @ x)
    n0 = vec[:, 0]
    if n0 @ up < 0:
        n0 = -n0
    w = wound - wound.mean(axis=0)
    w = w - np.outer(w @ n0, n0)
    _, vec = np.linalg.eigh(w.T @ w)
    e1 = vec[:, -1] - (vec[:, -1] @ n0) * n0
    e1 = e1 / np.linalg.norm(e1)
    if e1[np.argmax(np.abs(e1))] < 0:
        e1 = -e1
    return o, e1, np.cross(n0, e1), n0


def estimate_noise(uvh: np.ndarray, k: int = 16) -> float:
    """Scanner noise (mm) of a height field's points ``(N, 3)``: robust spread (1.4826 MAD) of each point's
    residual from the quadric fitted to its ``k`` nearest neighbours, corrected for the fit's leverage."""
    n = len(uvh)
    k = min(k, n)
    if k < 8:
        raise JaxplanError("too few points to estimate the scan noise")
    _, idx = cKDTree(uvh[:, :2]).query(uvh[:, :2], k=k)
    nb = uvh[idx]  # (n, k, 3)
    d = nb[:, :, :2] - uvh[:, None, :2]
    A = np.stack([np.ones_like(d[..., 0]), d[..., 0], d[..., 1], d[..., 0] ** 2, d[..., 0] * d[..., 1],
                  d[..., 1] ** 2], axis=-1)
    AtA = np.einsum("nki,nkj->nij", A, A) + 1e-9 * np.eye(6)
    Atb = np.einsum("nki,nk->ni", A, nb[..., 2])
    coef = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    res = nb[..., 2] - np.einsum("nki,ni->nk", A, coef)
    r = res[:, 0]  # the point itself (its own distance 0 puts it first)
    return float(1.4826 * np.median(np.abs(r)) / math.sqrt(max(1.0 - 6.0 / k, 0.1)))


def _sectors_covered(uv, centre, n_sectors):
    ang = np.arctan2(uv[:, 1] - centre[1], uv[:, 0] - centre[0])
    bins = np.floor((ang + np.pi) / (2 * np.pi) * n_sectors).astype(int) % n_sectors
    return np.bincount(bins, minlength=n_sectors) > 0


def rim_of(points: np.ndarray, wound_idx: np.ndarray, healthy: np.ndarray, rim_width: float,
           gap: float = 0.0) -> np.ndarray:
    """Indices of the healthy points (``healthy`` bool mask) between ``gap`` and ``gap + rim_width`` mm
    from the wound points."""
    wt = cKDTree(points[wound_idx])
    reach = rim_width + gap
    lo, hi = points[wound_idx].min(axis=0) - reach, points[wound_idx].max(axis=0) + reach
    near = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1) & healthy)
    d, _ = wt.query(points[near], k=1, distance_upper_bound=reach)
    return near[np.isfinite(d) & (d >= gap)]


def _fit(uvh, noise):
    """Thin-plate RBF with the largest smoothing whose residual RMS stays within ``noise`` (discrepancy
    principle); ``(rbf, smoothing, rms)``."""
    n = len(uvh)
    best = None
    for s in (100.0, 10.0, 1.0, 0.1, 0.01, 0.0):
        lam = s * n * noise**2
        rbf = RBFInterpolator(uvh[:, :2], uvh[:, 2], kernel="thin_plate_spline", smoothing=lam)
        rms = float(np.sqrt(np.mean((rbf(uvh[:, :2]) - uvh[:, 2]) ** 2)))
        best = (rbf, lam, rms)
        if rms <= noise or noise == 0:
            break
    return best


def rebuild_skin(points: np.ndarray, wound_idx: np.ndarray, healthy: np.ndarray, config, up=(0.0, 0.0, 1.0),
                 name: str = "wound", seed: int = 0, gap: float = 0.0) -> SkinPatch:
    """Fit the skin over the wound ``points[wound_idx]`` to its rim (see the module doc).

    Args:
      points: ``(N, 3)`` the whole scan (mm).  wound_idx: the wound's point indices.
      healthy: ``(N,)`` bool, the points that may serve as rim (not any wound).
      config: :class:`~jaxplan.layers.config.LayersConfig` (``rim_width``, ``noise``, ``rim_min_points``,
        ``rim_sectors``, ``max_rim_points``, ``noise_max_fraction``, ``min_depth``).
    Raises:
      JaxplanError: no rim (a wound-only cloud), a rim missing on one side (the wound touches the scan's
        edge), too few rim points, or a rim too noisy for ``min_depth``.
    """
    points = np.asarray(points, float)
    wound = points[wound_idx]
    rim = rim_of(points, wound_idx, healthy, config.rim_width, gap=gap)
    if len(rim) < config.rim_min_points:
        raise JaxplanError(f"{name}: only {len(rim)} healthy point(s) within {config.rim_width:g} mm around it; "
                           "rebuilding the skin needs a rim of healthy skin around the wound (a wound-only "
                           "cloud has none: use jaxplan wound for a single-layer fill)")
    o, e1, e2, n0 = plane_frame(points[rim], wound, np.asarray(up, float))
    uvh = np.c_[(points[rim] - o) @ e1, (points[rim] - o) @ e2, (points[rim] - o) @ n0]
    wuv = np.c_[(wound - o) @ e1, (wound - o) @ e2]
    covered = _sectors_covered(uvh, wuv.mean(axis=0), config.rim_sectors)
    if not covered.all():
        raise JaxplanError(f"{name} touches the scan's edge: no healthy rim on {int((~covered).sum())} of "
                           f"{config.rim_sectors} sides around it, so the skin over it cannot be rebuilt")
    noise = float(config.noise) if config.noise is not None else estimate_noise(uvh)
    if noise > config.noise_max_fraction * config.min_depth:
        raise JaxplanError(f"{name}: the rim is too noisy to rebuild the skin (noise {noise:.3g} mm against "
                           f"--min-depth {config.min_depth:g} mm)")
    if len(rim) > config.max_rim_points:
        rim = np.sort(np.random.default_rng(seed).choice(rim, config.max_rim_points, replace=False))
        uvh = np.c_[(points[rim] - o) @ e1, (points[rim] - o) @ e2, (points[rim] - o) @ n0]
    keep = np.ones(len(rim), bool)
    for _ in range(8):  # robust: rim points far below the fit (the start of a wall) are left out, refitted
        rbf, smoothing, rms = _fit(uvh[keep], noise)
        r = uvh[:, 2] - rbf(uvh[:, :2])
        new = r > -3.0 * max(noise, 1e-3)
        if np.array_equal(new, keep) or new.sum() < config.rim_min_points:
            break
        keep = new
    rim = rim[keep]
    from scipy.interpolate import RegularGridInterpolator

    lo, hi = uvh[:, :2].min(axis=0), uvh[:, :2].max(axis=0)
    gu = np.arange(lo[0], hi[0] + GRID_CELL, GRID_CELL)
    gv = np.arange(lo[1], hi[1] + GRID_CELL, GRID_CELL)
    U, V = np.meshgrid(gu, gv, indexing="ij")
    q = np.c_[U.ravel(), V.ravel()]
    H = np.concatenate([rbf(q[a:a + 20000]) for a in range(0, len(q), 20000)]).reshape(U.shape)
    grid = RegularGridInterpolator((gu, gv), H, method="linear")
    return SkinPatch(o, e1, e2, n0, rbf, noise, float(smoothing), rms, int(keep.sum()), rim, grid)
