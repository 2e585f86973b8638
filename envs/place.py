"""Setting a held object down with the arm, and judging where it ended.

``execute_place`` runs a ``grasping.place.PlacePlan`` after a pick held its object: the arm
moves above the target, comes straight down in a guarded move (it stops as soon as the
wrist force sensor, ``Panda.wrist_force``, departs from what it read above the target by
``contact_change`` newtons: the table has taken the object's weight, or the object met
something), opens the fingers, and goes back up. Physics only: the object is carried by
friction and released by opening, never attached or moved by hand.

``judge_place`` reads the simulator's truth (for evaluations only): the placed object must
stand upright on the table, its centre within the target's tolerance of the target's
position and, when the target fixes a yaw, its orientation within the angle tolerance,
symmetry-aware (a box turned half a turn, a can at any yaw, is where it should be).
World frame, metres, radians.
"""

from __future__ import annotations

import collections
import functools
import math
from dataclasses import dataclass

import numpy as np

from envs.arm_geometry import ObservedObstacles, panda_model
from envs.execute import ExecutionConfig, lowest_point
from envs.motion import contact_watch, follow, interpolate
from envs.scene import TabletopScene
from geometry.rigid import rot_z
from grasping.place import PlacePlan, PlaceTarget
from perception.evaluation.metrics import rotation_error
from perception.symmetry import Symmetry

__all__ = [
    "PlaceExecConfig",
    "PlaceResult",
    "PlaceVerdict",
    "choose_place",
    "execute_place",
    "judge_place",
]


@dataclass(frozen=True)
class PlaceExecConfig:
    """How a place is executed."""

    descent_time: float = 2.5
    """Duration of the planned straight descent, s (the guarded move stops it earlier)."""
    contact_change: float = 1.5
    """Change of the wrist force from its reading above the target that ends the descent,
    N (a held object of 0.15 kg already changes it by its weight when it lands)."""
    force_window: int = 4
    """Steps the wrist force is averaged over before it is compared."""
    settle_time: float = 1.0
    """Time the released object is left to come to rest before it is judged, s."""


@dataclass(frozen=True)
class PlaceResult:
    """What happened during the place (what the robot knows of it)."""

    placed: bool
    """The arm came down, released and retreated without a collision stopping it."""
    reason: str
    contact: bool
    """The guarded descent stopped on contact (else it ran to its planned end)."""
    steps: int


@dataclass(frozen=True)
class PlaceVerdict:
    """Where the object ended, against the target (the simulator's truth: evaluation only)."""

    success: bool
    reason: str
    distance_m: float
    """The object's centre from the target position, on the table."""
    angle_deg: float
    """Symmetry-aware angle to the target orientation (to upright when no yaw is fixed)."""
    tilt_deg: float
    """The canonical up axis from world up (symmetry-aware: a flip-symmetric can upside
    down is upright)."""
    on_table: bool


def _dense(q_way: np.ndarray, step: float) -> np.ndarray:
    """(W', 7) the joint path through the waypoints ``q_way`` (W, 7), no joint moving more
    than ``step`` between two configurations."""
    pieces = [interpolate(a, b, step)[:-1] for a, b in zip(q_way[:-1], q_way[1:])]
    return np.concatenate(pieces + [q_way[-1:]])


def choose_place(
    scene: TabletopScene,
    plans: list[PlacePlan],
    *,
    obstacle_points_world: np.ndarray,
    table_plane_world: tuple[np.ndarray, float] | None,
    execution: ExecutionConfig | None = None,
) -> tuple[PlacePlan | None, str]:
    """The first of ``plans`` whose path above the target and descent (down to the object
    held ``clearance`` above its rest: ``PlacePlan.checked_share``) keep the arm clear of
    the observed points and the table plane (``ObservedObstacles``, the margin of the grasp
    paths), and why the first refused one was refused; (None, why) when every one is.
    What the robot knows only: the points it saw, the plane it fitted, its own joints."""
    exe = execution or ExecutionConfig()
    panda, model = scene.panda, panda_model()
    width = panda.finger_width()
    here = model.panda_frames(panda, panda.joint_positions()[None], finger_width=width)[0]
    obstacles = ObservedObstacles(
        obstacle_points_world,
        table_plane_world=table_plane_world,
        margin=exe.path_margin,
        arm_frames=here,
    )
    first = ""
    for plan in plans:
        path = interpolate(panda.joint_positions(), plan.q_preplace, exe.path_resolution)
        descent = _dense(plan.q_descent, exe.path_resolution)
        descent = descent[: max(int(np.ceil(plan.checked_share * len(descent))), 1)]
        for name, q in (("the way above the target", path), ("the descent", descent)):
            _, hit = obstacles.first_collision(model.panda_frames(panda, q, finger_width=width))
            if hit:
                first = first or f"{name}: {hit}"
                break
        else:
            return plan, ""
    return None, f"every way down ({len(plans)}) is blocked; the first: {first}"


