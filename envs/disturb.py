"""A seeded disturbance: the object a pick has just estimated is pushed before the arm
reaches it (someone nudges it, it is bumped), so a grasp planned from the first look
misses unless the robot looks again.

The push is a rigid move along the table: a turn about the object's vertical axis through
its centre and a horizontal shift, drawn from the episode's seed, then the physics settles
it. The object keeps its height and stays on the table (the shift is shortened to keep its
centre ``margin`` inside the table's edges). It is a move of the world, as a hand would
make, not a perception: nothing the robot perceives reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.scene import TABLE_X, TABLE_Y, TabletopScene
from geometry.rigid import rot_z

__all__ = ["Push", "PushConfig", "push_object"]


@dataclass(frozen=True)
class PushConfig:
    """How far a push moves an object."""

    distance_m: tuple[float, float] = (0.04, 0.08)
    """Shift along the table, drawn uniformly in this range, metres."""
    turn_deg: tuple[float, float] = (15.0, 40.0)
    """Turn about the vertical, its size drawn uniformly in this range (either way), degrees."""
    margin_m: float = 0.1
    """The centre stays at least this far inside the table's edges."""


@dataclass(frozen=True)
class Push:
    """What a push did."""

    shift_m: np.ndarray
    """(2,) the horizontal shift asked for (after keeping to the table)."""
    turn_deg: float
    """The turn about the vertical, degrees (signed)."""
    moved_m: float
    """How far the object's centre ended from where it was, after settling."""


def push_object(
    scene: TabletopScene,
    body_id: int,
    rng: np.random.Generator,
    config: PushConfig = PushConfig(),
) -> Push:
    """Push object ``body_id`` along the table by a seeded shift and turn, and settle."""
    T = scene.T_world_obj(body_id)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    shift = rng.uniform(*config.distance_m) * np.array([np.cos(angle), np.sin(angle)])
    turn = float(rng.choice([-1.0, 1.0]) * rng.uniform(*config.turn_deg))
    lo = np.array([TABLE_X[0], TABLE_Y[0]]) + config.margin_m
    hi = np.array([TABLE_X[1], TABLE_Y[1]]) - config.margin_m
    shift = np.clip(T[:2, 3] + shift, lo, hi) - T[:2, 3]
    moved = T.copy()
    moved[:3, :3] = rot_z(np.radians(turn)) @ T[:3, :3]
    moved[:2, 3] = T[:2, 3] + shift
    scene.set_pose(body_id, moved)
    scene.settle(check=False)
    after = scene.T_world_obj(body_id)
    return Push(
        shift_m=shift, turn_deg=turn, moved_m=float(np.linalg.norm(after[:3, 3] - T[:3, 3]))
    )
