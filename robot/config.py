"""The robot's settings in one place: :class:`RobotConfig` (units in each field's name and help).

Every default the robot uses (IK checks, orientation smoothing, trajectory, G-code, placement
optimiser) is a field here; ``jaxplan robot`` builds its options, defaults and help text from these
fields (:func:`option_help`), and the library functions default to :data:`DEFAULT`. Nothing else in
``robot/`` repeats the numbers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


def _f(default, help_text: str):
    return field(default=default, metadata={"help": help_text})


@dataclass(frozen=True)
class RobotConfig:
    """Robot settings (mm, mm/s, degrees). Replace fields with :func:`dataclasses.replace`."""

    cone_deg: float = _f(10.0, "nozzle tolerance cone half-angle theta_t, degrees around the negative normal")
    pos_tol_mm: float = _f(0.1, "TCP position tolerance, mm")
    jump_bound_deg: float = _f(10.0, "largest joint change between consecutive waypoints of a stroke before "
                                     "it counts as a configuration flip, deg")
    normal_smooth_mm: float = _f(1.0, "the surface normal the cone is measured from: the path's normals "
                                      "Gaussian-smoothed along each stroke over this length, mm (0: as in "
                                      "the file; a scan's estimated normals turn tens of degrees between "
                                      "waypoints 1 mm apart)")
    smooth_mm: float = _f(3.0, "nozzle-orientation smoothing length along each stroke, mm")
    speed_mm_s: float = _f(5.0, "TCP printing speed, mm/s")
    joint_accel_rad_s2: float = _f(1.0, "joint acceleration limit of the time-optimal parametrisation where the URDF "
                                        "gives none (<limit acceleration=...>), rad/s^2 (1: MoveIt's time "
                                        "parametrisation's default; KUKA publishes none for the iiwa)")
    lower_feed: bool = _f(True, "lower the G-code's feed on a stroke whose joints cannot keep the printing speed "
                                "(to the stroke's feasible constant speed, reported); False: every stroke at "
                                "the printing speed, refused where a joint would exceed its limit")
    travel_speed_mm_s: float | None = _f(None, "speed of the travel moves between strokes, mm/s "
                                               "(default: the printing speed)")
    standoff_mm: float | None = _f(None, "nozzle tip stand-off above the print surface along the normal, mm; "
                                         "none: for a multi-layer path (a bead_height column) the tip rides at "
                                         "the top of the bead it lays, the path's layer height, else 0")
    spacing_mm: float = _f(1.0, "uniform waypoint spacing along the strokes, mm")
    corner_deg: float = _f(30.0, "a waypoint where the path turns by more than this is kept by the "
                                 "resampling (corners are not cut), deg")
    travel_clearance_mm: float = _f(5.0, "nozzle lift along the surface normal for a travel move between "
                                         "strokes, mm")
    filament_diameter_mm: float = _f(0.41, "extruded filament diameter, mm (0.41: inner diameter of a 22G "
                                           "Ruhr needle)")
    flow: float = _f(1.0, "flow multiplier on the extrusion")
    syringe_diameter_mm: float | None = _f(None, "syringe inner diameter, mm: E becomes plunger travel (mm) "
                                                 "instead of volume (mm^3)")
    purge_mm3: float = _f(2.0, "bioink purged after a tool change of a multi-material path (jaxplan fill "
                               "--materials), mm^3")
    margin_deg: float = _f(5.0, "joint-limit margin the placement optimiser aims for, deg; success needs "
                                "half of it")
    place_steps: int = _f(200, "Adam steps of the placement optimiser at most")

    def replace(self, **changes) -> RobotConfig:
        return dataclasses.replace(self, **changes)

    @property
    def travel_speed(self) -> float:
        """The travel speed in mm/s (the printing speed when not set)."""
        return self.travel_speed_mm_s or self.speed_mm_s


#: The defaults.
DEFAULT = RobotConfig()


def option_help(name: str, config: RobotConfig = DEFAULT) -> str:
    """``"<help> (default <value>)"`` for field ``name``, as the CLI shows it."""
    f = {f.name: f for f in dataclasses.fields(RobotConfig)}[name]
    v = getattr(config, name)
    shown = f"{v:g}" if isinstance(v, float) else ("none" if v is None else str(v))
    return f"{f.metadata['help']} (default {shown})"
