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
import numbers
from dataclasses import dataclass, field, fields

from .errors import JaxplanError


def option(default, unit: str, help: str, cli: bool | str = False, choices=None, off: str | None = None,
           file: str | None = None, gt=None, ge=None, le=None, words: tuple = ()):
    """A config field: ``default``, its ``unit`` and ``help``; ``cli`` fields become command-line options
    (``cli=True``: ``--NAME``; a string: that flag, e.g. ``"--speed"`` for ``speed_mm_s``; ``off``: the help of
    ``--no-NAME`` for a flag that is on by default; ``file="input"``: the option names a file that is read,
    :mod:`jaxplan.cli.args`). The allowed values, checked when a config is built:
    ``choices``, or a finite number (an integer for an ``int`` field) ``> gt``, ``>= ge``, ``<= le``, or one of
    the strings ``words`` (e.g. ``("auto",)``); a None default makes None allowed."""
    return field(default=default, metadata=dict(unit=unit, help=help, cli=cli, choices=choices, off=off, file=file,
                                                gt=gt, ge=ge, le=le, words=words))


def _allowed(f) -> str:
    """The allowed values of the config field ``f`` in words (for the error message)."""
    meta = f.metadata
    kind = "an integer" if f.type in ("int", int) else "a number"
    gt, ge, le = meta.get("gt"), meta.get("ge"), meta.get("le")
    if le is not None:
        lo = f"({gt:g}" if gt is not None else f"[{ge:g}" if ge is not None else "(-inf"
        text = f"{kind} in {lo}, {le:g}]"
    elif gt == 0:
        text = f"a positive {kind.split()[-1]}"
    elif gt is not None:
        text = f"{kind} > {gt:g}"
    else:
        text = f"{kind} >= {ge:g}"
    unit = meta.get("unit")
    text += f" ({unit})" if unit else ""
    words = meta.get("words") or ()
    return text + "".join(f" or {w!r}" for w in words)


def check_setting(cls, name: str, value) -> None:
    """Raise :class:`JaxplanError` when ``value`` is not allowed for the field ``name`` of the config class
    ``cls`` (its metadata, :func:`option`): one line naming the field, the value and what is allowed."""
    _check_field(next(f for f in fields(cls) if f.name == name), value)


def _check_field(f, value) -> None:
    meta, name = f.metadata, f.name
    if value is None and f.default is None:
        return
    flag = meta.get("cli")
    label = f"{name} ({flag if isinstance(flag, str) else '--' + name.replace('_', '-')})" if flag else name
    if isinstance(f.default, bool):
        if not isinstance(value, bool):
            raise JaxplanError(f"{label} must be True or False, got {value!r}")
        return
    if meta.get("choices"):
        if value not in meta["choices"]:
            raise JaxplanError(f"{label} must be one of {', '.join(meta['choices'])}, got {value!r}")
        return
    if meta.get("gt") is None and meta.get("ge") is None and meta.get("le") is None:
        return
    v = value
    if isinstance(v, str):
        if v.strip().lower() in meta.get("words", ()):
            return
        try:
            v = float(v)
        except ValueError:
            raise JaxplanError(f"{label} must be {_allowed(f)}, got {value!r}") from None
    integral = f.type in ("int", int)
    ok = isinstance(v, numbers.Integral if integral else numbers.Real) and not isinstance(v, bool)
    ok = ok and math.isfinite(v)
    ok = ok and (meta["gt"] is None or v > meta["gt"]) and (meta["ge"] is None or v >= meta["ge"])
    ok = ok and (meta["le"] is None or v <= meta["le"])
    if not ok:
        raise JaxplanError(f"{label} must be {_allowed(f)}, got {value!r}")


class ConfigBase:
    """Shared methods of the frozen configs: built, each checks itself (:meth:`check`)."""

    def __post_init__(self) -> None:
        self.check()

    def check(self):
        """Raise :class:`JaxplanError` for a setting outside its allowed values (each field's metadata,
        :func:`check_setting`, then the class's :meth:`check_together`); returns self."""
        for f in fields(self):  # type: ignore[arg-type]  # every subclass is a dataclass
            _check_field(f, getattr(self, f.name))
        self.check_together()
        return self

    def check_together(self) -> None:
        """The checks of a class that involve more than one field (none here)."""

    def replace(self, **changes):
        """A copy with ``changes`` (unknown names raise :class:`JaxplanError`)."""
        names = {f.name for f in fields(self)}
        bad = sorted(set(changes) - names)
        if bad:
            raise JaxplanError(f"{type(self).__name__} has no setting {', '.join(bad)}")
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)  # type: ignore[call-overload]  # every subclass is a dataclass


