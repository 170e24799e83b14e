"""The travel chains' kinematics and DLS step for small batches, bit for bit as the torch path.

:func:`jaxplan.robot.travel.solve_chains` solves a few chains at a time (2 to 4 in its retry ladder), sample by
sample, up to 40 iterations each: on such batches every torch operation costs its dispatch, and the TCP pose,
Jacobian and DLS step take a few hundred of them per iteration. Here the same arithmetic runs term for term in the
order torch computes it, so that the results are the same bits:

* the forward kinematics of :meth:`jaxplan.robot.kin.SerialKinematics.pose_and_jacobian` (joints about their z
  axis, fixed transforms that are signed permutations with an offset along one axis: the iiwa's) are
  elementwise sums and products: here on Python floats, one posture at a time (:meth:`SmallKinematics.pose`);
* torch's small matrix products (fewer than 400 multiply-adds: the flange -> TCP step, the rotation error, ``J
  J^T``, ``J^T x``, the null-space projector) are plain loops summing from zero in the order of the inner index
  (no fused multiply-add): :func:`matmul_seq` sums the same way on numpy arrays;
* what is not reproduced stays in torch, on the numpy arrays' memory: ``sin``, ``cos``, the cross product (a
  fused multiply-add), the sum of the squared task error (torch's reduction order), the norm of the position
  error, the linear solve and the inverse (LAPACK).

Metres inside, float64.
"""

from __future__ import annotations

import math

import numpy as np

#: Batches up to this size take the small-batch path (:func:`jaxplan.robot.travel.solve_chains`); larger ones the
#: torch path (its cost per posture is lower there).
SMALL_MAX_BATCH = 24


class SmallKinematics:
    """The TCP pose and Jacobian of a :class:`~jaxplan.robot.kin.SerialKinematics` whose ``plain`` holds, one
    posture at a time on Python floats (module doc)."""

    def __init__(self, kin, tcp_m):
        self.kin = kin
        Tt = (kin.tail @ tcp_m).tolist()
        self.t_tcp = [Tt[i][3] for i in range(3)]
        self.R_tcp = [Tt[i][:3] for i in range(3)]
        self.steps = [(k, float(tk), cols) for (k, tk), cols in zip(kin.shift, kin.cols)]

    def pose(self, s, c):
        """``(R rows, p, axes, origins)`` for one posture given ``sin q`` and ``1 - cos q`` (lists): the same
        sums as :meth:`~jaxplan.robot.kin.SerialKinematics.pose_and_jacobian`'s general loop (metres)."""
        col = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # the columns of R
        p = [0.0, 0.0, 0.0]
        axes, origins = [], []
        for (k, tk, cols), sj, cj in zip(self.steps, s, c):
            if k is not None:
                ck = col[k]
                p = [p[0] + ck[0] * tk, p[1] + ck[1] * tk, p[2] + ck[2] * tk]
            col = [[-x for x in col[m]] if neg else col[m] for m, neg in cols]
            origins.append(p)
            axes.append(col[2])
            (a0, a1, a2), (b0, b1, b2) = col[0], col[1]
            col = [[a0 + sj * b0 + cj * -a0, a1 + sj * b1 + cj * -a1, a2 + sj * b2 + cj * -a2],
                   [b0 + sj * -a0 + cj * -b0, b1 + sj * -a1 + cj * -b1, b2 + sj * -a2 + cj * -b2], col[2]]
        t = self.t_tcp
        p = [p[i] + (((0.0 + col[0][i] * t[0]) + col[1][i] * t[1]) + col[2][i] * t[2]) for i in range(3)]
        M = self.R_tcp  # R @ M summed as matmul_seq
        R = [[((0.0 + col[0][i] * M[0][j]) + col[1][i] * M[1][j]) + col[2][i] * M[2][j] for j in range(3)]
             for i in range(3)]
        return R, p, axes, origins


def _t(x):
    import torch

    return torch.from_numpy(np.ascontiguousarray(x))


