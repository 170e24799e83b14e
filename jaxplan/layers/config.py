"""Settings of the volumetric fill (``jaxplan fill``, :func:`jaxplan.plan_layers`), lengths in mm."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import ConfigBase as _Config
from ..config import option as _opt
from ..errors import JaxplanError


@dataclass(frozen=True)
class LayersConfig(_Config):
    """Every setting of the multi-layer fill, with its unit and default (the first group are CLI options)."""

    # ---- what a user chooses
    layer_height: float = _opt(1.0, "mm", "layer height h (filament thickness): the offset between layers",
                               cli=True, gt=0)
    width: float = _opt(1.0, "mm", "filament width W (bead width)", cli=True, gt=0)
    line_space: float | None = _opt(None, "mm", "spacing between passes (default: the width)", cli=True, gt=0)
    min_depth: float = _opt(0.3, "mm", "an unlabelled scan's wounds are the regions lying deeper than this "
                            "below the rebuilt skin", cli=True, gt=0)
    alternate: bool = _opt(True, "", "rotate the raster direction by 90 degrees between layers", cli=True,
                           off="keep the same raster direction in every layer")
    materials: str | None = _opt(None, "", "depth bands below the rebuilt skin, NAME:DEPTH,... deepest first "
                                 "(e.g. dermis:0.6,epidermis:0: a layer whose bead centre is deeper than 0.6 mm "
                                 "is dermis, the rest epidermis); tool T0 is the first", cli=True)
    noise: float | None = _opt(None, "mm", "scanner noise (default: estimated from the healthy rim)", cli=True, ge=0)
    rim_width: float = _opt(4.0, "mm", "healthy skin this far around a wound is the rim the skin is fitted to",
                            cli=True, gt=0)
    bead: str = _opt("levelled", "", "the ink's bead model the flow, touch-ups and predicted repair follow: "
                     "levelled (settles level under the nozzle), parabolic (cross-section h(1 - 4x²/W²) of the "
                     "extruded area; passes 2W/3 apart, the flat-top step-over) or rigid (constant thickness over "
                     "its footprint, the nozzle's disc reaching into a cell counting: passes half its footprint, "
                     "(W + one raster cell) / 2, apart, two beads over every column); --line-space overrides the "
                     "step-over. Parabolic and rigid beads are solved together (jaxplan/layers/solve.py)", cli=True,
                     choices=("levelled", "parabolic", "rigid"))
    # ---- tuned constants
    wall_deg: float = _opt(85.0, "degrees", "a point whose fresh normal is farther than this from the skin's "
                           "normal (a steep wall, an undercut) is offset along the wound's principal (depth) "
                           "direction instead of its normal (so a vertical cylinder wall stays where it is)", gt=0, le=180)
    crease_variation: float = _opt(0.03, "", "a point whose neighbourhood's surface variation (smallest PCA "
                                   "eigenvalue over their sum: 0 on a smooth surface, 1/3 at most) exceeds this "
                                   "sits on a crease (a wall meeting the bed); its blended normal is not used, it "
                                   "is offset along the principal direction", ge=0)
    min_bead: float = _opt(0.1, "layer heights", "the thinnest bead: layer 1 covers the bed where it lies deeper "
                           "than this below the skin (the last bead of every column follows the remaining depth, so "
                           "the wall's shallow outer ring is filled too)", ge=0)
    max_bead: float = _opt(2.0, "layer heights", "the thickest bead a column's last layer may be stretched to", gt=0)
    touch_up_tol: float = _opt(0.5, "layer heights", "a spot of the wound the layers' beads leave more than this "
                               "below the rebuilt skin gets touch-up strokes (jaxplan/layers/touchup.py)", ge=0)
    edge_ring: float = _opt(0.5, "widths", "with a parabolic or rigid bead, the wound's outer ring this wide (the "
                            "cells a bead's cross-section does not reach from the outermost pass) gets touch-ups from "
                            "edge_tol below the skin", ge=0)
    edge_tol: float = _opt(0.05, "layer heights", "the outer ring's touch-up tolerance (see edge_ring)", ge=0)
    touch_up_rounds: int = _opt(3, "rounds", "find-and-touch-up rounds (0: no touch-ups; each re-flows the path)", ge=0)
    crease_tol: float = _opt(0.05, "layer heights", "a crease point (see crease_variation) standing more than this "
                             "above a neighbour within a sampling pitch is the foot of a wall and left out of the "
                             "print surface", ge=0)
    normal_radius_pitches: float = _opt(3.0, "sampling pitches", "radius of the open3d KD-tree search behind "
                                        "each layer's fresh normals", gt=0)
    rim_min_points: int = _opt(30, "points", "fewest rim points a skin rebuild accepts", ge=1)
    rim_sectors: int = _opt(12, "sectors", "the rim must have points in every one of this many angular sectors "
                            "around the wound (a wound at the scan's edge has none on one side)", ge=1)
    max_rim_points: int = _opt(1500, "points", "rim points the RBF is fitted to (a uniform subsample beyond)", ge=1)
    noise_max_fraction: float = _opt(1.0 / 3.0, "min_depth", "a rim noisier than this fraction of min_depth "
                                     "is refused (its skin cannot tell min_depth apart)", gt=0)
    grow_sigmas: float = _opt(3.0, "median noise levels", "a depth-found wound grows outward while the median "
                              "depth of a point's neighbours exceeds this many noise levels of that median", ge=0)
    grid_mm: float = _opt(3.0, "mm", "spacing of the robust first surface's subsample (depth detection)", gt=0)
    cell: float | None = _opt(None, "mm", "raster cell of volumes (default W/4) and of the deposition model "
                              "(default W/8)", gt=0)
    purge_mm3: float = _opt(2.0, "mm^3", "bioink purged after a tool change (G-code)", ge=0)

    def check_together(self) -> None:
        """The materials spec parses (:func:`parse_materials`); the ranges and choices of every field are checked
        from their metadata (:meth:`jaxplan.config.ConfigBase.check`)."""
        if self.materials is not None:
            parse_materials(self.materials)

    @property
    def step_over(self) -> float | None:
        """The spacing between passes (mm): ``line_space``, else 2W/3 for parabolic beads (the flat-top
        overlap), half the footprint's width for rigid beads, (W + one deposition cell) / 2 (the bead model's
        footprint, :meth:`~jaxplan.layers.deposit.BeadStack.footprint`, takes every cell the disc reaches into;
        two boxes over every column follow a curved bed at half its width), else None (the width)."""
        if self.line_space is not None:
            return self.line_space
        if self.bead == "parabolic":
            return 2.0 * float(self.width) / 3.0
        if self.bead == "rigid":
            return 0.5 * (float(self.width) + float(self.cell or self.width / 8.0))
        return None

    def edge(self) -> tuple | None:
        """``(ring mm, tolerance mm)`` of the outer ring's touch-ups for a parabolic or rigid bead, else None."""
        if self.bead == "levelled":
            return None
        return float(self.edge_ring) * float(self.width), float(self.edge_tol) * float(self.layer_height)


