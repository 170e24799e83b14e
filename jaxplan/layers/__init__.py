"""Volumetric wounds (mm): the healthy skin rebuilt (:mod:`.skin`), wounds found by depth (:mod:`.depth`),
the layer stack (:mod:`.stack`), the bead model (:mod:`.deposit`), the pipeline (:mod:`.plan`:
:func:`plan_layers`), the post-print comparison (:mod:`.compare`), outputs, figures and the CLI."""

from .config import LayersConfig  # noqa: F401


def __getattr__(name):  # lazy: the planner pulls in JAX
    if name == "plan_layers":
        from .plan import plan_layers

        return plan_layers
    raise AttributeError(f"module 'jaxplan.layers' has no attribute {name!r}")
