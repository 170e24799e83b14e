"""jaxplan.robot: the 7-axis bioprinting arm (paper section 2.5).

Modules (torch / pytorch-kinematics are imported only inside them, never by
``import jaxplan`` or ``import jaxplan.robot``):

* :mod:`.arm` URDF -> pytorch-kinematics serial chain, limits, shipped KUKA iiwa 14
* :mod:`.tcp` flange -> needle-tip transform; :mod:`.placement` scan -> base frame
* :mod:`.frames` rigid transforms, Euler angles, quaternions; :mod:`.path_io` path CSV
* :mod:`.orientation` nozzle axis inside the tolerance cone, smooth
* :mod:`.ik` batched damped-least-squares IK; :mod:`.check` per-waypoint report
* :mod:`.place` differentiable placement margin and its Adam optimiser
* :mod:`.trajectory` uniform-speed resampling, timing, continuity
* :mod:`.export` poses CSV/JSON, joints CSV, 6-axis G-code; :mod:`.figures`
* :mod:`.cli` ``jaxplan robot check | export | place``

Units: millimetres and degrees at every public surface (radians where a
name or docstring says so); metres only inside the kinematic chain.
"""
