"""The fill's parameters for one wound (:func:`resolve_params`), lengths in mm.

Defaults: ``width`` 0.18 mm (the paper's dense fills), ``line_space = width``,
``indentation = width / 2``, ``point_space`` from Eq. (5)
(:func:`jaxplan.planner.auto_stp`) for the wound's density, capped at
:attr:`FillConfig.auto_steps_per_line` line spacings (coarser steps cut corners
between passes on curved wounds and leave gaps) and at least
:attr:`FillConfig.auto_min_steps` times the kernel's smallest step
(:func:`jaxplan.kernels.walk.min_step`).

Bad input: ``line_space`` smaller than half the filament width (between
``width / 2`` and ``width`` the filaments overlap, which is allowed),
non-positive parameters, and a ``point_space`` too small for the cloud density
or larger than half the wound raise :class:`JaxplanError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .. import planner
from ..config import FillConfig
from ..errors import JaxplanError
from ..kernels import walk as walk_kernel
from .select import Wound


@dataclass(frozen=True)
class ZigzagParams:
    """Resolved fill parameters of one wound (mm), and the settings of the stages."""

    point_space: float
    line_space: float
    indentation: float
    width: float
    perimeter: bool = True
    #: what the user should know about these parameters (e.g. an automatic step forced long by a sparse cloud)
    warnings: tuple = ()
    config: FillConfig = field(default_factory=FillConfig, repr=False, compare=False)

    def as_dict(self):
        return dict(point_space=self.point_space, line_space=self.line_space, indentation=self.indentation,
                    width=self.width, perimeter=self.perimeter)


def _num(name, value, allow_zero=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise JaxplanError(f"{name} must be a number of mm, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise JaxplanError(f"{name} must be a finite {'non-negative' if allow_zero else 'positive'} length in mm, got {value!r}")
    return v


def resolve_params(wound: Wound, point_space=None, line_space=None, indentation=None, width=None,
                   perimeter: bool | None = None, config: FillConfig | None = None) -> ZigzagParams:
    """Check and complete the fill parameters for ``wound`` (see the module doc).

    Each argument left None takes its value from ``config`` (default :class:`FillConfig`).
    """
    cfg = config if config is not None else FillConfig()
    point_space = cfg.point_space if point_space is None else point_space
    line_space = cfg.line_space if line_space is None else line_space
    indentation = cfg.indentation if indentation is None else indentation
    width = cfg.width if width is None else width
    perimeter = cfg.perimeter if perimeter is None else perimeter
    w = _num("width", width)
    ls = w if line_space is None else _num("line_space", line_space)
    ind = w / 2.0 if indentation is None else _num("indentation", indentation, allow_zero=True)
    if ls < 0.5 * w * (1 - 1e-9):
        raise JaxplanError(
            f"line_space {ls:g} mm is smaller than half the filament width {w:g} mm "
            f"(every point would be printed more than twice)"
        )
    min_ps = walk_kernel.min_step(wound.density)
    warnings = []
    if point_space is None or (isinstance(point_space, str) and point_space.strip().lower() == "auto"):
        # Eq. (5), but no longer than auto_steps_per_line line spacings and not below auto_min_steps
        # kernel minimum steps, where walks die: long chords over a curved wound cut corners between
        # passes and leave gaps (murine-back at 6 points/mm^2: Eq. 5 gives 2.6 mm steps and 89.6-91.8 %
        # coverage, 1.2 mm steps 95-96 %; at 15 points/mm^2 with 0.5 mm passes 1.2 mm steps give
        # 97.4-97.9 %, 0.8 mm steps 98.1-98.9 %).
        ps = max(min(planner.auto_stp(wound.density), cfg.auto_steps_per_line * ls), cfg.auto_min_steps * min_ps)
        if ps > cfg.auto_steps_per_line * ls * (1 + 1e-9):
            warnings.append(
                f"the cloud is sparse ({wound.density:.3g} points/mm²): the automatic point_space is {ps:.3g} mm, "
                f"{ps / ls:.1f} line spacings (at most {cfg.auto_steps_per_line:g} wanted); the passes cut corners "
                "and the zigzag may break into separate strokes; use a denser scan or a larger --line-space"
            )
    else:
        ps = _num("point_space", point_space)
        if ps < min_ps:
            raise JaxplanError(
                f"point_space {ps:g} mm is too small for a cloud of {wound.density:.3g} points/mm² "
                f"(at least {min_ps:.3g} mm: each step's quadric needs {walk_kernel.MIN_ROI} points)"
            )
    length, wid = wound.extent_mm
    if ps > 0.5 * max(length, 1e-9):
        raise JaxplanError(f"point_space {ps:g} mm is larger than half of wound {wound.index} ({length:.3g} mm long)")
    return ZigzagParams(point_space=ps, line_space=ls, indentation=ind, width=w, perimeter=bool(perimeter),
                        warnings=tuple(warnings), config=cfg)
