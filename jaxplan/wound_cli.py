"""``jaxplan wound``: zigzag coverage paths for every wound of a cloud (lengths in mm).

    jaxplan wound CLOUD [--labels SPEC] [--point-space S|auto] [--line-space L]
                  [--indentation I] [--width W] [--direction X,Y,Z]
                  [--compare-projection] [--no-figures] --out DIR

writes, per wound k, ``DIR/wound_k.csv`` (the tool path, :mod:`jaxplan.toolpath`:
x,y,z,nx,ny,nz,layer,pass,stroke in path order), ``DIR/wound_k.ply`` (the same
path, edges along the printed segments), ``DIR/wound_k.json`` (area_mm2, coverage, gap_area_mm2,
overfill_area_mm2, n_waypoints, n_passes, line_space, point_space, time_s,
...), ``DIR/wound_k.png`` and ``DIR/summary.json``.
"""

from __future__ import annotations

import time

import numpy as np

from .argfiles import input_path, not_a_file, output_dir
from .config import FillConfig, add_config_args, config_from_args
from .errors import JaxplanError, warn

#: What ``--out DIR`` receives (:func:`jaxplan.fill.output.write_outputs`), for :mod:`jaxplan.argfiles`.
OUT_CONTENTS = ("wound_*.csv", "wound_*.ply", "wound_*.json", "wound_*.png", "summary.json")


def _direction(text):
    if text is None:
        return None
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise JaxplanError(f"--direction must be X,Y,Z (three numbers), got {text!r}") from None
    if len(v) != 3 or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise JaxplanError(f"--direction must be a non-zero X,Y,Z vector, got {text!r}")
    return np.asarray(v)


def _run(args) -> int:
    from . import fill as W
    from ._atomic import check_destination, output_set
    from .commands import check_millimetres
    from .io import load_cloud

    out = check_destination(args.out, "dir", flag="--out")
    direction = _direction(args.direction)
    cfg = config_from_args(FillConfig, args)  # every option checked before the cloud is read
    t0 = time.perf_counter()
    cloud = load_cloud(args.cloud)
    check_millimetres(cloud.points, f"cloud {args.cloud}")
    wounds, ignored = W.select_wounds(cloud, labels=args.labels, connect=cfg.connect, direction=direction,
                                      config=cfg)
    plans = W.plan_wounds(wounds, progress=None, config=cfg)
    extra = dict(cloud=str(args.cloud), labels=args.labels, ignored_parts=ignored)
    if args.compare_projection:
        rows = []
        for i, p in enumerate(plans):
            if p.skipped:
                continue
            b = W.plan_projection(p.wound, point_space=p.params.point_space, line_space=p.params.line_space,
                                  indentation=p.params.indentation, width=p.params.width, config=cfg)
            plans[i] = p = p.with_metrics(projection={k: b.metrics.get(k) for k in (
                "coverage", "gap_area_mm2", "overfill_area_mm2", "n_waypoints", "pass_spacing")})
            rows.append(dict(wound=p.wound.index, conformal=p.metrics["coverage"], projection=b.metrics["coverage"]))
        extra["projection_comparison"] = rows
    for i, p in enumerate(plans):  # a sparse cloud forced a long automatic step and the zigzag fell apart: say so
        expected = 1 + bool(cfg.perimeter)
        if p.skipped or (p.metrics.get("n_strokes") or 0) <= expected:
            continue
        for warning in getattr(p.params, "warnings", None) or ():
            warning += f" (this fill has {p.metrics['n_strokes']} strokes, {expected} expected)"
            warn(f"wound {p.wound.index}: {warning}")
            plans[i] = p = p.with_metrics(warnings=[*(p.metrics.get("warnings") or []), warning])
    with output_set(out) as tmp:
        W.write_outputs(plans, tmp.folder, figures=not args.no_figures, extra=extra)
    print(W.table(plans))
    print(f"wrote {sum(1 for p in plans if not p.skipped)} path(s) to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``wound`` subcommand."""
    p = subparsers.add_parser(
        "wound",
        help="zigzag fill paths generated directly on each wound of a cloud",
        description="Plan a conformal zigzag fill (paper Section 2.2.1) for every wound in CLOUD. "
        "All lengths are millimetres.",
    )
    input_path(p.add_argument("cloud", help="point cloud: wound-only, labelled (a 'label' field), or a whole scan "
                              "with --labels"))
    not_a_file(p.add_argument("--labels", default=None,
                              help="which points are wound: FIELD (per-point field > 0, default 'label' when "
                              "present), FIELD=1,3 (those values), 'red' (reddish points), 'color:R,G,B[:TOL]', "
                              "or 'all'"))
    add_config_args(p, FillConfig)  # --width --line-space --point-space --indentation --no-perimeter --connect
    not_a_file(p.add_argument("--direction", default=None,
                              help="fixed pass direction X,Y,Z instead of the principal direction"))
    p.add_argument("--compare-projection", action="store_true",
                   help="also evaluate the naive projected bounding-box zigzag for each wound")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    output_dir(p.add_argument("--out", required=True, help="output directory"), OUT_CONTENTS)
    p.set_defaults(func=_run)
