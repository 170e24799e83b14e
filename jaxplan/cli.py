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

from . import interrupts
from .errors import JaxplanError


class ArgumentParser(argparse.ArgumentParser):
    """argparse with the README's error contract: one line ``jaxplan: error: ...`` and exit code 2.

    (argparse would print the whole usage block first.) Sub-parsers inherit
    the class, so every ``jaxplan ...`` command line behaves the same.
    """

    def error(self, message: str):  # noqa: D102 - argparse API
        message = " ".join(str(message).split())
        where = self.prog[len("jaxplan "):] + ": " if self.prog.startswith("jaxplan ") else ""
        sys.stderr.write(f"jaxplan: error: {where}{message} (see {self.prog} --help)\n")
        sys.exit(2)

#: Modules that contribute subcommands, in the order ``--help`` lists them.
SUBCOMMAND_MODULES = (
    "jaxplan.commands",
    "jaxplan.surface_cli",
    "jaxplan.wound_cli",
    "jaxplan.robot.cli",
    "jaxplan.tune_cli",  # jaxplan tune (issue 14)
)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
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
    """Run one ``jaxplan`` command; returns its exit code.

    0 success, 2 bad input (one line ``jaxplan: error: ...`` on stderr, nothing
    written), 3 unreachable waypoints (robot), 130 interrupted (Ctrl-C; no
    new output set is moved into place).
    """
    interrupts.install()
    try:
        _enable_compile_cache()
        parser = build_parser()
        args = parser.parse_args(argv)
        code = int(args.func(args) or 0)
        if interrupts.interrupted():  # an interrupt that some library swallowed
            raise KeyboardInterrupt
        return code
    except JaxplanError as exc:
        if interrupts.interrupted():
            print("jaxplan: interrupted", file=sys.stderr)
            return 130
        msg = " ".join(str(exc).split()) or exc.__class__.__name__
        print(f"jaxplan: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("jaxplan: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # the machine, not the input: a full disk, a vanished folder
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"jaxplan: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1


def run() -> None:
    """The console entry point: :func:`main`, then exit with its code.

    After an interrupt the process ends with ``os._exit(130)`` once stdout and stderr are flushed:
    XLA's worker threads may still be inside a kernel call, and a normal interpreter shutdown under
    them can crash (SIGSEGV) instead of exiting 130. Every output set has been cleaned up by then.
    """
    import os

    code = main()
    if code == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    run()
