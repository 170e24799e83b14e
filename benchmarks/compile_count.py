"""A pytest plugin that counts JAX's compile and compile-cache events of one test run (``jax.monitoring``).

    JAXPLAN_CACHE_DIR=$(mktemp -d) COMPILE_LOG=out.json PYTHONPATH=benchmarks \
        .venv/bin/python -m pytest -p no:dash -p compile_count -q tests/test_diff.py tests/test_walk.py

writes ``{"counts": {event: n}, "secs": {event: seconds}}`` to ``$COMPILE_LOG`` at exit (also after Ctrl-C).
"""
import atexit
import collections
import json
import os

import jax

stats = collections.Counter(); secs = collections.Counter()
def _dur(event, duration, **kw):
    if "compile" in event or "cache" in event:
        stats[event] += 1; secs[event] += duration
def _ev(event, **kw):
    if "compil" in event or "cache" in event:
        stats[event] += 1
jax.monitoring.register_event_duration_secs_listener(_dur)
jax.monitoring.register_event_listener(_ev)
def _dump():
    out = os.environ.get("COMPILE_LOG", "/tmp/compile_log.json")
    with open(out, "w") as f:
        json.dump({"counts": dict(stats), "secs": dict(secs)}, f, indent=1)
atexit.register(_dump)
