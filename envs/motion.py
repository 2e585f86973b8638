"""Moving the Panda to a grasp: the joint paths, checked before moving; following them under
physics; the shake; and stopping on a collision.

The check before moving uses only what the robot knows (``envs.arm_geometry``). A collision
while moving is measured, not predicted: after every step PyBullet's contact points between
the arm and the other bodies are read (simulator truth, as a real arm's torque sensing
would notice the hit), and a contact that counts stops the motion where it is.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import pybullet as p

from envs.arm_geometry import BASE_LINK, ObservedObstacles, panda_model
from envs.panda import FINGER_JOINTS, Panda

if TYPE_CHECKING:
    from envs.scene import TabletopScene
    from grasping.planners import GraspPlan

READY_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""Arm raised above the table, the detour when the direct joint path is blocked, rad."""


Watch = Callable[[], str]
"""Called after every step: '' to go on, else what was hit (the motion stops)."""


def interpolate(q_a: np.ndarray, q_b: np.ndarray, step: float) -> np.ndarray:
    """(W, 7) joint path from q_a to q_b (both included), no joint moving more than ``step``
    (rad) between two configurations."""
    num = max(int(np.ceil(np.abs(q_b - q_a).max() / step)), 1)
    s = np.linspace(0.0, 1.0, num + 1)[:, None]
    return q_a + s * (q_b - q_a)


def checked_paths(
    panda: Panda,
    plan: GraspPlan,
    obstacles: ObservedObstacles,
    *,
    opening: float,
    step: float,
) -> tuple[np.ndarray, np.ndarray, str]:
    """The (W, 7) path to the pre-grasp (direct, else via ``READY_Q``), the (A, 7) approach,
    and why they are refused ('' if they are not)."""
    model = panda_model()

    def frames(q: np.ndarray) -> np.ndarray:
        return model.panda_frames(panda, q, finger_width=opening)

    q_start = panda.joint_positions()
    path = interpolate(q_start, plan.q_pregrasp, step)
    _, blocked = obstacles.first_collision(frames(path))
    if blocked:
        detour = np.concatenate(
            [interpolate(q_start, READY_Q, step), interpolate(READY_Q, plan.q_pregrasp, step)]
        )
        if not obstacles.first_collision(frames(detour))[1]:
            path, blocked = detour, ""
    approach = np.concatenate(
        [interpolate(a, b, step)[:-1] for a, b in zip(plan.q_approach[:-1], plan.q_approach[1:])]
        + [plan.q_approach[-1:]]
    )
    if blocked:
        return path, approach, f"path to the pre-grasp: {blocked}"
    # The target's points are not among the obstacles: the fingers end around it.
    _, blocked = obstacles.first_collision(frames(approach))
    return path, approach, f"approach: {blocked}" if blocked else ""


def follow(
    panda: Panda, path: np.ndarray, duration: float, *, watch: Watch | None = None
) -> tuple[int, str]:
    """Stream the joint path ``path`` (W, 7) as position targets over ``duration`` seconds,
    then let the arm settle on its end (at most 1 s).

    Returns:
        (steps taken, what was hit: '' unless ``watch`` reported a hit, which stops the arm
        where it is).
    """
    steps = max(int(round(duration * 240)), 1)
    s = np.linspace(0.0, 1.0, steps)
    # Smooth start and stop (cubic ease) so that held objects are not jerked.
    s = 3 * s**2 - 2 * s**3
    knots = np.linspace(0.0, 1.0, len(path))
    targets = [
        np.array([np.interp(value, knots, path[:, j]) for j in range(path.shape[1])]) for value in s
    ] + [path[-1]] * 240
    for k, q in enumerate(targets):
        panda.set_arm_targets(q)
        panda.step()
        hit = watch() if watch is not None else ""
        if hit:
            panda.set_arm_targets(panda.joint_positions())
            return k + 1, hit
        settled = np.abs(panda.joint_positions() - path[-1]).max() < 2e-3
        if k >= steps and settled and np.abs(panda.joint_velocities()).max() < 0.05:
            return k + 1, ""
    return len(targets), ""


def shake(
    panda: Panda, q_centre: np.ndarray, *, amplitude: float, frequency: float, cycles: int
) -> int:
    """Swing the base and wrist joints sinusoidally about ``q_centre`` ((7,), rad) by
    ``amplitude`` rad at ``frequency`` Hz for ``cycles`` cycles; returns the steps taken."""
    steps = int(round(cycles / frequency * 240))
    offset = np.zeros(7)
    for k in range(steps):
        phase = np.sin(2 * np.pi * frequency * k / 240)
        offset[0] = amplitude * phase
        offset[5] = amplitude * phase
        panda.set_arm_targets(np.clip(q_centre + offset, panda.lower_limits, panda.upper_limits))
        panda.step()
    panda.move_to_joints(q_centre, max_steps=240, max_velocity=None)
    return steps + 240


FORCE_WINDOW = 4
"""Steps (1/240 s each) the external force is averaged over before it is compared."""


def contact_watch(
    scene: TabletopScene,
    *,
    allow_fingers: bool,
    min_force: float,
    target_body: int | None,
    held_body: int | None = None,
) -> Watch:
    """A ``Watch`` that reports when the arm's external force exceeds ``min_force``.

    The force is the vector sum of the normal forces of the arm's counted contacts with the
    table and the objects (what a real arm's collision reflex estimates from its joint
    torques). Contacts of the base link with the table (it stands there), of any link with
    ``held_body`` (the object in the hand, which the hand's palm may touch) and, with
    ``allow_fingers``, of the fingers with anything, do not count; points merely within
    PyBullet's contact margin carry no force. The report names the link that bears most.
    """
    panda, client = scene.panda, scene.client
    names = {
        j: p.getJointInfo(panda.body_id, j, physicsClientId=client)[12].decode()
        for j in range(p.getNumJoints(panda.body_id, physicsClientId=client))
    }
    names[BASE_LINK] = "panda_link0"

    recent: collections.deque = collections.deque(maxlen=FORCE_WINDOW)

    def watch() -> str:
        total = np.zeros(3)
        heaviest = (0.0, None, None)  # (force, link, body) of the contact bearing most
        for contact in p.getContactPoints(bodyA=panda.body_id, physicsClientId=client):
            body, link, force = contact[2], contact[3], contact[9]
            if body == panda.body_id or body == held_body or force <= 0.0:
                continue
            if (link == BASE_LINK and body == scene.table_id) or (
                allow_fingers and link in FINGER_JOINTS
            ):
                continue
            total += force * np.asarray(contact[7])  # normal on the other body, towards the arm
            heaviest = max(heaviest, (force, link, body))
        # Averaged over the last few steps, as a real arm filters its force estimate: one
        # step's contact impulse (a light object settling on a link) is not a push.
        recent.append(total)
        net = float(np.linalg.norm(np.mean(recent, axis=0)))
        if net <= min_force or heaviest[1] is None:  # no counted contact this step
            return ""
        _, link, body = heaviest
        return f"{names[link]} hit {_body_name(scene, body, target_body)} ({net:.0f} N)"

    return watch


def _body_name(scene: TabletopScene, body: int, target_body: int | None) -> str:
    if body == scene.table_id:
        return "the table"
    if body not in {o.body_id for o in scene.objects}:
        return f"body {body}"
    what = f"the {scene.object(body).category} (body {body})"
    return what + (", the target" if body == target_body else "")
