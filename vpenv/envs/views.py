"""Candidate viewpoints around a target grasp: directions, camera positions, feasibility.

The ``K`` candidate views are fixed world directions on the upper half sphere
(:func:`vpenv.geometry.fibonacci_hemisphere`); a view's camera sits at ``standoff`` metres from
the target grasp centre along its direction and looks at that centre. A view is infeasible when
its camera would be lower than ``min_camera_height`` above the table (z = 0).

Continuous actions ``a in [-1, 1]^2`` name a direction in the *target grasp frame*:
``theta = a0 * pi``, ``phi = a1 * pi / 2`` (see :func:`vpenv.geometry.angles_to_direction`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vpenv import geometry, numerics


@dataclass(frozen=True)
class CandidateViews:
    """The fixed set of candidate view directions and the feasibility rule.

    Attributes:
        num_views: ``K``.
        standoff: camera distance from the target grasp centre (m).
        min_elevation: lowest elevation of the candidate directions (rad, world frame).
        min_camera_height: lowest allowed camera height above the table (m).
    """

    num_views: int = 32
    standoff: float = 0.30
    min_elevation: float = float(np.deg2rad(10.0))
    min_camera_height: float = 0.05
    directions: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if int(self.num_views) != self.num_views or self.num_views < 1:
            raise ValueError(f"num_views must be a positive integer, got {self.num_views}")
        if not np.isfinite(self.standoff) or self.standoff <= 0:
            raise ValueError(f"standoff must be a positive distance in metres, got {self.standoff}")
        if not -np.pi / 2 <= self.min_elevation < np.pi / 2:
            raise ValueError(f"min_elevation must be in [-pi/2, pi/2), got {self.min_elevation}")
        dirs = geometry.fibonacci_hemisphere(int(self.num_views), self.min_elevation)
        dirs.setflags(write=False)
        object.__setattr__(self, "directions", dirs)

    def camera_positions(self, centre: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(K, 3)`` world camera positions around the target centre."""
        return np.asarray(centre, dtype=np.float64).reshape(1, 3) + self.standoff * self.directions

    def feasible(self, centre: NDArray[np.float64]) -> NDArray[np.bool_]:
        """``(K,)`` mask: True where the camera is at least ``min_camera_height`` above the table."""
        return self.camera_positions(centre)[:, 2] >= self.min_camera_height

    def in_grasp_frame(self, target_pose: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(K, 3)`` candidate directions expressed in the target grasp frame."""
        rot = np.asarray(target_pose, dtype=np.float64)[:3, :3]
        return numerics.matmul(self.directions, rot)

    def continuous_direction(
        self, action: NDArray, target_pose: NDArray[np.float64], centre: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool]:
        """World direction for a continuous action, lifted to the lowest feasible elevation.

        Returns the unit direction and whether it had to be lifted (the camera would otherwise
        be below ``min_camera_height``).
        """
        a = np.asarray(action, dtype=np.float64).reshape(2)
        local = geometry.angles_to_direction(a[0] * np.pi, a[1] * np.pi / 2.0)
        world = numerics.matvec(np.asarray(target_pose, dtype=np.float64)[:3, :3], local)
        return lift_to_height(world, np.asarray(centre, dtype=np.float64), self.standoff, self.min_camera_height)


def lift_to_height(
    direction: NDArray[np.float64], centre: NDArray[np.float64], standoff: float, min_height: float
) -> tuple[NDArray[np.float64], bool]:
    """Raise a unit ``direction``'s elevation (keeping its azimuth) so that
    ``centre + standoff * direction`` is at least ``min_height`` above the table.
    Returns ``(direction, lifted)``.
    """
    direction = geometry.normalize(direction)
    if centre[2] + standoff * direction[2] >= min_height - 1e-12:
        return direction, False
    sin_min = np.clip((min_height - centre[2]) / standoff, -1.0, 1.0)
    horizontal = direction[:2]
    norm = np.linalg.norm(horizontal)
    if norm < 1e-12:  # straight down: any azimuth is as good; take world +x
        horizontal, norm = np.array([1.0, 0.0]), np.float64(1.0)
    cos_min = np.sqrt(max(0.0, 1.0 - sin_min**2))
    lifted = np.array([*(horizontal / norm * cos_min), sin_min])
    return lifted, True


def direction_to_action(direction_grasp: NDArray[np.float64]) -> NDArray[np.float32]:
    """Continuous action ``(2,)`` for unit direction(s) given in the target grasp frame."""
    theta, phi = geometry.direction_to_angles(direction_grasp)
    action = np.stack([theta / np.pi, phi / (np.pi / 2.0)], axis=-1)
    return np.clip(action, -1.0, 1.0).astype(np.float32)