def resolve(cls, config=None, overrides: dict | None = None):
    """The settings of a planning entry point ``f(data, config=None, **overrides)``: ``config`` (default
    ``cls()``) with ``overrides`` applied by one rule, ``config.replace(**overrides)`` (an override wins; an
    unknown name raises :class:`JaxplanError`)."""
    cfg = cls() if config is None else config
    if not isinstance(cfg, cls):
        raise JaxplanError(f"config must be a {cls.__name__}, got {type(cfg).__name__} {cfg!r:.60}")
    return cfg.replace(**overrides) if overrides else cfg


@dataclass(frozen=True)
class FillConfig(ConfigBase):
    """Every setting of the wound fill (:func:`jaxplan.fill.plan.plan_wounds`), with its unit and default.

    The first group is what a user chooses (command-line options of
    ``jaxplan fill --layers 1``, alias ``jaxplan wound``); the rest are the tuned constants of the stages, each
    with the measurement that chose it.
    """

    # ---- what a user chooses
    width: float = option(0.18, "mm", "filament width", cli=True, gt=0)  # 0.18: the paper's dense fills (Section 3.4)
    line_space: float | None = option(None, "mm", "spacing between passes (default: the width)", cli=True, gt=0)
    point_space: float | str = option("auto", "mm", "step along the passes, or 'auto' (Eq. 5)", cli=True,
                               gt=0, words=("auto",))
    indentation: float | None = option(None, "mm", "inward offset of the outline (default: width/2)", cli=True, ge=0)
    perimeter: bool = option(True, "", "print a closed loop along the indented outline before the zigzag", cli=True,
                             off="no closed loop along the indented outline before the zigzag (pure zigzag, as in "
                             "the paper)")
    connect: float | None = option(None, "mm", "radius for splitting a wound-only cloud into wounds "
                                   "(default: connect_pitches point spacings)", cli=True, gt=0)
    min_points: int = option(30, "points", "fewest points of a connected part that counts as a wound "
                             "(smaller parts are scanner speckle)", ge=1)
    # ---- wound selection and parameter rules
    connect_pitches: float = option(2.5, "sampling pitches", "default connectivity radius of a wound-only cloud", gt=0)
    inside_tol: float = option(0.02, "filament widths", "tolerance of 'inside the indented outline'", ge=0)
    auto_steps_per_line: float = option(1.6, "line spacings", "largest automatic point_space: longer chords over a "
                                        "curved wound cut corners between passes", gt=0)
    auto_min_steps: float = option(5.0 / 3.0, "kernel minimum steps", "smallest automatic point_space, in multiples "
                                   "of the kernel's smallest step (kernels.walk.min_step), where walks start to die",
                                   gt=0)
    # ---- the distance field behind the passes
    field_method: str = option("sweep", "", "distance field solver: 'sweep' (fast sweeping on the height "
                               "map, all wounds in one call) or 'heat' (potpourri3d's heat method)",
                               choices=("sweep", "heat"))
    field_smooth_cells: float = option(0.5, "raster cells of s/2", "Gaussian blur of the height map behind the field "
                                       "(more blur: smoother level sets on a noisy scan, less of the wound followed)",
                                       ge=0)
    field_stride: int = option(1, "raster cells", "cells of s/2 per node of the field's raster (2: a coarser, "
                               "cheaper field)", ge=1)
    field_round_cells: float = option(0.0, "raster cells", "Gaussian blur of the swept field itself (0: none; a blur "
                                      "rounds the level sets' corners)", ge=0)
    field_nodes_per_call: int = option(1 << 18, "raster nodes", "nodes per call of the sweeping solver (a call's "
                                       "rasters sized to stay in the CPU's cache)", ge=1)
    field_pad: int = option(16, "raster nodes", "a raster's sides are padded to this times a power of two", ge=1)
    # ---- the step kernel's batches
    step_chunk_rows: int = option(128, "rows", "rows of one step-kernel call for a set of more than step_min_rows "
                                  "rows (it runs as several such calls, the last padded)", ge=1)
    step_min_rows: int = option(128, "rows", "a set of at most this many rows runs as one call of this many (each "
                                "row class is one more compile in a fresh process; a long loop over single wounds "
                                "may use 8)", ge=1)
    # ---- seeds and passes
    pass_inset: float = option(0.125, "filament widths", "with a perimeter, passes stop this much deeper inside "
                               "the indented outline", ge=0)
    max_turn_deg: float = option(75.0, "degrees", "largest angle between a pass step and the pass's start "
                                 "heading; a steeper step ends the walk of that pass half", gt=0, le=180)
    level_corrections: int = option(0, "kernel calls", "extra calls per pass step that re-aim its turn at the "
                                    "level set (each one more kernel call per step)", ge=0)
    densify: int = option(1, "points per chord", "waypoints inserted on the level set between walked waypoints", ge=1)
    hairpin_deg: float = option(120.0, "degrees", "a pass waypoint where the pass turns back by more is dropped",
                                gt=0, le=180)
    # ---- strokes
    subdiv: int = option(8, "samples per chord", "chord subdivisions to find where a pass crosses the outline", ge=1)
    perimeter_step: float = option(0.125, "filament widths", "perimeter waypoint spacing (a 0.5-width chord on a "
                                   "ragged outline sags ~0.05 width)", gt=0)
    dab_widths: float = option(1.0, "filament widths", "with a perimeter, a stroke that is one pass piece shorter "
                               "than this is not printed (a level set grazing the outline)", ge=0)
    snap_max_widths: float = option(0.25, "filament widths", "largest move of the final snap away from the height "
                                    "map (or snap_max_pitches, whichever is larger)", ge=0)
    snap_max_pitches: float = option(0.5, "sampling pitches", "see snap_max_widths", ge=0)

    @property
    def max_turn_cos(self) -> float:
        """Cosine of :attr:`max_turn_deg`."""
        return math.cos(math.radians(self.max_turn_deg))


