"""The synthetic murine dorsal skin model with four wounds (paper Sections 2.3, 3.5).

All lengths are millimetres. The paper scanned a nude mouse's back with four
wounds of different sizes, positions and depths and scaled the scan up five
times for planning and printing. This module builds a synthetic stand-in at
that scale:

* the *undamaged skin* is a smooth elongated dome (the upper part of an
  ellipsoid with semi-axes 110 x 55 x 35 mm, trimmed to 150 x 84 mm), the
  body axis along x, the spine along y = 0;
* four wounds are vertical depressions of that skin with slightly irregular
  elliptical outlines, a flat-ish bed and steep walls (a smoothstep wall from
  55 % of the radius outward). Their depths are 5.0, 3.0, 0.8 and 2.0 mm:
  wound 1 needs about five 1 mm layers, wound 3 a single one. Wounds 2 and 4
  sit on the flanks, where the skin is strongly inclined, so a vertically
  projected planar path visibly loses equidistance there;
* the surface is sampled at ``density`` points per mm² *of surface area*
  (a jittered grid thinned by the area element, so steep walls are not
  under-sampled), with optional Gaussian ``noise`` (mm, along the normal) as a
  scanner would add.

Every point carries ``fields["label"]``: 0 on healthy skin, k on wound k
(1..4). ``murine_back`` also returns ``info`` with per-wound truth (centre,
semi-axes, angle, depth, the true wound surface area) and the undamaged skin
as a callable (``info["skin_z"]``) and as a sampled cloud
(``info["skin_cloud"]``), as the multi-layer issue needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cloud import PointCloud
from .errors import JaxplanError

#: Ellipsoid semi-axes (mm) of the undamaged back: z = C sqrt(1 - x²/A² - y²/B²) - C + Z0.
_A, _B, _C = 110.0, 55.0, 35.0
#: Half extents (mm) of the sampled patch.
HALF_X, HALF_Y = 75.0, 42.0
#: Where the wound wall starts, as a fraction of the wound radius.
_WALL_START = 0.55


@dataclass(frozen=True)
class WoundSpec:
    """One synthetic wound (all lengths mm, angle radians)."""

    label: int
    cx: float
    cy: float
    a: float  # semi-axis along the wound's own major direction
    b: float  # semi-axis along its minor direction
    angle: float  # major direction, radians from +x
    depth: float
    wobble: tuple = ()  # ((amplitude, harmonic, phase), ...) of the outline

    def rho(self, x, y):
        """Normalized elliptical radius (1 on the outline), with an irregular outline."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        dx, dy = np.asarray(x) - self.cx, np.asarray(y) - self.cy
        u = (c * dx + s * dy) / self.a
        v = (-s * dx + c * dy) / self.b
        r = np.hypot(u, v)
        th = np.arctan2(v, u)
        scale = np.ones_like(r)
        for amp, k, ph in self.wobble:
            scale = scale + amp * np.sin(k * th + ph)
        return r / scale


#: The four wounds: deep, medium, shallow, flank.
WOUNDS = (
    WoundSpec(1, -38.0, 8.0, 17.0, 11.0, np.deg2rad(15.0), 5.0, ((0.06, 3, 0.4), (0.03, 5, 1.1))),
    WoundSpec(2, 24.0, -22.0, 13.0, 8.5, np.deg2rad(-30.0), 3.0, ((0.05, 3, 2.0), (0.04, 4, 0.3))),
    WoundSpec(3, 30.0, 18.0, 6.5, 5.0, np.deg2rad(60.0), 0.8, ((0.05, 2, 0.9),)),
    WoundSpec(4, -20.0, -27.0, 10.0, 6.0, np.deg2rad(80.0), 2.0, ((0.07, 3, 1.7), (0.03, 6, 0.2))),
)


# ------------------------------------------------------------------ geometry
def skin_z(x, y):
    """Height (mm) of the undamaged back skin at (x, y) mm."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    q = np.clip(1.0 - (x / _A) ** 2 - (y / _B) ** 2, 1e-6, None)
    return _C * np.sqrt(q) - _C


def _skin_grad(x, y):
    q = np.clip(1.0 - (x / _A) ** 2 - (y / _B) ** 2, 1e-6, None)
    sq = np.sqrt(q)
    return -_C * x / (_A**2 * sq), -_C * y / (_B**2 * sq)


def wall_profile(rho):
    """1 in the wound bed, 0 outside, smoothstep wall in between."""
    t = np.clip((rho - _WALL_START) / (1.0 - _WALL_START), 0.0, 1.0)
    return 1.0 - (3 * t**2 - 2 * t**3)


def wound_label(x, y, wounds=WOUNDS):
    """Wound label at (x, y): k inside wound k's outline, 0 on healthy skin."""
    lab = np.zeros(np.shape(x), dtype=np.int32)
    for w in wounds:
        lab[w.rho(x, y) < 1.0] = w.label
    return lab


