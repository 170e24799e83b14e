"""Homogeneous transforms: parsing, rigidity checks, Euler angles and quaternions.

All functions work on numpy arrays. Translations are in whatever unit the
caller uses (the robot modules use millimetres at their public surface);
angles are radians unless a name says ``_deg``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError, read_user_text

#: Tolerance on ``R^T R = I`` and ``det R = 1`` for a matrix to count as rigid.
RIGID_TOL = 1e-4


def check_rigid(T, what: str = "transform") -> np.ndarray:
    """Return ``T`` as a float64 ``(4, 4)`` array, or raise if it is not a rigid motion.

    A rigid transform has a finite rotation block with orthonormal columns and
    determinant +1 (within :data:`RIGID_TOL`) and a last row ``0 0 0 1``. The
    rotation block is re-orthonormalised (SVD) to remove rounding in files.
    """
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxplanError(f"{what} is not a numeric 4x4 matrix") from None
    if T.shape != (4, 4):
        raise JaxplanError(f"{what} must be a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise JaxplanError(f"{what} has NaN or infinite entries")
    if np.max(np.abs(T[3] - [0, 0, 0, 1])) > RIGID_TOL:
        raise JaxplanError(f"{what} is not rigid: its last row must be 0 0 0 1")
    R = T[:3, :3]
    err = np.max(np.abs(R.T @ R - np.eye(3)))
    if err > RIGID_TOL:
        raise JaxplanError(f"{what} is not rigid: its rotation block is not orthonormal "
                           f"(max |R^T R - I| = {err:.3g}; scaling and shear are not allowed)")
    if np.linalg.det(R) < 0:
        raise JaxplanError(f"{what} is not rigid: its rotation block is a reflection (det < 0)")
    U, _, Vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3] = U @ Vt
    out[:3, 3] = T[:3, 3]
    return out


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF convention: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed axes x, y, z), radians."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def xyz_rpy_to_transform(xyz, rpy) -> np.ndarray:
    """4x4 from a translation and URDF roll-pitch-yaw angles (radians)."""
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(*rpy)
    T[:3, 3] = xyz
    return T


def matrix_to_zyx_deg(R: np.ndarray) -> np.ndarray:
    """KUKA-style A, B, C in degrees for rotation(s) ``R`` (..., 3, 3).

    ``R = Rz(A) @ Ry(B) @ Rx(C)``: A about z, then B about the new y, then C
    about the newest x (intrinsic Z-Y'-X''). A, C in (-180, 180], B in [-90, 90].
    """
    R = np.asarray(R, dtype=np.float64)
    B = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    A = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    C = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    return np.degrees(np.stack([A, B, C], axis=-1))


def zyx_deg_to_matrix(abc_deg) -> np.ndarray:
    """Inverse of :func:`matrix_to_zyx_deg` for one triple (degrees)."""
    A, B, C = np.radians(abc_deg)
    return rpy_to_matrix(C, B, A)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` as (w, x, y, z) with w >= 0 for rotations ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    q = np.empty((len(flat), 4))
    for i, m in enumerate(flat):
        t = np.trace(m)
        if t > 0:
            s = 2.0 * np.sqrt(t + 1.0)
            q[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        else:
            k = int(np.argmax(np.diag(m)))
            if k == 0:
                s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
                q[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
            elif k == 1:
                s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
                q[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
            else:
                s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
                q[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q.reshape(R.shape[:-2] + (4,))


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix from a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotvec_to_matrix(r) -> np.ndarray:
    """Rodrigues: rotation by ``|r|`` radians about ``r``."""
    r = np.asarray(r, dtype=np.float64)
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    c = np.cross(a, b)
    s, d = np.linalg.norm(c), float(np.dot(a, b))
    if s < 1e-12:
        if d > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return rotvec_to_matrix(np.pi * perp / np.linalg.norm(perp))
    return rotvec_to_matrix(c / s * np.arctan2(s, d))


def read_matrix_file(path, what: str) -> np.ndarray:
    """Read a 4x4 matrix from a text file (four whitespace-separated rows) or
    JSON ``{"matrix": [[...], ...]}``; return it unchecked as float64."""
    p = Path(path)
    text = read_user_text(p, f"{what} file", "is not a text file (binary bytes); it must hold a 4x4 matrix")
    stripped = text.strip()
    if stripped.startswith("{"):
        try:
            obj = json.loads(stripped)
        except json.JSONDecodeError as exc:
            raise JaxplanError(f"{what} file {p} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
        if not isinstance(obj, dict) or "matrix" not in obj:
            raise JaxplanError(f'{what} file {p} must hold {{"matrix": [[...4 rows...]]}}')
        return _as_matrix(obj["matrix"], what, p)
    rows = [ln.split("#", 1)[0].replace(",", " ").split() for ln in stripped.splitlines()]
    rows = [r for r in rows if r]
    return _as_matrix(rows, what, p)


def _as_matrix(rows, what, p) -> np.ndarray:
    try:
        M = np.array([[float(v) for v in r] for r in rows], dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxplanError(f"{what} file {p} holds non-numeric entries") from None
    if M.shape != (4, 4):
        raise JaxplanError(f"{what} file {p} must hold a 4x4 matrix, got {len(rows)} row(s) "
                           f"of {sorted({len(r) for r in rows})} value(s)")
    return M
