"""Scripted experiments: TOML configs that regenerate the paper's analyses, resumable, serial or on Ray.

::

    from jaxplan import experiments
    cfg = experiments.load_config("experiments/configs/fig7-mapping.toml")
    experiments.run_config(cfg, "experiments/results")            # serial
    experiments.run_config(cfg, "out", backend=experiments.RayBackend())   # local Ray

See :mod:`jaxplan.experiments.schema` (configs and grids), :mod:`jaxplan.experiments.runner`
(rows, resuming, back-ends) and :mod:`jaxplan.experiments.kinds` (the kinds, and how to add one).
"""

from .kinds import KINDS, get_kind  # noqa: F401
from .runner import RayBackend, ResultStore, SerialBackend, run_config, write_report  # noqa: F401
from .schema import Case, ExperimentConfig, case_hash, load_config, parse_config  # noqa: F401

__all__ = ["KINDS", "Case", "ExperimentConfig", "RayBackend", "ResultStore", "SerialBackend", "case_hash",
           "get_kind", "load_config", "parse_config", "run_config", "write_report"]