def surface_z(x, y, wounds=WOUNDS):
    """Height (mm) of the wounded back: the skin minus each wound's depression."""
    z = skin_z(x, y)
    for w in wounds:
        z = z - w.depth * wall_profile(w.rho(x, y))
    return z


def _normals(fz, x, y, h=1e-4):
    gx = (fz(x + h, y) - fz(x - h, y)) / (2 * h)
    gy = (fz(x, y + h) - fz(x, y - h)) / (2 * h)
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _sample(fz, density, noise, seed, half_x=HALF_X, half_y=HALF_Y):
    """Points at ``density`` per mm² of surface area on z = fz(x, y) over the patch."""
    rng = np.random.default_rng(seed)
    # area element is at most ~1/cos(60 deg) on the flanks and wound walls
    over = 2.2
    h = 1.0 / np.sqrt(density * over)
    gx = np.arange(-half_x, half_x, h) + h / 2
    gy = np.arange(-half_y, half_y, h) + h / 2
    X, Y = np.meshgrid(gx, gy, indexing="xy")
    x = X.ravel() + rng.uniform(-0.5, 0.5, X.size) * h
    y = Y.ravel() + rng.uniform(-0.5, 0.5, X.size) * h
    n = _normals(fz, x, y)
    area = 1.0 / n[:, 2]  # surface area per unit xy area
    keep = rng.uniform(0.0, over, len(x)) < area
    x, y, n = x[keep], y[keep], n[keep]
    pts = np.stack([x, y, fz(x, y)], axis=1)
    if noise > 0:
        pts = pts + n * rng.normal(0.0, noise, (len(pts), 1))
    return pts, n


def wound_area(w: WoundSpec, cell: float = 0.05) -> float:
    """True surface area (mm²) of wound ``w`` of the wounded back, by fine quadrature."""
    r = max(w.a, w.b) * 1.25
    g = np.arange(-r, r, cell) + cell / 2
    X, Y = np.meshgrid(g + w.cx, g + w.cy)
    x, y = X.ravel(), Y.ravel()
    inside = w.rho(x, y) < 1.0
    n = _normals(surface_z, x[inside], y[inside])
    return float(np.sum(1.0 / n[:, 2]) * cell * cell)


# ------------------------------------------------------------------- builder
def murine_back(density: float = 6.0, noise: float = 0.0, seed: int = 0):
    """The murine-back wound model as a labelled point cloud (mm).

    Args:
      density: points per mm² of surface (the real scans have ~25).
      noise: standard deviation (mm) of Gaussian scanner noise along the normal.
      seed: random seed for sampling and noise.

    Returns:
      ``(cloud, info)``: ``cloud`` is a :class:`PointCloud` with analytic normals
      (+z side) and ``fields["label"]`` (0 healthy, k on wound k); ``info`` is a
      dict with ``"wounds"`` (list of dicts: label, centre (x, y, z), semi_axes,
      angle_rad, depth_mm, area_mm2, layers_1mm), ``"skin_z"`` (callable
      (x, y) -> z of the undamaged skin), ``"surface_z"`` (callable of the
      wounded surface), ``"label_at"`` (callable (x, y) -> label),
      ``"skin_cloud"`` (the undamaged skin sampled like the cloud, noise-free),
      ``"noise"`` and ``"density"``.
    """
    density = float(density)
    noise = float(noise)
    if not np.isfinite(density) or density <= 0:
        raise JaxplanError(f"murine-back density must be a positive number of points per mm², got {density}")
    if density > 400:
        raise JaxplanError(f"murine-back density {density} points/mm² is too high (at most 400)")
    if not np.isfinite(noise) or noise < 0:
        raise JaxplanError(f"murine-back noise must be >= 0 mm, got {noise}")
    pts, nrm = _sample(surface_z, density, noise, seed)
    label = wound_label(pts[:, 0], pts[:, 1])
    colors = np.where(label[:, None] > 0, np.array([0.80, 0.15, 0.15]), np.array([0.93, 0.80, 0.70]))
    cloud = PointCloud(pts, normals=nrm, colors=colors, fields={"label": label})
    skin_pts, skin_n = _sample(skin_z, density, 0.0, seed + 1)
    skin_cloud = PointCloud(skin_pts, normals=skin_n)
    wounds = []
    for w in WOUNDS:
        wounds.append(
            dict(
                label=w.label,
                centre=[w.cx, w.cy, float(surface_z(w.cx, w.cy))],
                semi_axes=[w.a, w.b],
                angle_rad=float(w.angle),
                depth_mm=w.depth,
                area_mm2=wound_area(w),
                layers_1mm=int(np.ceil(w.depth - 1e-9)),
            )
        )
    info = dict(
        wounds=wounds,
        skin_z=skin_z,
        surface_z=surface_z,
        label_at=wound_label,
        skin_cloud=skin_cloud,
        noise=noise,
        density=density,
    )
    return cloud, info


