"""The ``jaxplan`` command.

Each subcommand lives in the module that owns its work and registers itself
through an ``add_parser(subparsers)`` function that sets ``func`` on its
parser. ``func(args)`` returns the exit code. Every string argument is declared an input, an
output or not a file (:mod:`jaxplan.cli.args`); :func:`main` refuses an output onto an input before
the command runs. Bad input raises
:class:`jaxplan.errors.JaxplanError`, which becomes one line on stderr and
exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .. import interrupts
from ..errors import JaxplanError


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

#: Every subcommand: name -> (module that registers it, one-line help for ``jaxplan --help``).
#: A module's ``add_parser(sub)`` registers all of its commands. Only the module of the command
#: being run is imported; the others appear in ``--help`` by this table alone, so that
#: ``jaxplan --help`` loads no numerical library (tests/test_cli_start.py checks that the helps agree).
COMMANDS = {
    "map": ("jaxplan.cli.map", "map a planar pattern onto a point cloud (conformal or direct projection)"),
    "demo": ("jaxplan.cli.map",
             "the main job: map the paper's patterns on the semi-ellipsoid and plan the murine-back wounds"),
    "surface": ("jaxplan.cli.surface",
                "write a built-in substrate surface (semi-ellipsoid, cosine, origami, ...) as a point cloud"),
    "fill": ("jaxplan.cli.fill",
             "fill wounds: layer by layer up to the rebuilt skin, or one layer on the bed (--layers 1)"),
    "wound": ("jaxplan.cli.wound",
              "alias of `fill --layers 1`: one zigzag fill layer generated directly on each wound of a cloud"),
    "robot": ("jaxplan.cli.robot", "7-axis arm: reachability, nozzle angle, trajectories, export"),
    "compare": ("jaxplan.cli.compare", "judge a post-print scan against the rebuilt skin or the pre-op scan"),
    "simulate": ("jaxplan.cli.replan", "simulate printing a fill plan's first layers and the scan taken then"),
    "replan": ("jaxplan.cli.replan", "re-plan a fill's remaining layers from a scan taken after layer K"),
    "tune": ("jaxplan.cli.tune", "tune the step size stp by gradient: minimise J(stp) + W * L / stp"),
    "experiment": ("jaxplan.cli.experiment", "run TOML experiment configs (the paper's analyses), resumable"),
}

#: Modules that contribute subcommands, in the order ``--help`` lists them.
SUBCOMMAND_MODULES = tuple(dict.fromkeys(module for module, _ in COMMANDS.values()))


def _command_word(argv: list[str]) -> str | None:
    """The subcommand named on the command line (the first word that is not an option), if any."""
    for word in argv:
        if word == "--":
            return None
        if not word.startswith("-"):
            return word
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``jaxplan`` parser.

    With ``argv`` (what :func:`main` passes): only the module of the command that ``argv`` names is
    imported and registered, the other commands are listed by name and help. Without it: every
    command registered from its module (for code and tests that parse several command lines).
    """
    parser = ArgumentParser(
        prog="jaxplan",
        description="Conformal toolpath planning for robotic in situ bioprinting "
        "(all lengths in millimetres).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    word = None if argv is None else _command_word(list(argv))
    wanted = set(SUBCOMMAND_MODULES) if argv is None else {COMMANDS[word][0]} if word in COMMANDS else set()
    registered = set()
    for name, (module_name, summary) in COMMANDS.items():
        if module_name in wanted and module_name not in registered:
            importlib.import_module(module_name).add_parser(sub)
            registered.add(module_name)
        if name not in sub.choices:  # listed only: its module is imported when it is the command
            sub.add_parser(name, help=summary)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``jaxplan`` command; returns its exit code.

    0 success, 2 bad input (one line ``jaxplan: error: ...`` on stderr, nothing
    written), 3 unreachable waypoints (robot), 130 interrupted (Ctrl-C; no
    new output set is moved into place).
    """
    interrupts.install()
    import warnings

    shown = warnings.showwarning
    warnings.showwarning = _show_warning  # the libraries' warnings: one line through jaxplan.errors.warn
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        from .args import check_args

        check_args(parser, args)  # no output onto an input or onto another output, for every command (jaxplan.cli.args)
        with interrupts.deferred():  # a Ctrl-C while jaxlib was being loaded once ended the process by SIGSEGV
            from ..aot import enable_compile_cache

            enable_compile_cache()  # after parsing: --help and usage errors never load JAX
        code = int(args.func(args) or 0)
        if interrupts.interrupted():  # an interrupt that some library swallowed
            raise KeyboardInterrupt
        return code
    except JaxplanError as exc:
        if interrupts.interrupted():
            return _interrupted()
        msg = " ".join(str(exc).split()) or exc.__class__.__name__
        print(f"jaxplan: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return _interrupted()
    except OSError as exc:  # the machine, not the input: a full disk, a vanished folder
        if interrupts.interrupted():
            return _interrupted()
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"jaxplan: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
    except Exception:
        # a Ctrl-C that a library turned into its own error: open3d's extension, interrupted while it is
        # first imported (a lazy import inside planning), raises "ImportError: initialization failed"
        if interrupts.interrupted():
            return _interrupted()
        raise
    finally:
        warnings.showwarning = shown


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` while a command runs: one ``jaxplan: warning:`` line (no source line)."""
    from ..errors import warn

    warn(message)


def _interrupted() -> int:
    """Say that Ctrl-C ended the command; its exit code (130)."""
    print("jaxplan: interrupted", file=sys.stderr)
    return 130


def run() -> None:
    """The console entry point: :func:`main`, then exit with its code.

    After an interrupt the process ends with ``os._exit(130)`` once stdout and stderr are flushed:
    XLA's worker threads may still be inside a kernel call, and a normal interpreter shutdown under
    them can crash (SIGSEGV) instead of exiting 130. Every output set has been cleaned up by then.
    """
    import os

    from .. import _xla

    _xla.configure()  # the walk's XLA:CPU option, before JAX starts: the command's process only (jaxplan/_xla.py)
    code = main()
    if code == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    run()
