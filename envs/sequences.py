"""Scripted motion for tracking sequences: where the camera and every object are at frame k.

A sequence starts from a settled scene and a camera view, and moves them in closed form
(a scripted kind's frame k depends on k alone, so it can be resumed or replayed exactly)
or by the arm under physics:

- ``turntable``: every object turns about one vertical axis through the objects' mean
  position (a turntable or a lazy Susan), ``rate`` degrees a frame;
- ``orbit``: the objects stay and the camera circles that axis, ``rate`` degrees a frame
  (a camera carried around the table);
- ``slide``: every object slides along one horizontal direction, ``rate`` centimetres a
  frame, turning back every ``period`` frames (a tray pushed to and fro);
- ``occluder``: the turntable's motion while a board (:class:`Occluder`) passes between the
  camera and the objects in the middle half of the sequence, hiding each in turn (a hand
  or an arm passing in front);
- ``pushed``: the camera and the objects stay while the Panda pushes one object across the
  table with its closed fingers, ``rate`` centimetres a frame (``envs.arm_push``);
- ``held``: the Panda has grasped one object and lifts and carries it in its hand, ``rate``
  centimetres a frame, its fingers hiding part of it (``envs.arm_hold``).

The scripted kinds move the objects kinematically (``TabletopScene.set_pose``): their truth
is the script, not physics. A pushed or held object moves by physics alone, and its truth
is its simulated pose, and their frames must be played in order (the physics runs forward).
Directions come from the sequence's seed. What acts in a sequence besides the script (the
occluder's board, the pushing or carrying arm) is its actor (:func:`start_actor`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, get_args

import numpy as np
import pybullet as p

from envs.scene import TABLE_TOP_Z, TabletopScene
from envs.transforms import pos_quat_xyzw_from_T
from geometry.rigid import rot_z

if TYPE_CHECKING:
    from envs.arm_hold import ArmHold
    from envs.arm_push import ArmPush

__all__ = [
    "PHYSICAL_KINDS",
    "SEQUENCE_KINDS",
    "Motion",
    "Occluder",
    "SequenceKind",
    "set_frame",
    "start_actor",
]

SequenceKind = Literal["turntable", "orbit", "slide", "occluder", "pushed", "held"]
SEQUENCE_KINDS: tuple[str, ...] = get_args(SequenceKind)
PHYSICAL_KINDS = ("pushed", "held")
"""The kinds whose objects the robot moves under physics: the script leaves them alone."""


@dataclass(frozen=True)
class Motion:
    """One sequence's script: its kind, speed, the pivot or direction its seed drew, and
    the state it starts from."""

    kind: SequenceKind
    rate: float
    """Degrees a frame (turntable, orbit, occluder) or centimetres a frame (slide, and the
    hand's of a push or a carry)."""
    T_world_cam0: np.ndarray
    """(4, 4) the camera at frame 0."""
    poses0: dict[int, np.ndarray]
    """Body id -> (4, 4) ``T_world_obj`` at frame 0."""
    sign: float = 1.0
    """+1 or -1: which way it turns."""
    direction: np.ndarray | None = None
    """(2,) unit vector of a slide."""
    period: int = 10
    """Frames a slide goes one way before it turns back."""

    @classmethod
    def start(
        cls,
        kind: SequenceKind,
        rate: float,
        T_world_cam0: np.ndarray,
        poses0: dict[int, np.ndarray],
        rng: np.random.Generator,
    ) -> Motion:
        if kind not in SEQUENCE_KINDS:
            raise ValueError(f"unknown sequence kind {kind!r}; expected {SEQUENCE_KINDS}")
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        if not poses0:
            raise ValueError("a sequence needs at least one object")
        angle = rng.uniform(0.0, 2.0 * np.pi)
        return cls(
            kind=kind,
            rate=float(rate),
            T_world_cam0=np.asarray(T_world_cam0, dtype=float),
            poses0={b: np.asarray(T, dtype=float) for b, T in poses0.items()},
            sign=float(rng.choice([-1.0, 1.0])),
            direction=np.array([np.cos(angle), np.sin(angle)]),
        )

    @property
    def pivot(self) -> np.ndarray:
        """(3,) a point on the vertical axis the turntable and the orbit turn about."""
        return np.mean([T[:3, 3] for T in self.poses0.values()], axis=0)

    def _turn(self, frame: int) -> np.ndarray:
        """(4, 4) the rotation by frame ``frame``'s angle about the vertical pivot axis."""
        T = np.eye(4)
        T[:3, :3] = rot_z(np.radians(self.sign * self.rate * frame))
        T[:3, 3] = self.pivot - T[:3, :3] @ self.pivot
        return T

    def _offset(self, frame: int) -> np.ndarray:
        """(4, 4) the slide's translation at frame ``frame`` (a triangle wave)."""
        phase = frame % (2 * self.period)
        steps = phase if phase <= self.period else 2 * self.period - phase
        T = np.eye(4)
        T[:2, 3] = 0.01 * self.rate * steps * self.direction
        return T

    def camera(self, frame: int) -> np.ndarray:
        """(4, 4) ``T_world_cam`` at frame ``frame``."""
        if self.kind == "orbit":
            return self._turn(frame) @ self.T_world_cam0
        return self.T_world_cam0.copy()

    def poses(self, frame: int) -> dict[int, np.ndarray]:
        """Body id -> (4, 4) ``T_world_obj`` at frame ``frame``; none for a physical kind
        (its objects are where the physics takes them)."""
        if self.kind in PHYSICAL_KINDS:
            return {}
        if self.kind in ("turntable", "occluder"):
            move = self._turn(frame)
        elif self.kind == "slide":
            move = self._offset(frame)
        else:
            move = np.eye(4)
        return {b: move @ T for b, T in self.poses0.items()}


class Occluder:
    """A grey board that passes between the camera and the objects: a static body (no
    mass, so nothing pushes it and it pushes nothing while no physics is stepped) moved
    each frame along a line across the view, halfway from the camera to the objects.

    It is a body of the simulation, not an object of the scene: perception sees it as it
    would see a hand, and the scores never count it.
    """

    SIZE = (0.02, 0.07, 0.5)
    """Thickness (along the view), width (across it) and height, metres."""
    SWEEP = 0.25
    """It crosses from this far to one side of the view's centre line to as far the other."""

    def __init__(self, client: int) -> None:
        self.client = client
        half = [0.5 * x for x in self.SIZE]
        self.body = p.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=p.createVisualShape(
                p.GEOM_BOX,
                halfExtents=half,
                rgbaColor=[0.45, 0.45, 0.45, 1.0],
                physicsClientId=client,
            ),
            basePosition=[0.0, 0.0, -10.0],
            physicsClientId=client,
        )

    def pose(self, motion: Motion, frame: int, frames: int) -> np.ndarray:
        """(4, 4) the board's pose at ``frame`` of ``frames``: out of sight below the floor
        outside the sequence's middle half, else on its way across."""
        T = np.eye(4)
        first, last = frames // 4, (3 * frames) // 4
        if not first <= frame <= last or last == first:
            T[2, 3] = -10.0
            return T
        camera = motion.camera(frame)[:3, 3]
        towards = motion.pivot - camera
        towards[2] = 0.0
        towards /= max(np.linalg.norm(towards), 1e-9)
        across = np.array([-towards[1], towards[0], 0.0])
        share = (frame - first) / (last - first)
        middle = 0.5 * (camera + motion.pivot)
        T[:3, :3] = np.column_stack([towards, across, [0.0, 0.0, 1.0]])
        T[:3, 3] = middle + motion.sign * (2.0 * share - 1.0) * self.SWEEP * across
        T[2, 3] = TABLE_TOP_Z + 0.5 * self.SIZE[2]  # standing on the table
        return T

    def place(self, motion: Motion, frame: int, frames: int) -> None:
        position, quat_xyzw = pos_quat_xyzw_from_T(self.pose(motion, frame, frames))
        p.resetBasePositionAndOrientation(
            self.body, position, quat_xyzw, physicsClientId=self.client
        )

    def remove(self) -> None:
        p.removeBody(self.body, physicsClientId=self.client)