def murine_back_cloud(density: float = 6.0, noise: float = 0.0, seed: int = 0) -> PointCloud:
    """Only the labelled cloud of :func:`murine_back` (for the surface registry)."""
    return murine_back(density=density, noise=noise, seed=seed)[0]


# ------------------------------------------------------------------- a forearm
#: The forearm's length (x, mm) and the sampled half width around its top (y, mm).
ARM_HALF_X, ARM_HALF_Y = 70.0, 28.0

#: The forearm's two wounds: a murine-size one on its top, a shallower one on its flank.
ARM_WOUNDS = (
    WoundSpec(1, -12.0, 5.0, 15.0, 10.0, np.deg2rad(10.0), 4.0, ((0.06, 3, 0.7), (0.03, 5, 2.1))),
    WoundSpec(2, 28.0, -12.0, 11.0, 6.5, np.deg2rad(20.0), 2.5, ((0.05, 3, 1.3), (0.04, 4, 0.5))),
)


def arm_radius(x):
    """Half width (mm) of the forearm's elliptical cross-section at ``x`` (mm along its axis): 33.2 mm at the
    wrist end (x = +70) ... 38.8 mm at the elbow end (x = -70); the half height is 0.85 times it."""
    return 36.0 - 0.04 * np.asarray(x, dtype=np.float64)


def arm_skin_z(x, y):
    """Height (mm) of the undamaged forearm's skin at (x, y) mm: the upper half of a tapered elliptical
    cylinder along x (semi-axes :func:`arm_radius` across, 0.85 of it in height), its top line at z = 0."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ry = arm_radius(x)
    rz = 0.85 * ry
    return rz * np.sqrt(np.clip(1.0 - (y / ry) ** 2, 1e-6, None)) - rz


def arm_surface_z(x, y, wounds=ARM_WOUNDS):
    """Height (mm) of the wounded forearm: the skin minus each wound's depression (as :func:`surface_z`)."""
    z = arm_skin_z(x, y)
    for w in wounds:
        z = z - w.depth * wall_profile(w.rho(x, y))
    return z


def forearm(density: float = 6.0, noise: float = 0.0, seed: int = 0):
    """A synthetic forearm with two wounds as a labelled point cloud (mm): the curved arm-like counterpart of
    :func:`murine_back` (the same wound shape, sampling and fields).

    The skin is the upper part of a tapered elliptical cylinder along x (:func:`arm_skin_z`: 140 mm long, a
    cross-section 66-78 mm wide, sampled up to 28 mm either side of the top line, where it slopes by 42-53
    degrees); wound 1 (15 x 10 mm semi-axes, 4 mm deep: four 1 mm layers) lies on the top, wound 2 (11 x 6.5 mm,
    2.5 mm deep) on the flank. Returns ``(cloud, info)`` as :func:`murine_back` (``info["skin_z"]`` the
    undamaged skin, ``info["wounds"]`` the truth per wound)."""
    density = float(density)
    noise = float(noise)
    if not np.isfinite(density) or density <= 0 or density > 400:
        raise JaxplanError(f"forearm density must be a positive number of points per mm² (at most 400), got {density}")
    if not np.isfinite(noise) or noise < 0:
        raise JaxplanError(f"forearm noise must be >= 0 mm, got {noise}")
    pts, nrm = _sample(arm_surface_z, density, noise, seed, ARM_HALF_X, ARM_HALF_Y)
    label = wound_label(pts[:, 0], pts[:, 1], ARM_WOUNDS)
    colors = np.where(label[:, None] > 0, np.array([0.80, 0.15, 0.15]), np.array([0.93, 0.80, 0.70]))
    cloud = PointCloud(pts, normals=nrm, colors=colors, fields={"label": label})
    skin_pts, skin_n = _sample(arm_skin_z, density, 0.0, seed + 1, ARM_HALF_X, ARM_HALF_Y)
    wounds = [dict(label=w.label, centre=[w.cx, w.cy, float(arm_surface_z(w.cx, w.cy))], semi_axes=[w.a, w.b],
                   angle_rad=float(w.angle), depth_mm=w.depth, layers_1mm=int(np.ceil(w.depth - 1e-9)))
              for w in ARM_WOUNDS]
    info = dict(wounds=wounds, skin_z=arm_skin_z, surface_z=arm_surface_z,
                label_at=lambda x, y: wound_label(x, y, ARM_WOUNDS),
                skin_cloud=PointCloud(skin_pts, normals=skin_n), noise=noise, density=density)
    return cloud, info


def forearm_cloud(density: float = 6.0, noise: float = 0.0, seed: int = 0) -> PointCloud:
    """Only the labelled cloud of :func:`forearm` (for the surface registry)."""
    return forearm(density=density, noise=noise, seed=seed)[0]
