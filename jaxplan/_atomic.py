"""Output files written whole, as a set, with the process umask.

Two levels:

* :func:`atomic_path` / :func:`write_text` / :func:`write_json` /
  :func:`write_with`: one file, written to a temporary sibling and renamed
  over the target, so a reader never sees a half-written file;
* :func:`output_set`: every output of one command, written into a temporary
  folder beside the destination and moved into place only when all of them
  are complete (nothing is moved if the block raises or the user pressed
  Ctrl-C, see :mod:`jaxplan.interrupts`)::

      with output_set("wounds/") as out:          # a destination folder
          write_json(out / "summary.json", ...)    # out / name -> temporary path
      with output_set(["a.csv", "b.png"]) as out:  # or a list of files
          write_text(out["a.csv"], ...)            # out[dest] -> temporary path

  A destination folder that does not exist yet appears in one rename; into an
  existing one the files are moved one by one with Ctrl-C held back (an
  interrupt then ends the command after the last move), so the folder holds
  the previous complete set or the new one, never a mixture.

:func:`check_destination` validates an output path before any work is done.
Every file gets mode ``0666 & ~umask`` (temporary files are created 0600).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

from . import interrupts
from .errors import JaxplanError


def umask() -> int:
    """The process umask (read without changing it for longer than two calls)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _publish_mode(path: Path) -> None:
    """Give ``path`` the mode a plain ``open(path, "w")`` would have: 0666 & ~umask (0777 for folders)."""
    base = 0o777 if path.is_dir() else 0o666
    os.chmod(path, base & ~umask())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); rename it on success.

    Use it for writers that want a file name (open3d, matplotlib)::

        with atomic_path("cloud.ply") as tmp:
            o3d.io.write_point_cloud(str(tmp), pcd)

    The file ends with mode ``0666 & ~umask``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        _publish_mode(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON atomically (NaN/inf are refused; a mapping that is no dict, such as a
    result's metrics, :class:`jaxplan.results.Metrics`, is written as its dict)."""
    write_text(path, json.dumps(obj, indent=2, allow_nan=False, default=_as_json) + "\n")


def _as_json(obj):
    if isinstance(obj, Mapping):
        return dict(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def write_with(path: str | os.PathLike, writer: Callable[[Path], object]) -> None:
    """Call ``writer(tmp_path)`` and move the result onto ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)


# ------------------------------------------------------------------ destinations
def _probe_writable(folder: Path, what: str) -> None:
    """Create and remove a file in ``folder`` (the only test that is right for root, ACLs and read-only mounts)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".jaxplan-probe.", dir=folder)
    except OSError as exc:
        raise JaxplanError(f"{what}: cannot create files in {folder}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


def _existing_ancestor(path: Path) -> Path:
    """The nearest ancestor of ``path`` that exists (``path`` itself excluded)."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def check_destination(path: str | os.PathLike, kind: str = "file", suffixes: Iterable[str] | None = None,
                      flag: str = "output", create_parents: bool = False) -> Path:
    """Validate an output destination before any work; return it as a :class:`Path`.

    Args:
      path: the destination.
      kind: ``"file"`` (must not be a folder; its folder must exist, or with
        ``create_parents`` be creatable) or ``"dir"`` (must be a folder or not
        exist yet, below a writable folder).
      suffixes: allowed file extensions (lower case, with the dot), e.g.
        ``(".png", ".pdf")``; ``None`` allows any.
      flag: the option named in messages (``--out``).
      create_parents: for files, missing parent folders will be created.

    Raises:
      JaxplanError: naming the option, the path and what is wrong with it.
    """
    p = Path(os.fspath(path))
    if str(path) == "":
        raise JaxplanError(f"{flag} is empty")
    if kind == "file":
        if suffixes is not None:
            suffixes = tuple(s.lower() for s in suffixes)
            if p.suffix.lower() not in suffixes:
                raise JaxplanError(f"{flag} must name a {'/'.join(s[1:].upper() for s in suffixes)} file "
                                   f"({', '.join(suffixes)}), got {str(path)!r}")
        if p.is_dir():
            raise JaxplanError(f"{flag} {p} is a folder, not a file")
        parent = p.parent
        if not parent.exists():
            if not create_parents:
                raise JaxplanError(f"{flag}: output folder does not exist: {parent}")
            parent = _existing_ancestor(p)
        if not parent.is_dir():
            raise JaxplanError(f"{flag} {p}: {parent} is a file, not a folder")
        _probe_writable(parent, flag)
        return p
    if kind == "dir":
        if p.exists():
            if not p.is_dir():
                raise JaxplanError(f"{flag} {p} exists and is a file, not a folder")
            _probe_writable(p, flag)  # files are moved into it (the set is built beside it, or inside it
            return p                  # when its parent folder is not writable)
        anc = _existing_ancestor(p)
        if not anc.is_dir():
            raise JaxplanError(f"{flag} {p}: {anc} is a file, not a folder")
        _probe_writable(anc, flag)
        return p
    raise ValueError(f"kind must be 'file' or 'dir', got {kind!r}")


def check_distinct(paths: dict[str, str | os.PathLike | None],
                   inputs: dict[str, str | os.PathLike | None] | None = None) -> None:
    """Refuse two outputs onto one file, or an output that would overwrite an input.

    ``paths`` and ``inputs`` map option names to paths (``None`` entries are skipped).
    """
    seen: dict[str, str] = {}
    for flag, p in paths.items():
        if p is None:
            continue
        key = os.path.realpath(os.fspath(p))
        if key in seen:
            raise JaxplanError(f"{flag} and {seen[key]} name the same file: {p}")
        seen[key] = flag
    for flag, p in (inputs or {}).items():
        if p is None:
            continue
        key = os.path.realpath(os.fspath(p))
        if key in seen:
            raise JaxplanError(f"{seen[key]} {p} would overwrite the input {flag}; choose another output")


# ------------------------------------------------------------------ output sets
class OutputSet:
    """Temporary locations for the outputs of one command (see :func:`output_set`).

    ``out / "name"`` (folder mode) or ``out[dest]`` (file mode) is the
    temporary path to write; :attr:`paths` lists the final destinations.
    Temporary folders (``.NAME.partial-XXXX``) are made in the nearest existing
    folder above each destination, so that nothing else is created before the
    set is complete.
    """

    def __init__(self, dest_dir: Path | None, files: list[Path]):
        self._dest_dir = None if dest_dir is None else Path(os.path.abspath(dest_dir))
        self._files = [Path(os.path.abspath(f)) for f in files]
        self._tmp_dirs: dict[Path, Path] = {}  # existing folder -> the temporary folder made in it
        self._tmp: dict[Path, Path] = {}  # destination -> its temporary path (fixed at the start)
        try:
            if self._dest_dir is not None:
                self._tmp_for(self._dest_dir)
            for f in self._files:
                self._tmp_for(f)
        except BaseException:
            self._discard()
            raise

    def _anchor(self, dest: Path) -> Path:
        return dest.parent if dest.parent.is_dir() else _existing_ancestor(dest)

    def _tmp_for(self, dest: Path) -> Path:
        if dest in self._tmp:
            return self._tmp[dest]
        anchor = self._anchor(dest)
        if anchor not in self._tmp_dirs:
            try:
                self._tmp_dirs[anchor] = Path(tempfile.mkdtemp(prefix=f".{dest.name}.partial-", dir=anchor))
            except PermissionError:
                if dest != self._dest_dir or not dest.is_dir():
                    raise
                # an existing destination folder below a read-only one: build the set inside it
                tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.partial-", dir=dest))
                self._tmp_dirs[anchor] = tmp
                self._tmp[dest] = tmp / dest.name
                return self._tmp[dest]
        tmp = self._tmp_dirs[anchor] / dest.relative_to(anchor)
        if dest != self._dest_dir:
            tmp.parent.mkdir(parents=True, exist_ok=True)
        self._tmp[dest] = tmp
        return tmp

    @property
    def folder(self) -> Path:
        """The temporary folder that becomes the destination folder (folder mode only)."""
        if self._dest_dir is None:
            raise TypeError("output_set was given files; use out[dest]")
        tmp = self._tmp_for(self._dest_dir)
        tmp.mkdir(parents=True, exist_ok=True)
        return tmp

    def __truediv__(self, name: str) -> Path:
        return self.folder / name

    def __getitem__(self, dest: str | os.PathLike) -> Path:
        if self._dest_dir is not None:
            raise TypeError("output_set was given a folder; use out / name")
        d = Path(os.path.abspath(os.fspath(dest)))
        if d not in self._files:
            raise KeyError(f"{dest} is not one of this output set's files")
        return self._tmp_for(d)

    @property
    def paths(self) -> list[Path]:
        """The final destinations (folder mode: the files written so far, under the destination folder)."""
        if self._dest_dir is None:
            return list(self._files)
        return [self._dest_dir / q.relative_to(self.folder) for q in sorted(self.folder.rglob("*")) if q.is_file()]

    # -- commit / discard
    def _commit(self) -> None:
        for tmp in self._tmp_dirs.values():
            for q in tmp.rglob("*"):
                _publish_mode(q)
        if self._dest_dir is not None:
            dest, tmp = self._dest_dir, self.folder
            if not dest.exists():
                dest.parent.mkdir(parents=True, exist_ok=True)
                os.rename(tmp, dest)  # the whole set appears at once
            else:
                for q in sorted(tmp.rglob("*")):
                    target = dest / q.relative_to(tmp)
                    if q.is_dir():
                        target.mkdir(exist_ok=True)
                    else:
                        os.replace(q, target)
        for f in self._files:
            tmp = self._tmp_for(f)
            if not tmp.exists():
                raise JaxplanError(f"internal error: output {f} was not written")
        for f in self._files:
            f.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self._tmp_for(f), f)

    def _discard(self) -> None:
        for tmp in self._tmp_dirs.values():
            shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def output_set(dest: str | os.PathLike | Iterable[str | os.PathLike]) -> Iterator[OutputSet]:
    """Write all outputs of a command into temporary space, move them into place when all are complete.

    Args:
      dest: a destination folder (a ``str``/``PathLike``: files written to
        ``out / name`` end up in it) or a list of destination files (write
        each to ``out[dest]``). Validate them first with
        :func:`check_destination`.

    On success every file gets mode ``0666 & ~umask`` and is moved into place.
    If the block raises, or Ctrl-C was pressed at any time during it (even an
    interrupt that a library swallowed), nothing is moved, the temporary
    space is removed and the exception (``KeyboardInterrupt`` for Ctrl-C)
    propagates. The moves themselves run with Ctrl-C held back.
    """
    if isinstance(dest, (str, os.PathLike)):
        s = OutputSet(Path(os.fspath(dest)), [])
    else:
        files = [Path(os.fspath(f)) for f in dest if f is not None]
        if len({os.path.realpath(f) for f in files}) != len(files):
            raise JaxplanError("two outputs name the same file")
        s = OutputSet(None, files)
    try:
        yield s
        with interrupts.deferred():
            interrupts.raise_if_interrupted()
            s._commit()
    finally:
        s._discard()
