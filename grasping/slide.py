"""The slide pre-grasp: what is planned for pressing a flat object down with the closed
fingers and dragging it by friction towards the table's edge, world frame.

A ``SlidePlan`` says where the fingertips press (a point on the object's top), which way
and how far they drag it; ``envs.slide`` executes it under physics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OVERHANG = 0.06
"""How far a flat object must reach past the table's edge for a grasp across its thin side,
metres. Measured with the planners (``tests/grasping/test_overhang_grasp.py``): a 20 x 12 x
3 cm box is planned from 6 cm on, taken along the edge by an off-centre face grasp whose
6.4 cm wide hand body, below the table's plane, must clear the edge; from outside the
table, towards it, the side edges lie beyond the arm's reach."""


@dataclass(frozen=True)
class SlidePlan:
    """A straight slide of the fingertips over the table, world frame, metres."""

    contact_world: np.ndarray
    """(3,) where the closed fingertips first press: a point on the object's top."""
    direction_world: np.ndarray
    """(3,) unit horizontal direction of the drag (its z is 0)."""
    distance: float
    """How far the fingertips drag, metres (> 0)."""

    def __post_init__(self) -> None:
        contact = np.asarray(self.contact_world, dtype=float)
        direction = np.asarray(self.direction_world, dtype=float)
        if contact.shape != (3,) or not np.all(np.isfinite(contact)):
            raise ValueError(f"a slide's contact must be a finite (3,) point, got {contact}")
        if direction.shape != (3,) or not np.all(np.isfinite(direction)):
            raise ValueError(f"a slide's direction must be a finite (3,) vector, got {direction}")
        horizontal = np.array([direction[0], direction[1], 0.0])
        norm = float(np.linalg.norm(horizontal))
        if norm < 1e-6 or abs(direction[2]) > 1e-6 * max(norm, 1.0):
            raise ValueError(f"a slide's direction must be horizontal, non-zero: {direction}")
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"a slide's distance must be positive, got {self.distance}")
        object.__setattr__(self, "contact_world", contact)
        object.__setattr__(self, "direction_world", horizontal / norm)
        object.__setattr__(self, "distance", float(self.distance))

    @property
    def end_world(self) -> np.ndarray:
        """(3,) where the fingertips stop pressing."""
        return self.contact_world + self.distance * self.direction_world
