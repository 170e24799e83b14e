"""The shared argument module of the ``jaxplan`` commands: options generated from the configs, the declarations
of which arguments name files (checked for every command in one place), and the readers the commands share.

**Options from a config.** :func:`add_config_args` adds one option per ``cli`` field of a frozen config
(:func:`jaxplan.config.option`: default, unit, help; ``cli=True`` gives ``--NAME``, ``cli="--flag"`` another
flag), and :func:`config_from_args` builds the config back from the parsed options, so that a default cannot
differ between the API, the command line and the docs.

**Files.** Every argument of a ``jaxplan`` command that holds a string says what it is, where it is added::

    from jaxplan.cli.args import input_path, not_a_file, output_dir, output_file

    input_path(p.add_argument("scan", help="..."))                      # read (a file; folders are not checked)
    output_file(p.add_argument("--json", help="..."))                   # written
    output_file(p.add_argument("--out", ...), also=lambda f: [f.with_suffix(".json")])  # plus files beside it
    output_dir(p.add_argument("--out", ...), contents=("skin.ply", "wound_*.csv"))      # a folder, what goes in
    not_a_file(p.add_argument("--labels", help="..."))                  # a string that is not a path

Each call marks the argparse ``Action`` (attribute :data:`ATTR`) and returns it. ``contents`` are the
names a command writes inside its output folder, relative to it, as ``fnmatch`` patterns per path
component (``"*/table.md"``: ``table.md`` one folder down); a callable ``contents(args)`` gives them
from the parsed options (``robot export --out-dir`` writes only the files not named elsewhere).
Options generated from a config are declared by :func:`add_config_args`: a field
with ``file="input"`` in its metadata is an input, the others are not files.

:func:`check_args` runs in :func:`jaxplan.cli.main.main` after parsing and before the command: two outputs
onto one file, or an output onto an existing input file (directly, through an ``also`` file, or
through an output folder's ``contents``), is one line ``jaxplan: error: ...``, exit 2, before
anything is read or written. ``tests/test_robustness_31.py`` walks every subcommand of the parser: a
string argument without a declaration fails it, and every declared (input, output) pair is tried as
a collision, so a new command is covered by declaring its arguments.

**Shared readers**: :func:`load_cloud_arg` (a cloud file or a built-in surface name), the pattern options
(:func:`add_pattern_args`, :func:`build_pattern`) and :func:`check_millimetres` (a scan saved in metres is
refused). Lengths are millimetres.

This module imports nothing numerical at import time (``jaxplan --help`` stays light).
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import JaxplanError

if TYPE_CHECKING:
    import numpy as np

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
    from .._atomic import check_distinct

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


# ------------------------------------------------------------------------------ options generated from a config
#: The attribute of a parsed namespace that names the config options the command line gave
#: (``add_config_args(..., note_given=True)``): a default can then be told apart from the same value typed.
GIVEN = "config_options_given"


class NotedAction(argparse.Action):
    """argparse's store (or, with ``nargs=0``, store ``const``) that also adds its dest to ``namespace.GIVEN``."""

    def __call__(self, parser, namespace, values, option_string=None):  # noqa: D102 - argparse API
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)
        setattr(namespace, GIVEN, frozenset(getattr(namespace, GIVEN, frozenset())) | {self.dest})


def given(args: argparse.Namespace) -> frozenset:
    """The dests of the config options the command line gave (see :data:`GIVEN`)."""
    return frozenset(getattr(args, GIVEN, frozenset()))


def flag_of(f) -> str:
    """The command-line flag of config field ``f``: its ``cli`` string, else ``--name-with-dashes``."""
    cli = f.metadata.get("cli")
    return cli if isinstance(cli, str) else "--" + f.name.replace("_", "-")


def _type_of(f):
    """The argparse ``type`` of a config field (None: keep the string)."""
    if isinstance(f.default, bool):
        return None
    if f.type in ("int", int):
        return int
    if f.type in ("float", float, "float | None", "float | str"):
        return float if f.type != "float | str" else None
    return None


def option_help(f) -> str:
    """The help text of config field ``f``'s option: its help, then its unit and default in parentheses."""
    meta = f.metadata
    unit = f"{meta['unit']}; " if meta.get("unit") else ""
    default = "" if f.default is None else f" ({unit}default {f.default})"
    if f.default is None and unit:
        default = f" ({meta['unit']})"
    return f"{meta['help']}{default}"


def _add_flag(parser, f, note_given: bool):
    """A boolean field's option: ``--no-NAME`` when it defaults to True, else ``--NAME``."""
    meta = f.metadata
    name = flag_of(f)
    if f.default:
        flag = name if isinstance(meta.get("cli"), str) else "--no-" + name[2:]
        kw = dict(dest=f.name, help=meta.get("off") or f"not: {meta['help']}")
        if note_given:
            return parser.add_argument(flag, action=NotedAction, nargs=0, const=False, default=True, **kw)
        return parser.add_argument(flag, action="store_false", **kw)
    kw = dict(dest=f.name, help=meta["help"])
    if note_given:
        return parser.add_argument(name, action=NotedAction, nargs=0, const=True, default=False, **kw)
    return parser.add_argument(name, action="store_true", **kw)


