"""The registry of experiment kinds: one small module per kind.

A kind module defines

* ``Params``: a :class:`jaxplan.experiments.schema.CaseParams` subclass (pydantic, scalar fields;
  ``schema.fixed(...)`` for a field that cannot be swept): one case of a grid;
* ``Paper``: a :class:`jaxplan.experiments.schema.PaperRef` subclass: the reference figures of
  the config's ``[paper]`` table;
* ``run(cases: list[Params]) -> list[dict]``: the metrics of each case, in order (plan them
  together, in one batched call, where the library allows it). A case that fails may return
  ``{"error": "..."}``; an exception fails the whole batch, and the runner then retries each
  case alone so that only the failing one records its error;
* ``report(config, rows) -> (markdown, figures)``: the body of ``table.md`` (ours beside the
  paper's) and ``{"file.png": writer(path)}``, drawn from the rows only;

and optionally ``group(params) -> hashable`` (cases with one key go into the same batches: e.g.
the same cloud) and ``DISTRIBUTE = False`` (the kind runs in the driver even under ``--ray``,
e.g. one that times Ray itself). Add a kind by writing the module and one line in :data:`KINDS`.
"""

from __future__ import annotations

import importlib

#: kind name -> module that implements it
KINDS = {
    "mapping": "jaxplan.experiments.kinds.mapping",
    "wound": "jaxplan.experiments.kinds.wound",
    "scale": "jaxplan.experiments.kinds.scale",
    "layers": "jaxplan.experiments.kinds.layers",
    "tune": "jaxplan.experiments.kinds.tune",
}


def get_kind(name: str):
    """The module of kind ``name`` (imported on first use)."""
    return importlib.import_module(KINDS[name])
