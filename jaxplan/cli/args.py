"""Which command-line arguments name files: declared once per argument, checked for every command in one place.

Every argument of a ``jaxplan`` command that holds a string says what it is, where it is added::

    from jaxplan.argfiles import input_path, not_a_file, output_dir, output_file

    input_path(p.add_argument("scan", help="..."))                      # read (a file; folders are not checked)
    output_file(p.add_argument("--json", help="..."))                   # written
    output_file(p.add_argument("--out", ...), also=lambda f: [f.with_suffix(".json")])  # plus files beside it
    output_dir(p.add_argument("--out", ...), contents=("skin.ply", "wound_*.csv"))      # a folder, what goes in
    not_a_file(p.add_argument("--labels", help="..."))                  # a string that is not a path

Each call marks the argparse ``Action`` (attribute :data:`ATTR`) and returns it. ``contents`` are the
names a command writes inside its output folder, relative to it, as ``fnmatch`` patterns per path
component (``"*/table.md"``: ``table.md`` one folder down); a callable ``contents(args)`` gives them
from the parsed options (``robot export --out-dir`` writes only the files not named elsewhere).
Options generated from a config (:func:`jaxplan.config.add_config_args`) are declared there: a field
with ``file="input"`` in its metadata is an input, the others are not files.

:func:`check_args` runs in :func:`jaxplan.cli.main` after parsing and before the command: two outputs
onto one file, or an output onto an existing input file (directly, through an ``also`` file, or
through an output folder's ``contents``), is one line ``jaxplan: error: ...``, exit 2, before
anything is read or written. ``tests/test_robustness_31.py`` walks every subcommand of the parser: a
string argument without a declaration fails it, and every declared (input, output) pair is tried as
a collision, so a new command is covered by declaring its arguments.

This module imports nothing numerical (``jaxplan --help`` stays light).
"""

from __future__ import annotations

import argparse
import fnmatch
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from .errors import JaxplanError

#: The attribute of an argparse ``Action`` that holds its :class:`FileRole`.
ATTR = "jaxplan_file"


@dataclass(frozen=True)
class FileRole:
    """What a string argument names.

    ``role``: ``"input"``, ``"output"`` or ``"text"`` (not a path). ``kind``: ``"file"`` or ``"dir"``
    for outputs. ``also``: for a file output, ``also(Path) -> paths`` written beside it. ``contents``:
    for a folder output, patterns (or ``contents(args) -> patterns``) of what is written in it.
    """

    role: str
    kind: str = "file"
    also: Callable[[Path], Iterable[Path]] | None = None
    contents: tuple | Callable[[argparse.Namespace], Iterable[str]] = ()


def _mark(action: argparse.Action, role: FileRole) -> argparse.Action:
    setattr(action, ATTR, role)
    return action


def input_path(action: argparse.Action) -> argparse.Action:
    """Declare ``action`` an input (a file that is read; its value may also be a non-file, e.g. a built-in name)."""
    return _mark(action, FileRole("input"))


def output_file(action: argparse.Action, also: Callable[[Path], Iterable[Path]] | None = None) -> argparse.Action:
    """Declare ``action`` an output file; ``also(path)``: the other files written beside it."""
    return _mark(action, FileRole("output", "file", also=also))


def output_dir(action: argparse.Action, contents: tuple | Callable[[argparse.Namespace], Iterable[str]]
               ) -> argparse.Action:
    """Declare ``action`` an output folder and what is written in it (patterns relative to it, or a callable of
    the parsed args)."""
    return _mark(action, FileRole("output", "dir", contents=contents if callable(contents) else tuple(contents)))


def not_a_file(action: argparse.Action) -> argparse.Action:
    """Declare that ``action``'s string is not a path (a name, a spec, coordinates)."""
    return _mark(action, FileRole("text"))


def role_of(action: argparse.Action) -> FileRole | None:
    """The declaration of ``action``, or None."""
    return getattr(action, ATTR, None)


def needs_declaration(action: argparse.Action) -> bool:
    """Whether ``action`` takes a free string (it could be a path) and so must be declared."""
    if isinstance(action, (argparse._SubParsersAction, argparse._HelpAction, argparse._VersionAction)):
        return False
    if action.nargs == 0 or action.choices is not None:
        return False  # flags; a fixed set of words
    return action.type in (None, str, Path, os.fspath)


