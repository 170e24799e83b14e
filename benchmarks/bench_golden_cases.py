"""Warm time of the golden cases in the checkout this runs in (lengths mm, times s).

The cases of ``tests/golden/record.py``: the demo's six mappings on the semi-ellipsoid, the murine-back
fill (4 wounds, width 0.5 mm) and the arm phantom's fill (2 wounds, width 0.5 mm). After one warm-up
call each (compilation, caches) every case runs ``--repeat`` times and the fastest is printed. For an
A/B of two versions run it in both checkouts, one after the other in one shell command:

    (cd OLD && .venv/bin/python benchmarks/bench_golden_cases.py --tag before)
    (cd NEW && .venv/bin/python benchmarks/bench_golden_cases.py --tag after)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "golden"))
import record  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="this")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    from jaxplan import fill as W
    from jaxplan.io import load_cloud
    from jaxplan.murine import murine_back

    cloud, _ = murine_back(density=6.0, noise=0.02, seed=0)
    jobs = {"mapping (6 paths)": lambda: list(record._mapping_cases()),
            "murine fill (4 wounds)": lambda: W.plan_wound(cloud, width=0.5, progress=False)}
    scan = record.DATA / "arm-phantom-2-wounds.pcd"
    if scan.exists():
        arm = load_cloud(scan)
        jobs["arm scan fill (2 wounds)"] = lambda: W.plan_wound(arm, width=0.5, progress=False)
    for f in jobs.values():
        f()
    for name, f in jobs.items():
        best = float("inf")
        for _ in range(args.repeat):
            t = time.perf_counter()
            f()
            best = min(best, time.perf_counter() - t)
        print(f"{args.tag}\t{name}\t{best:.3f}", flush=True)


if __name__ == "__main__":
    main()
