"""Parallel-jaw hand geometry (GPD's cfg/hand_geometry.cfg defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vpenv.validation import require_positive


@dataclass(frozen=True)
class HandGeometry:
    """Two-finger hand dimensions in metres.

    The hand frame follows GPD: x = approach (palm -> object), y = closing direction (binormal),
    z = hand axis (along the fingers' long edge). The frame's origin is the centre of the palm;
    the fingers reach from x = 0 to x = ``hand_depth``; their inner faces are
    ``outer_diameter / 2 - finger_width`` from the centre line.
    """

    finger_width: float = 0.01
    outer_diameter: float = 0.12
    hand_depth: float = 0.06
    hand_height: float = 0.02
    init_bite: float = 0.01
    max_aperture: float = 0.085

    def __post_init__(self) -> None:
        require_positive(self)
        if self.inner_diameter <= 0:
            raise ValueError("outer_diameter must exceed 2 * finger_width")
        if self.init_bite > self.hand_depth:
            raise ValueError("init_bite cannot exceed hand_depth")

    @property
    def inner_diameter(self) -> float:
        """Distance between the fingers' inner faces when fully open."""
        return self.outer_diameter - 2.0 * self.finger_width

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


#: The Panda gripper as a vpenv hand: the pads open to 0.08 m; fingers 0.046 m long beyond the
#: palm face (tips at 0.1122 m, palm face at 0.0659 m along ``panda_hand`` z), 0.026 m thick along
#: the closing direction at their base (the finger hull's thickness; 0.014 m at the tip) and
#: 0.021 m wide along the hand axis (half of it, 0.0105 m, is ``hand_height``: the project's hand
#: boxes span ``|z| <= hand_height``). From ``franka_panda/meshes/collision/finger.obj``. The hand
#: body behind the palm is wider (0.21 m across the closing direction) than ``outer_diameter``;
#: the arm-level collision check covers it.
PANDA_HAND = HandGeometry(
    finger_width=0.026,
    outer_diameter=0.08 + 2 * 0.026,
    hand_depth=0.046,
    hand_height=0.0105,
    init_bite=0.01,
    max_aperture=0.08,
)

#: The hand names :func:`hand_geometry` knows: ``"gpd"`` is GPD's default hand (the
#: :class:`HandGeometry` defaults, what the shipped classifier was trained for), ``"panda"`` the
#: Franka Panda gripper that executes grasps (:data:`PANDA_HAND`).
HANDS: tuple[str, ...] = ("gpd", "panda")


def hand_geometry(name: str) -> HandGeometry:
    """The :class:`HandGeometry` of a hand name (:data:`HANDS`); an unknown name is a ValueError."""
    if name == "gpd":
        return HandGeometry()
    if name == "panda":
        return PANDA_HAND
    raise ValueError(f"hand must be one of {', '.join(HANDS)}, got {name!r}")


def hand_box_corners(hand: HandGeometry, palm_thickness: float = 0.01) -> NDArray[np.float64]:
    """The 8 corners ``(8, 3)`` of the hand's bounding box in the hand frame: palm and fingers,
    ``-palm_thickness <= x <= hand_depth``, ``|y| <= outer_diameter / 2``, ``|z| <= hand_height``."""
    corners = np.array(np.meshgrid([-palm_thickness, hand.hand_depth], [-0.5, 0.5], [-1.0, 1.0], indexing="ij"))
    corners = corners.reshape(3, -1).T
    corners[:, 1] *= hand.outer_diameter
    corners[:, 2] *= hand.hand_height
    return corners


def lowest_hand_height(poses: ArrayLike, hand: HandGeometry, palm_thickness: float = 0.01) -> NDArray[np.float64]:
    """World height ``(N,)`` of the lowest corner of each hand's bounding box (poses ``(N, 4, 4)``)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    corners = _cached_box_corners(hand, float(palm_thickness))
    return (np.einsum("nj,kj->nk", poses[:, 2, :3], corners) + poses[:, 2, 3, None]).min(axis=1, initial=np.inf)


@lru_cache(maxsize=16)
def _cached_box_corners(hand: HandGeometry, palm_thickness: float) -> NDArray[np.float64]:
    """:func:`hand_box_corners`, made once per hand (read-only): the label and detector table
    tests call :func:`lowest_hand_height` for every batch."""
    corners = hand_box_corners(hand, palm_thickness)
    corners.setflags(write=False)
    return corners
