"""Ctrl-C for the ``jaxplan`` command: never swallowed, never half an output set.

:func:`install` (called by :func:`jaxplan.cli.main.main`) replaces Python's SIGINT
handler by one that records the interrupt and then raises
``KeyboardInterrupt`` as usual. Where a library swallows that exception (a
``__del__``, a callback from C: Python prints "Exception ignored ..." and goes
on), the record remains: :func:`jaxplan._atomic.output_set` then moves nothing
into place and the command still ends with exit code 130. Inside
:func:`deferred` (moving a complete output set into place) an interrupt is
only recorded, and acted on when the block ends.

Without :func:`install` (library use) Python's default handling is unchanged.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

_state = {"interrupted": False, "deferring": 0, "installed": False}


def _handler(signum, frame):
    _state["interrupted"] = True
    if _state["deferring"]:
        return
    raise KeyboardInterrupt


def _unraisable(hook):
    def quiet(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            _state["interrupted"] = True  # swallowed by a library: remember it, say nothing
            return
        hook(unraisable)

    return quiet


def install() -> None:
    """Record every SIGINT (main thread only; a no-op elsewhere or when called twice)."""
    if _state["installed"] or threading.current_thread() is not threading.main_thread():
        return
    signal.signal(signal.SIGINT, _handler)
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    _state["installed"] = True


def interrupted() -> bool:
    """Whether Ctrl-C was pressed since :func:`install` (even if the exception was swallowed)."""
    return _state["interrupted"]


def raise_if_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` if an interrupt was recorded."""
    if _state["interrupted"]:
        raise KeyboardInterrupt


@contextlib.contextmanager
def deferred():
    """Hold Ctrl-C back for the duration of the block (it is recorded, then raised at the end)."""
    _state["deferring"] += 1
    try:
        yield
    finally:
        _state["deferring"] -= 1
    if not _state["deferring"] and _state["interrupted"] and _state["installed"]:
        raise KeyboardInterrupt
