"""Conformal direct zigzag vs the projected bounding-box zigzag: simulated coverage (mm, mm²).

    .venv/bin/python experiments/wound_coverage.py [--width 0.5] [--out experiments/results]

Cases: the four wounds of the murine-back model; a wound region on each of the
paper's curved substrates (semi-ellipsoid 11:10:9, z = 0.5 cos(x + cos y),
origami hexagram), labelled as the points whose xy lies in a disc; and the
real scans in ../shared/data/wounds (skipped when absent). Both methods use
the same line_space (= width), point_space (Eq. 5), indentation (width / 2)
and the same coverage simulation (jaxplan.coverage). Writes
``wound_coverage.md`` (table) and ``wound_coverage.png`` (bar chart).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from jaxplan import surfaces
from jaxplan import wound as W
from jaxplan.cloud import PointCloud

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "wounds"


def labelled_disc(cloud: PointCloud, radius: float) -> PointCloud:
    lab = (np.hypot(cloud.points[:, 0], cloud.points[:, 1]) < radius).astype(int)
    return PointCloud(cloud.points, normals=cloud.normals, fields={"label": lab})


def cases():
    from jaxplan.murine import murine_back

    cloud, _ = murine_back(density=6.0, noise=0.02, seed=0)
    yield "murine-back", cloud
    yield "semi-ellipsoid", labelled_disc(surfaces.make_surface("semi-ellipsoid", density=25.0), 8.0)
    yield "cosine surface", labelled_disc(surfaces.make_surface("cosine", density=40.0), 4.5)
    yield "origami", labelled_disc(surfaces.make_surface("origami", density=40.0), 8.0)
    if DATA.is_dir():
        from jaxplan.io import load_cloud

        for f in sorted(DATA.glob("*.pcd")):
            yield f.stem, load_cloud(f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=float, default=0.5)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    a = ap.parse_args()
    rows = []
    for name, cloud in cases():
        t = time.perf_counter()
        plans = W.plan_wound(cloud, width=a.width)
        for p in plans:
            if p.skipped:
                continue
            b = W.plan_projection(p.wound, point_space=p.params.point_space, line_space=p.params.line_space,
                                  indentation=p.params.indentation, width=p.params.width)
            m, mb = p.metrics, b.metrics
            rows.append(dict(case=f"{name} #{p.wound.index}", area=m["area_mm2"], conformal=m["coverage"],
                             gap=m["gap_area_mm2"], over=m["overfill_area_mm2"], projection=mb["coverage"],
                             pgap=mb["gap_area_mm2"], pover=mb["overfill_area_mm2"],
                             cv=m["pass_spacing"].get("cv"), pcv=mb["pass_spacing"].get("cv"),
                             margin=m["min_indent_margin_mm"], pmargin=mb["min_indent_margin_mm"]))
            print(rows[-1], flush=True)
        print(f"{name}: {time.perf_counter() - t:.1f} s", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"Simulated coverage, filament width {a.width} mm, line_space = width, indentation = width/2, "
             "point_space from Eq. 5. S_d = wound surface area; coverage = S_e/S_d; gap = S_h; spacing CV = "
             "std/mean of the on-surface pass spacing; margin = min over waypoints of (signed distance to the "
             "outline - indentation), negative = outside the indented outline.", "",
             "| case | S_d mm² | conformal coverage | gap mm² | overfill mm² | spacing CV | margin mm | "
             "projection coverage | gap mm² | overfill mm² | spacing CV | margin mm |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    f = lambda v, d=3: "-" if v is None else f"{v:.{d}f}"
    for r in rows:
        lines.append(f"| {r['case']} | {r['area']:.1f} | {100 * r['conformal']:.2f}% | {r['gap']:.2f} | "
                     f"{r['over']:.2f} | {f(r['cv'], 2)} | {f(r['margin'])} | {100 * r['projection']:.2f}% | "
                     f"{r['pgap']:.2f} | {r['pover']:.2f} | {f(r['pcv'], 2)} | {f(r['pmargin'])} |")
    from jaxplan._atomic import write_text
    from jaxplan.wound_figures import plot_comparison

    write_text(out / "wound_coverage.md", "\n".join(lines) + "\n")
    plot_comparison(rows, out / "wound_coverage.png")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
