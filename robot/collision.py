"""Clearance of the tool (needle, syringe, holder) from the scan: KD-tree distance queries.

The tool is a stack of cones / cylinders on the nozzle axis (TCP z, pointing out of the needle into the
tissue), each ``(name, from_mm, to_mm, r_from_mm, r_to_mm)``: it spans ``from..to`` mm behind the tip
(along -z) with its radius going linearly from ``r_from`` to ``r_to``. The default
(:data:`DEFAULT_TOOL`): a 22G needle (outer diameter 0.72 mm, 12.7 mm long), its Luer hub (a cone to
8 mm diameter), a 10 mL syringe barrel (16 mm diameter, 60 mm) and a holder (40 mm diameter up to the
flange, 120 mm behind the tip). A tool file is JSON ``{"parts": [[name, from, to, r_from, r_to], ...]}``.

Clearance of a part at a pose: the distance from points sampled on its axis (at most 1 mm apart, and
a quarter of its smallest radius) to the nearest scan point, minus the part's radius there
(``scipy.spatial.cKDTree``). Scan points within ``tip_exclude_mm`` of the needle tip are the bead's
own surface and ignored. Negative clearance is a collision. Millimetres.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxplan.errors import JaxplanError

#: name, from (mm behind the tip), to, radius at from, radius at to (mm).
DEFAULT_TOOL = (("needle", 0.0, 12.7, 0.36, 0.36), ("hub", 12.7, 20.0, 2.0, 4.0),
                ("barrel", 20.0, 80.0, 8.0, 8.0), ("holder", 80.0, 120.0, 20.0, 20.0))
#: Scan points this close to the tip (mm) are the bead's own.
TIP_EXCLUDE_MM = 1.0


def load_tool(path) -> tuple:
    """The tool parts of a tool file (module doc); one-line :class:`JaxplanError` when malformed."""
    p = Path(path)
    try:
        parts = json.loads(p.read_text())["parts"]
        out = tuple((str(n), float(a), float(b), float(ra), float(rb)) for n, a, b, ra, rb in parts)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise JaxplanError(f"tool file {p}: expected JSON {{\"parts\": [[name, from_mm, to_mm, r_from_mm, "
                           f"r_to_mm], ...]}} ({exc.__class__.__name__})") from None
    if not out or any(not (0 <= a < b) or ra < 0 or rb < 0 for _, a, b, ra, rb in out):
        raise JaxplanError(f"tool file {p}: every part needs 0 <= from < to and radii >= 0 (mm)")
    return out


def _samples(tool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis samples: distance behind the tip (mm), radius there (mm), part index."""
    zs, rs, ks = [], [], []
    for k, (_, a, b, ra, rb) in enumerate(tool):
        step = min(1.0, max(min(ra, rb), 0.05) / 4 if min(ra, rb) < 4 else 1.0)
        n = max(2, int(np.ceil((b - a) / step)) + 1)
        z = np.linspace(a, b, n)
        zs.append(z)
        rs.append(ra + (rb - ra) * (z - a) / (b - a))
        ks.append(np.full(n, k))
    return np.concatenate(zs), np.concatenate(rs), np.concatenate(ks)


@dataclass(frozen=True)
class Clearance:
    """Per pose: ``clearance_mm`` (smallest over the parts; +inf where no scan point is near),
    ``part`` (index of the closest part), and ``per_part`` ``(M, parts)`` mm."""

    clearance_mm: np.ndarray
    part: np.ndarray
    per_part: np.ndarray
    names: tuple

    def collisions(self, indices=None) -> list:
        """``[{index, link, clearance_mm}]`` of the poses with negative clearance."""
        idx = np.flatnonzero(self.clearance_mm < 0)
        lab = np.arange(len(self.clearance_mm)) if indices is None else np.asarray(indices)
        return [{"index": int(lab[i]), "link": self.names[int(self.part[i])],
                 "clearance_mm": round(float(self.clearance_mm[i]), 3)} for i in idx]


def tool_clearance(cloud_points: np.ndarray, tips: np.ndarray, axes: np.ndarray, tool=DEFAULT_TOOL,
                   tip_exclude_mm: float = TIP_EXCLUDE_MM, tree=None) -> Clearance:
    """Clearance of ``tool`` from ``cloud_points`` (mm) at poses with needle tips ``tips`` (M, 3) and
    nozzle axes ``axes`` (M, 3, unit, pointing into the tissue), all in one frame (module doc)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud_points) if tree is None else tree
    z, r, k = _samples(tool)
    tips = np.asarray(tips, np.float64)
    axes = np.asarray(axes, np.float64)
    S = tips[:, None, :] - z[None, :, None] * axes[:, None, :]  # (M, S, 3): behind the tip, along -axis
    pts = np.asarray(cloud_points, np.float64)
    Q = S.reshape(-1, 3)
    owner = np.repeat(np.arange(len(tips)), len(z))
    best = np.full(len(Q), np.inf)
    todo = np.arange(len(Q))
    kq = 16
    while len(todo):  # nearest scan point not the bead's own; more neighbours where all were the bead's
        k_eff = min(kq, len(pts))
        d, j = tree.query(Q[todo], k=k_eff)
        d, j = d.reshape(len(todo), k_eff), j.reshape(len(todo), k_eff)
        valid = j < len(pts)
        own = np.linalg.norm(pts[np.where(valid, j, 0)] - tips[owner[todo]][:, None, :], axis=2) < tip_exclude_mm
        dd = np.where(valid & ~own, d, np.inf).min(axis=1)
        best[todo] = dd
        again = ~np.isfinite(dd) & valid.all(axis=1) & (k_eff < len(pts))
        todo = todo[again]
        kq *= 4
    d = best.reshape(len(tips), len(z))
    c = d - r[None, :]
    per = np.full((len(tips), len(tool)), np.inf)
    for p in range(len(tool)):
        per[:, p] = c[:, k == p].min(axis=1)
    part = np.argmin(per, axis=1)
    return Clearance(per[np.arange(len(tips)), part], part, per, tuple(t[0] for t in tool))
