"""The Panda picks one object up and carries it in its hand: the ``held`` sequence's actor.

Before frame 0 the arm grasps one object from above under physics: the hand straight down
over its centre, the fingers open, closing across its narrowest horizontal side (at most
``MAX_SPAN``) ``GRIP_DEPTH`` below its top, with ``envs.panda.Panda.close_gripper``'s
force. Frame 0 shows it grasped where it stood; frame ``k``'s hand is ``k * rate``
centimetres along a path of ``LIFT`` straight up, then ``CARRY`` sideways (across the
camera's line of sight, towards its optical axis where the arm reaches, so that it stays
in view) while the hand turns ``TURN`` about the vertical, streamed as joint
targets (``envs.arm_push.stream``) while the simulation steps. Nothing holds the object but
the fingers' friction (no constraint, no teleport): the truth of every frame is its
simulated pose, and the fingers hide part of it.

The object is the first of the scene's objects, narrowest first (the most room between the
open fingers), whose box fits between them and for which the arm reaches the grasp and
the whole path (carried either way). This is the simulator's sequence generator:
it reads the scene's truth (the objects' poses and sizes) to stage the grasp, as a scripted
demonstration would; perception never sees any of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from envs.arm_push import WAYPOINT, UnplayableError, joints_along, stream
from envs.motion import READY_Q, follow, interpolate
from envs.panda import MAX_WIDTH
from envs.scene import TABLE_TOP_Z, TabletopScene
from geometry.rigid import make_T, rot_z
from grasping import panda_ik
from grasping.slide import DOWN, FINGERTIP_DEPTH

if TYPE_CHECKING:
    from envs.sequences import Motion

__all__ = ["ArmHold", "NoHoldError"]

MAX_SPAN = 0.072
"""Widest side the open fingers (8 cm) close across, metres: 4 mm to spare on each side
as they come down."""
GRIP_DEPTH = 0.03
"""The grasp frame this far below the object's top (at most half its height), metres."""
TIP_CLEARANCE = 0.008
"""The fingertips stay this far above the table at the grasp, metres."""
ABOVE = 0.12
"""The open hand comes down onto the grasp from this high above it, metres."""
LIFT = 0.12
"""The hand first rises this far, metres."""
CARRY = 0.15
"""Then moves this far sideways, metres."""
TURN = np.deg2rad(45.0)
"""While turning this far about the vertical, rad."""
SPEED = 0.05
"""Hand speed along the path, m/s."""


class NoHoldError(UnplayableError):
    """No object of the scene can be grasped from above and carried: a scene seed a held
    sequence cannot be played on."""


@dataclass
class ArmHold:
    """One staged hold: which object, the path of the hand, and where along it it is."""

    scene: TabletopScene
    body_id: int
    """The object held."""
    joints: np.ndarray
    """(W, 7) the joints along the path, one every ``WAYPOINT`` from the grasp."""
    q_grasp: np.ndarray
    """(7,) the joints at the grasp."""
    q_above: np.ndarray
    """(7,) the joints ``ABOVE`` over the grasp."""
    q_before: np.ndarray
    """(7,) the arm's joints before the hold was staged (put back by ``remove``)."""
    poses_before: dict[int, np.ndarray]
    """Body id -> (4, 4) every object's ``T_world_obj`` before it (put back by ``remove``)."""
    travelled: float = 0.0
    """Where the hand is along the path now, metres."""

    @property
    def length(self) -> float:
        """The path's length, metres."""
        return (len(self.joints) - 1) * WAYPOINT

    @classmethod
    def start(cls, scene: TabletopScene, motion: Motion) -> ArmHold:
        """Choose the object (see the module docstring), grasp it and close the hand."""
        if scene.panda is None:
            raise ValueError("a held sequence needs the scene's robot")
        poses = {o.body_id: scene.T_world_obj(o.body_id) for o in scene.objects}
        camera = motion.T_world_cam0
        right = camera[:3, 0] * [1.0, 1.0, 0.0]  # the image's x axis, level
        across = right / max(float(np.linalg.norm(right)), 1e-9)
        for body, T in sorted(poses.items(), key=lambda item: _span(scene, *item)):
            # Carried towards the image's centre first, so that it stays in view.
            off = float((T[:3, 3] - camera[:3, 3]) @ across)
            first = -1.0 if off > 0 else 1.0
            for side in (first, -first):
                found = _path(T, scene.object(body).size, side * across, motion.sign)
                if found is not None:
                    hold = cls(scene, body, *found, scene.panda.joint_positions(), poses)
                    hold._grasp()
                    return hold
        raise NoHoldError(
            f"no object of scene {scene.seed} can be grasped from above and carried: none "
            f"is under {100 * MAX_SPAN:.1f} cm across, or the arm reaches none; try another seed"
        )

    def _grasp(self) -> None:
        """Fingers open, over the grasp via the raised pose, down, and close."""
        panda = self.scene.panda
        panda.open_gripper(width=MAX_WIDTH)
        step = np.deg2rad(3.0)
        path = np.concatenate(
            [
                interpolate(panda.joint_positions(), READY_Q, step),
                interpolate(READY_Q, self.q_above, step),
            ]
        )
        follow(panda, path, 3.0)
        follow(panda, np.stack([self.q_above, self.q_grasp]), 2.0)
        panda.close_gripper()

    def place(self, motion: Motion, frame: int, frames: int) -> None:
        """Carry on to frame ``frame``: the hand ``frame * rate`` cm along the path (at most
        its length), streamed from where it is under physics."""
        goal = min(frame * 0.01 * motion.rate, self.length)
        stream(self.scene.panda, self.joints, self.travelled, goal, SPEED)
        self.travelled = max(goal, self.travelled)

    def remove(self) -> None:
        """Put the arm (fingers open) and every object back where they were before."""
        self.scene.panda.reset_joints(self.q_before)
        for body, T in self.poses_before.items():
            self.scene.set_pose(body, T)


