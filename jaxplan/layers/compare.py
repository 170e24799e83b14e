"""The repair judged after printing: a post-print scan registered to a reference and its deviations (mm).

:func:`register` aligns AFTER to REFERENCE (the rebuilt skin, ``skin.ply``, or the pre-op scan) with
open3d's point-to-plane ICP and a robust (Tukey) kernel, coarse to fine: voxel down-samples whose coarsest
keeps about 400 points (at most a tenth of the reference's extent, so a small reference keeps enough),
halved down to 1.5 sampling pitches (correspondences within 3 voxels), then the full clouds (within 2
pitches, at least 0.5 mm). With a healthy-skin mask only the reference's healthy skin is used, and only
the AFTER points lying on it once aligned (re-selected after every stage: the repaired wound and its
deposit never pull the fit). It refuses, in one line naming the ICP fitness and RMSE, an overlap too
small (fitness under 0.2, 0.5 for ``replan``; RMSE over a third of the final correspondence distance) and
an ambiguous fit: a healthy skin whose point-to-plane residuals do not pin the motion to within
``max_slide`` mm (:func:`slide`: the standard error of the fit along its least pinned direction, from the
residual RMSE and the normal matrix; a plane slides in its own plane, a cylinder along its axis). A nearly
flat ring or a slightly tapered limb still pins it: over thousands of points a small curvature is enough.
The same registration serves ``jaxplan compare`` and ``jaxplan replan``.
:func:`deviations` gives each AFTER point's signed distance to the reference surface (along the nearest
reference point's normal, positive above it) and statistics overall and per wound (a reference field
``label`` or ``wound`` > 0, carried over by the nearest reference point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..cloud import PointCloud, surface_density
from ..errors import JaxplanError


@dataclass(frozen=True, eq=False)
class Registration:
    """``T`` (4x4, AFTER → REFERENCE, mm), the ICP ``fitness`` and ``rmse`` (mm) of the last stage."""

    T: np.ndarray
    fitness: float
    rmse: float
    stages: list


def _o3d(points, normals=None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
    return pc


#: Fewest points of either cloud that ICP registers.
MIN_POINTS = 10


def check_sizes(n_after: int, n_reference: int, after: str = "the post-print scan",
                reference: str = "the reference") -> None:
    """Refuse a cloud too small to register, saying which one (``after`` / ``reference``: how to name them)."""
    for what, n in ((after, n_after), (reference, n_reference)):
        if n < MIN_POINTS:
            raise JaxplanError(f"{what} has {n} point(s); registration needs at least {MIN_POINTS} in each cloud")


def motion(T: np.ndarray) -> tuple[float, float]:
    """``(translation (mm), rotation angle (degrees))`` of a 4x4 rigid transform."""
    R = np.asarray(T)[:3, :3]
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2))))
    return float(np.linalg.norm(np.asarray(T)[:3, 3])), angle


def _voxels(n_points: int, pitch: float, extent: float, min_points: int) -> list:
    """Voxel sizes (mm) of the coarse stages: the coarsest keeps about ``min_points`` points (but is at most a
    tenth of the extent), each next one half the last, down to 1.5 pitches."""
    area = n_points * pitch * pitch
    v = max(min(extent / 10.0, math.sqrt(area / max(min_points, 1))), pitch)
    out = []
    while v > 1.5 * pitch:
        out.append(v)
        v /= 2.0
    return out


def _normal_matrix(P: np.ndarray, N: np.ndarray) -> np.ndarray:
    """The 6x6 normal matrix ``J^T J`` of point-to-plane residuals, ``J = [(p - c) x n / r, n]`` (rotations
    scaled by the cloud's radius ``r`` about its centroid ``c``: a unit rotation step moves points by ~1 mm)."""
    c = P.mean(axis=0)
    r = max(float(np.sqrt(np.mean(np.sum((P - c) ** 2, axis=1)))), 1e-9)
    J = np.c_[np.cross(P - c, N) / r, N]
    return J.T @ J


def slide(P: np.ndarray, N: np.ndarray, rmse: float) -> float:
    """The standard error (mm, 1 sigma) of a point-to-plane fit of the points ``P`` (normals ``N``, residual
    ``rmse`` mm) along its least pinned direction: ``rmse / sqrt(lambda_min)`` of :func:`_normal_matrix` (a
    rotation's share measured as the motion of a point at the cloud's radius). Infinite where the normal matrix
    is singular (a plane in its own plane, a cylinder along its axis); a cloud fitted to itself (RMSE 0) on a
    nearly flat ring holds; noisy scans of one do not."""
    lam = np.linalg.eigvalsh(_normal_matrix(P, N))
    if not lam[0] > 1e-12 * max(float(lam[-1]), 1e-300):
        return math.inf
    return float(rmse) / math.sqrt(float(lam[0]))


def register(after: PointCloud, reference: PointCloud, reference_mask: np.ndarray | None = None,
             init: np.ndarray | None = None, iterations: int = 15, min_points: int = 400,
             margin: float = 2.0, min_fitness: float = 0.2, max_slide: float = 0.1,
             cache: dict | None = None, final_iterations: int = 10) -> Registration:
    """Robust point-to-plane ICP of ``after`` onto ``reference`` (module doc); ``reference_mask`` restricts the
    reference to those points (the healthy skin) and ``after`` to its points farther than ``margin`` mm from
    every other reference point once aligned (the wound, its deposit), re-selected after every stage.

    Raises :class:`JaxplanError` (one line naming the fitness and RMSE) when too few points overlap (final
    fitness below ``min_fitness``, or RMSE above a third of the final correspondence distance) or when the
    healthy skin does not pin the motion (:func:`slide` above ``max_slide`` mm: a flat ring, a cylinder).
    ``min_fitness`` 0.2 (``compare``: AFTER may reach beyond the reference); ``replan`` asks 0.5 of the scan's
    points on the healthy skin. ``cache``: a dict kept with this ``reference`` and ``reference_mask`` (a
    :class:`~jaxplan.layers.loop.Plan`'s): the reference's side of the work (its sampling pitch, KD-trees and
    down-sampled clouds with their normals) is done once and reused by the next registration to it.
    ``iterations``: the most ICP iterations of a coarse stage, ``final_iterations`` of the last one (on every
    point)."""
    import open3d as o3d

    # open3d sums ICP's normal equations over threads in whatever order they finish: one thread, so that the
    # same scans give the same transform bit for bit
    n = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        return _register(after, reference, reference_mask, init, iterations, min_points, margin, min_fitness,
                         max_slide, {} if cache is None else cache, final_iterations)
    finally:
        o3d.utility.set_max_threads(n)


def _reference_side(reference, reference_mask, cache: dict) -> dict:
    """The reference's healthy points, normals, KD-tree of the other points, pitch and extent (cached)."""
    if "R" not in cache:
        ref = reference.with_normals()
        R, Rn = ref.points, ref.normals
        other = None
        if reference_mask is not None:
            mask = np.asarray(reference_mask, bool)
            if (~mask).any():
                other = cKDTree(R[~mask])
            R, Rn = R[mask], Rn[mask]
        cache.update(R=R, Rn=Rn, other=other, down={})
        if len(R) >= MIN_POINTS:
            cache.update(pitch=1.0 / math.sqrt(surface_density(R)), extent=float(np.ptp(R, axis=0).max()),
                         dst=_o3d(R, Rn))
    return cache


def _down(c: dict, vox: float):
    """The reference's healthy points down-sampled to voxels of ``vox`` mm with their normals (cached)."""
    import open3d as o3d

    if vox not in c["down"]:
        d = c["dst"].voxel_down_sample(vox)
        d.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * vox, max_nn=30))
        d.orient_normals_to_align_with_direction(np.asarray(c["Rn"].mean(axis=0)))
        c["down"][vox] = d
    return c["down"][vox]


