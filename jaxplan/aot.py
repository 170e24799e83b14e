"""Compiled kernels kept across runs: ``jax.export`` on top of JAX's compilation cache.

JAX's persistent compilation cache (``$JAXPLAN_CACHE_DIR``, :func:`enable_compile_cache`)
saves the XLA compile of a kernel, but every new process still *traces* and
*lowers* the Python function before it can look the executable up: for the
walk (:func:`jaxplan.planner.walk_chunk`) that is most of a warm ``jaxplan map``
(BENCHMARKS.md, issue 17). :func:`aot` wraps a jitted function so that the first call
with a given set of argument shapes exports it (``jax.export``: the traced,
lowered StableHLO module) into ``$JAXPLAN_CACHE_DIR/export/``, and every later
process deserializes that module instead of tracing again; its compile then
hits the compilation cache as before.

The saved module is keyed by the function's name, the jax/jaxlib versions, the
backend, the static arguments, the argument tree and shapes/dtypes, and a hash
of the *source* of the jaxplan package and its kernels: editing any module
makes every saved kernel stale, so an export can never run code older than the
checkout. Within one process a wrapped function behaves like the jitted one
(same module, same results bit for bit); with ``JAXPLAN_CACHE_DIR=off``, or
when exporting fails for any reason, it *is* the jitted function.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
from pathlib import Path

#: Subfolder of the compile cache that holds exported modules.
SUBDIR = "export"

_SOURCE_HASH: str | None = None
_REGISTERED = False


def cache_dir() -> Path | None:
    """Where exported modules live (``$JAXPLAN_CACHE_DIR/export``), or None when caching is off.

    ``JAXPLAN_CACHE_DIR=off`` turns off both caches; ``JAXPLAN_AOT=off`` only this one (the
    compilation cache stays: what ``benchmarks/bench_cold_start.py`` compares).
    """
    where = os.environ.get("JAXPLAN_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxplan"))
    if where.lower() == "off" or os.environ.get("JAXPLAN_AOT", "on").lower() in ("off", "0", "no"):
        return None
    return Path(where) / SUBDIR


def enable_compile_cache() -> None:
    """Keep XLA's compiled kernels across processes in ``$JAXPLAN_CACHE_DIR`` (default ~/.cache/jaxplan).

    Called by the ``jaxplan`` command and, for library use, when jaxplan's kernels are first defined (before
    anything of jaxplan's compiles: JAX reads the setting at a process's first compile). ``JAXPLAN_CACHE_DIR=off``
    turns it off; a cache folder the user gave JAX already (``jax_compilation_cache_dir``) is kept. Without it
    every new process compiles each kernel shape again. The entries' keys do not depend on the folder's path
    (XLA's own caches in it are off unless ``JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES`` is set), so a cache copied
    or moved to another folder is hit as it was.
    """
    where = os.environ.get("JAXPLAN_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxplan"))
    if where.lower() == "off":
        return
    try:
        import jax

        if jax.config.jax_compilation_cache_dir:
            return
        jax.config.update("jax_compilation_cache_dir", where)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        if "JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES" not in os.environ:
            # JAX's default points XLA's GPU autotune cache into the cache folder, and that path is part of every
            # entry's key: a cache copied or moved elsewhere (a CI cache, an image, a benchmark's copy) hit nothing
            jax.config.update("jax_persistent_cache_enable_xla_caches", "none")
    except Exception:  # a cache is an optimisation only
        pass


def source_hash() -> str:
    """SHA-256 over the source files of the installed jaxplan package (library, kernels, robot)."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        import jaxplan
        import jaxplan.kernels

        h = hashlib.sha256()
        roots = sorted({Path(jaxplan.__file__).parent, Path(jaxplan.kernels.__file__).parent})
        for root in roots:
            for f in sorted(root.rglob("*.py")):
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
        _SOURCE_HASH = h.hexdigest()[:20]
    return _SOURCE_HASH


def _register_pytrees() -> None:
    """Let ``jax.export`` serialize the kernels' NamedTuple arguments and results."""
    global _REGISTERED
    if _REGISTERED:
        return
    from jax import export

    from .kernels import neighbors, quadric, step, walk

    for cls in (neighbors.Grid, quadric.Quadric, walk.State, walk.StepInput, step.Roi, step.Choices):
        try:
            export.register_namedtuple_serialization(cls, serialized_name=f"jaxplan.{cls.__module__}.{cls.__name__}")
        except ValueError:  # registered already (a module reloaded)
            pass
    _REGISTERED = True


class AotFunction:
    """A jitted function whose lowered module is saved once and reused by later processes (see module doc).

    Args:
      name: a stable name for the saved files.
      fn: the function (``jax.jit``-able; static arguments are keyword-only, named in ``static_argnames``).
      static_argnames: keyword arguments that select a different module (hashable, with a stable repr).
    """

    def __init__(self, name: str, fn, static_argnames: tuple[str, ...] = ()):
        import jax

        enable_compile_cache()  # defined at import of the modules that use them: before their first compile

        self.name = name
        self.fn = fn
        self.static_argnames = tuple(static_argnames)
        self.jitted = jax.jit(fn, static_argnames=self.static_argnames)
        self._calls: dict = {}  # in-process: key -> jitted exported call (or the jitted function)
        self._sharding = None  # the default device's, on the first call
        self._lock = threading.Lock()  # one thread prepares (and compiles) a new key; the others wait for it
        self.loaded = 0  # modules read from disk in this process
        self.saved = 0  # modules exported and written in this process

    def __call__(self, *args, **kwargs):
        import jax

        statics = {k: kwargs.pop(k) for k in self.static_argnames if k in kwargs}
        leaves, tree = jax.tree_util.tree_flatten((args, kwargs))
        if any(isinstance(x, jax.core.Tracer) for x in leaves):  # under an outer transformation
            return self.jitted(*args, **kwargs, **statics)
        avals = tuple((tuple(getattr(x, "shape", ())), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)
        key = (tree, avals, tuple(sorted(statics.items())))
        call = self._calls.get(key)
        if call is None:  # the first call of these shapes in this process: prepared and compiled by one thread
            with self._lock:
                call = self._calls.get(key)
                if call is None:
                    call = self._prepare(args, kwargs, statics, tree, avals)
                    out = self._invoke(call, leaves, tree, statics)
                    self._calls[key] = call
                    return out
        return self._invoke(call, leaves, tree, statics)

    def _invoke(self, call, leaves, tree, statics):
        import jax

        args, kwargs = jax.tree_util.tree_unflatten(tree, leaves)
        if call is self.jitted:
            return call(*args, **kwargs, **statics)
        # numpy leaves go to the compiled call as they are (its own C++ dispatch places them on the default device,
        # ~0.5 ms less per walk call than a device_put of its ~20 host leaves first); only arrays committed to
        # another device are moved, in one call
        if self._sharding is None:
            self._sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        placed = self._sharding
        todo = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array) and x.committed and x.sharding != placed]
        if todo:
            leaves = list(leaves)
            for i, x in zip(todo, jax.device_put([leaves[i] for i in todo], placed)):
                leaves[i] = x
        args, kwargs = jax.tree_util.tree_unflatten(tree, leaves)
        return call(*args, **kwargs)

    def _cache_size(self) -> int:
        """Compiled variants in this process (as ``jax.jit``'s ``_cache_size``; tests check no recompiles)."""
        calls = {id(c): c for c in self._calls.values()}
        calls[id(self.jitted)] = self.jitted
        return sum(c._cache_size() for c in calls.values())

    def _prepare(self, args, kwargs, statics, tree, avals):
        import jax

        where = cache_dir()
        if where is None:
            return self.jitted
        try:
            from jax import export

            _register_pytrees()
            ident = repr((self.name, jax.__version__, jax.lib.__version__ if hasattr(jax.lib, "__version__") else "",
                          jax.default_backend(), source_hash(), str(tree), avals, sorted(statics.items())))
            path = where / f"{self.name}-{hashlib.sha256(ident.encode()).hexdigest()[:32]}.jaxexport"
            exp = None
            if path.is_file():
                try:
                    exp = export.deserialize(bytearray(path.read_bytes()))
                    self.loaded += 1
                except Exception:  # a truncated or foreign file: export afresh
                    exp = None
            if exp is None:
                device = jax.devices()[0]
                placed = jax.tree_util.tree_map(lambda x: jax.device_put(x, device), (args, kwargs))
                fn = jax.jit(lambda *a, **k: self.fn(*a, **k, **statics))
                data = export.export(fn)(*placed[0], **placed[1]).serialize()
                _write_atomic(path, data)
                # compiled as later processes compile it: the module read back from its bytes (a freshly exported
                # one lowers to another XLA compile-cache key, so the next process compiled the kernel again)
                exp = export.deserialize(bytearray(data))
                self.saved += 1
            return jax.jit(exp.call)
        except Exception:  # exporting is an optimisation only: fall back to the plain jit
            return self.jitted


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def aot(name: str, static_argnames: tuple[str, ...] = ()):
    """Decorator: ``@aot("walk_chunk", static_argnames=("cap",))`` in place of ``@partial(jax.jit, ...)``."""

    def wrap(fn):
        return AotFunction(name, fn, static_argnames)

    return wrap