def add_config_args(parser, cls, only_cli: bool = True, names=None, skip=(), note_given: bool = False) -> None:
    """Add an option for every (``cli``) field of the config class ``cls`` to an argparse parser.

    A boolean field that defaults to True becomes ``--no-NAME``; the others
    ``--NAME`` (or the field's ``cli`` flag) with the field's default, type and help (unit appended). ``names``:
    only these fields, in this order; ``skip``: not these. ``note_given``: the options record that they were
    given (:func:`given`). Each option is declared to the file checks: an input file when the field says
    ``file="input"``, else not a file.
    """
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    chosen = [by_name[n] for n in names] if names is not None else list(by_name.values())
    for f in chosen:
        meta = f.metadata
        if (only_cli and not meta.get("cli")) or f.name in skip:
            continue
        if isinstance(f.default, bool):
            _add_flag(parser, f, note_given)
            continue
        kw = dict(default=f.default, help=option_help(f).replace("%", "%%"))
        if meta.get("choices"):
            kw["choices"] = meta["choices"]
        t = _type_of(f)
        if t is not None:
            kw["type"] = t
        if note_given:
            kw["action"] = NotedAction
        action = parser.add_argument(flag_of(f), dest=f.name, **kw)
        (input_path if meta.get("file") == "input" else not_a_file)(action)


def config_from_args(cls, args, base=None):
    """The config ``cls`` (or ``base`` with changes) from the parsed options of :func:`add_config_args`."""
    cfg = base if base is not None else cls()
    changes = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
    return cfg.replace(**changes)


# ------------------------------------------------------------------------------------ readers the commands share
PATTERNS = ("zigzag", "spiral", "knot")


def load_cloud_arg(spec: str, density: float | None = None, noise: float = 0.0, seed: int = 0):
    """A cloud from a file path, or from a built-in surface name (``semi-ellipsoid``, ...)."""
    from .. import io, surfaces

    if os.path.exists(spec):
        return io.load_cloud(spec)
    name = spec[len("builtin:"):] if spec.startswith("builtin:") else spec
    if name in surfaces.SURFACES:
        kw = {"noise": noise, "seed": seed}
        if density is not None:
            kw["density"] = density
        return surfaces.make_surface(name, **kw)
    if spec.startswith("builtin:") or os.sep not in spec and "." not in spec:
        raise JaxplanError(f"unknown surface {name!r}; built-in surfaces: {', '.join(sorted(surfaces.SURFACES))}")
    raise JaxplanError(f"cloud file not found: {spec}")


def add_pattern_args(p: argparse.ArgumentParser) -> None:
    """The options of the built-in planar patterns (``map``, ``tune``), mm and degrees."""
    g = p.add_argument_group("pattern options (mm, degrees)")
    g.add_argument("--spacing", type=float, default=1.5, help="zigzag line spacing (default 1.5)")
    g.add_argument("--length", type=float, default=11.0, help="zigzag pass length (default 11)")
    g.add_argument("--width", type=float, default=11.0, help="zigzag extent across passes (default 11)")
    g.add_argument("--angle", type=float, default=0.0, help="zigzag pass direction from +x (default 0)")
    g.add_argument("--pitch", type=float, default=1.5, help="square spiral pitch (default 1.5)")
    g.add_argument("--turns", type=int, default=3, help="square spiral turns (default 3)")
    g.add_argument("--size", type=float, default=10.0, help="knot size (default 10)")
    not_a_file(g.add_argument("--center", default="auto",
                   help="X,Y where the pattern's bounding-box centre goes, or 'auto' for the cloud's xy centre "
                        "(ignored for FILE.csv patterns, which are used as given)"))


def build_pattern(args, cloud) -> np.ndarray:
    """The planar polyline (``(n, 2)`` mm) that ``--pattern`` and the pattern options name, placed on ``cloud``."""
    from .. import patterns

    name = args.pattern
    if name not in PATTERNS:
        if not os.path.exists(name):
            raise JaxplanError(f"pattern must be one of {', '.join(PATTERNS)} or an existing CSV file, got {name!r}")
        return patterns.load_polyline_csv(name)
    if args.center == "auto":
        lo, hi = cloud.points[:, :2].min(axis=0), cloud.points[:, :2].max(axis=0)
        center = tuple(0.5 * (lo + hi))
    else:
        try:
            center = tuple(float(v) for v in args.center.split(","))
            assert len(center) == 2
        except (ValueError, AssertionError):
            raise JaxplanError(f"--center must be X,Y or auto, got {args.center!r}") from None
    if name == "zigzag":
        return patterns.zigzag(args.spacing, args.length, args.width, args.angle, center=center)
    if name == "spiral":
        return patterns.square_spiral(args.pitch, args.turns, center=center)
    return patterns.knot(args.size, center=center)


#: Below these sizes a cloud cannot be in millimetres (see :func:`check_millimetres`).
MIN_EXTENT_MM = 1.0
MIN_SPACING_MM = 5e-3


def check_millimetres(points, what: str) -> None:
    """Refuse a cloud or path whose size says it is not in millimetres (e.g. a scan saved in metres).

    Implausible in mm: every side of the bounding box below :data:`MIN_EXTENT_MM`,
    or (for clouds under 10 mm across, where it is cheap) a median
    nearest-neighbour spacing below :data:`MIN_SPACING_MM`.
    """
    import numpy as np

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        return  # the loaders and planners say what is wrong with these
    ext = np.ptp(pts, axis=0)
    hint = "units are millimetres: is it in metres? (scale it by 1000)"
    if float(ext.max()) < MIN_EXTENT_MM:
        raise JaxplanError(f"{what} spans only {' x '.join(f'{e:.3g}' for e in ext)} mm; {hint}")
    if len(pts) >= 3 and float(ext.max()) < 10.0:
        from scipy.spatial import cKDTree

        sub = pts[np.linspace(0, len(pts) - 1, min(len(pts), 2000)).astype(np.int64)]
        d, _ = cKDTree(pts).query(sub, k=2)
        spacing = float(np.median(d[:, 1]))
        if 0 < spacing < MIN_SPACING_MM:
            raise JaxplanError(f"{what} has points only {spacing:.3g} mm apart (median); {hint}")
