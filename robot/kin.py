"""Fast batched kinematics of a serial chain of revolute joints: TCP pose and geometric Jacobian.

The same kinematics as pytorch-kinematics' ``forward_kinematics_tensor`` / ``jacobian_tensor`` (the
fixed transforms and joint axes are read from its chain: ``_static_offsets`` and each joint's axis), but
one product of 3x3 rotations per joint along the serial path only, and the Jacobian from the joint
axes and origins (``J_v = a_j x (p - o_j)``, ``J_w = a_j``) directly at the TCP. The path-wide
redundancy resolution (:mod:`jaxplan.robot.redundancy`) solves tens of thousands of IK problems per
path; the general tree traversal was the bottleneck. Chains with prismatic joints fall back to
pytorch-kinematics (:func:`for_arm` returns None). Metres inside, float64, CPU.
"""

from __future__ import annotations

import torch

from .arm import DTYPE, Arm

_CACHE: dict = {}
#: Batches from this size on take :meth:`SerialKinematics._plain` (the same results; smaller ones are faster
#: with the fewer, larger operations of the general loop).
PLAIN_MIN_BATCH = 1024


class SerialKinematics:
    """``pose_and_jacobian(q, tcp)`` for a revolute serial chain (see module doc)."""

    def __init__(self, arm: Arm):
        chain = arm.chain
        S = chain._static_offsets.to(DTYPE)
        eye = torch.eye(4, dtype=DTYPE)
        C = eye.clone()
        self.pre, self.K, self.K2, self.axis, self.about_z = [], [], [], [], []
        self.cols, self.shift = [], []  # the fixed transforms' structure (_signed_columns, _one_axis), or None
        for f in chain._serial_frames:
            C = C @ S[chain.frame_to_idx[f.name]]
            if f.joint.joint_type == "fixed":
                continue
            a = f.joint.axis.to(DTYPE)
            a = a / a.norm()
            K = torch.tensor([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=DTYPE)
            self.pre.append(C)
            self.K.append(K)
            self.K2.append(K @ K)
            self.axis.append(a)
            self.about_z.append(bool(torch.equal(a, torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE))))
            self.cols.append(_signed_columns(C[:3, :3]))
            self.shift.append(_one_axis(C[:3, 3]))
            C = eye.clone()
        self.tail = C
        self.n = len(self.pre)
        self.plain = all(self.about_z) and None not in self.cols and None not in self.shift  # :meth:`_plain`

    def pose_and_jacobian(self, q: torch.Tensor, tcp: torch.Tensor, need_jacobian: bool = True):
        """TCP poses ``(B, 4, 4)`` (m) for joints ``q`` (B, n) and flange -> TCP ``tcp`` (4x4, m), and the
        TCP geometric Jacobian ``(B, 6, n)`` (rows v then w, base frame)."""
        B = q.shape[0]
        s, c = torch.sin(q), 1.0 - torch.cos(q)
        if self.plain and B >= PLAIN_MIN_BATCH:
            return self._plain(s, c, tcp, need_jacobian)
        R = torch.eye(3, dtype=DTYPE).expand(B, 3, 3)
        p = torch.zeros(B, 3, dtype=DTYPE)
        axes, origins = [], []
        for j in range(self.n):
            P = self.pre[j]
            p = p + R @ P[:3, 3] if self.shift[j] is None else _shifted(p, R, *self.shift[j])
            R = R @ P[:3, :3] if self.cols[j] is None else _permuted(R, self.cols[j])
            origins.append(p)
            if self.about_z[j]:  # the same sums as below without the products by 0 and 1 (bit for bit)
                axes.append(R[:, :, 2])
                R = _about_z(R, s[:, j, None], c[:, j, None])
                continue
            axes.append(R @ self.axis[j])
            # the joint's rotation about its axis: R (I + sin K + (1 - cos) K^2), products with constants only
            R = R + s[:, j, None, None] * (R @ self.K[j]) + c[:, j, None, None] * (R @ self.K2[j])
        return self._tcp(R, p, tcp, axes, origins, need_jacobian)

    def _plain(self, s: torch.Tensor, c: torch.Tensor, tcp: torch.Tensor, need_jacobian: bool):
        """:meth:`pose_and_jacobian` for joints all about their z axis and fixed transforms that are signed
        permutations with an offset along one axis (the iiwa's, :func:`_signed_columns`, :func:`_one_axis`): the
        same sums, term for term, on the 9 entries of ``R`` and the 3 of ``p`` as separate ``(B,)`` vectors
        (contiguous: each operation runs over the batch at once), the Jacobian's cross products written out."""
        B = s.shape[0]
        sT, cT = s.T.contiguous(), c.T.contiguous()
        one, zero = torch.ones(B, dtype=DTYPE), torch.zeros(B, dtype=DTYPE)
        R = [[one, zero, zero], [zero, one, zero], [zero, zero, one]]  # R[row][column]
        p = [zero, zero, zero]
        axes, origins = [], []
        for j in range(self.n):
            k, tk = self.shift[j]
            if k is not None:
                p = [p[i] + R[i][k] * tk for i in range(3)]
            if self.cols[j] != [(0, False), (1, False), (2, False)]:
                R = [[-R[i][m] if neg else R[i][m] for m, neg in self.cols[j]] for i in range(3)]
            origins.append(p)
            axes.append([R[i][2] for i in range(3)])
            sj, cj = sT[j], cT[j]  # c (-x) is -(c x), a + -(b) is a - b: the general loop's sums exactly
            R = [[R[i][0] + sj * R[i][1] - cj * R[i][0], R[i][1] - sj * R[i][0] - cj * R[i][1], R[i][2]]
                 for i in range(3)]
        Rm = torch.stack([torch.stack(r, 1) for r in R], 1)
        T = self._tcp(Rm, torch.stack(p, 1), tcp, None, None, False)[0]
        if not need_jacobian:
            return T, None
        P = [T[:, i, 3] for i in range(3)]
        rows = [[], [], [], [], [], []]
        for a, o in zip(axes, origins):
            d = [P[i] - o[i] for i in range(3)]
            # torch.cross's sums: a_1 d_2 - a_2 d_1 with one rounding of the first product (a fused multiply-add)
            rows[0].append(torch.addcmul(-a[2] * d[1], a[1], d[2]))
            rows[1].append(torch.addcmul(-a[0] * d[2], a[2], d[0]))
            rows[2].append(torch.addcmul(-a[1] * d[0], a[0], d[1]))
            for i in range(3):
                rows[3 + i].append(a[i])
        J = torch.stack([torch.stack(r, 1) for r in rows], 1)
        return T, J

    def _tcp(self, R, p, tcp, axes, origins, need_jacobian):
        """The flange -> TCP step and the Jacobian from the joints' axes and origins."""
        B = R.shape[0]
        Tt = self.tail @ tcp
        p = p + R @ Tt[:3, 3]
        R = R @ Tt[:3, :3]
        T = torch.zeros(B, 4, 4, dtype=DTYPE)
        T[:, :3, :3] = R
        T[:, :3, 3] = p
        T[:, 3, 3] = 1.0
        if not need_jacobian:
            return T, None
        A = torch.stack(axes, dim=2)  # (B, 3, n)
        O = torch.stack(origins, dim=2)  # (B, 3, n)
        Jv = torch.cross(A, p.unsqueeze(-1) - O, dim=1)
        return T, torch.cat([Jv, A], dim=1)


