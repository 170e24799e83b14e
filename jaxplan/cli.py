"""The ``jaxplan`` command.

Each subcommand lives in the module that owns its work and registers itself
through an ``add_parser(subparsers)`` function that sets ``func`` on its
parser. ``func(args)`` returns the exit code. Bad input raises
:class:`jaxplan.errors.JaxplanError`, which becomes one line on stderr and
exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import JaxplanError

#: Modules that contribute subcommands, in the order ``--help`` lists them.
SUBCOMMAND_MODULES = (
    "jaxplan.commands",
    "jaxplan.surface_cli",
    "jaxplan.wound_cli",
    "jaxplan.robot.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxplan",
        description="Conformal toolpath planning for robotic in situ bioprinting "
        "(all lengths in millimetres).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a module not written yet
            if exc.name == name:
                continue
            raise
        module.add_parser(sub)
    return parser


def _enable_compile_cache() -> None:
    """Persist compiled kernels across runs (``$JAXPLAN_CACHE_DIR``, default ~/.cache/jaxplan; 'off' disables)."""
    import os

    where = os.environ.get("JAXPLAN_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxplan"))
    if where.lower() == "off":
        return
    try:
        import jax

        jax.config.update("jax_compilation_cache_dir", where)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except Exception:  # a cache is an optimisation only
        pass


def main(argv: list[str] | None = None) -> int:
    _enable_compile_cache()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except JaxplanError as exc:
        print(f"jaxplan: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("jaxplan: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
