"""The Panda pushes one object across the table: the ``pushed`` tracking sequence's actor.

Before frame 0 the arm closes its fingers and goes, under physics, over a point just
behind one object (hand down, its wide side across the push, the fingers leaning
``TILT`` forward so that they, not the palm, lead), then down until its fingertips are
``PUSH_HEIGHT`` above the table there. Frame ``k``'s fingertips are ``k * rate``
centimetres further along the push line (at most ``MAX_PUSH``): the joints along the line
(the closed-form IK, ``grasping.panda_ik``) are streamed as position targets at
``PUSH_SPEED`` while the simulation steps, so the object moves only because the hand
presses on its side (the fingers; a bowl's flared rim meets the hand where the fingers
join it): no constraint, no teleport. It may turn, slip along the fingers or knock another
object: the truth of every frame is the simulated pose.

The object and the direction are the first, of the scene's objects and the eight headings
from the sequence's seeded direction (in 45 degree steps), for which the start is clear of
the other objects, the push ends on the table and the arm reaches the whole line, tried
heading towards the camera first: the hand then comes down behind the object as the camera
sees it, not in front of it (the camera stands across the table from the robot). This is
the simulator's sequence generator: it reads the scene's truth (the objects' poses and
sizes) to stage the push; perception never sees any of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from envs.motion import READY_Q, follow, interpolate
from envs.scene import TABLE_TOP_Z, TABLE_X, TABLE_Y, TabletopScene
from geometry.rigid import make_T, rot_y, rot_z
from grasping import panda_ik
from grasping.slide import DOWN, FINGERTIP_DEPTH

if TYPE_CHECKING:
    from envs.sequences import Motion

__all__ = ["WAYPOINT", "ArmPush", "NoPushError", "UnplayableError", "joints_along", "stream"]

PUSH_HEIGHT = 0.015
"""Fingertips above the table while pushing, metres: below the middle of every object the
categories draw (so the push does not tip it) and clear of the table (no rubbing on it)."""
CLEARANCE = 0.025
"""The fingertips start this far behind the side of the object's box, metres."""
ABOVE = 0.25
"""The hand comes down onto the start from this high above the table, metres: above the
tallest object, so the approach touches none."""
MAX_PUSH = 0.15
"""Farthest the fingertips travel along the line, metres (then they stay): the object,
pushed towards the camera, stays in view."""
PUSH_SPEED = 0.05
"""Fingertip speed along the line, m/s."""
TABLE_MARGIN = 0.1
"""The object's centre, pushed the whole way, stays this far inside the table's edges."""
TILT = np.deg2rad(25.0)
"""The fingers lean this far forward from straight down, rad: the palm, 2 cm wider than the
fingers along the push, stays behind them (pushing straight down, it meets any object
taller than the fingers first)."""
WAYPOINT = 0.01
"""Spacing of a path's IK waypoints, metres."""
_Q7_STEP = 0.15
"""Largest turn of the seventh joint between two waypoints, rad (no branch jump)."""


class UnplayableError(ValueError):
    """A scene an arm's sequence kind cannot be played on: nothing in it the arm can push,
    or take from above and carry (the message names the scene)."""


class NoPushError(UnplayableError):
    """No object of the scene can be pushed from any heading (out of reach or blocked): a
    scene seed a pushed sequence cannot be played on."""


@dataclass
class ArmPush:
    """One staged push: which object, along which line, and where the fingertips are."""

    scene: TabletopScene
    body_id: int
    """The object pushed."""
    start_world: np.ndarray
    """(3,) the fingertips' start, world frame, metres."""
    direction_world: np.ndarray
    """(3,) unit horizontal push direction."""
    distance: float
    """How far the fingertips travel at most, metres."""
    joints: np.ndarray
    """(W, 7) the joints along the line, one every ``WAYPOINT`` from the start."""
    q_above: np.ndarray
    """(7,) the joints with the hand ``ABOVE`` over the start, as on the line."""
    q_before: np.ndarray
    """(7,) the arm's joints before the push was staged (put back by ``remove``)."""
    poses_before: dict[int, np.ndarray]
    """Body id -> (4, 4) every object's ``T_world_obj`` before it (put back by ``remove``)."""
    travelled: float = 0.0
    """Where the fingertips are along the line now, metres."""

    @classmethod
    def start(cls, scene: TabletopScene, motion: Motion) -> ArmPush:
        """Choose the push (see the module docstring) and bring the arm to its start."""
        if scene.panda is None:
            raise ValueError("a pushed sequence needs the scene's robot")
        poses = {o.body_id: scene.T_world_obj(o.body_id) for o in scene.objects}
        heading0 = float(np.arctan2(motion.direction[1], motion.direction[0]))
        camera = motion.T_world_cam0[:2, 3]
        tried = []
        for order, body in enumerate(poses):
            toward = camera - poses[body][:2, 3]
            toward /= max(float(np.linalg.norm(toward)), 1e-9)
            for k in range(8):
                heading = heading0 + motion.sign * k * np.pi / 4
                along = float(np.cos(heading) * toward[0] + np.sin(heading) * toward[1])
                tried.append((-round(along, 6), order, k, body, heading))
        for *_, body, heading in sorted(tried):
            line = _line(scene, poses, body, heading, MAX_PUSH)
            if line is None:
                continue
            push = cls(
                scene,
                body,
                line[0],
                np.array([np.cos(heading), np.sin(heading), 0.0]),
                MAX_PUSH,
                line[1],
                line[2],
                scene.panda.joint_positions(),
                poses,
            )
            push._approach()
            return push
        raise NoPushError(
            f"no object of scene {scene.seed} can be pushed: every heading is out of the "
            "arm's reach, off the table or blocked by another object; try another seed"
        )

    def _approach(self) -> None:
        """Fingers closed, over the start via the raised pose, then down onto it."""
        panda = self.scene.panda
        panda.close_gripper()
        step = np.deg2rad(3.0)
        path = np.concatenate(
            [
                interpolate(panda.joint_positions(), READY_Q, step),
                interpolate(READY_Q, self.q_above, step),
            ]
        )
        follow(panda, path, 3.0)
        follow(panda, np.stack([self.q_above, self.joints[0]]), 2.0)

    def place(self, motion: Motion, frame: int, frames: int) -> None:
        """Push on to frame ``frame``: the fingertips ``frame * rate`` cm along the line (at
        most ``distance``), streamed from where they are under physics."""
        goal = min(frame * 0.01 * motion.rate, self.distance)
        stream(self.scene.panda, self.joints, self.travelled, goal, PUSH_SPEED)
        self.travelled = max(goal, self.travelled)

    def remove(self) -> None:
        """Put the arm (fingers open) and every object back where they were before the push."""
        self.scene.panda.reset_joints(self.q_before)
        for body, T in self.poses_before.items():
            self.scene.set_pose(body, T)


