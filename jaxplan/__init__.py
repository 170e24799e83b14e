"""jaxplan: JAX-accelerated conformal toolpath planning for robotic in situ bioprinting.

Units are millimetres throughout. The main entry points::

    import jaxplan
    cloud = jaxplan.load_cloud("scan.ply")
    uv = jaxplan.patterns.zigzag(spacing=1.5, length=11.0, width=11.0)
    path = jaxplan.map_path(cloud, uv, stp="auto", method="conformal")
"""

from . import metrics, patterns, surfaces  # noqa: F401
from .cloud import PointCloud  # noqa: F401
from .errors import JaxplanError  # noqa: F401
from .io import load_cloud, save_cloud  # noqa: F401
from .planner import Path, SurfaceIndex, auto_stp, map_path, project_vertical, snap, walk  # noqa: F401
from . import murine as _murine

_murine.register()  # the murine-back wound model as built-in surface "murine-back"

__version__ = "0.1.0"
__all__ = [
    "JaxplanError", "Path", "PointCloud", "SurfaceIndex", "auto_stp", "load_cloud", "map_path", "metrics",
    "patterns", "plan_wound", "plan_wounds", "project_vertical", "save_cloud", "snap", "surfaces", "walk",
]


def __getattr__(name):  # lazy: the wound planner pulls in more than the core needs
    if name in ("tune_stp", "mapping_objective"):  # the differentiable planner (issue 14)
        from . import diff, tune

        return tune.tune_stp if name == "tune_stp" else diff.mapping_objective
    if name in ("plan_wound", "plan_wounds"):
        from . import wound

        return getattr(wound, name)
    raise AttributeError(f"module 'jaxplan' has no attribute {name!r}")
