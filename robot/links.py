"""The arm's links as capsules fitted to the URDF's collision geometry, placed by the forward kinematics.

Every ``<collision>`` element of a link on the serial chain becomes one capsule (a segment and a radius,
mm, in the link's frame), the conservative fit of its geometry (it contains it):

* ``<cylinder radius r length L>``: the segment over its axis (``L`` long), radius ``r`` (the ends are
  rounded: they reach ``r`` beyond the faces);
* ``<capsule radius r length L>``: the same (URDF capsules have exactly this shape);
* ``<sphere radius r>``: a segment of length 0;
* ``<box size a b c>``: the segment along the longest edge, radius half the diagonal of the other two;
* ``<mesh filename scale>``: the vertices (read by open3d; ``package://`` and relative names are looked up
  beside the URDF) fitted by their principal axis: the segment spans their projections on it, the radius
  is their largest distance from it.

The shipped iiwa 14 carries cylinders for the base, the shoulder column, the upper arm, the forearm and
the wrist (``data/kuka_iiwa14.urdf``). A URDF without collision geometry has no link capsules (nothing is
checked for its links). :func:`capsules_at` places them for joint angles ``q`` (base frame, mm).
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError

from .threads import one_thread


@dataclass(frozen=True)
class LinkCapsules:
    """Capsules in their links' frames: ``link`` names (C), ``frame`` indices into the chain's
    forward-kinematics frames (C), segment ends ``a``, ``b`` (C, 3) mm, ``radius`` (C,) mm."""

    link: tuple
    frame: np.ndarray
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray

    def __len__(self) -> int:
        return len(self.link)


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = (float(v) for v in (rpy or (0.0, 0.0, 0.0)))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _mesh_fit(filename: str, scale, base_dir: Path, link: str):
    """Segment ends (2, 3) and radius (m) of the capsule that contains a mesh's vertices (its own frame)."""
    import open3d as o3d

    name = filename
    for pre in ("package://", "file://"):
        if name.startswith(pre):
            name = name[len(pre):]
    cands = [Path(name), base_dir / name] + [base_dir.joinpath(*Path(name).parts[k:]) for k in range(1, 4)]
    path = next((c for c in cands if c.is_file()), None)
    if path is None:
        raise JaxplanError(f"URDF link {link!r}: collision mesh {filename!r} not found (looked beside the URDF)")
    V = np.asarray(o3d.io.read_triangle_mesh(str(path)).vertices, np.float64)
    if not len(V):
        raise JaxplanError(f"URDF link {link!r}: collision mesh {path} has no vertices (not a mesh open3d reads)")
    V = V * (np.asarray(scale, np.float64) if scale is not None else 1.0)
    c = V.mean(axis=0)
    _, _, vt = np.linalg.svd(V - c, full_matrices=False)
    u = vt[0]
    t = (V - c) @ u
    rad = np.linalg.norm((V - c) - t[:, None] * u[None], axis=1).max()
    return np.stack([c + t.min() * u, c + t.max() * u]), float(rad)


def _urdf_text(arm):
    src = arm.source
    if src.startswith("<shipped "):
        return resources.files("jaxplan.robot.data").joinpath(src[len("<shipped "):-1]).read_text(), Path(".")
    p = Path(src)
    return p.read_text(), p.parent


def link_capsules(arm) -> LinkCapsules:
    """The capsules of ``arm``'s links on its serial chain (module doc); cached on the arm."""
    hit = getattr(arm, "_link_capsules", None)
    if hit is not None:
        return hit
    from pytorch_kinematics.urdf_parser_py import urdf as U

    text, base_dir = _urdf_text(arm)
    with contextlib.redirect_stderr(io.StringIO()):
        robot = U.URDF.from_xml_string(text)
    frames = arm.chain.frame_to_idx
    serial = {f.name for f in arm.chain._serial_frames}
    names, fidx, A, B, R = [], [], [], [], []
    for link in robot.links:
        if link.name not in serial:
            continue
        for col in (link.collisions or []):
            g = col.geometry
            o = col.origin
            rot = _rpy_matrix(o.rpy if o is not None else None)
            off = np.asarray(o.xyz if o is not None and o.xyz is not None else (0.0, 0.0, 0.0), np.float64)
            if isinstance(g, (U.Cylinder, U.Capsule)):
                seg, r = np.array([[0, 0, -g.length / 2], [0, 0, g.length / 2]]), float(g.radius)
            elif isinstance(g, U.Sphere):
                seg, r = np.zeros((2, 3)), float(g.radius)
            elif isinstance(g, U.Box):
                size = np.asarray(g.size, np.float64)
                k = int(np.argmax(size))
                seg = np.zeros((2, 3))
                seg[:, k] = [-size[k] / 2, size[k] / 2]
                r = 0.5 * float(np.linalg.norm(np.delete(size, k)))
            elif isinstance(g, U.Mesh):
                seg, r = _mesh_fit(g.filename, g.scale, base_dir, link.name)
            else:
                continue
            seg = seg @ rot.T + off
            names.append(link.name)
            fidx.append(frames[link.name])
            A.append(seg[0] * 1000.0)
            B.append(seg[1] * 1000.0)
            R.append(r * 1000.0)
    out = LinkCapsules(tuple(names), np.asarray(fidx, np.int64), np.asarray(A, np.float64).reshape(-1, 3),
                       np.asarray(B, np.float64).reshape(-1, 3), np.asarray(R, np.float64))
    arm._link_capsules = out
    return out


@one_thread()
def capsules_at(arm, q, caps: LinkCapsules | None = None):
    """Segment ends ``(M, C, 3)`` twice (a, b) in the base frame, mm, for joint angles ``q`` (M, dof) rad."""
    import torch

    from .arm import DTYPE

    caps = link_capsules(arm) if caps is None else caps
    q = np.atleast_2d(np.asarray(q, np.float64))
    if not len(caps):
        z = np.zeros((len(q), 0, 3))
        return z, z
    with torch.no_grad():
        T = arm.fk_all(torch.as_tensor(q, dtype=DTYPE)).numpy()  # (F, M, 4, 4) metres
    T = T[caps.frame]  # (C, M, 4, 4)
    Rm, t = T[..., :3, :3], T[..., :3, 3] * 1000.0
    a = np.einsum("cmij,cj->mci", Rm, caps.a) + np.transpose(t, (1, 0, 2))
    b = np.einsum("cmij,cj->mci", Rm, caps.b) + np.transpose(t, (1, 0, 2))
    return a, b


def capsule_samples(caps: LinkCapsules):
    """Fractions along each capsule's segment where its clearance is sampled: ``(C, S)`` in [0, 1] (padded by
    repeating the last), spaced at most ``radius / 8`` (the sampled clearance overestimates the capsule's by at
    most ``spacing^2 / (8 radius)`` = ``radius / 512``)."""
    L = np.linalg.norm(caps.b - caps.a, axis=1)
    n = np.maximum(2, np.ceil(L / np.maximum(caps.radius / 8, 1e-3)).astype(int) + 1)
    S = int(n.max(initial=2))
    out = np.ones((len(caps), S))
    for c, k in enumerate(n):
        out[c, :k] = np.linspace(0.0, 1.0, k)
    return out
