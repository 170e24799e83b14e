"""A ``jax.monitoring`` listener that records every trace, lowering and XLA compile, per test (off by default).

``JAXPLAN_COMPILE_LOG=DIR pytest ...`` turns it on (tests/conftest.py): each process (the pytest process or
xdist worker, and every ``jaxplan`` subprocess a test starts: they inherit ``PYTHONPATH`` with
``tests/compile_log_site``, whose ``sitecustomize`` installs the same listener) writes ``DIR/<who>-<pid>.json``
at its end, and every :data:`CHECKPOINT_S` seconds between tests (so a run stopped by Ctrl-C, whose xdist workers
never reach their end, still leaves a record): per test (``nodeid``) its wall seconds, the number of backend
compiles and persistent-cache hits, the seconds of tracing (``jaxpr_trace``), lowering (``jaxpr_to_mlir_module``)
and ``backend_compile``, and one row per compile (the jitted function's name, the ``aot`` kernel's name when it is
one, the jaxplan/kernels/tests frame that asked for it, a hash of its argument shapes). ``python
tests/compile_log.py DIR`` prints the tables.
A record only: nothing here changes what a test runs.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

ENV = "JAXPLAN_COMPILE_LOG"
TEST_ENV = "JAXPLAN_COMPILE_LOG_TEST"  # the test a subprocess runs for (set by the pytest process)
_ROOT = str(Path(__file__).resolve().parents[1])
_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
           "/jax/core/compile/backend_compile_duration": "compile"}

_state = {"test": None, "phase": "", "start": None, "hit": False}
_tests: dict = {}
_rows: list = []
_lock = threading.Lock()
_installed = False


def _test_record(nodeid):
    rec = _tests.get(nodeid)
    if rec is None:
        rec = _tests[nodeid] = {"wall_s": 0.0, "compiles": 0, "hits": 0, "trace_s": 0.0, "lower_s": 0.0,
                                "compile_s": 0.0, "hit_s": 0.0}
    return rec


def _where():
    """(site, aot name, shape key) of the compile being recorded, from the Python stack."""
    site = aot = key = shapes = None
    f = sys._getframe(2)
    while f is not None:
        code = f.f_code
        fname = code.co_filename
        if key is None and code.co_name == "from_hlo" and "global_in_avals" in f.f_locals:
            avals = f.f_locals["global_in_avals"]
            key = hashlib.sha1(str([str(a) for a in avals]).encode()).hexdigest()[:10]
            shapes = " ".join(a.str_short() if hasattr(a, "str_short") else str(a) for a in avals)[:400]
        if fname.startswith(_ROOT) and "compile_log" not in fname and "site-packages" not in fname:
            if fname.endswith("jaxplan/aot.py"):
                if aot is None and isinstance(f.f_locals.get("self"), object) and hasattr(f.f_locals.get("self"),
                                                                                         "static_argnames"):
                    self = f.f_locals["self"]
                    aot = self.name
                    statics = f.f_locals.get("statics")
                    if statics:
                        aot += "[" + ",".join(f"{k}={v}" for k, v in sorted(statics.items())) + "]"
            elif site is None:
                site = f"{os.path.relpath(fname, _ROOT)}:{code.co_name}"
                break
        f = f.f_back
    return site, aot, key, shapes


def _on_event(event, **kwargs):
    if event == "/jax/compilation_cache/cache_hits":
        _state["hit"] = True


def _on_duration(event, duration, **kwargs):
    kind = _EVENTS.get(event)
    if kind is None:
        return
    with _lock:
        nodeid = _state["test"] or os.environ.get(TEST_ENV) or "(outside a test)"
        rec = _test_record(nodeid)
        row = {"test": nodeid, "phase": _state["phase"], "ev": kind, "fn": str(kwargs.get("fun_name", "")),
               "s": round(duration, 4)}
        if kind == "compile":
            hit = _state["hit"]
            _state["hit"] = False
            row["hit"] = hit
            row["site"], row["aot"], row["key"], row["shapes"] = _where()
            if hit:
                rec["hits"] += 1
                rec["hit_s"] += duration
            else:
                rec["compiles"] += 1
                rec["compile_s"] += duration
        else:
            rec[f"{kind}_s"] += duration
        _rows.append(row)


def install() -> None:
    """Register the listener in this process (idempotent); write the record at exit."""
    global _installed
    if _installed or not os.environ.get(ENV):
        return
    _installed = True  # before importing jax: in an xdist worker that import runs compile_log_site's hook,
    # which calls install() again (both listeners registered: every event booked twice, before this line)
    from jax import monitoring

    monitoring.register_event_listener(_on_event)
    monitoring.register_event_duration_secs_listener(_on_duration)
    atexit.register(write)


def start_test(nodeid: str, phase: str) -> None:
    _state["test"], _state["phase"], _state["start"] = nodeid, phase, time.perf_counter()
    os.environ[TEST_ENV] = nodeid


#: Seconds between the records written while the tests run (a process stopped by Ctrl-C or killed with its
#: pytest-xdist controller never reaches ``atexit``: the record it leaves is at most this old).
CHECKPOINT_S = 30.0
_last_write = [time.perf_counter()]


def end_test() -> None:
    if _state["start"] is not None and _state["test"] is not None:
        with _lock:
            _test_record(_state["test"])["wall_s"] += time.perf_counter() - _state["start"]
    _state["test"], _state["phase"], _state["start"] = None, "", None
    os.environ.pop(TEST_ENV, None)
    if time.perf_counter() - _last_write[0] >= CHECKPOINT_S:
        write()


def write() -> None:
    where = os.environ.get(ENV)
    if not where or not (_tests or _rows):
        return
    who = os.environ.get("PYTEST_XDIST_WORKER") or ("pytest" if "pytest" in sys.modules else "sub")
    if os.environ.get(TEST_ENV) and "pytest" not in sys.modules:
        who = "sub"
    out = Path(where)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{who}-{os.getpid()}.json"
    _last_write[0] = time.perf_counter()
    with _lock:
        data = {"who": who, "pid": os.getpid(), "argv": sys.argv[:4], "tests": _tests, "rows": _rows}
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, path)


def _load(where):
    tests, rows = defaultdict(lambda: defaultdict(float)), []
    for p in sorted(Path(where).glob("*.json")):
        d = json.loads(p.read_text())
        for nodeid, rec in d["tests"].items():
            for k, v in rec.items():
                if d["who"] == "sub" and k == "wall_s":
                    continue  # the subprocess ran inside its test's wall time
                tests[nodeid][k] += v
        rows += d["rows"]
    return tests, rows


def report(where, top: int = 30) -> str:
    """Markdown tables: totals, per file, per kernel (site / aot name), the costliest tests."""
    tests, rows = _load(where)
    lines = []
    tot = defaultdict(float)
    for rec in tests.values():
        for k, v in rec.items():
            tot[k] += v
    lines.append(f"tests {len(tests)}; wall {tot['wall_s']:.0f} s; compiles {tot['compiles']:.0f} "
                 f"({tot['compile_s']:.0f} s backend_compile); cache hits {tot['hits']:.0f} ({tot['hit_s']:.0f} s); "
                 f"trace {tot['trace_s']:.0f} s; lower {tot['lower_s']:.0f} s")
    per_file = defaultdict(lambda: defaultdict(float))
    for nodeid, rec in tests.items():
        f = nodeid.split("::")[0]
        for k, v in rec.items():
            per_file[f][k] += v
    lines += ["", "| file | wall s | compiles | compile s | hits | trace s | lower s |",
              "|---|--:|--:|--:|--:|--:|--:|"]
    for f, r in sorted(per_file.items(), key=lambda kv: -kv[1]["compile_s"] - kv[1]["trace_s"] - kv[1]["lower_s"]):
        lines.append(f"| {f} | {r['wall_s']:.0f} | {r['compiles']:.0f} | {r['compile_s']:.0f} | {r['hits']:.0f} | "
                     f"{r['trace_s']:.0f} | {r['lower_s']:.0f} |")
    # kernels: compiles (not hits) grouped by aot name or jitted name + site; distinct shape keys
    ker = defaultdict(lambda: {"n": 0, "s": 0.0, "keys": set(), "tests": set()})
    for r in rows:
        if r["ev"] != "compile" or r.get("hit"):
            continue
        name = r.get("aot") or r["fn"]
        k = ker[(name, r.get("site") or "")]
        k["n"] += 1
        k["s"] += r["s"]
        k["keys"].add(r.get("key"))
        k["tests"].add(r["test"].split("::")[0])
    lines += ["", "| kernel (aot name or jit name) | asked for at | compiles | distinct shapes | compile s | files |",
              "|---|---|--:|--:|--:|---|"]
    for (name, site), k in sorted(ker.items(), key=lambda kv: -kv[1]["s"])[:top]:
        files = ", ".join(sorted(t.replace("tests/", "") for t in k["tests"]))
        lines.append(f"| {name} | {site} | {k['n']} | {len(k['keys'])} | {k['s']:.0f} | {files[:120]} |")
    lines += ["", "| test | wall s | compiles | compile s | trace+lower s |", "|---|--:|--:|--:|--:|"]
    for nodeid, r in sorted(tests.items(), key=lambda kv: -kv[1]["compile_s"])[:top]:
        lines.append(f"| {nodeid} | {r['wall_s']:.1f} | {r['compiles']:.0f} | {r['compile_s']:.1f} | "
                     f"{r['trace_s'] + r['lower_s']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 30))
