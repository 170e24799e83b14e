"""The damped-least-squares direction of the path IK (:func:`jaxplan.robot.ik.solve_ik`), batched.

``dq = J^+ e + (I - J^+ J) g`` with ``J^+ = J^T A^-1``, ``A = J J^T + lambda^2 I``: for large batches computed as
``g + J^T A^-1 (e - J g)`` (the same vector, without forming ``J^+`` or the projector), ``A`` solved by a Cholesky
factorisation unrolled over its rows (:func:`spd_solve`), every operation on all the batch's targets at once with
the batch on the last axis; small batches (under :data:`SOLVE_MIN_BATCH`) as the formula reads, with torch's
batched inverse (fewer operations: faster there). The two agree to rounding.
"""

from __future__ import annotations

import torch

#: Batches from this size on take the Cholesky solve.
SOLVE_MIN_BATCH = 256


def dls_direction(Jt: torch.Tensor, e: torch.Tensor, g: torch.Tensor, lam2: torch.Tensor) -> torch.Tensor:
    """``(B, n)`` the DLS step (module doc) for task Jacobians ``Jt`` (B, m, n), task errors ``e`` (B, m), the
    null-space term ``g`` (B, n) and the damping ``lam2`` (B,)."""
    B, m, n = Jt.shape
    if B < SOLVE_MIN_BATCH:
        A = Jt @ Jt.transpose(1, 2) + lam2.view(B, 1, 1) * torch.eye(m, dtype=Jt.dtype)
        Jpinv = Jt.transpose(1, 2) @ torch.linalg.inv(A)  # (B, n, m)
        dq = (Jpinv @ e.unsqueeze(-1)).squeeze(-1)
        Nproj = torch.eye(n, dtype=Jt.dtype) - Jpinv @ Jt
        return dq + (Nproj @ g.unsqueeze(-1)).squeeze(-1)
    J = Jt.permute(1, 2, 0).contiguous()  # (m, n, B)
    G = g.T.contiguous()  # (n, B)
    y = spd_solve(J, lam2, e.T - (J * G).sum(1))  # A^-1 (e - J g)
    return (G + (J * y[:, None]).sum(0)).T


def limit_push(q: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, zone: float, gain: float) -> torch.Tensor:
    """``(B, n)`` the joint-limit repulsion of a null-space term: each joint of ``q`` within ``zone`` (rad) of its
    limit ``lo`` / ``hi`` pushed back in proportion to how far inside the zone it is, ``gain`` rad at the limit."""
    return gain * (torch.clamp(zone - (q - lo), min=0) - torch.clamp(zone - (hi - q), min=0)) / zone


def spd_solve(J: torch.Tensor, lam2: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(J J^T + lam2 I)^-1 b`` per batch column: ``J`` (m, n, B), ``lam2`` (B,), ``b`` (m, B); the Cholesky
    factor ``L`` row by row, then the two triangular solves (``lam2 > 0``: the matrix is positive definite)."""
    m = J.shape[0]
    L = [[None] * m for _ in range(m)]
    for i in range(m):
        for j in range(i + 1):
            a = (J[i] * J[j]).sum(0)
            if i == j:
                a = a + lam2
            for k in range(j):
                a = a - L[i][k] * L[j][k]
            L[i][j] = torch.sqrt(a) if i == j else a / L[j][j]
    z = [None] * m
    for i in range(m):
        a = b[i]
        for k in range(i):
            a = a - L[i][k] * z[k]
        z[i] = a / L[i][i]
    y = [None] * m
    for i in reversed(range(m)):
        a = z[i]
        for k in range(i + 1, m):
            a = a - L[k][i] * y[k]
        y[i] = a / L[i][i]
    return torch.stack(y)
