"""The wound fill as stages (lengths in mm); :mod:`jaxplan.fill.plan` runs them in order.

select → params → region/batch → seeds (on the field) → passes → strokes → result.

The public names below (``jaxplan.fill.plan_wound``, ...) are imported on first use (PEP 562), so that any
stage can still be imported alone. ``jaxplan.wound`` (a module before) is this package.
"""

from __future__ import annotations

import importlib

#: public name -> the module that defines it
_PUBLIC = {
    "FillConfig": "jaxplan.config",
    "Wound": "jaxplan.fill.select",
    "select_wounds": "jaxplan.fill.select",
    "WoundPlan": "jaxplan.fill.result",
    "ZigzagParams": "jaxplan.fill.params",
    "resolve_params": "jaxplan.fill.params",
    "plan_wound": "jaxplan.fill.plan",
    "plan_wounds": "jaxplan.fill.plan",
    "plan_projection": "jaxplan.fill.projection",
    "demo_wounds": "jaxplan.fill.output",
    "table": "jaxplan.fill.output",
    "write_outputs": "jaxplan.fill.output",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'jaxplan.fill' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