@dataclass(frozen=True)
class MapConfig(ConfigBase):
    """Settings of ``jaxplan map`` (mapping a planar pattern onto a surface, mm)."""

    stp: float | str = option("auto", "mm", "step length, or 'auto' (Eq. 5: density * stp^2 / 2 = 20)", cli=True,
                              gt=0, words=("auto",))
    method: str = option("conformal", "", "conformal (the paper's planner, Eq. 4), geodesic (the planar turn taken "
                         "in the tangent plane: straight runs are geodesics) or projection (the baseline)", cli=True,
                         choices=("conformal", "geodesic", "projection"))
    on_gap: str = option("split", "", "where the path leaves the cloud: resume after the gap as a new pass (split) "
                         "or stop", cli=True, choices=("split", "stop"))
    solver: str = option("exact", "", "step solver: exact (multisection) or al (augmented Lagrangian, optax; "
                         "needed by --keep-out and --max-slope)", cli=True, choices=("exact", "al"))
    keep_out: object = option(None, "", "CSV of keep-out points, rows x,y,z (mm), or polyline vertices, rows "
                                  "x,y,z,id (rows of one id form one polyline); needs --solver al and "
                                  "--keep-out-radius", cli=True, file="input")
    keep_out_radius: float | None = option(None, "mm", "clearance every waypoint keeps from the keep-out points and "
                                           "polylines", cli=True, gt=0)
    max_slope: float | None = option(None, "degrees", "largest surface slope (normal against the cloud's up axis) "
                                     "a waypoint may have; needs --solver al", cli=True, gt=0, le=90)
    precision: str = option("float32", "", "the walk's arithmetic: float32, or float64 (paths that do not depend on "
                            "the batch, the device or XLA's fusion, to ~1e-13 mm; slower per step)",
                            cli=True, choices=("float32", "float64"))
    adaptive: bool = option(True, "", "let the walk fall back to a longer ROI where the paper's holds too few points "
                            "(False: the paper's ROI only)")