def start_actor(motion: Motion, scene: TabletopScene) -> Occluder | ArmPush | ArmHold | None:
    """What acts in ``motion``'s sequence besides the script, staged in ``scene``: the
    occluder's board, the pushing arm (brought to its start), the arm holding an object
    (grasped), or None; ``envs.arm_push.UnplayableError`` where the scene has nothing the
    arm can push or hold. Each has ``place(motion, frame, frames)`` and ``remove()`` (which
    puts back what it moved)."""
    if motion.kind == "occluder":
        return Occluder(scene.client)
    if motion.kind == "pushed":
        from envs.arm_push import ArmPush

        return ArmPush.start(scene, motion)
    if motion.kind == "held":
        from envs.arm_hold import ArmHold

        return ArmHold.start(scene, motion)
    return None


def set_frame(
    motion: Motion,
    scene: TabletopScene,
    frame: int,
    frames: int,
    actor: Occluder | ArmPush | ArmHold | None = None,
) -> np.ndarray:
    """Move ``scene``'s objects (and ``actor``, if any: ``start_actor``'s) to frame
    ``frame`` of a sequence of ``frames``; returns the camera's (4, 4) ``T_world_cam``
    there. eval-track and export-capture play a sequence with it, so both show the same
    frames. A physical kind's frames must be played in order (the physics runs forward)."""
    for body, T in motion.poses(frame).items():
        scene.set_pose(body, T)
    if actor is not None:
        actor.place(motion, frame, frames)
    return motion.camera(frame)
