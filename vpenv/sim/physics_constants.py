"""Physical defaults shared by the project's PyBullet trials (SI units; no vpenv imports).

One source for the values that the pile (:class:`~vpenv.sim.pile.PileParams`), the Panda's grasp
execution (:class:`~vpenv.robot.grasp_execution.ExecutionParams`) and the gripper physics check
(:class:`~vpenv.experiments.physics_check.PhysicsCheckParams`) share. Frictions are PyBullet's
coefficients (it multiplies the two bodies' at a contact).
"""

from __future__ import annotations

#: Simulation time step (s): PyBullet's default, 240 Hz.
TIME_STEP = 1.0 / 240.0
#: Density of a dynamic object (kg/m^3): a packaged dry good; mass = mesh volume x density.
OBJECT_DENSITY = 400.0
#: Lateral friction of the table.
TABLE_FRICTION = 1.0
#: Spinning friction of a dynamic object.
SPINNING_FRICTION = 0.001
#: Force each finger of a two-finger gripper closes with (N): the Panda finger joint's URDF effort.
FINGER_FORCE = 20.0
#: Closing speed of a finger (m/s).
FINGER_SPEED = 0.1
