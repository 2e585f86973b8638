"""Grasp execution with the full Panda arm in PyBullet, and its outcomes.

``execute_plan`` takes a ``grasping.planners.GraspPlan`` for one object of a
``TabletopScene`` and runs it under physics only: no teleporting, no constraint between
gripper and object, no changed masses, no collision switched off.

1. Check the joint path current -> pre-grasp (straight in joint space, else via a raised
   ready pose) and the approach pre-grasp -> grasp for collisions of the arm with the table
   and the objects, before anything moves: the joints are set on a saved copy of the
   simulation state, ``getClosestPoints`` is asked at every few degrees, and the state is
   restored exactly.
2. Drive along that path to the pre-grasp, fingers at the plan's opening.
3. Approach in a straight line (through the planner's IK waypoints on it).
4. Close with a set force; lift 15 cm; shake.
5. Success: the object's lowest point is at least 10 cm above the table after the shake,
   both fingers touch it, and the finger width is in (0, 8 cm).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
import pybullet as p

from envs.panda import ARM_JOINTS, FINGER_JOINTS, MAX_WIDTH, Panda
from envs.scene import TABLE_TOP_Z, TabletopScene

if TYPE_CHECKING:
    from grasping.planners import GraspPlan, PlanFailure

READY_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""Arm raised above the table, the detour when the direct joint path is blocked, rad."""


class Outcome(IntEnum):
    """What became of one pick."""

    SUCCESS = 0
    NO_GRASP_FOUND = 1
    IK_FAILED = 2
    PATH_IN_COLLISION = 3
    SLIPPED = 4
    """Held after closing, dropped during the lift or the shake."""
    MISSED = 5
    """The fingers closed without holding the object between both of them."""
    KNOCKED_OVER = 6
    """The object tipped over (or was pushed away) and was not picked."""
    EMPTY_ESTIMATE = 7
    OBJECT_UNREACHABLE = 8
    ERROR = 9
    """The episode raised (or its worker process died); the reason names the error. Never
    an outcome of ``execute_plan``: the evaluations record it instead of crashing."""


@dataclass(frozen=True)
class ExecutionConfig:
    """How a plan is executed and judged."""

    close_force: float = 40.0
    """Finger force while closing and holding, N per finger."""
    joint_speed: float = 1.0
    """Largest joint speed on the way to the pre-grasp, rad/s."""
    approach_time: float = 1.5
    """Duration of the straight approach, s."""
    lift_time: float = 1.5
    """Duration of the lift, s."""
    shake_amplitude: float = 0.08
    """Amplitude of the shake on the base and wrist joints, rad."""
    shake_frequency: float = 1.5
    """Shake frequency, Hz."""
    shake_cycles: int = 2
    """Full shake cycles."""
    path_resolution: float = np.deg2rad(3.0)
    """Largest joint change between two collision-checked configurations, rad."""
    path_margin: float = 0.005
    """Clearance the arm must keep from the table and the objects along the path, metres."""
    success_height: float = 0.10
    """Lowest point of the object above the table for a success, metres."""
    tipped_angle: float = np.deg2rad(30.0)
    """Tilt of the object's up axis beyond which it counts as knocked over, rad."""


@dataclass(frozen=True)
class ExecutionResult:
    """The outcome of one pick and what was measured."""

    outcome: Outcome
    reason: str
    height_above_table: float = 0.0
    """Lowest point of the object above the table at the end, metres."""
    finger_width: float = 0.0
    """Distance between the finger pads at the end, metres."""
    fingers_touching: tuple[bool, bool] = (False, False)
    """Whether the (left, right) finger touches the object at the end."""
    steps: int = 0
    """Simulation steps taken."""


_FAILURE_OUTCOME = {
    "EMPTY_ESTIMATE": Outcome.EMPTY_ESTIMATE,
    "NO_GRASP_FOUND": Outcome.NO_GRASP_FOUND,
    "OBJECT_UNREACHABLE": Outcome.OBJECT_UNREACHABLE,
    "IK_FAILED": Outcome.IK_FAILED,
}


def result_of_failure(failure: PlanFailure) -> ExecutionResult:
    """The outcome of a pick whose planning failed (nothing was executed)."""
    return ExecutionResult(outcome=_FAILURE_OUTCOME[failure.reason.name], reason=failure.detail)


