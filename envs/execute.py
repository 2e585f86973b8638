"""Grasp execution with the full Panda arm in PyBullet, and its outcomes.

``execute_plan`` takes a ``grasping.planners.GraspPlan`` and runs it under physics only: no
teleporting, no constraint between gripper and object, no changed masses, no collision
switched off. Before anything moves, only what the robot knows is used: its own link
geometry and what its camera observed. After that, the physics decides.

1. Check the joint path current -> pre-grasp (straight in joint space, else via a raised
   ready pose) and the approach pre-grasp -> grasp against the observed points (and an
   estimated table plane, if given) at every few degrees (``envs.arm_geometry``); a path
   that comes too close is refused: ``PATH_IN_COLLISION``, nothing moved.
2. Drive along that path to the pre-grasp, fingers at the plan's opening, then approach in
   a straight line (through the planner's IK waypoints on it). Any contact of the arm with
   the table or an object on the way to the pre-grasp, or of a link other than the fingers
   during the approach, stops the arm: ``COLLISION``.
3. Close with a set force; lift 15 cm; shake.
4. Success: some object (whichever the physics put there: ``held_body``) is between both
   fingers, its lowest point at least 10 cm above the table after the shake, and the
   finger width is in (0, 8 cm).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import ConvexHull

from envs.arm_geometry import ObservedObstacles, panda_model
from envs.motion import checked_paths, contact_watch, follow, shake
from envs.panda import MAX_WIDTH
from envs.scene import TABLE_TOP_Z, TabletopScene

if TYPE_CHECKING:
    from grasping.planners import GraspPlan, PlanFailure
    from grasping.support import TableExtent


class Outcome(IntEnum):
    """What became of one pick."""

    SUCCESS = 0
    NO_GRASP_FOUND = 1
    IK_FAILED = 2
    PATH_IN_COLLISION = 3
    """The planned path comes too close to what was observed: refused before moving."""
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
    COLLISION = 10
    """The arm or hand hit something on the way to the grasp: the move stopped."""
    UNKNOWN_OBJECT = 11
    """Perception found an object of no known category; nothing was attempted."""
    NOT_GRASPABLE_AS_PLACED = 12
    """The planner found the object graspable in principle but not as it lies (every grasp
    that fits the opening meets the table): refused before anything moved."""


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
    """Clearance the arm must keep from the observed points (and the table plane) along the
    path, metres."""
    contact_force: float = 20.0
    """Net external force on the arm (the vector sum of its counted contacts' normal
    forces) above which the motion stops as a collision, N: a Panda's collision reflex,
    which libfranka's examples set at 20-25 N (``setCollisionBehavior``'s Cartesian force
    thresholds). Below it the arm goes on and may push, tip or knock over what it meets."""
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
    """Lowest point of the object (the held one, else the target) above the table at the
    end, metres."""
    finger_width: float = 0.0
    """Distance between the finger pads at the end, metres."""
    fingers_touching: tuple[bool, bool] = (False, False)
    """Whether the (left, right) finger touches that object at the end."""
    steps: int = 0
    """Simulation steps taken."""
    held_body: int | None = None
    """PyBullet body id of the object held at the end of a success (None otherwise)."""


_FAILURE_OUTCOME = {
    "EMPTY_ESTIMATE": Outcome.EMPTY_ESTIMATE,
    "NO_GRASP_FOUND": Outcome.NO_GRASP_FOUND,
    "OBJECT_UNREACHABLE": Outcome.OBJECT_UNREACHABLE,
    "IK_FAILED": Outcome.IK_FAILED,
    "NOT_GRASPABLE_AS_PLACED": Outcome.NOT_GRASPABLE_AS_PLACED,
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


def lowest_point(scene: TabletopScene, body: int) -> float:
    """Height of object ``body``'s lowest collision vertex above the table, metres.

    From the pose and the instance's own geometry: ``getAABB`` of these compound bodies
    reaches centimetres below the true shape.
    """
    T = scene.T_world_obj(body)
    vertices = np.concatenate(scene.object(body).instance.collision_pieces)
    return float((vertices @ T[2, :3] + T[2, 3]).min()) - TABLE_TOP_Z


def _tilt(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle between the object's up axes (canonical z) in two poses, rad."""
    return float(np.arccos(np.clip(T_a[:3, 2] @ T_b[:3, 2], -1.0, 1.0)))


def _nearest_object(scene: TabletopScene, point_world: np.ndarray) -> int | None:
    """Body id of the object whose collision shape is nearest to ``point_world`` (3,), by the
    signed distance to its convex pieces (negative inside: the grasp point usually is)."""
    best, nearest = np.inf, None
    for obj in scene.objects:
        T = scene.T_world_obj(obj.body_id)
        point_obj = (point_world - T[:3, 3]) @ T[:3, :3]
        for piece in obj.instance.collision_pieces:
            # Joggled, so that a flat piece still gives a hull.
            planes = ConvexHull(piece, qhull_options="QJ").equations
            distance = float((planes[:, :3] @ point_obj + planes[:, 3]).max())
            if distance < best:
                best, nearest = distance, obj.body_id
    return nearest


def _between_fingers(scene: TabletopScene, first: int | None) -> list[int]:
    """Objects both fingers touch, ``first`` (if among them) first, then by body id."""
    bodies = [o.body_id for o in scene.objects if all(scene.panda.fingers_touching(o.body_id))]
    return sorted(bodies, key=lambda b: (b != first, b))


