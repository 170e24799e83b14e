"""``jaxplan compare``: a post-print scan judged against a reference (the rebuilt skin or the pre-op scan), mm.

    jaxplan compare AFTER REFERENCE [--healthy FIELD] [--no-figures] --out DIR
"""

from __future__ import annotations

import io

import numpy as np

from .args import input_path, not_a_file, output_dir

#: What ``compare --out DIR`` writes there (:func:`_run_compare`), for the file checks of :mod:`jaxplan.cli.args`.
COMPARE_CONTENTS = ("deviations.csv", "compare.json", "compare.png")


def _run_compare(args) -> int:
    from .._atomic import check_destination, output_set, write_json, write_text
    from ..fill.result import finite
    from ..io import load_cloud
    from ..layers.compare import check_sizes, compare
    from .args import check_millimetres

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
            from ..layers.figures import plot_compare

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
    """Register ``compare``."""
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
