"""Regenerate the paper's step-size study (Fig. 5d-f, Table 1): J and time against stp.

For each paper surface (semi-ellipsoid, cosine, origami) a zigzag is mapped
conformally at a range of step lengths around the Eq. (5) value; the overall
deviation J = J_d + J_a and the planning time per path are recorded and
plotted, with the Eq. (5) step marked. Outputs (under ``--out``, default
``experiments/results``): ``stp_study.md`` (a table like the paper's Table 1),
``stp_study.json`` and ``stp_study.png``.

Run: ``.venv/bin/python experiments/stp_study.py [--quick]``. Lengths in mm.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jaxplan  # noqa: E402
from jaxplan import _atomic, patterns, planner, surfaces  # noqa: E402


def study(name: str, factors, reps: int = 3, log=print) -> dict:
    cloud = surfaces.make_surface(name)
    density = cloud.density()
    s5 = planner.auto_stp(density)
    uv = patterns.zigzag(1.5, 10.0, 10.0)
    rows = []
    for f in factors:
        stp = s5 * f
        index = planner.SurfaceIndex.build(cloud, stp)
        jaxplan.map_path(index, uv, stp=stp)  # compile / warm up
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            path = jaxplan.map_path(index, uv, stp=stp)
            times.append(time.perf_counter() - t0)
        m = path.metrics
        rows.append({"stp": stp, "factor": f, "J_d": m["J_d"], "J_a": m["J_a"], "J": m["J"],
                     "n_waypoints": m["n_waypoints"], "time_s": float(np.median(times))})
        log(f"  {name:15s} stp {stp:.3f} mm (x{f:.2f}): J {m['J']:.4f} (J_a {m['J_a']:.4f}), "
            f"{m['n_waypoints']} waypoints, {np.median(times) * 1e3:.0f} ms")
    return {"surface": name, "density_per_mm2": density, "density_per_cm2": density * 100, "eq5_stp": s5,
            "rows": rows}


def plot(results, filename):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(4.5 * len(results), 3.8), squeeze=False)
    for ax, res in zip(axes[0], results):
        s = [r["stp"] for r in res["rows"]]
        ax.plot(s, [r["J"] for r in res["rows"]], "o-", color="tab:red", label="J = J_d + J_a")
        ax.plot(s, [r["J_a"] for r in res["rows"]], "s--", color="tab:orange", label="J_a")
        ax.set_xlabel("stp (mm)")
        ax.set_ylabel("overall deviation J")
        ax.axvline(res["eq5_stp"], color="0.4", ls=":", label="Eq. (5)")
        ax2 = ax.twinx()
        ax2.plot(s, [r["time_s"] * 1e3 for r in res["rows"]], "^-", color="tab:blue", label="time")
        ax2.set_ylabel("time per path (ms)", color="tab:blue")
        ax.set_title(f"{res['surface']} ({res['density_per_mm2']:.0f} pts/mm²)")
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    with _atomic.atomic_path(filename) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument("--quick", action="store_true", help="one surface, three steps")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = ["semi-ellipsoid"] if args.quick else ["semi-ellipsoid", "cosine", "origami"]
    factors = [0.6, 1.0, 1.6] if args.quick else [0.5, 0.7, 1.0, 1.4, 2.0]
    results = [study(n, factors, reps=1 if args.quick else 3) for n in names]
    lines = ["| surface | density (cm⁻²) | Eq. (5) stp (mm) | J at Eq. (5) stp | time per path (s) |", "|---|---|---|---|---|"]
    for res in results:
        at = min(res["rows"], key=lambda r: abs(r["factor"] - 1.0))
        lines.append(f"| {res['surface']} | {res['density_per_cm2']:.2g} | {res['eq5_stp']:.3f} | {at['J']:.4f} | "
                     f"{at['time_s']:.3f} |")
    lines.append("\nPaper (Table 1): ellipsoid 1.5e4 cm⁻², 1.30 mm, J 0.0249, 2.36 s; mathematical 1.1e5, 0.210, "
                 "0.00942, 2.45 s; origami 1.8e5, 0.110, 0.00364, 6.25 s.")
    _atomic.write_text(out / "stp_study.md", "\n".join(lines) + "\n")
    _atomic.write_json(out / "stp_study.json", results)
    plot(results, out / "stp_study.png")
    print("\n".join(lines))
    print(f"written: {out / 'stp_study.md'}, {out / 'stp_study.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
