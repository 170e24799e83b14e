"""The ``jaxplan`` command line: one module per command and one shared argument module.

* :mod:`jaxplan.cli.main`: the parser, the command table and the dispatch (the ``jaxplan`` console script and
  ``python -m jaxplan`` run :func:`jaxplan.cli.main.run`);
* :mod:`jaxplan.cli.args`: options generated from the configs, which arguments name files, the shared readers;
* one module per command: :mod:`~jaxplan.cli.map` (``map``, ``demo``), :mod:`~jaxplan.cli.surface`,
  :mod:`~jaxplan.cli.fill` (``fill``, and its alias ``wound``), :mod:`~jaxplan.cli.compare`,
  :mod:`~jaxplan.cli.replan` (``simulate``, ``replan``), :mod:`~jaxplan.cli.tune`,
  :mod:`~jaxplan.cli.experiment`, :mod:`~jaxplan.cli.robot`.

Importing this package loads nothing numerical (``jaxplan --help`` stays light).
"""