def scene_points_world(
    scene: TabletopScene, *, target_body: int, spacing: float = 0.01, rng: np.random.Generator
) -> np.ndarray:
    """(N, 3) ground-truth points of everything but the target, world frame, metres.

    The table top on a ``spacing`` grid over the workspace plus surface samples of the other
    objects: the observation the oracle planner gets.
    """
    x = np.arange(0.2, 0.8 + 1e-9, spacing)
    y = np.arange(-0.35, 0.35 + 1e-9, spacing)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    points = [np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, TABLE_TOP_Z)], axis=-1)]
    for obj in scene.objects:
        if obj.body_id == target_body:
            continue
        surface = obj.instance.visual.sample(2000, seed=int(rng.integers(2**31)))
        T = scene.T_world_obj(obj.body_id)
        points.append(surface @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(points)


def _interpolate(q_a: np.ndarray, q_b: np.ndarray, step: float) -> np.ndarray:
    """(W, 7) joint path from q_a to q_b (both included), no joint moving more than ``step``."""
    num = max(int(np.ceil(np.abs(q_b - q_a).max() / step)), 1)
    s = np.linspace(0.0, 1.0, num + 1)[:, None]
    return q_a + s * (q_b - q_a)


def _path_collision(
    scene: TabletopScene,
    path: np.ndarray,
    *,
    opening: float,
    skip_bodies: tuple[int, ...],
    margin: float,
) -> str:
    """Check an arm path for collisions with the table and objects; '' if it is free.

    The joints are set along the path on a saved simulation state, which is restored
    before returning: no simulation step is taken, so nothing else moves.
    """
    panda, client = scene.panda, scene.client
    obstacles = [scene.table_id] + [
        o.body_id for o in scene.objects if o.body_id not in skip_bodies
    ]
    state = p.saveState(physicsClientId=client)
    try:
        for q in path:
            for j, angle in zip(ARM_JOINTS, q):
                p.resetJointState(panda.body_id, j, float(angle), physicsClientId=client)
            for j in FINGER_JOINTS:
                p.resetJointState(panda.body_id, j, 0.5 * opening, physicsClientId=client)
            for body in obstacles:
                # The base link (-1) stands on the table; every other link must stay clear.
                for link in range(p.getNumJoints(panda.body_id, physicsClientId=client)):
                    hits = p.getClosestPoints(
                        panda.body_id, body, margin, linkIndexA=link, physicsClientId=client
                    )
                    if hits:
                        what = "table" if body == scene.table_id else f"object {body}"
                        return f"link {link} comes within {margin * 1e3:.0f} mm of the {what}"
        return ""
    finally:
        p.restoreState(stateId=state, physicsClientId=client)
        p.removeState(state, physicsClientId=client)


def _follow(panda: Panda, path: np.ndarray, duration: float) -> int:
    """Stream the joint path ``path`` (W, 7) as position targets over ``duration`` seconds,
    then let the arm settle on its end; returns the steps taken."""
    steps = max(int(round(duration * 240)), 1)
    s = np.linspace(0.0, 1.0, steps)
    # Smooth start and stop (cubic ease) so that held objects are not jerked.
    s = 3 * s**2 - 2 * s**3
    knots = np.linspace(0.0, 1.0, len(path))
    for value in s:
        q = np.array([np.interp(value, knots, path[:, j]) for j in range(path.shape[1])])
        panda.set_arm_targets(q)
        panda.step()
    panda.move_to_joints(path[-1], max_steps=240, max_velocity=None)
    return steps + 240


def _lowest_point(scene: TabletopScene, body: int) -> float:
    """Height of the object's lowest collision vertex above the table, metres.

    From the pose and the instance's own geometry: ``getAABB`` of these compound bodies
    reaches centimetres below the true shape.
    """
    T = scene.T_world_obj(body)
    vertices = np.concatenate(scene.object(body).instance.collision_pieces)
    return float((vertices @ T[2, :3] + T[2, 3]).min()) - TABLE_TOP_Z


def _tilt(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle between the object's up axes (canonical z) in two poses, rad."""
    return float(np.arccos(np.clip(T_a[:3, 2] @ T_b[:3, 2], -1.0, 1.0)))


def execute_plan(
    scene: TabletopScene,
    plan: GraspPlan,
    *,
    target_body: int,
    config: ExecutionConfig | None = None,
) -> ExecutionResult:
    """Run a grasp plan on object ``target_body`` of ``scene`` and judge it.

    Args:
        scene: the scene, its Panda at rest wherever it is.
        plan: a plan from a ``grasping`` planner for that object.
        target_body: PyBullet body id of the object to pick.
        config: execution and success settings.
    """
    cfg = config or ExecutionConfig()
    panda = scene.panda
    q_start = panda.joint_positions()
    opening = float(np.clip(plan.opening, 0.0, MAX_WIDTH))
    check = dict(opening=opening, margin=cfg.path_margin)
    step = cfg.path_resolution
    path = _interpolate(q_start, plan.q_pregrasp, step)
    blocked = _path_collision(scene, path, skip_bodies=(), **check)
    if blocked:
        detour = np.concatenate(
            [_interpolate(q_start, READY_Q, step), _interpolate(READY_Q, plan.q_pregrasp, step)]
        )
        if not _path_collision(scene, detour, skip_bodies=(), **check):
            path, blocked = detour, ""
    if blocked:
        return ExecutionResult(Outcome.PATH_IN_COLLISION, f"path to the pre-grasp: {blocked}")
    approach = np.concatenate(
        [_interpolate(a, b, step)[:-1] for a, b in zip(plan.q_approach[:-1], plan.q_approach[1:])]
        + [plan.q_approach[-1:]]
    )
    # The fingers end around the target, so only the table and other objects count here.
    blocked = _path_collision(scene, approach, skip_bodies=(target_body,), **check)
    if blocked:
        return ExecutionResult(Outcome.PATH_IN_COLLISION, f"approach: {blocked}")

    T_start = scene.T_world_obj(target_body)
    panda.set_finger_target(opening, cfg.close_force)
    duration = float(np.abs(np.diff(path, axis=0)).sum(axis=0).max()) / cfg.joint_speed
    steps = _follow(panda, path, max(duration, 0.5))
    steps += _follow(panda, approach, cfg.approach_time)
    width = panda.close_gripper(cfg.close_force)
    steps += 240
    touching = panda.fingers_touching(target_body)
    T_closed = scene.T_world_obj(target_body)
    if not all(touching) or width <= 1e-3:
        if _tilt(T_start, T_closed) > cfg.tipped_angle:
            return ExecutionResult(
                Outcome.KNOCKED_OVER,
                "the object tipped over before the fingers closed on it",
                _lowest_point(scene, target_body),
                width,
                touching,
                steps,
            )
        return ExecutionResult(
            Outcome.MISSED,
            f"fingers closed to {width * 1e3:.1f} mm touching (left, right) = {touching}",
            _lowest_point(scene, target_body),
            width,
            touching,
            steps,
        )

    steps += _follow(panda, np.stack([plan.q_grasp, plan.q_lift]), cfg.lift_time)
    steps += _shake(panda, plan.q_lift, cfg)
    panda.step(120)
    steps += 120
    height = _lowest_point(scene, target_body)
    width = panda.finger_width()
    touching = panda.fingers_touching(target_body)
    held = all(touching) and 0.0 < width < MAX_WIDTH
    if held and height >= cfg.success_height:
        return ExecutionResult(
            Outcome.SUCCESS,
            f"held {height * 1e2:.1f} cm above the table",
            height,
            width,
            touching,
            steps,
        )
    if _tilt(T_start, scene.T_world_obj(target_body)) > cfg.tipped_angle and height < 0.02:
        reason = "dropped during the lift or the shake and fell over"
    else:
        reason = f"dropped: {height * 1e2:.1f} cm above the table, touching {touching}"
    return ExecutionResult(Outcome.SLIPPED, reason, height, width, touching, steps)


def _shake(panda: Panda, q_centre: np.ndarray, cfg: ExecutionConfig) -> int:
    """Swing the base and wrist joints sinusoidally about ``q_centre``; returns the steps."""
    steps = int(round(cfg.shake_cycles / cfg.shake_frequency * 240))
    offset = np.zeros(7)
    for k in range(steps):
        phase = np.sin(2 * np.pi * cfg.shake_frequency * k / 240)
        offset[0] = cfg.shake_amplitude * phase
        offset[5] = cfg.shake_amplitude * phase
        panda.set_arm_targets(np.clip(q_centre + offset, panda.lower_limits, panda.upper_limits))
        panda.step()
    panda.move_to_joints(q_centre, max_steps=240, max_velocity=None)
    return steps + 240
