"""The one-layer fill: a conformal zigzag on the bed of every wound of a cloud (:mod:`jaxplan.fill`), lengths in mm.

    jaxplan fill CLOUD --layers 1 [--labels SPEC] [--point-space S|auto] [--line-space L]
                 [--indentation I] [--width W] [--direction X,Y,Z]
                 [--compare-projection] [--no-figures] --out DIR
    jaxplan wound CLOUD ...          (the alias: the same options and outputs, the command's name before issue 32)

writes, per wound k, ``DIR/wound_k.csv`` (the tool path, :mod:`jaxplan.toolpath`:
x,y,z,nx,ny,nz,layer,pass,stroke in path order), ``DIR/wound_k.ply`` (the same
path, edges along the printed segments), ``DIR/wound_k.json`` (area_mm2, coverage, gap_area_mm2,
overfill_area_mm2, n_waypoints, n_passes, line_space, point_space, time_s,
...), ``DIR/wound_k.png`` and ``DIR/summary.json``. :func:`run_one_layer` is what both command lines run.
"""

from __future__ import annotations

import time

import numpy as np

from ..config import FillConfig
from ..errors import JaxplanError, warn
from .args import add_config_args, config_from_args, input_path, not_a_file, output_dir

#: What ``--out DIR`` receives (:func:`jaxplan.fill.output.write_outputs`), for the file checks of
#: :mod:`jaxplan.cli.args`.
OUT_CONTENTS = ("wound_*.csv", "wound_*.ply", "wound_*.json", "wound_*.png", "summary.json")
#: The help line of the alias (``jaxplan --help`` lists it from :data:`jaxplan.cli.main.COMMANDS`).
ALIAS_HELP = "alias of `fill --layers 1`: one zigzag fill layer generated directly on each wound of a cloud"
#: The options of the one-layer fill besides the ``cli`` fields of :class:`~jaxplan.config.FillConfig`, with their
#: defaults (``fill`` refuses them without ``--layers 1``).
EXTRA_DEFAULTS = {"direction": None, "compare_projection": False}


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


def add_one_layer_args(p, skip=(), note_given: bool = False) -> None:
    """The one-layer fill's options: :class:`FillConfig`'s ``cli`` fields (less ``skip``, which the parser has
    already), ``--direction`` and ``--compare-projection``."""
    add_config_args(p, FillConfig, skip=skip, note_given=note_given)  # --width --line-space --point-space ...
    not_a_file(p.add_argument("--direction", default=None,
                              help="fixed pass direction X,Y,Z instead of the principal direction"))
    p.add_argument("--compare-projection", action="store_true",
                   help="also evaluate the naive projected bounding-box zigzag for each wound")


def _compare_projection(W, plans, cfg) -> list[dict]:
    """``--compare-projection``: the projected bounding-box zigzag of each wound beside its conformal fill."""
    rows = []
    for i, p in enumerate(plans):  # the results are frozen: each plan replaced by its copy with the metric
        if p.skipped:
            continue
        b = W.plan_projection(p.wound, point_space=p.params.point_space, line_space=p.params.line_space,
                              indentation=p.params.indentation, width=p.params.width, config=cfg)
        plans[i] = p = p.with_metrics(projection={k: b.metrics.get(k) for k in (
            "coverage", "gap_area_mm2", "overfill_area_mm2", "n_waypoints", "pass_spacing")})
        rows.append(dict(wound=p.wound.index, conformal=p.metrics["coverage"], projection=b.metrics["coverage"]))
    return rows


def run_one_layer(args, cloud_path: str) -> int:
    """Plan and write the one-layer fill of every wound of the cloud file ``cloud_path``; the exit code.

    ``args``: the parsed options of :func:`add_one_layer_args` plus ``labels``, ``no_figures`` and ``out``.
    """
    from .. import fill as W
    from .._atomic import check_destination, output_set
    from ..io import load_cloud
    from .args import check_millimetres

    out = check_destination(args.out, "dir", flag="--out")
    direction = _direction(args.direction)
    cfg = config_from_args(FillConfig, args)  # every option checked before the cloud is read
    t0 = time.perf_counter()
    cloud = load_cloud(cloud_path)
    check_millimetres(cloud.points, f"cloud {cloud_path}")
    wounds, ignored = W.select_wounds(cloud, labels=args.labels, connect=cfg.connect, direction=direction,
                                      config=cfg)
    plans = W.plan_wounds(wounds, progress=None, config=cfg)
    extra = dict(cloud=str(cloud_path), labels=args.labels, ignored_parts=ignored)
    if args.compare_projection:
        extra["projection_comparison"] = _compare_projection(W, plans, cfg)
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


def cmd_wound(args) -> int:
    """``jaxplan wound CLOUD ...``: :func:`run_one_layer`, as ``jaxplan fill CLOUD --layers 1 ...`` runs it."""
    return run_one_layer(args, args.cloud)


def add_parser(subparsers) -> None:
    """Register ``wound``, the alias of ``fill --layers 1`` (its options, defaults and outputs as before)."""
    p = subparsers.add_parser(
        "wound",
        help=ALIAS_HELP,
        description="Alias of `jaxplan fill CLOUD --layers 1`. Plan a conformal zigzag fill (paper Section 2.2.1) "
        "for every wound in CLOUD. All lengths are millimetres.",
    )
    input_path(p.add_argument("cloud", help="point cloud: wound-only, labelled (a 'label' field), or a whole scan "
                              "with --labels"))
    not_a_file(p.add_argument("--labels", default=None,
                              help="which points are wound: FIELD (per-point field > 0, default 'label' when "
                              "present), FIELD=1,3 (those values), 'red' (reddish points), 'color:R,G,B[:TOL]', "
                              "or 'all'"))
    add_one_layer_args(p)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    output_dir(p.add_argument("--out", required=True, help="output directory"), OUT_CONTENTS)
    p.set_defaults(func=cmd_wound)
