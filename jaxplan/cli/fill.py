"""``jaxplan fill``: fill the wounds of a scan, layer by layer up to the rebuilt skin (:mod:`jaxplan.layers`), or
with ``--layers 1`` one zigzag layer on each wound's bed (:mod:`jaxplan.fill`, :mod:`jaxplan.cli.wound`); mm.

    jaxplan fill SCAN [--labels SPEC] [--min-depth D] [--layer-height H] [--width W] [--line-space L]
                 [--alternate/--no-alternate] [--materials NAME:DEPTH,...] [--noise S] [--rim-width R]
                 [--bead MODEL] [--no-figures] --out DIR
    jaxplan fill CLOUD --layers 1 [--labels SPEC] [--width W] [--line-space L] [--point-space S|auto]
                 [--indentation I] [--no-perimeter] [--connect R] [--direction X,Y,Z] [--compare-projection]
                 [--no-figures] --out DIR

``--layers 1`` writes what ``jaxplan wound`` (its alias) writes, with its defaults: ``--width`` is then the
one-layer fill's (:class:`~jaxplan.config.FillConfig`, 0.18 mm) unless given. The options of one kind of fill
given to the other are refused (exit 2), so that none is silently ignored.
"""

from __future__ import annotations

import dataclasses
import time

from ..config import FillConfig
from ..errors import JaxplanError
from ..layers.config import LayersConfig
from .args import NotedAction, add_config_args, config_from_args, given, input_path, not_a_file, output_dir
from .wound import EXTRA_DEFAULTS, add_one_layer_args, run_one_layer

#: What ``fill --out DIR`` writes there (:func:`jaxplan.layers.output.write_outputs`; with ``--layers 1``
#: :func:`jaxplan.fill.output.write_outputs`), for the file checks of :mod:`jaxplan.cli.args`.
FILL_CONTENTS = ("wound_*.csv", "wound_*.ply", "wound_*.json", "wound_*.png", "skin.ply", "summary.json")


#: The options ``fill`` shares with the one-layer fill (:class:`FillConfig`): the rest of either kind's are its own.
SHARED = ("width", "line_space")


def _cli_fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.metadata.get("cli")]


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _one_layer_args(args) -> None:
    """``--layers 1``: refuse the multi-layer fill's own options; the shared ones not given take the one-layer
    fill's defaults."""
    mine = given(args)
    for name in _cli_fields(LayersConfig):
        if name in mine and name not in SHARED:
            flag = _flag(name) if name != "alternate" else "--alternate/--no-alternate"
            raise JaxplanError(f"{flag} belongs to the multi-layer fill: not with --layers 1 (one layer on the bed)")
    if args.labels == "depth":
        raise JaxplanError("--labels depth finds wounds below the rebuilt skin of the multi-layer fill: not with "
                           "--layers 1; give FIELD, FIELD=1,3, 'red', 'color:R,G,B[:TOL]' or 'all'")
    for name in SHARED:
        if name not in mine:
            setattr(args, name, getattr(FillConfig(), name))


def _refuse_one_layer_args(args) -> None:
    """The multi-layer fill: the one-layer fill's own options are refused (they would be ignored)."""
    mine = given(args)
    for name in _cli_fields(FillConfig):
        if name in mine and name not in SHARED:
            flag = "--no-perimeter" if name == "perimeter" else _flag(name)
            raise JaxplanError(f"{flag} belongs to the one-layer fill: give --layers 1 with it")
    for name, default in EXTRA_DEFAULTS.items():
        if getattr(args, name) != default:
            raise JaxplanError(f"{_flag(name)} belongs to the one-layer fill: give --layers 1 with it")


def cmd_fill(args) -> int:
    """``jaxplan fill``: :func:`run_one_layer` with ``--layers 1``, else the multi-layer fill."""
    if args.layers == "1":
        _one_layer_args(args)
        return run_one_layer(args, args.scan)
    _refuse_one_layer_args(args)
    return _run_layers(args)


def _run_layers(args) -> int:
    from .._atomic import check_destination, output_set
    from ..io import load_cloud
    from ..layers.output import table, write_outputs
    from ..layers.plan import plan_layers
    from .args import check_millimetres

    out = check_destination(args.out, "dir", flag="--out")
    cfg = config_from_args(LayersConfig, args)  # every option checked (when built) before the scan is read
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
        "fill", help="fill wounds: layer by layer up to the rebuilt skin, or one layer on the bed (--layers 1)",
        description="Rebuild the healthy skin over each wound of a whole SCAN (thin-plate RBF from the rim), "
        "find the wounds (labels, colours, or their depth below the skin) and plan a conformal fill layer by "
        "layer up to the skin (paper Section 2.2.2). With --layers 1: one conformal zigzag layer on the bed of "
        "every wound of a cloud (paper Section 2.2.1), what `jaxplan wound` writes. All lengths are millimetres.")
    input_path(p.add_argument("scan", help="a whole scan with healthy skin around the wounds (with --layers 1: "
                              "any cloud, as for jaxplan wound)"))
    not_a_file(p.add_argument("--labels", default=None,
                   help="which points are wound: FIELD, FIELD=1,3, 'red', 'color:R,G,B[:TOL]' (as jaxplan wound), "
                   "or 'depth' (deeper than --min-depth below the rebuilt skin; the default for a scan without "
                   "a 'label' field)"))
    p.add_argument("--layers", choices=("all", "1"), default="all",
                   help="all: layer by layer up to the rebuilt skin (default); 1: one zigzag layer on each wound's "
                   "bed (jaxplan.fill; the output of jaxplan wound, --width then defaulting to "
                   f"{FillConfig().width:g} mm)")
    add_config_args(p, LayersConfig, note_given=True)
    p.add_argument("--alternate", dest="alternate", action=NotedAction, nargs=0, const=True,
                   help="rotate the raster direction by 90 degrees between layers (the default)")
    one = p.add_argument_group("one layer on the bed (--layers 1 only; as jaxplan wound)")
    add_one_layer_args(one, skip=SHARED, note_given=True)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    output_dir(p.add_argument("--out", required=True, help="output directory"), FILL_CONTENTS)
    p.set_defaults(func=cmd_fill)
