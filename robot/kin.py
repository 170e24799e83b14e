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


class SerialKinematics:
    """``pose_and_jacobian(q, tcp)`` for a revolute serial chain (see module doc)."""

    def __init__(self, arm: Arm):
        chain = arm.chain
        S = chain._static_offsets.to(DTYPE)
        eye = torch.eye(4, dtype=DTYPE)
        C = eye.clone()
        self.pre, self.K, self.K2, self.axis = [], [], [], []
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
            C = eye.clone()
        self.tail = C
        self.n = len(self.pre)

    def pose_and_jacobian(self, q: torch.Tensor, tcp: torch.Tensor, need_jacobian: bool = True):
        """TCP poses ``(B, 4, 4)`` (m) for joints ``q`` (B, n) and flange -> TCP ``tcp`` (4x4, m), and the
        TCP geometric Jacobian ``(B, 6, n)`` (rows v then w, base frame)."""
        B = q.shape[0]
        R = torch.eye(3, dtype=DTYPE).expand(B, 3, 3)
        p = torch.zeros(B, 3, dtype=DTYPE)
        s, c = torch.sin(q), 1.0 - torch.cos(q)
        axes, origins = [], []
        for j in range(self.n):
            P = self.pre[j]
            p = p + R @ P[:3, 3]
            R = R @ P[:3, :3]
            axes.append(R @ self.axis[j])
            origins.append(p)
            # the joint's rotation about its axis: R (I + sin K + (1 - cos) K^2), products with constants only
            R = R + s[:, j, None, None] * (R @ self.K[j]) + c[:, j, None, None] * (R @ self.K2[j])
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