def execute_place(
    scene: TabletopScene,
    plan: PlacePlan,
    *,
    held_body: int | None = None,
    config: PlaceExecConfig | None = None,
    execution: ExecutionConfig | None = None,
) -> PlaceResult:
    """Set the held object down along ``plan``: above the target, the guarded descent,
    release, retreat. ``held_body`` only words the reasons; ``execution`` gives the joint
    speed, path resolution and the arm's collision stop (``ExecutionConfig``)."""
    cfg = config or PlaceExecConfig()
    exe = execution or ExecutionConfig()
    panda = scene.panda
    watch = functools.partial(
        contact_watch,
        scene,
        min_force=exe.contact_force,
        target_body=held_body,
        held_body=held_body,
    )
    path = interpolate(panda.joint_positions(), plan.q_preplace, exe.path_resolution)
    duration = float(np.abs(np.diff(path, axis=0)).sum(axis=0).max()) / exe.joint_speed
    steps, hit = follow(panda, path, max(duration, 0.5), watch=watch(allow_fingers=True))
    if hit:
        return PlaceResult(False, f"on the way above the target, {hit}", False, steps)
    panda.wrist_force()  # the sensor on; it reads after a step
    panda.step(24)
    steps += 24
    reference = np.mean([_read(panda) for _ in range(cfg.force_window)], axis=0)
    steps += cfg.force_window
    recent: collections.deque = collections.deque(maxlen=cfg.force_window)
    arm = watch(allow_fingers=True)
    landed = {"contact": False}

    def guard() -> str:
        recent.append(panda.wrist_force())
        if len(recent) == recent.maxlen:
            change = float(np.linalg.norm(np.mean(recent, axis=0) - reference))
            if change > cfg.contact_change:
                landed["contact"] = True
                return f"contact ({change:.1f} N at the wrist)"
        return arm()

    descent = _dense(plan.q_descent, exe.path_resolution)
    more, hit = follow(panda, descent, cfg.descent_time, watch=guard)
    steps += more
    if hit and not landed["contact"]:
        return PlaceResult(False, f"during the descent, {hit}", False, steps)
    panda.open_gripper(width=plan.release_opening)
    steps += 240
    here = panda.joint_positions()
    up = interpolate(here, plan.q_retreat, exe.path_resolution)
    more, hit = follow(panda, up, 1.0, watch=watch(allow_fingers=True))
    steps += more
    panda.step(int(round(cfg.settle_time * 240)))
    steps += int(round(cfg.settle_time * 240))
    how = "on contact" if landed["contact"] else "at the descent's end (no contact sensed)"
    if hit:
        return PlaceResult(
            True, f"released {how}; the retreat stopped: {hit}", landed["contact"], steps
        )
    return PlaceResult(True, f"released {how}", landed["contact"], steps)


def _read(panda) -> np.ndarray:
    panda.step()
    return panda.wrist_force()


def judge_place(
    scene: TabletopScene, body: int, target: PlaceTarget, symmetry: Symmetry
) -> PlaceVerdict:
    """Whether ``body`` rests where ``target`` asks (truth: for evaluations only)."""
    T = scene.T_world_obj(body)
    distance = float(np.linalg.norm(T[:2, 3] - np.asarray(target.xy)))
    up = T[:3, 2]
    tilt = math.degrees(math.acos(float(np.clip(up[2], -1.0, 1.0))))
    if symmetry.kind == "axis" and symmetry.flip:
        tilt = min(tilt, 180.0 - tilt)
    elif symmetry.kind == "discrete":  # the group's up axes are as good (a box upside down)
        ups = np.einsum("ij,gj->gi", T[:3, :3], symmetry.rotation_matrices()[:, :, 2])
        tilt = math.degrees(math.acos(float(np.clip(ups[:, 2].max(), -1.0, 1.0))))
    if target.yaw is None:
        angle = tilt
    else:
        angle = math.degrees(rotation_error(rot_z(target.yaw), T[:3, :3], symmetry))
    lowest = lowest_point(scene, body)  # above the table top
    on_table = -0.01 < lowest < 0.02
    misses = []
    if not on_table:
        misses.append(f"its lowest point is {lowest * 1e2:.1f} cm above the table top")
    if distance > target.tolerance_m:
        misses.append(f"{distance * 1e2:.1f} cm from the target")
    if angle > target.tolerance_deg:
        what = "from upright" if target.yaw is None else "from the target orientation"
        misses.append(f"{angle:.0f} deg {what}")
    reason = (
        f"placed {distance * 1e2:.1f} cm and {angle:.0f} deg from the target"
        if not misses
        else "not placed as asked: " + ", ".join(misses)
    )
    return PlaceVerdict(not misses, reason, distance, angle, tilt, on_table)
