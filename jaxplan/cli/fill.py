"""``jaxplan fill`` (the multi-layer fill of volumetric wounds) and ``jaxplan compare`` (a post-print scan
judged against a reference); lengths in mm.

    jaxplan fill SCAN [--labels SPEC] [--min-depth D] [--layer-height H] [--width W] [--line-space L]
                 [--alternate/--no-alternate] [--materials NAME:DEPTH,...] [--noise S] [--rim-width R]
                 [--no-figures] --out DIR
    jaxplan compare AFTER REFERENCE [--healthy FIELD] [--no-figures] --out DIR
    jaxplan simulate PLAN_DIR --layers 1-K --out SCAN.ply [--bead levelled|rigid|parabolic] [--flow F]
                 [--clog X,Y,R,F] [--move TX,TY,TZ,RX,RY,RZ] [--noise S] [--density D] [--seed N] [--preop FILE]
    jaxplan replan SCAN PLAN_DIR --after-layer K --out DIR [--wound N] [--preop FILE] [--no-figures]
"""

from __future__ import annotations

import time

from ..layers.config import LayersConfig
from .args import add_config_args, config_from_args, input_path, not_a_file, output_dir

#: What ``fill --out DIR`` writes there (:func:`jaxplan.layers.output.write_outputs`; with ``--layers 1``
#: :func:`jaxplan.fill.output.write_outputs`), for the file checks of :mod:`jaxplan.cli.args`.
FILL_CONTENTS = ("wound_*.csv", "wound_*.ply", "wound_*.json", "wound_*.png", "skin.ply", "summary.json")


def _run_fill(args) -> int:
    from .._atomic import check_destination, output_set
    from ..io import load_cloud
    from ..layers.output import table, write_outputs
    from ..layers.plan import plan_layers
    from .args import check_millimetres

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



def add_parser(subparsers) -> None:
    """Register ``fill``."""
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
