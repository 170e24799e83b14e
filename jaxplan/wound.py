"""Wound coverage paths: a zigzag fill generated directly on a wound's point cloud (lengths in mm).

This implements the paper's Section 2.2.1 (Figs. 3, 10, 11): a planar path
mapped conformally no longer covers a curved wound, so the fill is generated
point by point on the wound surface itself. The fill is a pipeline of stages
in :mod:`jaxplan.fill` (see :mod:`jaxplan.fill.plan` for the order and the
README's Architecture section); its settings are one :class:`FillConfig`.
This module re-exports the public names, so ``from jaxplan import wound``
keeps working.
"""

from __future__ import annotations

from .config import FillConfig
from .fill.output import demo_wounds, table, write_outputs
from .fill.params import ZigzagParams, resolve_params
from .fill.plan import plan_wound, plan_wounds
from .fill.projection import plan_projection
from .fill.result import WoundPlan
from .fill.select import Wound, select_wounds

__all__ = ["FillConfig", "Wound", "WoundPlan", "ZigzagParams", "demo_wounds", "plan_projection", "plan_wound",
           "plan_wounds", "resolve_params", "select_wounds", "table", "write_outputs"]
