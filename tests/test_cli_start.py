"""Start-up of the ``jaxplan`` command: ``--help`` without numerical libraries, and kernels kept across runs."""

from __future__ import annotations

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan.cli.main as cli
from jaxplan import aot

HEAVY = ("jax", "open3d", "matplotlib", "scipy", "torch", "numpy")


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_help_and_usage_errors_load_no_numerical_library():
    loaded = _modules_after(
        "import contextlib, io, jaxplan.cli.main as c\n"
        "for argv in (['--help'], ['no-such-command'], []):\n"
        "    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
        "        try: c.main(argv)\n"
        "        except SystemExit: pass")
    assert not [m for m in HEAVY if m in loaded], sorted(m for m in HEAVY if m in loaded)


def test_import_jaxplan_is_lazy_and_names_resolve():
    loaded = _modules_after("import jaxplan")
    assert "jax" not in loaded and "open3d" not in loaded
    import jaxplan

    for name in jaxplan.__all__:
        assert getattr(jaxplan, name) is not None
    assert jaxplan.io.load_cloud is jaxplan.load_cloud  # submodules as attributes, as before
    with pytest.raises(AttributeError):
        jaxplan.no_such_name  # noqa: B018


def test_only_the_command_sets_xla_flags():
    """``import jaxplan`` (and its planner) leaves the process's ``XLA_FLAGS`` alone (a library does not change its
    host's process); the ``jaxplan`` command's entry, :func:`jaxplan.cli.main.run`, sets the walk's option
    (jaxplan/_xla.py) before JAX starts, and says so (``in_effect``) to the planner."""
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("JAXPLAN_XLA_FLAGS", "XLA_FLAGS")}
    lib = ("import os, jaxplan, jaxplan.planner\n"
           "from jaxplan import _xla\n"
           "print('LIB', repr(os.environ.get('XLA_FLAGS')), _xla.in_effect())\n")
    cli = ("import os, sys, jaxplan.cli.main as c\n"
           "sys.argv = ['jaxplan', '--help']\n"
           "try:\n    c.run()\nexcept SystemExit:\n    pass\n"
           "import jaxplan.planner\n"
           "from jaxplan import _xla\n"
           "print('CLI', repr(os.environ.get('XLA_FLAGS')), _xla.in_effect())\n")
    lines = {}
    for code in (lib, cli):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        lines.update(ln.split(" ", 1) for ln in out.stdout.splitlines() if ln[:4] in ("LIB ", "CLI "))
    from jaxplan import _xla

    assert lines["LIB"] == "None False"
    assert lines["CLI"] == f"{_xla.FLAGS!r} True"


def test_command_table_matches_the_modules():
    full = cli.build_parser()
    sub = next(a for a in full._actions if a.dest == "command")
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert list(helps) == list(cli.COMMANDS)
    assert helps == {name: summary for name, (_, summary) in cli.COMMANDS.items()}
    # a command's own parser is the module's (options present), the others are listed only
    p = cli.build_parser(["map", "--help"])
    choices = next(a for a in p._actions if a.dest == "command").choices
    assert "--stp" in choices["map"].format_help()
    assert "--line-space" not in choices["wound"].format_help()  # listed only: its module not imported


def _square_plus(x, y, *, power):
    return jnp.sum(x ** power) + y, x * 2.0