def matmul_seq(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` (batched, broadcasting; inner size under 8) summed as torch's small products are: in the inner
    index's order, each product rounded (no fused multiply-add). numpy sums a reduced axis of fewer than 8 in order
    (its pairwise summation starts at 8)."""
    assert A.shape[-1] < 8
    return (A[..., :, None, :] * np.swapaxes(B, -1, -2)[..., None, :, :]).sum(-1)


def poses(sk: SmallKinematics, q: np.ndarray):
    """``(R (B, 3, 3), p (B, 3), frames (B, 2 n, 3))`` at joints ``q`` (B, n): :meth:`SmallKinematics.pose` of each
    posture (``sin`` and ``cos`` by torch); ``frames``: the joints' axes, then their origins."""
    import torch

    tq = _t(q)
    out = [sk.pose(s, c) for s, c in zip(torch.sin(tq).tolist(), (1.0 - torch.cos(tq)).tolist())]
    Rp = np.array([R + [p] for R, p, _a, _o in out])  # (B, 4, 3): the rows of R, then p
    return Rp[:, :3], Rp[:, 3], [a + o for _R, _p, a, o in out]


def jacobian(p: np.ndarray, frames) -> np.ndarray:
    """``(B, 6, n)`` the TCP Jacobians at TCP positions ``p`` from :func:`poses`' ``frames``: ``a_j x (p - o_j)`` by
    torch's cross product (a fused multiply-add), then the axes ``a_j``."""
    import torch

    F = np.array(frames).transpose(0, 2, 1)  # (B, 3, 2 n)
    n = F.shape[2] // 2
    A = np.ascontiguousarray(F[:, :, :n])
    D = p[:, :, None] - F[:, :, n:]
    return np.concatenate([torch.cross(_t(A), _t(D), dim=1).numpy(), A], axis=1)


def rotation_error(Rt: np.ndarray, R: np.ndarray):
    """``E = Rt R^T`` and its rotation vector's small-angle part ``w`` (B, 3)."""
    E = matmul_seq(Rt, R.transpose(0, 2, 1))
    w = 0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1)
    return E, w


_EYES: dict = {}


def _eye(n: int) -> np.ndarray:
    """The ``n x n`` identity (cached: read only)."""
    if n not in _EYES:
        _EYES[n] = np.eye(n)
        _EYES[n].flags.writeable = False
    return _EYES[n]


def dls_step(Js: np.ndarray, e: np.ndarray, lam2: np.ndarray, g: np.ndarray | None) -> np.ndarray:
    """The DLS step of :func:`jaxplan.robot.travel.solve_chains` (``g`` None: ``J^T (J J^T + lam2 I)^-1 e``) or
    of :func:`jaxplan.robot.dls.dls_direction` (its small-batch formula, the null-space term ``g``), numpy but for the
    solve and the inverse (torch, LAPACK)."""
    import torch

    B, m, n = Js.shape
    JsT = Js.transpose(0, 2, 1)
    A = matmul_seq(Js, JsT) + lam2[:, None, None] * _eye(m)
    if g is None:
        x = torch.linalg.solve(_t(A), _t(e[:, :, None])).numpy()
        return matmul_seq(JsT, x)[:, :, 0]
    Jpinv = matmul_seq(JsT, torch.linalg.inv(_t(A)).numpy())
    dq = matmul_seq(Jpinv, e[:, :, None])[:, :, 0]
    Nproj = _eye(n) - matmul_seq(Jpinv, Js)
    return dq + matmul_seq(Nproj, g[:, :, None])[:, :, 0]


def limit_push(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, zone: float, gain: float) -> np.ndarray:
    """:func:`jaxplan.robot.dls.limit_push` in numpy."""
    return gain * (np.maximum(zone - (q - lo), 0.0) - np.maximum(zone - (hi - q), 0.0)) / zone


def solve_chains_small(sk: SmallKinematics, lo, hi, q, targets, iters, limit_gain, zone_deg, rot_scale, out):
    """The sample loop of :func:`jaxplan.robot.travel.solve_chains` on the small-batch path (``out``: its per-chain
    ``(q, position error, rotation error)`` lists, filled in place)."""
    import torch

    from .travel import chain_targets, keep_sample

    zone = math.radians(zone_deg)
    lo, hi, q = np.asarray(lo, np.float64), np.asarray(hi, np.float64), np.array(q, np.float64)
    for j in range(max((len(t[0]) for t in targets), default=0)):
        Pt, Rt = chain_targets(targets, j)
        for _ in range(iters):
            R, p, frames = poses(sk, q)
            dp = Pt - p
            _E, w = rotation_error(Rt, R)
            if np.sqrt((dp * dp).sum(1)).max() < 1e-6 and np.sqrt((w * w).sum(1)).max() < 1e-6:
                break
            J = jacobian(p, frames)  # after the test: the torch path's Jacobian there is not used
            e = np.concatenate([dp, rot_scale * w], axis=1)
            Js = np.concatenate([J[:, :3], rot_scale * J[:, 3:]], axis=1)
            lam2 = 1e-8 + 0.1 * torch.sum(_t(e * e), 1).numpy()
            g = limit_push(q, lo, hi, zone, limit_gain) if limit_gain else None
            dq = dls_step(Js, e, lam2, g)
            scale = np.maximum(np.abs(dq).max(axis=1, keepdims=True) / 0.2, 1.0)
            q = np.minimum(np.maximum(q + dq / scale, lo), hi)
        R, p, _ = poses(sk, q)
        pe = _t(p - Pt).norm(dim=1).numpy() * 1000.0
        keep_sample(out, targets, j, q, pe, rotation_error(Rt, R)[0])
