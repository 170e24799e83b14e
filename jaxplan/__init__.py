"""jaxplan: JAX-accelerated conformal toolpath planning for robotic in situ bioprinting.

Units are millimetres throughout. The main entry points::

    import jaxplan
    cloud = jaxplan.load_cloud("scan.ply")
    uv = jaxplan.patterns.zigzag(spacing=1.5, length=11.0, width=11.0)
    path = jaxplan.map_path(cloud, uv, stp="auto", method="conformal")

Every name below is imported on first use (PEP 562), so that ``import jaxplan``
and the ``jaxplan`` command start without loading JAX, open3d or matplotlib until
a command needs them (``jaxplan --help`` reads no numerical library at all).
"""

from __future__ import annotations

import importlib
import importlib.util

__version__ = "0.1.0"

#: public name -> (module, attribute or None for the module itself)
_LAZY = {
    "metrics": ("jaxplan.metrics", None),
    "patterns": ("jaxplan.patterns", None),
    "surfaces": ("jaxplan.surfaces", None),
    "PointCloud": ("jaxplan.cloud", "PointCloud"),
    "JaxplanError": ("jaxplan.errors", "JaxplanError"),
    "load_cloud": ("jaxplan.io", "load_cloud"),
    "save_cloud": ("jaxplan.io", "save_cloud"),
    "Path": ("jaxplan.planner", "Path"),
    "SurfaceIndex": ("jaxplan.planner", "SurfaceIndex"),
    "auto_stp": ("jaxplan.planner", "auto_stp"),
    "map_path": ("jaxplan.planner", "map_path"),
    "project_vertical": ("jaxplan.planner", "project_vertical"),
    "snap": ("jaxplan.planner", "snap"),
    "walk": ("jaxplan.planner", "walk"),
    "plan_wound": ("jaxplan.fill.plan", "plan_wound"),
    "plan_wounds": ("jaxplan.fill.plan", "plan_wounds"),
    "wound": ("jaxplan.fill", None),  # the module jaxplan.wound of earlier versions: the fill's package
    "plan_layers": ("jaxplan.layers.plan", "plan_layers"),
    "replan": ("jaxplan.layers.loop", "replan"),  # the closed loop: re-plan the layers after a mid-print scan
    "load_plan": ("jaxplan.layers.loop", "load_plan"),
    "simulate_print": ("jaxplan.layers.loop", "simulate"),
    "tune_stp": ("jaxplan.tune", "tune_stp"),  # the differentiable planner
    "MapConfig": ("jaxplan.config", "MapConfig"),  # the settings of map_path, plan_wounds, plan_layers, tune_stp
    "FillConfig": ("jaxplan.config", "FillConfig"),
    "LayersConfig": ("jaxplan.layers.config", "LayersConfig"),
    "TuneConfig": ("jaxplan.tune", "TuneConfig"),
    "mapping_objective": ("jaxplan.diff", "mapping_objective"),  # J of a mapping, differentiable (jaxplan.diff)
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    spec = _LAZY.get(name)
    if spec is None:  # a submodule (jaxplan.io, jaxplan.murine, ...), as a plain package attribute
        if name.startswith("_") or importlib.util.find_spec(f"jaxplan.{name}") is None:
            raise AttributeError(f"module 'jaxplan' has no attribute {name!r}")
        return importlib.import_module(f"jaxplan.{name}")
    module = importlib.import_module(spec[0])
    value = module if spec[1] is None else getattr(module, spec[1])
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