def _span(scene: TabletopScene, body: int, T_world_obj: np.ndarray) -> float:
    """The narrowest horizontal side of the object's box, metres."""
    up = int(np.argmax(np.abs(T_world_obj[2, :3])))
    return float(min(s for k, s in enumerate(scene.object(body).size) if k != up))


def _path(T_world_obj: np.ndarray, size: np.ndarray, across: np.ndarray, sign: float):
    """((W, 7) the path's joints, (7,) the grasp's, (7,) those above it) of grasping the
    object of box ``size`` at ``T_world_obj`` from above and carrying it along ``across``
    ((3,) horizontal unit) turning by ``sign * TURN``; None where it does not fit or reach."""
    R = T_world_obj[:3, :3]
    up = int(np.argmax(np.abs(R[2])))  # the box axis nearest the vertical
    height = float(size[up])
    sides = [k for k in range(3) if k != up]
    narrow = min(sides, key=lambda k: size[k])
    if size[narrow] > MAX_SPAN:
        return None
    closing = R[:, narrow] - R[2, narrow] * np.array([0.0, 0.0, 1.0])
    phi = float(np.arctan2(closing[1], closing[0]))
    top = T_world_obj[2, 3] + 0.5 * height
    grasp = T_world_obj[:3, 3].copy()
    grasp[2] = top - min(GRIP_DEPTH, 0.5 * height)
    if grasp[2] - FINGERTIP_DEPTH < TABLE_TOP_Z + TIP_CLEARANCE:
        grasp[2] = TABLE_TOP_Z + TIP_CLEARANCE + FINGERTIP_DEPTH
    lift = np.linspace(0.0, LIFT, int(round(LIFT / WAYPOINT)) + 1)
    carry = np.linspace(0.0, CARRY, int(round(CARRY / WAYPOINT)) + 1)[1:]
    rise = grasp + lift[:, None] * [0.0, 0.0, 1.0]
    targets = np.concatenate([rise, rise[-1] + carry[:, None] * across])
    turn = np.concatenate([np.zeros(len(lift)), sign * TURN * carry / CARRY])
    # Closing along ``closing``: DOWN @ rot_z(yaw) closes along (-sin yaw, -cos yaw, 0).
    for yaw in (-phi - 0.5 * np.pi, -phi + 0.5 * np.pi):
        R_grasp = DOWN @ rot_z(yaw)
        q_above, ok = panda_ik.solve(make_T(R_grasp, grasp + [0.0, 0.0, ABOVE])[None], READY_Q)
        if not ok[0]:
            continue
        q_grasp, ok = panda_ik.solve(make_T(R_grasp, grasp)[None], q_above[0])
        if not ok[0]:
            continue
        # Turning the hand about the vertical: rot_z(t) @ DOWN @ rot_z(yaw).
        Rs = np.array([rot_z(t) @ R_grasp for t in turn])
        joints = joints_along(Rs, targets, q_grasp[0])
        if joints is not None:
            return joints, q_grasp[0], q_above[0]
    return None
