"""jaxplan.robot: the 7-axis bioprinting arm (paper section 2.5).

Modules (torch / pytorch-kinematics are imported only inside them, never by
``import jaxplan`` or ``import jaxplan.robot``):

* :mod:`.arm` URDF -> pytorch-kinematics serial chain, limits, shipped KUKA iiwa 14
* :mod:`.tcp` flange -> needle-tip transform; :mod:`.placement` scan -> base frame
* :mod:`.frames` rigid transforms, Euler angles, quaternions
* :mod:`.config` :class:`RobotConfig`, every robot default with its unit
* :mod:`.api` :func:`check_toolpath`, :func:`export_toolpath`: a
  :class:`jaxplan.toolpath.ToolPath` (or a WoundPlan, a mapped Path, a file) to the robot, no file needed
* :mod:`.orientation` nozzle axis inside the tolerance cone, smooth
* :mod:`.ik` batched damped-least-squares IK; :mod:`.check` per-waypoint report
* :mod:`.place` differentiable placement margin and its Adam optimiser
* :mod:`.trajectory` uniform-speed resampling, timing, continuity
* :mod:`.export` poses CSV/JSON, joints CSV, 6-axis G-code; :mod:`.figures`
* the command line ``jaxplan robot check | export | place``: :mod:`jaxplan.cli.robot`

Units: millimetres and degrees at every public surface (radians where a
name or docstring says so); metres only inside the kinematic chain.
"""

from .config import DEFAULT, RobotConfig  # noqa: F401  (no torch)

__all__ = ["DEFAULT", "RobotConfig", "check_toolpath", "export_toolpath"]


def __getattr__(name):  # lazy: torch is imported only when the arm is needed
    if name in ("check_toolpath", "export_toolpath"):
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'jaxplan.robot' has no attribute {name!r}")
