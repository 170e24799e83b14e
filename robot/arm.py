"""The arm: a URDF turned into a pytorch-kinematics serial chain with joint limits.

The shipped default is a KUKA LBR iiwa 14 R820 (``data/kuka_iiwa14.urdf``,
built from its published DH parameters and data-sheet joint limits). Any
other URDF works: pass its path and, when the tree has more than one leaf,
the end-effector (flange) link name.

Units: the chain works in metres and radians, as URDF does. Everything the
rest of :mod:`jaxplan.robot` shows the user is millimetres and degrees.
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from jaxplan.errors import JaxplanError, read_user_text

#: File name of the shipped arm inside ``jaxplan.robot.data``.
DEFAULT_URDF = "kuka_iiwa14.urdf"
#: Its flange link.
DEFAULT_EE_LINK = "iiwa_link_ee"
#: Everything is computed in double precision (sub-micrometre FK).
DTYPE = torch.float64
#: Limit used for a joint without limits (continuous): +-this many radians.
UNLIMITED = 2 * math.pi


@dataclass
class Arm:
    """A serial arm from its base link to its flange (end-effector) link.

    Attributes:
      chain: the :class:`pytorch_kinematics.SerialChain` (float64, CPU, metres).
      name: robot name from the URDF.
      base_link, ee_link: link names.
      joint_names: movable joints from base to flange, ``n_dof`` of them.
      lower, upper: ``(n_dof,)`` joint limits, radians (metres for prismatic);
        joints without limits get +-2 pi.
      velocity: ``(n_dof,)`` joint speed limits (rad/s), ``inf`` where the URDF has none.
      acceleration: ``(n_dof,)`` joint acceleration limits (rad/s^2) from a ``<limit acceleration=...>``
        attribute (not standard URDF; some tools write it), ``nan`` where the URDF has none.
      source: the URDF path (or ``"<shipped iiwa14>"``).
    """

    chain: object
    name: str
    base_link: str
    ee_link: str
    joint_names: list
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    source: str
    acceleration: np.ndarray = None

    @property
    def n_dof(self) -> int:
        return len(self.joint_names)

    def fk_all(self, q: torch.Tensor) -> torch.Tensor:
        """``(F, B, 4, 4)`` world transforms of every frame of the chain (metres)."""
        return self.chain.forward_kinematics_tensor(q)

    def flange(self, q) -> np.ndarray:
        """Flange pose(s) ``(B, 4, 4)`` in the base frame, **millimetres**, for joint angles (rad)."""
        q = torch.as_tensor(np.atleast_2d(q), dtype=DTYPE)
        T = self.fk_all(q)[self.chain._serial_eef_frame_idx].detach().numpy().copy()
        T[:, :3, 3] *= 1000.0
        return T

    def joint_origins(self, q) -> np.ndarray:
        """``(B, F, 3)`` positions of every frame along the chain (mm), for drawing the arm."""
        q = torch.as_tensor(np.atleast_2d(q), dtype=DTYPE)
        T = self.fk_all(q).detach().numpy()
        idx = [self.chain.frame_to_idx[f.name] for f in self.chain._serial_frames]
        return np.transpose(T[idx, :, :3, 3], (1, 0, 2)) * 1000.0

    def mid(self) -> np.ndarray:
        """Middle of the joint ranges (rad)."""
        return 0.5 * (self.lower + self.upper)


def _parse_urdf_tree(text: str, source: str):
    from pytorch_kinematics.urdf_parser_py.urdf import URDF  # heavy import kept local

    sink = io.StringIO()
    try:
        with contextlib.redirect_stderr(sink):
            robot = URDF.from_xml_string(text)
    except Exception as exc:  # parser raises many kinds; all mean "malformed"
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise JaxplanError(f"malformed URDF {source}: {msg}") from None
    if not robot.links:
        raise JaxplanError(f"malformed URDF {source}: it has no links")
    link_names = {l.name for l in robot.links}
    for j in robot.joints:
        for end in (j.parent, j.child):
            if end not in link_names:
                raise JaxplanError(f"malformed URDF {source}: joint {j.name!r} refers to missing link {end!r}")
        if j.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise JaxplanError(f"URDF {source}: joint {j.name!r} has unsupported type {j.type!r}")
    children = {}
    parents = {}
    for j in robot.joints:
        if j.child in parents:
            raise JaxplanError(f"malformed URDF {source}: link {j.child!r} has two parent joints")
        parents[j.child] = j
        children.setdefault(j.parent, []).append(j)
    roots = [l for l in link_names if l not in parents]
    if len(roots) != 1:
        raise JaxplanError(f"malformed URDF {source}: expected one root link, found {len(roots)}")
    return robot, roots[0], parents, children


def _default_ee(root, parents, children, source) -> str:
    """The leaf link reached through the most movable joints (unique, or an error)."""
    leaves = [l for l in parents if l not in children]
    if not leaves:
        raise JaxplanError(f"URDF {source} has no joints")

    def n_movable(link):
        n = 0
        while link in parents:
            n += parents[link].type != "fixed"
            link = parents[link].parent
        return n

    scores = {l: n_movable(l) for l in leaves}
    best = max(scores.values())
    top = sorted(l for l, s in scores.items() if s == best)
    if len(top) > 1:
        raise JaxplanError(f"URDF {source} has several end links ({', '.join(top)}); choose one with --ee-link")
    return top[0]


def load_arm(urdf: str | Path | None = None, ee_link: str | None = None) -> Arm:
    """Build the :class:`Arm` from a URDF file (default: the shipped iiwa 14).

    Raises :class:`JaxplanError` for an unreadable or malformed URDF, an
    end-effector link that is not in it, or a chain without movable joints.
    """
    import pytorch_kinematics as pk

    if urdf is None:
        text = resources.files("jaxplan.robot.data").joinpath(DEFAULT_URDF).read_text()
        source = f"<shipped {DEFAULT_URDF}>"
        ee_link = ee_link or DEFAULT_EE_LINK
    else:
        p = Path(urdf)
        text = read_user_text(p, "URDF", "is not a text file (a malformed URDF)")
        source = str(p)
    robot, root, parents, children = _parse_urdf_tree(text, source)
    if ee_link is None:
        ee_link = _default_ee(root, parents, children, source)
    if ee_link not in parents and ee_link != root:
        known = sorted(parents)
        raise JaxplanError(f"end-effector link {ee_link!r} does not exist in URDF {source} "
                           f"(links: {', '.join([root] + known[:12])}{', ...' if len(known) > 12 else ''})")
    sink = io.StringIO()
    try:
        with contextlib.redirect_stderr(sink), contextlib.redirect_stdout(sink):
            chain = pk.build_serial_chain_from_urdf(text, ee_link)
    except Exception as exc:
        raise JaxplanError(f"malformed URDF {source}: cannot build a chain to {ee_link!r} ({exc})") from None
    chain = chain.to(dtype=DTYPE, device="cpu")
    joints = chain.get_joints()
    if not joints:
        raise JaxplanError(f"URDF {source}: no movable joint between the root and {ee_link!r}")
    lo, hi, vel = [], [], []
    for j in joints:
        lim = j.limits
        urdf_joint = next(jj for jj in robot.joints if jj.name == j.name)
        if lim is None or urdf_joint.type == "continuous" or lim[0] is None or lim[1] is None or lim[0] >= lim[1]:
            lo.append(-UNLIMITED)
            hi.append(UNLIMITED)
        else:
            lo.append(float(lim[0]))
            hi.append(float(lim[1]))
        v = j.velocity_limits
        vel.append(float(v[1]) if v is not None and v[1] else math.inf)
    lower, upper = np.array(lo), np.array(hi)
    acc = _acceleration_limits(text, [j.name for j in joints])
    chain.low = torch.as_tensor(lower, dtype=DTYPE)
    chain.high = torch.as_tensor(upper, dtype=DTYPE)
    return Arm(chain=chain, name=robot.name or "robot", base_link=root, ee_link=ee_link,
               joint_names=[j.name for j in joints], lower=lower, upper=upper,
               velocity=np.array(vel), source=source, acceleration=acc)


def _acceleration_limits(text: str, names: list) -> np.ndarray:
    """``(len(names),)`` the ``acceleration`` attribute of each joint's ``<limit>`` (rad/s^2), ``nan`` where
    absent or not a positive number."""
    import xml.etree.ElementTree as ET

    out = np.full(len(names), np.nan)
    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return out
    for j in root.iter("joint"):
        lim = j.find("limit")
        if j.get("name") in names and lim is not None and lim.get("acceleration") is not None:
            try:
                v = float(lim.get("acceleration"))
            except ValueError:
                continue
            if math.isfinite(v) and v > 0:
                out[names.index(j.get("name"))] = v
    return out