def parse_materials(spec: str | None) -> list[tuple[str, float]]:
    """``[(name, min_depth_mm), ...]`` deepest band first, from ``NAME:DEPTH,...``; the last band must
    reach 0 (the skin). Raises :class:`JaxplanError` for a malformed spec."""
    if spec is None:
        return []
    bands = []
    for part in str(spec).split(","):
        part = part.strip()
        if not part:
            continue
        name, sep, depth = part.rpartition(":")
        try:
            d = float(depth)
        except ValueError:
            d = float("nan")
        if not sep or not name.strip() or not (d == d) or d < 0 or d == float("inf"):
            raise JaxplanError(f"bad --materials band {part!r}: use NAME:DEPTH with DEPTH >= 0 mm below the skin "
                               "(e.g. dermis:0.6,epidermis:0)")
        bands.append((name.strip(), d))
    if not bands:
        raise JaxplanError("--materials is empty: use NAME:DEPTH,... (e.g. dermis:0.6,epidermis:0)")
    depths = [d for _, d in bands]
    if any(a <= b for a, b in zip(depths, depths[1:])):
        raise JaxplanError(f"--materials bands must be listed deepest first with decreasing depths, got {spec!r}")
    if depths[-1] != 0:
        raise JaxplanError(f"--materials: the last band must reach the skin (depth 0), got {spec!r}")
    if len({n for n, _ in bands}) != len(bands):
        raise JaxplanError(f"--materials names a material twice: {spec!r}")
    return bands


def material_of(depth_mm: float, bands) -> int:
    """Index (tool number) of the band holding ``depth_mm`` below the skin (0: the deepest band)."""
    for i, (_, d) in enumerate(bands):
        if depth_mm > d:
            return i
    return len(bands) - 1