def _register(after, reference, reference_mask, init, iterations, min_points, margin, min_fitness,
              max_slide, cache, final_iterations) -> Registration:
    import open3d as o3d

    check_sizes(after.n, reference.n)
    c = _reference_side(reference, reference_mask, cache)
    R, Rn, other = c["R"], c["Rn"], c["other"]
    A = np.asarray(after.points, float)
    check_sizes(len(A), len(R), reference="the reference's healthy points")
    pitch, extent, dst = c["pitch"], c["extent"], c["dst"]
    T = np.eye(4) if init is None else np.asarray(init, float)
    reg = o3d.pipelines.registration
    # a stage ends when an iteration changes the fitness and the RMSE (mm) by less than 1e-6
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iterations)
    ref_T, d_ref = None, None  # AFTER's distances to the other points under ref_T (inf beyond margin + 5 mm)

    def moving(T):  # the points of AFTER that lie on the reference's healthy skin under T
        nonlocal ref_T, d_ref
        if other is None:
            return A
        # a point's distance under T is its distance under ref_T within the largest displacement between them
        # (at a corner of AFTER's box: a rigid motion's displacement is affine in the point)
        move = np.inf if ref_T is None else float(np.linalg.norm(
            _corners(A) @ (T[:3, :3] - ref_T[:3, :3]).T + (T[:3, 3] - ref_T[:3, 3]), axis=1).max())
        if move > 5.0:
            ref_T = T.copy()
            d_ref = other.query(A @ T[:3, :3].T + T[:3, 3], k=1, distance_upper_bound=margin + 5.0)[0]
            move = 0.0
        keep = d_ref > margin + move
        band = np.flatnonzero(~keep & (d_ref >= margin - move))
        if len(band):
            d, _ = other.query(A[band] @ T[:3, :3].T + T[:3, 3], k=1, distance_upper_bound=margin)
            keep[band[~np.isfinite(d)]] = True
        return A[keep]

    stages = []
    n0 = len(moving(T))
    if n0 < 100:
        raise JaxplanError(f"the scan shows too little healthy skin to register (ICP fitness 0.00, RMSE - mm: "
                           f"{n0} of its points lie on the reference's healthy skin, at least 100 needed)")
    for vox in _voxels(len(R), pitch, extent, min_points):
        s = _o3d(moving(T)).voxel_down_sample(vox)
        d = _down(c, vox)
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=vox))
        r = reg.registration_icp(s, d, 3.0 * vox, T, est, crit)
        T = np.asarray(r.transformation)
        stages.append(dict(voxel_mm=vox, n_points=len(s.points), fitness=float(r.fitness),
                           rmse_mm=float(r.inlier_rmse)))
    dist = max(2.0 * pitch, 0.5)
    src = _o3d(moving(T))
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=0.5 * dist))
    # the last stage starts within a fraction of a pitch: it has converged after a few iterations
    r = reg.registration_icp(src, dst, dist, T, est, reg.ICPConvergenceCriteria(
        relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=min(iterations, final_iterations)))
    T = np.asarray(r.transformation)
    fit, rmse = float(r.fitness), float(r.inlier_rmse)
    stages.append(dict(voxel_mm=0.0, n_points=len(src.points), fitness=fit, rmse_mm=rmse))
    what = f"ICP fitness {fit:.2f}, RMSE {rmse:.3f} mm over {len(src.points)} healthy points"
    if len(src.points) < 100:
        raise JaxplanError(f"the scan shows too little healthy skin to register ({what}; at least 100 needed)")
    if not np.all(np.isfinite(T)) or fit < min_fitness or rmse > dist / 3.0:
        raise JaxplanError(f"the scans could not be registered ({what}: they overlap too little or show "
                           "different surfaces; bring them roughly into place first)")
    pairs = np.asarray(r.correspondence_set)
    Q = np.asarray(src.points)[pairs[:, 0]] @ T[:3, :3].T + T[:3, 3]
    se = slide(Q, Rn[pairs[:, 1]], rmse)
    stages[-1].update(slide_mm=se)
    if not se <= max_slide:
        raise JaxplanError(f"the registration is ambiguous ({what}; the healthy skin is too flat to pin the "
                           f"motion: it may slide {se:.2g} mm, at most {max_slide:g} mm); scan more of the curved "
                           "skin around the wound")
    return Registration(T, fit, rmse, stages)


