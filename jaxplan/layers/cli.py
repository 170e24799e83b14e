"""``jaxplan fill`` (the multi-layer fill of volumetric wounds) and ``jaxplan compare`` (a post-print scan
judged against a reference); lengths in mm.

    jaxplan fill SCAN [--labels SPEC] [--min-depth D] [--layer-height H] [--width W] [--line-space L]
                 [--alternate/--no-alternate] [--materials NAME:DEPTH,...] [--noise S] [--rim-width R]
                 [--no-figures] --out DIR
    jaxplan compare AFTER REFERENCE [--healthy FIELD] [--no-figures] --out DIR
"""

from __future__ import annotations

import io
import time

import numpy as np

from ..config import add_config_args, config_from_args
from ..argfiles import input_path, not_a_file, output_dir
from .config import LayersConfig


#: What ``fill --out DIR`` and ``compare --out DIR`` write there (:func:`jaxplan.layers.output.write_outputs`,
#: :func:`_run_compare`), for :mod:`jaxplan.argfiles`.
FILL_CONTENTS = ("wound_*.csv", "wound_*.ply", "wound_*.json", "wound_*.png", "skin.ply", "summary.json")
COMPARE_CONTENTS = ("deviations.csv", "compare.json", "compare.png")


def _run_fill(args) -> int:
    from .._atomic import check_destination, output_set
    from ..commands import check_millimetres
    from ..io import load_cloud
    from .output import table, write_outputs
    from .plan import plan_layers

    out = check_destination(args.out, "dir", flag="--out")
    cfg = config_from_args(LayersConfig, args).check()  # every option checked before the scan is read
    t0 = time.perf_counter()
    cloud = load_cloud(args.scan)
    check_millimetres(cloud.points, f"scan {args.scan}")
    result = plan_layers(cloud, labels=args.labels, config=cfg, progress=None)
    with output_set(out) as tmp:
        write_outputs(result, tmp.folder, figures=not args.no_figures,
                      extra=dict(scan=str(args.scan), labels=args.labels))
    print(table(result))
    n = sum(1 for w in result.wounds if w.skipped is None)
    print(f"wrote {n} multi-layer path(s) and skin.ply to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


def _run_compare(args) -> int:
    from .._atomic import check_destination, output_set, write_json, write_text
    from ..commands import check_millimetres
    from ..fill.result import finite
    from ..io import load_cloud
    from .compare import check_sizes, compare

    out = check_destination(args.out, "dir", flag="--out")
    after = load_cloud(args.after)
    reference = load_cloud(args.reference)
    check_sizes(after.n, reference.n, f"AFTER {args.after}", f"REFERENCE {args.reference}")
    check_millimetres(after.points, f"scan {args.after}")
    check_millimetres(reference.points, f"reference {args.reference}")
    res = compare(after, reference, healthy_field=args.healthy)
    buf = io.StringIO()
    buf.write("x,y,z,deviation\n")
    for p, d in zip(res["points"], res["deviation"]):
        buf.write(f"{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{d:.6f}\n")
    obj = dict(units="mm", after=str(args.after), reference=str(args.reference),
               transform_after_to_reference=np.asarray(res["T"]).tolist(), registration=res["registration"],
               deviation=res["stats"])
    with output_set(out) as tmp:
        write_text(tmp / "deviations.csv", buf.getvalue())
        write_json(tmp / "compare.json", finite(obj))
        if not args.no_figures:
            from .figures import plot_compare

            s = res["stats"]["all"]
            plot_compare(res["points"], res["deviation"], tmp / "compare.png",
                         f"deviation {s['mean_abs']:.2f} ± {s['std_abs']:.2f} mm (max {s['max_abs']:.2f})")
    s = res["stats"]
    for key, v in s.items():
        print(f"{key:>10}: {v['mean_abs']:.3f} ± {v['std_abs']:.3f} mm (max {v['max_abs']:.3f}, n {v['n_points']})")
    r = res["registration"]
    print(f"registered: rotation {r['rotation_deg']:.3f} deg, translation {r['translation_mm']:.3f} mm, "
          f"ICP rmse {r['rmse_mm']:.3f} mm; wrote {args.out}")
    return 0


def add_parser(subparsers) -> None:
    """Register ``fill`` and ``compare``."""
    p = subparsers.add_parser(
        "fill", help="multi-layer fill of volumetric wounds up to the rebuilt skin",
        description="Rebuild the healthy skin over each wound of a whole SCAN (thin-plate RBF from the rim), "
        "find the wounds (labels, colours, or their depth below the skin) and plan a conformal fill layer by "
        "layer up to the skin (paper Section 2.2.2). All lengths are millimetres.")
    input_path(p.add_argument("scan", help="a whole scan with healthy skin around the wounds"))
    not_a_file(p.add_argument("--labels", default=None,
                   help="which points are wound: FIELD, FIELD=1,3, 'red', 'color:R,G,B[:TOL]' (as jaxplan wound), "
                   "or 'depth' (deeper than --min-depth below the rebuilt skin; the default for a scan without "
                   "a 'label' field)"))
    add_config_args(p, LayersConfig)
    p.add_argument("--alternate", dest="alternate", action="store_true",
                   help="rotate the raster direction by 90 degrees between layers (the default)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    output_dir(p.add_argument("--out", required=True, help="output directory"), FILL_CONTENTS)
    p.set_defaults(func=_run_fill)

    c = subparsers.add_parser(
        "compare", help="judge a post-print scan against the rebuilt skin or the pre-op scan",
        description="Register AFTER to REFERENCE with open3d point-to-plane ICP (coarse to fine) and write "
        "per-point deviations (deviations.csv), a heatmap (compare.png) and statistics per wound "
        "(compare.json). All lengths are millimetres.")
    input_path(c.add_argument("after", help="the post-print scan"))
    input_path(c.add_argument("reference", help="the reference: skin.ply of jaxplan fill, or the pre-op scan"))
    not_a_file(c.add_argument("--healthy", default=None, metavar="FIELD",
                              help="register on the reference's healthy skin only (its points with FIELD = 0)"))
    c.add_argument("--no-figures", action="store_true", help="skip the PNG figure")
    output_dir(c.add_argument("--out", required=True, help="output directory"), COMPARE_CONTENTS)
    c.set_defaults(func=_run_compare)
