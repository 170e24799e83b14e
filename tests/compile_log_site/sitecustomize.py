"""Installs tests/compile_log.py's listener in the ``jaxplan`` subprocesses of a test run with JAXPLAN_COMPILE_LOG
set (tests/conftest.py puts this folder on their PYTHONPATH only then), once the process imports jax (a process
that never does, such as ``jaxplan --help``, stays without it)."""

import importlib.abc
import importlib.util
import os
import sys


class _AfterJax(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname != "jax":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec("jax")
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            try:
                sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
                import compile_log

                compile_log.install()
            except Exception:  # a record only
                pass

        spec.loader.exec_module = exec_module
        return spec


if os.environ.get("JAXPLAN_COMPILE_LOG"):
    sys.meta_path.insert(0, _AfterJax())