def test_aot_saves_once_then_loads_the_same_module(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("JAXPLAN_AOT", raising=False)
    x = jnp.arange(5.0, dtype=jnp.float32)
    first = aot.AotFunction("square_plus", _square_plus, static_argnames=("power",))
    a = first(x, jnp.float32(1.0), power=2)
    assert (first.saved, first.loaded) == (1, 0)
    files = sorted((tmp_path / aot.SUBDIR).glob("square_plus-*.jaxexport"))
    assert len(files) == 1
    later = aot.AotFunction("square_plus", _square_plus, static_argnames=("power",))  # a later process
    b = later(x, jnp.float32(1.0), power=2)
    assert (later.saved, later.loaded) == (0, 1)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    assert float(a[0]) == 31.0
    # another static value or shape is another module; the same call again compiles nothing new
    later(x, jnp.float32(1.0), power=3)
    later(jnp.arange(7.0, dtype=jnp.float32), jnp.float32(1.0), power=2)
    assert len(list((tmp_path / aot.SUBDIR).glob("square_plus-*.jaxexport"))) == 3
    size = later._cache_size()
    later(x, jnp.float32(2.0), power=2)
    assert later._cache_size() == size


def test_aot_ignores_a_damaged_file_and_can_be_switched_off(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXPLAN_CACHE_DIR", str(tmp_path))
    x = jnp.ones(3, jnp.float32)
    aot.AotFunction("sp", _square_plus, static_argnames=("power",))(x, jnp.float32(0.0), power=2)
    (f,) = (tmp_path / aot.SUBDIR).glob("sp-*.jaxexport")
    f.write_bytes(b"not a module")
    again = aot.AotFunction("sp", _square_plus, static_argnames=("power",))
    assert float(again(x, jnp.float32(0.0), power=2)[0]) == 3.0
    assert again.saved == 1 and f.read_bytes() != b"not a module"
    monkeypatch.setenv("JAXPLAN_AOT", "off")
    off = aot.AotFunction("sp2", _square_plus, static_argnames=("power",))
    assert float(off(x, jnp.float32(0.0), power=2)[0]) == 3.0
    assert not list((tmp_path / aot.SUBDIR).glob("sp2-*"))


def test_aot_first_call_from_many_threads_prepares_once(tmp_path, monkeypatch):
    """The walk calls its kernel from a thread per core (``planner.passes_apart``): the first call of a shape
    exports and compiles it once while the other threads wait, and numpy leaves (put on the device by the
    call) give the numbers of device arrays."""
    from concurrent.futures import ThreadPoolExecutor

    monkeypatch.setenv("JAXPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("JAXPLAN_AOT", raising=False)
    fn = aot.AotFunction("sq_threads", _square_plus, static_argnames=("power",))
    xs = [np.arange(5.0, dtype=np.float32) + i for i in range(8)]
    with ThreadPoolExecutor(4) as pool:
        out = list(pool.map(lambda x: fn(x, np.float32(1.0), power=2), xs))
    assert (fn.saved, fn.loaded) == (1, 0) and len(list((tmp_path / aot.SUBDIR).glob("sq_threads-*"))) == 1
    for x, (s, twice) in zip(xs, out):
        assert float(s) == float(np.sum(x.astype(np.float64) ** 2) + 1.0)
        np.testing.assert_array_equal(np.asarray(twice), 2.0 * x)
    again = fn(jnp.asarray(xs[3]), jnp.float32(1.0), power=2)
    np.testing.assert_array_equal(np.asarray(again[1]), np.asarray(out[3][1]))


def test_a_compile_cache_copied_to_another_folder_is_hit(tmp_path):
    """Each process compiles one kernel with the cache in folder A, then with a copy of A in folder B: the copy
    is hit (no new entry in B, a cache hit), as a CI cache or an image's copied cache must be (JAX's default put
    the folder's path into every entry's key through XLA's GPU autotune cache)."""
    import os
    import shutil
    import subprocess
    import sys

    code = ("import jax, jax.numpy as jnp; from jaxplan.aot import enable_compile_cache; enable_compile_cache();"
            "from jax._src import monitoring as m; hits = [];"
            "m.register_event_listener(lambda e, **k: hits.append(e) if e.endswith('cache_hits') else None);"
            "print(float(jax.jit(lambda x: jnp.sin(x) * 3.0 + x ** 2)(jnp.arange(4.0)).sum()), len(hits))")
    env = {k: v for k, v in os.environ.items() if k != "JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES"}

    def run(folder):
        out = subprocess.run([sys.executable, "-c", code], env=dict(env, JAXPLAN_CACHE_DIR=str(folder)),
                             capture_output=True, text=True, check=True).stdout.split()
        return float(out[0]), int(out[1])

    value, hits = run(tmp_path / "a")
    entries = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert hits == 0 and entries
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    again, hits = run(tmp_path / "b")
    assert again == value and hits == len(entries)  # every program the first process compiled, from the copy
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == entries
