"""The repair judged after printing: a post-print scan registered to a reference and its deviations (mm).

:func:`register` aligns AFTER to REFERENCE (the rebuilt skin, ``skin.ply``, or the pre-op scan) with
open3d's point-to-plane ICP, coarse to fine: voxel down-samples of 8, 4, 2 and 1 sampling pitches
(correspondences within 3 voxels), then the full clouds (within 2 pitches); optionally on healthy skin
only (the reference's points whose ``field`` is 0), since the repaired wound is what differs.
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


def register(after: PointCloud, reference: PointCloud, reference_mask: np.ndarray | None = None,
             init: np.ndarray | None = None, iterations: int = 60) -> Registration:
    """Point-to-plane ICP of ``after`` onto ``reference`` (module doc); ``reference_mask`` restricts the
    reference to those points (healthy skin)."""
    import open3d as o3d

    check_sizes(after.n, reference.n)
    ref = reference.with_normals()
    R, Rn = ref.points, ref.normals
    if reference_mask is not None:
        R, Rn = R[reference_mask], Rn[reference_mask]
    check_sizes(len(after.points), len(R), reference="the reference's healthy points")
    pitch = 1.0 / math.sqrt(surface_density(R))
    src, dst = _o3d(after.points), _o3d(R, Rn)
    T = np.eye(4) if init is None else np.asarray(init, float)
    reg = o3d.pipelines.registration
    est = reg.TransformationEstimationPointToPlane()
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=iterations)
    stages = []
    for mult in (8.0, 4.0, 2.0, 1.0):
        vox = mult * pitch
        s = src.voxel_down_sample(vox)
        d = dst.voxel_down_sample(vox)
        d.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * vox, max_nn=30))
        r = reg.registration_icp(s, d, 3.0 * vox, T, est, crit)
        T = np.asarray(r.transformation)
        stages.append(dict(voxel_mm=vox, fitness=float(r.fitness), rmse_mm=float(r.inlier_rmse)))
    r = reg.registration_icp(src, dst, 2.0 * pitch, T, est, crit)
    T = np.asarray(r.transformation)
    stages.append(dict(voxel_mm=0.0, fitness=float(r.fitness), rmse_mm=float(r.inlier_rmse)))
    if not np.all(np.isfinite(T)) or r.fitness < 0.2:
        raise JaxplanError(f"the scans could not be registered (ICP fitness {r.fitness:.2f}: they overlap too "
                           "little; bring them roughly into place first)")
    return Registration(T, float(r.fitness), float(r.inlier_rmse), stages)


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
    Rm = reg.T[:3, :3]
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(Rm) - 1) / 2))))
    return dict(T=reg.T, registration=dict(fitness=reg.fitness, rmse_mm=reg.rmse, stages=reg.stages,
                                           rotation_deg=angle, translation_mm=float(np.linalg.norm(reg.T[:3, 3])),
                                           healthy_only=field),
                points=P, deviation=d, stats=out)
