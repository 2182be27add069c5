"""``ViewpointGrasp-v0(robot="panda")``: the wrist camera rides a Franka Panda beside the table.

The arm (:class:`vpenv.robot.PandaArm`, base at the table's -x edge) is loaded into the env's
scene at construction and stays there. ``robot="floating"`` puts the camera on the floating Panda
hand instead (:class:`vpenv.robot.FloatingHand`: no arm, the VGN/GIGA setting), which reaches
every view where the hand touches neither the table nor the object; the rules below are the same
for any :class:`vpenv.robot.Robot`, with the floating hand's reachability. At every reset, after the object is placed and the target
chosen, each candidate view that passes the height rule is asked of
:class:`vpenv.robot.Reachability`: can the wrist camera stand at that view's position looking at
the target centre, for one of :data:`ROLLS` turns about the optical axis (a turn changes the
image's orientation, not what the view sees), with IK converged, joints in their limits and the
arm touching neither itself, the table nor the object? The answers are cached per scene state
(``Scene.revision``), so a rewind or a re-query of the same episode costs nothing.

Choices the env makes with the arm:

* The mask (``action_mask``, :meth:`ViewpointGraspEnv.action_masks`) is the reachable views.
  Policies that read it (smart, head-on, oracle, random) choose among reachable views.
* A masked view is still a legal action: the arm cannot go there, so the step renders nothing
  and gives reward 0 with ``info["view_reachable"] = False`` (and counts as a view taken);
  without the arm a masked action is a ``ValueError`` as before.
* When no view is reachable, ``reset`` still succeeds with ``info["no_feasible_view"] = True``
  and an all-zero mask; any step (a valid index) then gives reward 0, ends the episode
  (``terminated``; it takes ``max_views`` such steps when ``max_views > 1``) and says
  ``info["no_feasible_view"] = True``. Never an exception.
* The arm is invisible to every depth render (its links are transparent, which TinyRenderer
  skips), so the wrist camera never sees it, and it is not in ``scene.objects``, so it is never
  in the detector's cloud. The ``rgb_array`` picture shows it, holding the camera at the last
  view (at its ready pose before the first step).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv.robot import ROBOTS, Reach, Reachability, make_robot

#: Turns about the optical axis tried per view (multiples of 90 degrees).
ROLLS = 4
#: The ``rgb_array`` observer with an arm: far enough back to show the object, the arm and its camera.
ARM_OBSERVER: dict[str, Any] = {"position": (0.8, -0.9, 0.85), "target": (-0.12, 0.0, 0.25), "fov_y_deg": 48.0}


class WristArm:
    """The robot in the env's scene (``name``: one of :data:`vpenv.robot.ROBOTS`), its
    reachability queries and its pose in pictures."""

    def __init__(self, scene, name: str = "panda") -> None:
        if name not in ROBOTS:
            raise ValueError(f"unknown robot {name!r}; choose from {ROBOTS}")
        self.arm = make_robot(name, scene)
        self.arm.show(False)
        self.reach = Reachability(self.arm)

    def views(
        self, positions: NDArray[np.float64], centre: NDArray[np.float64], feasible: NDArray[np.bool_]
    ) -> tuple[NDArray[np.bool_], list[Reach | None]]:
        """``(mask, answers)``: which of the views ``positions`` (K, 3) looking at ``centre`` the
        arm reaches; only the ``feasible`` ones are asked (the others' answers are ``None``)."""
        answers: list[Reach | None] = [
            self.reach.view(position, centre, rolls=ROLLS) if ok else None for position, ok in zip(positions, feasible)
        ]
        mask = np.array([a is not None and a.reachable for a in answers], dtype=bool)
        return mask, answers

    @contextlib.contextmanager
    def shown(self, joints: NDArray[np.float64] | None = None) -> Iterator[None]:
        """Within the block the arm is visible, at ``joints`` (default its ready pose)."""
        arm = self.arm
        saved = arm.joint_positions()
        arm.set_joints(arm.ready if joints is None else joints)
        arm.show(True)
        try:
            yield
        finally:
            arm.show(False)
            arm.set_joints(saved)