def _half_extent(T_world_obj: np.ndarray, size: np.ndarray, direction: np.ndarray) -> float:
    """How far the object's box reaches from its centre along horizontal ``direction``."""
    corners = np.array(np.meshgrid(*[[-0.5 * s, 0.5 * s] for s in size])).reshape(3, -1).T
    return float(np.max((corners @ T_world_obj[:3, :3].T) @ direction))


def _line(scene, poses, body, heading: float, distance: float):
    """((3,) the fingertips' start, (W, 7) the joints along the line, (7,) the joints above
    the start) of pushing ``body`` along ``heading`` (rad), or None where that push is
    blocked, off the table or out of reach."""
    direction = np.array([np.cos(heading), np.sin(heading), 0.0])
    T = poses[body]
    behind = _half_extent(T, scene.object(body).size, direction) + CLEARANCE
    start = T[:3, 3] - behind * direction
    start[2] = TABLE_TOP_Z + PUSH_HEIGHT
    end = T[:3, 3] + distance * direction
    inside = (TABLE_X[0] + TABLE_MARGIN <= end[0] <= TABLE_X[1] - TABLE_MARGIN) and (
        TABLE_Y[0] + TABLE_MARGIN <= end[1] <= TABLE_Y[1] - TABLE_MARGIN
    )
    if not inside:
        return None
    for other, T_other in poses.items():
        if other == body:
            continue
        reach = 0.5 * float(np.linalg.norm(scene.object(other).size[:2])) + CLEARANCE
        if np.linalg.norm(T_other[:2, 3] - start[:2]) < reach:
            return None
    num = int(np.ceil(distance / WAYPOINT)) + 1
    tips = start + np.linspace(0.0, distance, num)[:, None] * direction
    best = None
    # The closing axis across the push: the hand's wide side does not reach over the object.
    for yaw, lean in ((-heading, TILT), (np.pi - heading, -TILT)):
        R = DOWN @ rot_z(yaw) @ rot_y(lean)  # its x along the push, z leaning forward
        targets = tips - FINGERTIP_DEPTH * R[:, 2]
        q_above, ok = panda_ik.solve(make_T(R, targets[0] + [0.0, 0.0, ABOVE])[None], READY_Q)
        if not ok[0]:
            continue
        joints = joints_along(R, targets, q_above[0])
        if joints is None:
            continue
        motion = float(np.abs(np.diff(joints, axis=0)).sum())
        if best is None or motion < best[0]:
            best = (motion, joints, q_above[0])
    return None if best is None else (start, best[1], best[2])


def joints_along(R: np.ndarray, targets: np.ndarray, q: np.ndarray) -> np.ndarray | None:
    """(W, 7) joints with the grasp frame at rotation ``R`` ((3, 3), or (W, 3, 3) one a
    target) and at ``targets`` (W, 3), world frame (the base is at its origin), each solved
    near the previous one (``q`` (7,) first) with the seventh joint turning at most
    ``_Q7_STEP``; None where one is out of reach so."""
    R = np.broadcast_to(np.asarray(R, dtype=float), (len(targets), 3, 3))
    path = []
    for R_k, target in zip(R, targets, strict=True):
        q7 = q[6] + np.linspace(-_Q7_STEP, _Q7_STEP, 7)
        solved, ok = panda_ik.solve(make_T(R_k, target)[None], q, q7_values=q7)
        if not ok[0]:
            return None
        q = solved[0]
        path.append(q)
    return np.array(path)


def stream(panda, joints: np.ndarray, start: float, goal: float, speed: float) -> None:
    """Move ``panda`` along ``joints`` ((W, 7), one every ``WAYPOINT`` metres of the path)
    from path length ``start`` to ``goal`` (metres) at ``speed`` (m/s), as position
    targets while the simulation steps; nothing when ``goal <= start``."""
    if goal <= start:
        return
    knots = np.arange(len(joints)) * WAYPOINT
    s = np.linspace(start, goal, max(int(round((goal - start) / 0.002)), 2))
    path = np.stack([np.interp(s, knots, joints[:, j]) for j in range(7)], axis=1)
    steps = max(int(round((goal - start) / speed * 240)), 1)
    for k in range(steps):
        panda.set_arm_targets(path[min(int((k + 1) * len(path) / steps), len(path) - 1)])
        panda.step()
