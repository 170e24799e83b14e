"""Typed settings of the planner: one frozen dataclass per job, one source of defaults (lengths in mm).

Every tunable of the wound fill is a field of :class:`FillConfig` (and of the
surface mapping, :class:`MapConfig`), with its unit, default and help text in
the field's metadata. The command line is generated from these fields
(:func:`jaxplan.cli.args.add_config_args`, :func:`jaxplan.cli.args.config_from_args`), so that a default
cannot differ between the API, the CLI and the docs. Code that wants other settings
builds a config (``FillConfig(width=0.5)``, ``cfg.replace(step_min_rows=8)``)
and passes it; nothing assigns module globals.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields

from .errors import JaxplanError


def option(default, unit: str, help: str, cli: bool | str = False, choices=None, off: str | None = None,
         file: str | None = None):
    """A config field: ``default``, its ``unit`` and ``help``; ``cli`` fields become command-line options
    (``cli=True``: ``--NAME``; a string: that flag, e.g. ``"--speed"`` for ``speed_mm_s``; ``off``: the help of
    ``--no-NAME`` for a flag that is on by default; ``file="input"``: the option names a file that is read,
    :mod:`jaxplan.cli.args`)."""
    return field(default=default, metadata=dict(unit=unit, help=help, cli=cli, choices=choices, off=off, file=file))


class ConfigBase:
    """Shared methods of the frozen configs."""

    def replace(self, **changes):
        """A copy with ``changes`` (unknown names raise :class:`JaxplanError`)."""
        names = {f.name for f in fields(self)}
        bad = sorted(set(changes) - names)
        if bad:
            raise JaxplanError(f"{type(self).__name__} has no setting {', '.join(bad)}")
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)  # type: ignore[call-overload]  # every subclass is a dataclass


@dataclass(frozen=True)
class FillConfig(ConfigBase):
    """Every setting of the wound fill (:func:`jaxplan.fill.plan.plan_wounds`), with its unit and default.

    The first group is what a user chooses (command-line options of
    ``jaxplan wound``); the rest are the tuned constants of the stages, each
    with the measurement that chose it.
    """

    # ---- what a user chooses
    width: float = option(0.18, "mm", "filament width", cli=True)  # 0.18: the paper's dense fills (Section 3.4)
    line_space: float | None = option(None, "mm", "spacing between passes (default: the width)", cli=True)
    point_space: float | str = option("auto", "mm", "step along the passes, or 'auto' (Eq. 5)", cli=True)
    indentation: float | None = option(None, "mm", "inward offset of the outline (default: width/2)", cli=True)
    perimeter: bool = option(True, "", "print a closed loop along the indented outline before the zigzag", cli=True,
                             off="no closed loop along the indented outline before the zigzag (pure zigzag, as in "
                             "the paper)")
    connect: float | None = option(None, "mm", "radius for splitting a wound-only cloud into wounds "
                                   "(default: connect_pitches point spacings)", cli=True)
    min_points: int = option(30, "points", "fewest points of a connected part that counts as a wound "
                             "(smaller parts are scanner speckle)")
    # ---- wound selection and parameter rules
    connect_pitches: float = option(2.5, "sampling pitches", "default connectivity radius of a wound-only cloud")
    inside_tol: float = option(0.02, "filament widths", "tolerance of 'inside the indented outline'")
    auto_steps_per_line: float = option(1.6, "line spacings", "largest automatic point_space: longer chords over a "
                                        "curved wound cut corners between passes")
    auto_min_steps: float = option(5.0 / 3.0, "kernel minimum steps", "smallest automatic point_space, in multiples "
                                   "of the kernel's smallest step (kernels.walk.min_step), where walks start to die")
    # ---- the distance field behind the passes
    field_method: str = option("sweep", "", "distance field solver: 'sweep' (fast sweeping on the height "
                               "map, all wounds in one call) or 'heat' (potpourri3d's heat method)",
                               choices=("sweep", "heat"))
    field_smooth_cells: float = option(0.5, "raster cells of s/2", "Gaussian blur of the height map behind the field "
                                       "(more blur: smoother level sets on a noisy scan, less of the wound followed)")
    field_stride: int = option(1, "raster cells", "cells of s/2 per node of the field's raster (2: a coarser, "
                               "cheaper field)")
    field_round_cells: float = option(0.0, "raster cells", "Gaussian blur of the swept field itself (0: none; a blur "
                                      "rounds the level sets' corners)")
    field_nodes_per_call: int = option(1 << 18, "raster nodes", "nodes per call of the sweeping solver (a call's "
                                       "rasters sized to stay in the CPU's cache)")
    field_pad: int = option(16, "raster nodes", "rasters are padded to multiples of this per side")
    # ---- the step kernel's batches
    step_chunk_rows: int = option(512, "rows", "rows of one step-kernel call (larger sets run as several calls)")
    step_min_rows: int = option(64, "rows", "fewest rows a call is padded to (each extra shape is one more "
                                "compile in a fresh process; a long loop over single wounds may use 8)")
    # ---- seeds and passes
    pass_inset: float = option(0.125, "filament widths", "with a perimeter, passes stop this much deeper inside "
                               "the indented outline")
    max_turn_deg: float = option(75.0, "degrees", "largest angle between a pass step and the pass's start "
                                 "heading; a steeper step ends the walk of that pass half")
    level_corrections: int = option(0, "kernel calls", "extra calls per pass step that re-aim its turn at the "
                                    "level set (each one more kernel call per step)")
    densify: int = option(1, "points per chord", "waypoints inserted on the level set between walked waypoints")
    hairpin_deg: float = option(120.0, "degrees", "a pass waypoint where the pass turns back by more is dropped")
    # ---- strokes
    subdiv: int = option(8, "samples per chord", "chord subdivisions to find where a pass crosses the outline")
    perimeter_step: float = option(0.125, "filament widths", "perimeter waypoint spacing (a 0.5-width chord on a "
                                   "ragged outline sags ~0.05 width)")
    dab_widths: float = option(1.0, "filament widths", "with a perimeter, a stroke that is one pass piece shorter "
                               "than this is not printed (a level set grazing the outline)")
    snap_max_widths: float = option(0.25, "filament widths", "largest move of the final snap away from the height "
                                    "map (or snap_max_pitches, whichever is larger)")
    snap_max_pitches: float = option(0.5, "sampling pitches", "see snap_max_widths")

    @property
    def max_turn_cos(self) -> float:
        """Cosine of :attr:`max_turn_deg`."""
        return math.cos(math.radians(self.max_turn_deg))


@dataclass(frozen=True)
class MapConfig(ConfigBase):
    """Settings of ``jaxplan map`` (mapping a planar pattern onto a surface, mm)."""

    stp: float | str = option("auto", "mm", "step length, or 'auto' (Eq. 5: density * stp^2 / 2 = 20)", cli=True)
    method: str = option("conformal", "", "conformal (the paper's planner, Eq. 4), geodesic (the planar turn taken "
                         "in the tangent plane: straight runs are geodesics) or projection (the baseline)", cli=True,
                         choices=("conformal", "geodesic", "projection"))
    on_gap: str = option("split", "", "where the path leaves the cloud: resume after the gap as a new pass (split) "
                         "or stop", cli=True, choices=("split", "stop"))
    solver: str = option("exact", "", "step solver: exact (multisection) or al (augmented Lagrangian, optax; "
                         "needed by --keep-out and --max-slope)", cli=True, choices=("exact", "al"))
    keep_out: str | None = option(None, "", "CSV of keep-out points, rows x,y,z (mm), or polyline vertices, rows "
                                  "x,y,z,id (rows of one id form one polyline); needs --solver al and "
                                  "--keep-out-radius", cli=True, file="input")
    keep_out_radius: float | None = option(None, "mm", "clearance every waypoint keeps from the keep-out points and "
                                           "polylines", cli=True)
    max_slope: float | None = option(None, "degrees", "largest surface slope (normal against the cloud's up axis) "
                                     "a waypoint may have; needs --solver al", cli=True)
    precision: str = option("float32", "", "the walk's arithmetic: float32, or float64 (paths that do not depend on "
                            "the batch, the device or XLA's fusion, to ~1e-13 mm; slower per step)",
                            cli=True, choices=("float32", "float64"))
