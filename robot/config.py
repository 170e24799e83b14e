"""The robot's settings in one place: :class:`RobotConfig` (each field with its unit, default and help).

Every default the robot uses (IK checks, orientation smoothing, trajectory, G-code, placement
optimiser) is a field here, declared with :func:`jaxplan.config.option` like the planner's configs
(:class:`~jaxplan.config.FillConfig`, :class:`~jaxplan.config.MapConfig`); ``jaxplan robot`` builds its
options, defaults and help text from these fields (:func:`jaxplan.cli.args.add_config_args`; a field's ``cli``
names its flag), and the library functions default to :data:`DEFAULT`. Nothing else in ``robot/`` repeats the
numbers. The field names carry their units (``speed_mm_s``), as user code knows them.
"""

from __future__ import annotations

from dataclasses import dataclass

from jaxplan.config import ConfigBase, option


@dataclass(frozen=True)
class RobotConfig(ConfigBase):
    """Robot settings (mm, mm/s, degrees). ``replace(**changes)`` gives a copy with other settings."""

    cone_deg: float = option(10.0, "degrees", "nozzle tolerance cone half-angle theta_t around the negative normal",
                             cli=True)
    clear_cone_deg: float = option(40.0, "degrees", "where no nozzle direction inside the cone clears the scan, "
                                   "the clearing tilt may turn the nozzle up to this far from the path's normal, the "
                                   "cone's axis moving with it (reported in report.json's clear_tilt: n_beyond_cone); "
                                   "0, or at most --cone-deg: never beyond the cone", cli=True)
    pos_tol_mm: float = option(0.1, "mm", "TCP position tolerance", cli="--tol-mm")
    jump_bound_deg: float = option(10.0, "degrees", "largest joint change between consecutive waypoints of a stroke "
                                   "before it counts as a configuration flip", cli="--jump-deg")
    normal_smooth_mm: float = option(1.0, "mm", "the surface normal the cone is measured from: the path's normals "
                                     "Gaussian-smoothed along each stroke over this length (0: as in the file; a "
                                     "scan's estimated normals turn tens of degrees between waypoints 1 mm apart)",
                                     cli=True)
    smooth_mm: float = option(3.0, "mm", "nozzle-orientation smoothing length along each stroke", cli=True)
    speed_mm_s: float = option(5.0, "mm/s", "TCP printing speed", cli="--speed")
    joint_accel_rad_s2: float = option(1.0, "rad/s^2", "joint acceleration limit of the time-optimal "
                                       "parametrisation where the URDF gives none (<limit acceleration=...>; 1: "
                                       "MoveIt's time parametrisation's default; KUKA publishes none for the iiwa)",
                                       cli="--joint-accel")
    lower_feed: bool = option(True, "", "lower the G-code's feed on a stroke whose joints cannot keep the printing "
                              "speed (to the stroke's feasible constant speed, reported); False: every stroke at the "
                              "printing speed, refused where a joint would exceed its limit", cli="--fixed-feed",
                              off="print every stroke at the printing speed (--speed), refused where a joint would "
                              "exceed its speed limit, instead of lowering the feed of that stroke")
    travel_speed_mm_s: float | None = option(None, "mm/s", "speed of the travel moves between strokes (default: the "
                                             "printing speed)", cli="--travel-speed")
    posture_speed_mm_s: float = option(100.0, "mm/s", "TCP speed cap of a lifted posture change between strokes (a "
                                       "joint-space move away from the patient, its G0 feeds set by the joints' speed "
                                       "and acceleration limits, the TCP never faster than this; 100: well under the "
                                       "250 mm/s reduced speed of ISO 10218-1 for a person inside the cell)",
                                       cli="--posture-speed", gt=0)
    one_feed_per_stroke: bool = option(False, "", "where the joints cannot keep the printing speed, print the whole "
                                       "stroke at the feed of its slowest part (a pneumatic extruder's bead follows the "
                                       "speed); default: the feed lowered only over the pieces of the stroke that need "
                                       "it (E per mm kept)", cli="--one-feed-per-stroke")
    standoff_mm: float | None = option(None, "mm", "nozzle tip stand-off above the print surface along the normal; "
                                       "none: for a multi-layer path (a bead_height column) the tip rides at the top "
                                       "of the bead it lays, the path's layer height, else 0", cli="--standoff")
    spacing_mm: float = option(1.0, "mm", "uniform waypoint spacing along the strokes", cli="--spacing")
    corner_deg: float = option(30.0, "degrees", "a waypoint where the path turns by more than this is kept by the "
                               "resampling (corners are not cut)", cli=True)
    travel_clearance_mm: float = option(5.0, "mm", "nozzle lift along the surface normal for a travel move between "
                                        "strokes", cli="--clearance")
    filament_diameter_mm: float = option(0.41, "mm", "extruded filament diameter (0.41: inner diameter of a 22G "
                                         "Ruhr needle)", cli="--filament-diameter")
    flow: float = option(1.0, "", "flow multiplier on the extrusion", cli=True)
    syringe_diameter_mm: float | None = option(None, "mm", "syringe inner diameter: E becomes plunger travel (mm) "
                                               "instead of volume (mm^3)", cli="--syringe-diameter")
    purge_mm3: float = option(2.0, "mm^3", "bioink purged after a tool change of a multi-material path (jaxplan "
                              "fill --materials)", cli="--purge")
    margin_deg: float = option(5.0, "degrees", "joint-limit margin the placement optimiser aims for; success needs "
                               "half of it", cli=True)
    place_steps: int = option(200, "steps", "Adam steps of the placement optimiser at most", cli="--steps")

    @property
    def travel_speed(self) -> float:
        """The travel speed in mm/s (the printing speed when not set)."""
        return self.travel_speed_mm_s or self.speed_mm_s


#: The defaults.
DEFAULT = RobotConfig()