def label(action: argparse.Action) -> str:
    """How messages name an argument: its first long option, or its metavar / dest in capitals."""
    if action.option_strings:
        return max(action.option_strings, key=len)
    return str(action.metavar or action.dest.upper())


def chosen_parsers(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[argparse.ArgumentParser]:
    """The parser and the sub-parsers that ``args`` went through (``jaxplan``, ``robot``, ``export``)."""
    out = [parser]
    while True:
        sub = next((a for a in out[-1]._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None:
            return out
        name = getattr(args, sub.dest, None)
        if name is None or name not in sub.choices:
            return out
        out.append(sub.choices[name])


def leaf_parsers(parser: argparse.ArgumentParser, prefix: tuple = ()) -> list[tuple[tuple, argparse.ArgumentParser]]:
    """Every runnable command of ``parser``: ``((words...), its parser)`` (e.g. ``(("robot", "export"), p)``)."""
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    if sub is None:
        return [(prefix, parser)]
    out = []
    for name, p in sub.choices.items():
        out += leaf_parsers(p, prefix + (name,))
    return out


def _values(v) -> list[str]:
    if v is None:
        return []
    if isinstance(v, (list, tuple)):
        return [str(x) for x in v if x is not None]
    return [str(v)]


def _real(p) -> str:
    return os.path.realpath(os.fspath(p))


def _matches(rel: str, patterns: Iterable[str]) -> str | None:
    """The pattern that ``rel`` (a path relative to an output folder) matches, component by component."""
    parts = Path(rel).parts
    for pat in patterns:
        pp = Path(pat).parts
        if len(pp) == len(parts) and all(fnmatch.fnmatchcase(a, b) for a, b in zip(parts, pp)):
            return pat
    return None


def contents_of(role: FileRole, args: argparse.Namespace) -> tuple:
    """The patterns a folder output writes, for these ``args``."""
    c = role.contents
    return tuple(c(args) if callable(c) else c)


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse (one :class:`JaxplanError`) outputs that collide with each other or would overwrite an input.

    Inputs count when they are existing files (an existing input folder: an output folder may not be it).
    File outputs are compared by their real paths (with their
    ``also`` files); an input inside an output folder is refused when its path there matches the folder's
    ``contents``, and so is a file output that the folder would also write.
    """
    from ._atomic import check_distinct

    inputs: dict[str, str] = {}
    files: dict[str, str] = {}
    input_dirs: dict[str, str] = {}
    folders: list[tuple[str, str, tuple]] = []
    for p in chosen_parsers(parser, args):
        for a in p._actions:
            role = role_of(a)
            if role is None or role.role == "text":
                continue
            vals = _values(getattr(args, a.dest, None))
            name = label(a)
            for k, v in enumerate(vals):
                key = name if len(vals) == 1 else f"{name} #{k + 1}"
                if role.role == "input":
                    if os.path.isfile(v):
                        inputs[key] = v
                    elif os.path.isdir(v):
                        input_dirs[key] = v
                elif role.kind == "dir":
                    folders.append((key, v, contents_of(role, args)))
                else:
                    files[key] = v
                    for extra in (role.also(Path(v)) if role.also else ()):
                        files[f"{key}'s {Path(extra).suffix or Path(extra).name}"] = str(extra)
    check_distinct(files, inputs)
    for key, folder, patterns in folders:
        for what, d in input_dirs.items():  # replan --out PLAN_DIR would replace the plan it reads
            if patterns and _real(folder) == _real(d):
                raise JaxplanError(f"{key} {folder} is the input folder {what}: writing there would replace what "
                                   "is read; choose another output folder")
        if not patterns:
            continue
        root = _real(folder)
        for what, p, is_input in [(k, v, True) for k, v in inputs.items()] + [(k, v, False) for k, v in files.items()]:
            rel = os.path.relpath(_real(p), root)
            if rel == os.curdir or rel.startswith(os.pardir + os.sep) or rel == os.pardir or os.path.isabs(rel):
                continue
            pat = _matches(rel, patterns)
            if pat is None:
                continue
            if is_input:
                raise JaxplanError(f"{key} {folder} would overwrite the input {what}: it writes {rel} there; "
                                   "choose another output folder")
            raise JaxplanError(f"{key} {folder} and {what} name the same file: {p}")


__all__ = ["ATTR", "FileRole", "check_args", "chosen_parsers", "input_path", "leaf_parsers", "needs_declaration",
           "not_a_file", "output_dir", "output_file", "role_of"]