def _corners(A: np.ndarray) -> np.ndarray:
    """The 8 corners of the bounding box of the points ``A``: a rigid motion's displacement is affine in the
    point, so its largest length over the box is at a corner."""
    lo, hi = A.min(axis=0), A.max(axis=0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def deviations(points: np.ndarray, reference: PointCloud) -> tuple[np.ndarray, np.ndarray]:
    """``(signed distance (mm), index of the nearest reference point)`` of each of ``points``."""
    ref = reference.with_normals()
    _, nn = cKDTree(ref.points).query(points, k=1)
    d = np.einsum("ij,ij->i", points - ref.points[nn], ref.normals[nn])
    return d, nn


def stats(d: np.ndarray) -> dict:
    a = np.abs(d)
    return dict(n_points=int(len(d)), mean_abs=float(a.mean()), std_abs=float(a.std()), max_abs=float(a.max()),
                signed_mean=float(d.mean()), rms=float(np.sqrt(np.mean(d**2))), p95_abs=float(np.percentile(a, 95)))


def compare(after: PointCloud, reference: PointCloud, healthy_field: str | None = None) -> dict:
    """Register ``after`` to ``reference`` and measure; returns a dict with ``T``, ``registration``,
    ``points`` (AFTER registered), ``deviation`` (per point) and ``stats`` (``all`` and per wound)."""
    mask = None
    field = healthy_field
    if field is not None:
        if field not in reference.fields:
            raise JaxplanError(f"the reference has no per-point field {field!r} to tell healthy skin "
                               f"(fields: {', '.join(sorted(reference.fields)) or 'none'})")
        mask = np.rint(np.asarray(reference.fields[field])) == 0
        if mask.sum() < 10:
            raise JaxplanError(f"the reference has fewer than 10 healthy points ({field} = 0)")
    reg = register(after, reference, mask)
    P = after.points @ reg.T[:3, :3].T + reg.T[:3, 3]
    d, nn = deviations(P, reference)
    out = dict(all=stats(d))
    for name in ("label", "wound"):
        if name in reference.fields:
            lab = np.rint(np.asarray(reference.fields[name])).astype(np.int64)[nn]
            for k in np.unique(lab[lab > 0]):
                out[f"wound_{int(k)}"] = stats(d[lab == k])
            if (lab == 0).any():
                out["healthy"] = stats(d[lab == 0])
            break
    trans, angle = motion(reg.T)
    return dict(T=reg.T, registration=dict(fitness=reg.fitness, rmse_mm=reg.rmse, stages=reg.stages,
                                           rotation_deg=angle, translation_mm=trans,
                                           healthy_only=field),
                points=P, deviation=d, stats=out)