def _signed_columns(M: torch.Tensor):
    """``[(k, negated)]`` per column of the 3x3 ``M`` when it is a signed permutation (entries 0 and +-1, one
    non-zero per column: column ``j`` of ``R M`` is then ``+-R_k``, exactly), else None."""
    out = []
    for j in range(3):
        nz = torch.nonzero(M[:, j]).flatten()
        if len(nz) != 1 or abs(float(M[nz[0], j])) != 1.0:
            return None
        out.append((int(nz[0]), float(M[nz[0], j]) < 0))
    return out


def _permuted(R: torch.Tensor, cols) -> torch.Tensor:
    """``R M`` for a signed permutation ``M`` given as :func:`_signed_columns`: the products by 0 and 1 left out."""
    if cols == [(0, False), (1, False), (2, False)]:
        return R
    return torch.stack([-R[:, :, k] if neg else R[:, :, k] for k, neg in cols], dim=2)


def _one_axis(t: torch.Tensor):
    """``(k, t_k)`` when the offset ``t`` (3,) is zero but for its coordinate ``k`` (``(None, 0)`` when all zero), else
    None."""
    nz = torch.nonzero(t).flatten()
    if len(nz) > 1:
        return None
    return (None, 0.0) if not len(nz) else (int(nz[0]), t[nz[0]])


def _shifted(p: torch.Tensor, R: torch.Tensor, k, tk) -> torch.Tensor:
    """``p + R t`` for an offset along one axis ``k`` (:func:`_one_axis`): ``R t`` is ``t_k R_k`` plus exact zeros."""
    return p if k is None else p + R[:, :, k] * tk


def _about_z(R: torch.Tensor, s: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """``R + s (R K) + c (R K^2)`` for a joint axis ``(0, 0, 1)`` (``K`` its cross-product matrix): ``R K`` has the
    columns ``(R_1, -R_0, 0)`` and ``R K^2`` ``(-R_0, -R_1, 0)``, so the columns are the same sums, term for term,
    as :meth:`SerialKinematics.pose_and_jacobian`'s general products (which add only exact zeros to them)."""
    R0, R1 = R[:, :, 0], R[:, :, 1]
    return torch.stack([R0 + s * R1 + c * -R0, R1 + s * -R0 + c * -R1, R[:, :, 2]], dim=2)


def for_arm(arm: Arm):
    """The cached :class:`SerialKinematics` of ``arm``'s chain, or None when it has a prismatic joint."""
    key = id(arm.chain)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is arm.chain:
        return hit[1]
    kin = None
    if all(f.joint.joint_type in ("fixed", "revolute", "continuous") for f in arm.chain._serial_frames):
        kin = SerialKinematics(arm)
    _CACHE[key] = (arm.chain, kin)
    return kin
