"""Parallel-jaw hand geometry (GPD's cfg/hand_geometry.cfg defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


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
        for name, value in asdict(self).items():
            if not value > 0:
                raise ValueError(f"HandGeometry.{name} must be positive, got {value}")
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
