"""Cold start of the ``jaxplan`` command: wall time of whole processes, side by side in one run.

Each process is a fresh interpreter (what a user at the command line waits for). Cases:

* ``jaxplan --help``;
* ``jaxplan map CLOUD.ply --pattern zigzag --out ...`` on a semi-ellipsoid written once to PLY, on a warm
  compile cache, with the saved kernels of :mod:`jaxplan.aot` (``aot``) and without them (``JAXPLAN_AOT=off``:
  JAX's compilation cache only, the start-up before ``jaxplan.aot``).

With ``--new-size D1,D2,...`` it measures instead the first ``jaxplan map`` on a cloud of a size never seen before
with the rest of the compile cache warm (issue 30): a cache is warmed once by ``jaxplan map`` on the 20 points/mm²
semi-ellipsoid (run twice); then for each density ``D`` the semi-ellipsoid at ``D`` points/mm² is mapped twice, on a fresh copy
of that warm cache (the first run compiles what that size needs that the cache lacks, the second finds it).

With ``--baseline CHECKOUT`` the same commands also run with another checkout's ``.venv/bin/jaxplan`` (for
example main before a change), interleaved with this one, so that a busy machine slows both alike. Each
command runs once to warm the caches, then ``--repeat`` times; the table gives the median and the fastest.
Then ``python -X importtime`` of one ``jaxplan map`` gives the import time of the big libraries.

    python benchmarks/bench_cold_start.py [--repeat 5] [--baseline /path/to/old/checkout] [--out FILE.md]
    python benchmarks/bench_cold_start.py --new-size 23.7,31.3,37.1 [--baseline ...] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import machine, publish, table  # noqa: E402

HERE = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"bench_cold_start: {' '.join(cmd)} failed: {proc.stderr.strip()[-400:]}")
    return dt


def _imports(jaxplan_bin: str, args: list[str], env: dict) -> dict[str, float]:
    """Cumulative import time (s) of the big libraries in one ``jaxplan`` process (``-X importtime``)."""
    python = str(Path(jaxplan_bin).with_name("python"))
    code = "import sys; from jaxplan.cli.main import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run([python, "-X", "importtime", "-c", code, *args], env=env, capture_output=True, text=True)
    top = {}
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cum, name = (x.strip() for x in line[len("import time:"):].split("|"))
        if cum.isdigit() and name in ("jax", "open3d", "scipy", "matplotlib", "torch", "jaxplan", "numpy"):
            top[name] = max(top.get(name, 0.0), int(cum) / 1e6)
    return top


def new_sizes(tools: dict[str, str], densities: list[float], env: dict, out: str | None) -> None:
    """The first and second ``jaxplan map`` on a semi-ellipsoid at each density, on a copy of a warm cache."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make = lambda d: tmp / f"semi-ellipsoid-{d:g}.ply"
        for d in [20.0, *densities]:
            subprocess.run([tools["this"], "surface", "semi-ellipsoid", "--density", f"{d:g}", "--out", str(make(d))],
                           env=dict(env, JAXPLAN_CACHE_DIR="off"), check=True, stdout=subprocess.DEVNULL)
        mapping = lambda d: ["map", str(make(d)), "--pattern", "zigzag", "--out", str(tmp / "path.csv")]
        warm = {}
        for who, tool in tools.items():  # one warm cache per checkout: everything but the new sizes
            warm[who] = tmp / f"warm-{who}"
            for _ in range(2):  # twice: before jaxplan.aot compiled the module it had just exported as later runs do,
                _run([tool, *mapping(20.0)], dict(env, JAXPLAN_CACHE_DIR=str(warm[who])))  # the 2nd compiled again
        for d in densities:
            for who, tool in tools.items():  # interleaved
                cache = tmp / f"cache-{who}-{d:g}"
                shutil.copytree(warm[who], cache)
                e = dict(env, JAXPLAN_CACHE_DIR=str(cache))
                first, second = _run([tool, *mapping(d)], e), _run([tool, *mapping(d)], e)
                rows.append([who, f"{d:g}", f"{first:.2f}", f"{second:.2f}"])
                shutil.rmtree(cache)
    lines = ["# The first `jaxplan map` on a cloud of a new size, the rest of the cache warm", "", machine(),
             "`jaxplan map semi-ellipsoid-D.ply --pattern zigzag` (PLY written by `jaxplan surface semi-ellipsoid "
             "--density D`), on a copy of a cache warmed by the same command at 20 points/mm²; wall seconds.", ""]
    lines += table(["checkout", "points/mm²", "first run s", "second run s"], "lrrr", rows)
    publish("\n".join(lines), out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline", default=None, help="another checkout whose .venv/bin/jaxplan runs beside this one")
    ap.add_argument("--out", default=None)
    ap.add_argument("--new-size", default=None, help="densities (points/mm², comma-separated): see the module doc")
    args = ap.parse_args()

    cache = os.environ.get("JAXPLAN_CACHE_DIR") or str(HERE / ".jax-cache")
    env = dict(os.environ, JAXPLAN_CACHE_DIR=cache)
    tools = {"this": str(HERE / ".venv" / "bin" / "jaxplan")}
    if args.baseline:
        tools["baseline"] = str(Path(args.baseline).resolve() / ".venv" / "bin" / "jaxplan")
    if args.new_size:
        return new_sizes(tools, [float(d) for d in args.new_size.split(",")], env, args.out)
    with tempfile.TemporaryDirectory() as tmp:
        cloud = Path(tmp) / "semi-ellipsoid.ply"
        subprocess.run([tools["this"], "surface", "semi-ellipsoid", "--density", "20", "--out", str(cloud)],
                       env=env, check=True, stdout=subprocess.DEVNULL)
        mapping = ["map", str(cloud), "--pattern", "zigzag", "--out", str(Path(tmp) / "path.csv")]
        cases = []  # (label, command, env)
        for who, tool in tools.items():
            cases.append((f"{who}: jaxplan --help", [tool, "--help"], env))
            if who == "this":
                cases.append((f"{who}: jaxplan map (compile cache, no saved kernels)", [tool, *mapping],
                              dict(env, JAXPLAN_AOT="off")))
                cases.append((f"{who}: jaxplan map (compile cache + saved kernels)", [tool, *mapping], env))
            else:
                cases.append((f"{who}: jaxplan map (compile cache)", [tool, *mapping], env))
        for _, cmd, e in cases:  # warm every cache
            _run(cmd, e)
        times = {label: [] for label, _, _ in cases}
        for _ in range(args.repeat):  # interleaved: a busy machine slows every case alike
            for label, cmd, e in cases:
                times[label].append(_run(cmd, e))
        imports = {who: _imports(tool, mapping, env) for who, tool in tools.items()}

    rows = [[label, f"{statistics.median(t):.2f}", f"{min(t):.2f}"] for label, t in times.items()]
    lines = ["# Cold start: whole `jaxplan` processes", "", machine(),
             f"{args.repeat} interleaved runs after one warm-up each; wall seconds.", ""]
    lines += table(["command", "median s", "fastest s"], "lrr", rows)
    lines += ["", "Import time (cumulative, s) of the big libraries in one `jaxplan map` (`python -X importtime`):", ""]
    libs = ["jax", "numpy", "scipy", "open3d", "matplotlib", "torch"]
    lines += table(["checkout"] + libs, "l" + "r" * len(libs),
                   [[who] + [f"{imports[who][m]:.2f}" if m in imports[who] else "-" for m in libs] for who in tools])
    publish("\n".join(lines), args.out)


if __name__ == "__main__":
    main()