def _name(scene: TabletopScene, body: int) -> str:
    return f"{scene.object(body).category} (body {body})"


def execute_plan(
    scene: TabletopScene,
    plan: GraspPlan,
    *,
    obstacle_points_world: np.ndarray,
    table_plane_world: tuple[np.ndarray, float] | None = None,
    target_body: int | None = None,
    config: ExecutionConfig | None = None,
    table_extent: TableExtent | None = None,
) -> ExecutionResult:
    """Run a grasp plan in ``scene`` and judge what the physics made of it.

    Args:
        scene: the scene, its Panda at rest wherever it is.
        plan: a plan from a ``grasping`` planner.
        obstacle_points_world: (P, 3) observed points of everything but the target, world
            frame, metres: what the path is checked against before moving (points on the
            arm itself are recognised and dropped).
        table_plane_world: an estimated support plane, (normal n (3,), d) with
            n . x + d = 0 on it, metres (the perception's ``plane_world`` split as
            ``(plane[:3], plane[3])``); the table beyond the camera's view is known only
            through it. None: only the points count.
        target_body: PyBullet body id of the object the plan is for; used to tell whether
            it was knocked over and to word the reasons. None: the object nearest to the
            grasp point. Any object held counts as a success (``held_body`` says which).
        config: execution and success settings.
        table_extent: where the table plane holds (its edges, as the planner took them);
            beyond them the arm may go below it. None: everywhere.
    """
    cfg = config or ExecutionConfig()
    panda = scene.panda
    opening = float(np.clip(plan.opening, 0.0, MAX_WIDTH))
    here = panda_model().panda_frames(
        panda, panda.joint_positions()[None], finger_width=panda.finger_width()
    )[0]
    obstacles = ObservedObstacles(
        obstacle_points_world,
        table_plane_world=table_plane_world,
        margin=cfg.path_margin,
        arm_frames=here,
        table_extent=table_extent,
    )
    path, approach, blocked = checked_paths(
        scene.panda, plan, obstacles, opening=opening, step=cfg.path_resolution
    )
    if blocked:
        return ExecutionResult(Outcome.PATH_IN_COLLISION, blocked)

    target = (
        target_body
        if target_body is not None
        else _nearest_object(scene, plan.T_world_grasp[:3, 3])
    )
    T_start = scene.T_world_obj(target) if target is not None else None

    def result(outcome: Outcome, reason: str, body: int | None, steps: int, held=None):
        height = lowest_point(scene, body) if body is not None else 0.0
        touching = panda.fingers_touching(body) if body is not None else (False, False)
        return ExecutionResult(outcome, reason, height, panda.finger_width(), touching, steps, held)

    def tipped() -> bool:
        return target is not None and _tilt(T_start, scene.T_world_obj(target)) > cfg.tipped_angle

    watch = functools.partial(contact_watch, scene, min_force=cfg.contact_force, target_body=target)
    panda.set_finger_target(opening, cfg.close_force)
    duration = float(np.abs(np.diff(path, axis=0)).sum(axis=0).max()) / cfg.joint_speed
    steps, hit = follow(panda, path, max(duration, 0.5), watch=watch(allow_fingers=False))
    if hit:
        reason = f"on the way to the pre-grasp, {hit}: the arm stopped there"
        return result(Outcome.COLLISION, reason, target, steps)
    more, hit = follow(panda, approach, cfg.approach_time, watch=watch(allow_fingers=True))
    steps += more
    if hit:
        reason = f"during the approach, {hit}: the arm stopped there"
        return result(Outcome.COLLISION, reason, target, steps)

    width = panda.close_gripper(cfg.close_force)
    steps += 240
    between = _between_fingers(scene, target)
    if not between or width <= 1e-3:
        if tipped():
            reason = "the object tipped over before the fingers closed on it"
            return result(Outcome.KNOCKED_OVER, reason, target, steps)
        touching = panda.fingers_touching(target) if target is not None else (False, False)
        reason = f"fingers closed to {width * 1e3:.1f} mm touching (left, right) = {touching}"
        return result(Outcome.MISSED, reason, target, steps)

    steps += follow(panda, np.stack([plan.q_grasp, plan.q_lift]), cfg.lift_time)[0]
    steps += shake(
        panda,
        plan.q_lift,
        amplitude=cfg.shake_amplitude,
        frequency=cfg.shake_frequency,
        cycles=cfg.shake_cycles,
    )
    panda.step(120)
    steps += 120
    width = panda.finger_width()
    held = [
        b
        for b in _between_fingers(scene, target)
        if 0.0 < width < MAX_WIDTH and lowest_point(scene, b) >= cfg.success_height
    ]
    if held:
        body = held[0]
        height = lowest_point(scene, body)
        reason = f"held the {_name(scene, body)} {height * 1e2:.1f} cm above the table"
        if target is not None and body != target:
            reason += f", not the target {_name(scene, target)}"
        return result(Outcome.SUCCESS, reason, body, steps, held=body)
    dropped = between[0]
    height = lowest_point(scene, dropped)
    if dropped == target and tipped() and height < 0.02:
        reason = "dropped during the lift or the shake and fell over"
    else:
        touching = panda.fingers_touching(dropped)
        reason = (
            f"dropped the {_name(scene, dropped)}: {height * 1e2:.1f} cm above the table, "
            f"touching {touching}"
        )
    return result(Outcome.SLIPPED, reason, dropped, steps)
