"""Run the cases of an experiment config, one row per case in ``DIR/<name>/results.jsonl``.

* **Resumable**: each row is keyed by its case's hash (:func:`jaxplan.experiments.schema.case_hash`);
  a rerun skips every case that has a row (``retry_errors`` reruns the failed ones) and the table
  is redrawn from all rows of the grid.
* **Rows whole**: a row is one line written by a single ``write`` (then ``fsync``) with Ctrl-C held
  back (:func:`jaxplan.interrupts.deferred`); a truncated last line (the machine died mid-write)
  is dropped when the file is read again. Ctrl-C stops the run between rows.
* **Failures recorded**: a case that raises gets a row with ``status = "error"`` and the message;
  the run goes on.
* **Back-ends**: in-process (serial), or Ray (:class:`RayBackend`): each batch of cases (``batch``
  in the config, grouped by the kind's ``group``) is one call on a pool of Ray actors (one per CPU) that
  plans them in one batched call; an actor keeps the kernels it compiled from one batch to the next.

Then ``table.md`` and the figures are drawn from the rows (the kind's ``report``) and written as one
complete set (:func:`jaxplan._atomic.output_set`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import interrupts
from .._atomic import output_set, write_text
from ..errors import JaxplanError
from .schema import ExperimentConfig

#: Metric keys that are measurements of time (differ between runs of the same case), at any depth.
TIME_KEYS = ("time_s", "time_first_s", "plan_time_s", "wounds_per_s", "paths_per_s", "timing")


def without_times(obj):
    """``obj`` (a row's metrics) without the :data:`TIME_KEYS` at any depth: what two runs of a case share."""
    if isinstance(obj, dict):
        return {k: without_times(v) for k, v in obj.items() if k not in TIME_KEYS}
    if isinstance(obj, list):
        return [without_times(v) for v in obj]
    return obj


def versions() -> dict:
    """Versions recorded in every row."""
    import jax

    import jaxplan

    return {"jaxplan": jaxplan.__version__, "jax": jax.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def clean(obj):
    """``obj`` made JSON-safe: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


# ------------------------------------------------------------------------------ the rows file
class ResultStore:
    """``results.jsonl``: one JSON row per line, appended whole; the last row of a case wins."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def load(self) -> list[dict]:
        """All complete rows (a truncated or unreadable last line is cut off the file)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        rows, good = [], 0
        for line in data.splitlines(keepends=True):
            if not line.endswith(b"\n"):
                break
            try:
                row = json.loads(line)
            except ValueError:
                break
            if not isinstance(row, dict) or "case" not in row:
                break
            rows.append(row)
            good += len(line)
        if good != len(data):  # the rest is the remains of an interrupted write: drop it
            with open(self.path, "r+b") as f:
                f.truncate(good)
        return rows

    def append(self, row: dict) -> None:
        line = (json.dumps(row, sort_keys=True, allow_nan=False) + "\n").encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with interrupts.deferred():
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)


def latest(rows: list[dict]) -> dict[str, dict]:
    """The last row of each case."""
    out = {}
    for r in rows:
        out[r["case"]] = r
    return out


# ------------------------------------------------------------------------------ one batch
def run_batch(kind: str, params: list[dict]) -> list[dict]:
    """Plan one batch of cases of ``kind`` (a Ray task, or called in-process); one partial row per case.

    The kind's ``run`` gets all cases at once; if it raises, each case is run alone so that only the
    failing one records its error (``KeyboardInterrupt`` is never caught).
    """
    from ..aot import enable_compile_cache
    from .kinds import get_kind

    enable_compile_cache()
    mod = get_kind(kind)
    cases = [mod.Params.model_validate(p) for p in params]

    def attempt(batch):
        t0 = time.perf_counter()
        out = mod.run(batch)
        if len(out) != len(batch):
            raise RuntimeError(f"kind {kind!r} returned {len(out)} results for {len(batch)} cases")
        dt = (time.perf_counter() - t0) / len(batch)
        return [(m, dt) for m in out]

    try:
        results = attempt(cases)
    except Exception as exc:  # noqa: BLE001 - recorded in the rows, the run goes on
        if len(cases) == 1:
            results = [({"error": _message(exc)}, 0.0)]
        else:
            results = []
            for c in cases:
                try:
                    results += attempt([c])
                except Exception as exc1:  # noqa: BLE001
                    results.append(({"error": _message(exc1)}, 0.0))
    rows = []
    ver = versions()
    for c, (m, dt) in zip(cases, results):
        m = dict(m)
        err = m.pop("error", None)
        rows.append({"status": "error" if err else "ok", "error": err, "metrics": clean(m),
                     "time_s": float(dt), "seed": c.seed, "versions": ver, "host": platform.node()})
    return rows


def _message(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def batches(config: ExperimentConfig, cases) -> list[list]:
    """The cases cut into batches: grouped by the kind's ``group`` key (grid order kept), ``batch`` each."""
    mod = config.module
    group = getattr(mod, "group", None)
    groups: dict = {}
    for c in cases:
        groups.setdefault(group(c.params) if group else None, []).append(c)
    out = []
    for g in groups.values():
        out += [g[i:i + config.batch] for i in range(0, len(g), config.batch)]
    return out


# ------------------------------------------------------------------------------ back-ends
class SerialBackend:
    """Batches run one after the other in this process."""

    name = "serial"

    def start(self):
        return self

    def map(self, kind: str, work: list[list[dict]]):
        for i, params in enumerate(work):
            yield i, run_batch(kind, params)

    def stop(self):
        pass


#: Ray's timeouts when joining a cluster (set before Ray is imported, unless the environment sets them): one
#: try, 3 s for the GCS connection, 5 s for its cluster id. An address that accepts the connection but is not
#: a Ray head is then given up after about 11 s (Ray's defaults: up to 20 tries of 40 s); one where nothing
#: listens fails in :meth:`RayBackend.check` at once.
JOIN_RAY_ENV = {"RAY_gcs_server_port_wait_time_s": "1", "RAY_gcs_rpc_server_connect_timeout_s": "3",
                "RAY_py_gcs_connect_timeout_s": "5"}


@contextlib.contextmanager
def _stderr_into(path: str | None):
    """File descriptor 2 (where Ray's C++ core writes its log lines) sent to ``path`` inside the block."""
    if path is None:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
    try:
        os.dup2(fd, 2)
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        os.close(fd)


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a Ray address ``HOST:PORT`` or ``ray://HOST:PORT``; None for ``auto`` / ``local``."""
    if address in ("auto", "local"):
        return None
    a = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = a.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise JaxplanError(f"--ray {address!r}: give HOST:PORT (the Ray head's address, e.g. 10.0.0.5:6379), "
                           "ray://HOST:PORT or auto")
    return host, int(port)


class BatchWorker:
    """A Ray actor's body: :func:`run_batch` in one long-lived process (its compiled kernels kept)."""

    def run(self, kind: str, params: list[dict]) -> list[dict]:
        return run_batch(kind, params)


class RayBackend:
    """Batches on a pool of Ray actors: a local Ray on this machine's cores (``address=None``) or a cluster.

    On a cluster every node needs jaxplan installed (``pip install -e '.[cluster]'``).
    """

    name = "ray"

    #: Seconds :meth:`check` waits for the cluster's address to accept a connection.
    PROBE_TIMEOUT_S = 3.0

    def __init__(self, address: str | None = None, num_cpus: int | None = None, verbose: bool = False):
        self.address, self.num_cpus, self._started, self._ray = address, num_cpus, False, None
        self.verbose, self._log = verbose, None

    def check(self):
        """Refuse a bad ``num_cpus`` and an ``address`` where nothing answers, in seconds and before any work.

        A ``HOST:PORT`` address (or ``ray://HOST:PORT``) must accept a TCP connection within
        :data:`PROBE_TIMEOUT_S`; ``auto`` and ``local`` are left to Ray. Returns ``self``.
        """
        if self.num_cpus is not None and self.num_cpus < 1:
            raise JaxplanError(f"--num-cpus must be a positive number of CPUs, got {self.num_cpus}")
        hp = _host_port(self.address) if self.address else None
        if hp is not None:
            import socket

            try:
                socket.create_connection(hp, timeout=self.PROBE_TIMEOUT_S).close()
            except OSError as exc:
                why = (f"no answer within {self.PROBE_TIMEOUT_S:g} s" if isinstance(exc, TimeoutError)
                       else (exc.strerror or str(exc) or type(exc).__name__).lower())
                raise JaxplanError(f"--ray: nothing answers at {self.address} ({why}): is the Ray head running "
                                   "there (ray start --head)?") from None
        return self

    def start(self):
        if self.address and "ray" not in sys.modules:  # Ray reads them when it is imported
            for k, v in JOIN_RAY_ENV.items():
                os.environ.setdefault(k, v)
        try:
            import ray
        except ImportError:
            raise JaxplanError("--ray needs Ray: pip install -e '.[cluster]'") from None
        self._ray = ray
        import warnings

        # Ray starts its processes with fork + exec (no shared state): JAX's warning about forking does not apply
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        if not ray.is_initialized():
            self.check()
            if not self.verbose:  # Ray's own log lines (its C++ core's warnings) go to a file, not the user's stderr
                fd, self._log = tempfile.mkstemp(prefix="jaxplan-ray-", suffix=".log")
                os.close(fd)
            env = {k: os.environ[k] for k in ("JAXPLAN_CACHE_DIR", "XLA_FLAGS", "JAX_PLATFORMS") if k in os.environ}
            kw = dict(include_dashboard=False, log_to_driver=self.verbose,
                      logging_level="INFO" if self.verbose else "ERROR",
                      runtime_env={"env_vars": env} if env else None)
            try:
                with _stderr_into(self._log):
                    if self.address:
                        ray.init(address=self.address, **kw)
                    else:
                        # Ray runs its workers at nice 15 by default: on a shared machine they would then plan at a
                        # lower priority than the same work run serially in this process
                        os.environ.setdefault("RAY_worker_niceness", "0")
                        ray.init(num_cpus=self.num_cpus or os.cpu_count() or 1, **kw)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                where = f"cluster {self.address!r}" if self.address else "a local Ray"
                log = f" (Ray's log: {self._log})" if self._log else ""
                raise JaxplanError(f"--ray: cannot start {where}: {' '.join(str(exc).split())}{log}") from None
            self._started = True
        return self

    def map(self, kind: str, work: list[list[dict]]):
        """Run the batches on a pool of Ray actors, one per CPU (at most one per batch), in completion order.

        An actor is one long-lived worker process: the kernels it compiled for one batch stay compiled for
        the next (a task could land in a fresh worker each time and compile again). A batch whose actor dies
        is recorded as failed and the actor is replaced; the pool is killed at the end.
        """
        ray = self._ray
        Worker = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(BatchWorker)
        cpus = int(ray.cluster_resources().get("CPU", 1)) or 1
        free = [Worker.remote() for _ in range(max(1, min(cpus, len(work))))]
        todo = list(range(len(work)))
        pending = {}
        try:
            while todo or pending:
                while todo and free:
                    actor, i = free.pop(), todo.pop(0)
                    pending[actor.run.remote(kind, work[i])] = (i, actor)
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i, actor = pending.pop(ref)
                    try:
                        rows = ray.get(ref)
                        free.append(actor)
                    except ray.exceptions.RayError as exc:  # the worker died: every case of the batch failed
                        rows = [{"status": "error", "error": _message(exc), "metrics": {}, "time_s": 0.0,
                                 "seed": p.get("seed"), "versions": versions(), "host": ""} for p in work[i]]
                        ray.kill(actor)
                        free.append(Worker.remote())
                    yield i, rows
        finally:
            for actor in free + [a for _, a in pending.values()]:
                ray.kill(actor)

    def stop(self):
        if self._started:
            with _stderr_into(self._log):
                self._ray.shutdown()
            self._started = False
        if self._log and os.path.exists(self._log):
            os.unlink(self._log)  # a run that went through: nothing to look at
            self._log = None


# ------------------------------------------------------------------------------ a whole config
def run_config(config: ExperimentConfig, out_dir, backend=None, retry_errors: bool = False,
               progress: bool = True, log=print) -> dict:
    """Run the missing cases of ``config`` into ``out_dir/<name>/results.jsonl``, then redraw its report.

    Returns ``{"cases", "skipped", "ran", "errors", "time_s", "folder"}``.
    """
    folder = Path(out_dir) / config.name
    store = ResultStore(folder / "results.jsonl")
    have = latest(store.load())
    todo = [c for c in config.cases
            if c.hash not in have or (retry_errors and have[c.hash].get("status") != "ok")]
    skipped = len(config.cases) - len(todo)
    t0 = time.perf_counter()
    ran = errors = 0
    if todo:
        mod = config.module
        if backend is None or not getattr(mod, "DISTRIBUTE", True):
            if backend is not None and backend.name != "serial":
                log(f"{config.name}: kind {config.kind!r} runs in this process (it is not distributed)")
            backend = SerialBackend()
        work_cases = batches(config, todo)
        work = [[c.as_dict() for c in b] for b in work_cases]
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=config.name, unit="case", disable=not progress, leave=True,
                   file=sys.stderr, dynamic_ncols=True)
        backend.start()
        try:
            for i, rows in backend.map(config.kind, work):
                for c, row in zip(work_cases[i], rows):
                    store.append({"case": c.hash, "config": config.name, "kind": config.kind, "index": c.index,
                                  "params": c.as_dict(), **row})
                    ran += 1
                    errors += row["status"] != "ok"
                bar.update(len(rows))
                interrupts.raise_if_interrupted()
        finally:
            bar.close()
            backend.stop()
    elapsed = time.perf_counter() - t0
    write_report(config, folder, store)
    return {"cases": len(config.cases), "skipped": skipped, "ran": ran, "errors": errors, "time_s": elapsed,
            "folder": str(folder)}


def grid_rows(config: ExperimentConfig, rows: list[dict]) -> list[dict]:
    """The latest row of every case of the grid that has one, in grid order."""
    have = latest(rows)
    return [have[c.hash] for c in config.cases if c.hash in have]


def write_report(config: ExperimentConfig, folder: Path, store: ResultStore | None = None) -> list[Path]:
    """Draw ``table.md`` and the kind's figures from the rows (one complete set); returns the files."""
    store = store or ResultStore(folder / "results.jsonl")
    rows = grid_rows(config, store.load())
    ok = [r for r in rows if r["status"] == "ok"]
    body, figures = config.module.report(config, ok) if ok else ("No case has completed yet.\n", {})
    head = [f"# {config.name}", ""]
    if config.description:
        head += [config.description, ""]
    swept = ", ".join(f"{k} ({len(v)})" for k, v in config.grid.items() if len(v) > 1) or "none"
    fixed = ", ".join(f"{k} = {v[0]}" for k, v in config.grid.items() if len(v) == 1)
    head += [f"Kind `{config.kind}`; {len(config.cases)} cases ({len(ok)} done, "
             f"{sum(r['status'] != 'ok' for r in rows)} failed, {len(config.cases) - len(rows)} not run); "
             f"swept: {swept}" + (f"; fixed: {fixed}" if fixed else "") + ".",
             f"Config `{config.source}`; rows in `results.jsonl`; regenerate with "
             f"`jaxplan experiment run {config.source}`.", ""]
    if config.paper.source:
        head += [f"Paper reference: {config.paper.source}.", ""]
    head.append("")
    tail = []
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        tail += ["", "## Failed cases", ""]
        tail += [f"* `{r['case']}` {json.dumps(r['params'], sort_keys=True)}: {r['error']}" for r in bad]
    vers = {json.dumps(r.get("versions"), sort_keys=True) for r in ok}
    if len(vers) == 1:
        tail += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in json.loads(vers.pop()).items()) + "."]
    text = "\n".join(head) + body.rstrip() + "\n" + "\n".join(tail) + "\n"
    names = ["table.md", *figures]
    folder.mkdir(parents=True, exist_ok=True)
    with output_set([folder / n for n in names]) as out:
        write_text(out[folder / "table.md"], text)
        for n, writer in figures.items():
            writer(out[folder / n])
    return [folder / n for n in names]
