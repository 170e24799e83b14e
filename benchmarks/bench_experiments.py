"""One experiment config run serially and with ``--ray`` (a local Ray on this machine's cores), side by side.

    .venv/bin/python benchmarks/bench_experiments.py [CONFIG] [--num-cpus N]

Each run is a fresh ``jaxplan experiment run`` process into its own empty folder (its wall time
includes start-up: importing JAX, and for ``--ray`` starting Ray and its workers); an untimed serial run
first fills the persistent compile cache so that neither timed run compiles. The rows of the two runs
are checked to be equal (times and host aside). Default config: benchmarks/experiment_bench.toml
(4 cases of the wound kind, 2 per batch: serially two batched calls, on Ray two tasks at once).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
JAXPLAN = [sys.executable, "-m", "jaxplan"]


def run(config: str, out: Path, extra=()) -> float:
    t0 = time.perf_counter()
    subprocess.run([*JAXPLAN, "experiment", "run", config, "--out", str(out), "--quiet", *extra], check=True,
                   cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def rows(folder: Path):
    from jaxplan.experiments.runner import without_times

    (f,) = folder.glob("*/results.jsonl")
    out = []
    for line in f.read_text().splitlines():
        r = json.loads(line)
        out.append((r["case"], r["status"], json.dumps(without_times(r["metrics"]), sort_keys=True)))
    return sorted(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "benchmarks" / "experiment_bench.toml"))
    ap.add_argument("--num-cpus", type=int, default=os.cpu_count())
    a = ap.parse_args()
    os.environ.setdefault("JAXPLAN_CACHE_DIR", str(ROOT / ".jax-cache"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        warm = run(a.config, tmp / "warm")
        serial = run(a.config, tmp / "serial")
        ray = run(a.config, tmp / "ray", ["--ray", "--num-cpus", str(a.num_cpus)])
        same = rows(tmp / "serial") == rows(tmp / "ray")
    print(f"config {a.config}: warm-up {warm:.1f} s; serial {serial:.1f} s; --ray ({a.num_cpus} CPUs) {ray:.1f} s; "
          f"serial / ray = {serial / ray:.2f}; rows equal: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
