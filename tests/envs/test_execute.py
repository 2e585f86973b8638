"""Grasp execution in PyBullet: the grasp frame, paths checked against what was observed,
what was held, oracle picks (collisions while moving: ``test_collisions``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as p
import pytest
from execute_helpers import NO_POINTS, TABLE_PLANE, oracle_plan, sim_state, single_scene

from envs.categories import CATEGORY_NAMES, make_instance
from envs.execute import (
    ExecutionResult,
    Outcome,
    _nearest_object,
    execute_plan,
    result_of_failure,
    scene_points_world,
)
from envs.panda import FINGER_JOINTS, GRASPTARGET_LINK
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from geometry.rigid import make_T, rot_x
from grasping.frames import rotation_angle
from grasping.kinematics import PandaKinematics
from grasping.planners import (
    PlanFailure,
    PlanFailureReason,
    make_planner,
    oracle_estimate,
)
from grasping.shapes import ShapePrior

PANDA_HAND_LINK = 8


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory):
    return tmp_path_factory.mktemp("objects")


def _set_arm(scene: TabletopScene, q: np.ndarray, finger: float = 0.02) -> None:
    for j, angle in enumerate(q):
        p.resetJointState(scene.panda.body_id, j, float(angle), physicsClientId=scene.client)
    for j in FINGER_JOINTS:
        p.resetJointState(scene.panda.body_id, j, finger, physicsClientId=scene.client)


def _link_position(scene: TabletopScene, link: int) -> np.ndarray:
    state = p.getLinkState(
        scene.panda.body_id, link, computeForwardKinematics=True, physicsClientId=scene.client
    )
    return np.asarray(state[4])


def _seen_from(instance, direction: np.ndarray, num: int, seed: int) -> np.ndarray:
    """Surface points of ``instance`` whose normals face a camera looking back along
    ``direction`` (3,): the side a view shows (self-occlusion aside)."""
    points, faces = instance.visual.sample(num, return_index=True, seed=seed)
    facing = instance.visual.face_normals[faces] @ direction > 0.2
    return points[facing]


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_shape_priors_match_the_generated_objects(category: str) -> None:
    """The planner's prior, from the size and the points one view shows (profile fitted in
    the true frame), lies on the whole real surface of generated instances to within a few
    millimetres; the size-only template is looser (a bottle's neck is not in the size)."""
    direction = np.array([np.cos(0.6), np.sin(0.6), 0.8])
    direction /= np.linalg.norm(direction)
    for seed in range(3):
        instance = make_instance(category, seed)
        surface = instance.visual.sample(2000, seed=seed)
        seen = _seen_from(instance, direction, 3000, seed + 100)
        prior = ShapePrior.from_points(category, instance.size, seen)
        distance = np.abs(prior.distance(surface))
        assert np.median(distance) < 2e-3, (seed, np.median(distance))
        assert np.percentile(distance, 90) < 6e-3, (seed, np.percentile(distance, 90))
        template = np.abs(ShapePrior(category, instance.size).distance(surface))
        assert np.percentile(template, 90) < 0.02, (seed, np.percentile(template, 90))


def test_grasp_frame_matches_pybullet(kinematics: PandaKinematics, cache_dir) -> None:
    """pytorch-kinematics FK equals PyBullet's panda_grasptarget; its z axis points from the
    hand to the fingertips and its y axis is the finger travel direction."""
    scene = single_scene("can", cache_dir)
    try:
        rng = np.random.default_rng(0)
        for _ in range(5):
            q = rng.uniform(kinematics.joint_lower, kinematics.joint_upper)
            _set_arm(scene, q)
            T_pb = scene.panda.T_world_grasptarget()
            T_pk = kinematics.fk(q)
            assert np.linalg.norm(T_pb[:3, 3] - T_pk[:3, 3]) < 1e-5
            assert rotation_angle(T_pb[:3, :3], T_pk[:3, :3]) < 1e-4
            hand_to_target = T_pb[:3, 3] - _link_position(scene, PANDA_HAND_LINK)
            assert np.allclose(hand_to_target, 0.105 * T_pb[:3, 2], atol=1e-6)
            left = _link_position(scene, FINGER_JOINTS[0])
            _set_arm(scene, q, finger=0.04)
            moved = _link_position(scene, FINGER_JOINTS[0]) - left
            assert np.allclose(moved, 0.02 * T_pb[:3, 1], atol=1e-6)
    finally:
        scene.close()


@pytest.mark.parametrize("plane", [None, TABLE_PLANE])
def test_blocked_path_is_refused_without_moving_anything(kinematics, cache_dir, plane) -> None:
    """A pre-grasp inside the table is caught before execution, from the observed table
    points or from the table plane, and the check leaves the simulation exactly as it was."""
    scene = single_scene("can", cache_dir)
    try:
        obj = scene.reset(3, kind="single")[0]
        rng = np.random.default_rng(0)
        plan, points = oracle_plan(scene, kinematics, obj, rng)
        under = make_T(rot_x(np.pi), np.array([0.45, 0.25, TABLE_TOP_Z - 0.03]))[None]
        ik = kinematics.solve_grasps(
            T_world_pregrasp=under,
            T_world_grasp=under,
            T_world_lift=under,
            q_current=plan.q_pregrasp,
            rng=rng,
        )
        assert ik.ok[0]
        bad = dataclasses.replace(plan, q_pregrasp=ik.q_pregrasp[0])
        before = sim_state(scene)
        result = execute_plan(
            scene,
            bad,
            obstacle_points_world=points if plane is None else NO_POINTS,
            table_plane_world=plane,
            target_body=obj.body_id,
        )
        assert result.outcome == Outcome.PATH_IN_COLLISION
        assert ("table plane" if plane else "observed points") in result.reason
        assert result.steps == 0
        after = sim_state(scene)
        assert np.array_equal(after[0], before[0])
        assert all(np.array_equal(a, b) for a, b in zip(after[1], before[1]))
    finally:
        scene.close()


def test_observed_wall_refuses_the_path_that_runs_without_it(kinematics, cache_dir) -> None:
    """A shell of observed points around the pre-grasp (any path there must cross it) is
    refused before moving, direct or via the ready pose; the same plan with nothing observed
    runs, and the object it lifts is the one reported held."""
    scene = single_scene("can", cache_dir)
    try:
        obj = scene.reset(4, kind="single")[0]
        rng = np.random.default_rng(4)
        plan, _ = oracle_plan(scene, kinematics, obj, rng)
        direction = rng.normal(size=(4000, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        wall = plan.T_world_pregrasp[:3, 3] + 0.15 * direction
        before = sim_state(scene)
        refused = execute_plan(scene, plan, obstacle_points_world=wall, target_body=obj.body_id)
        assert refused.outcome == Outcome.PATH_IN_COLLISION, refused
        assert "pre-grasp" in refused.reason and "observed points" in refused.reason
        assert refused.steps == 0 and np.array_equal(sim_state(scene)[0], before[0])
        done = execute_plan(scene, plan, obstacle_points_world=NO_POINTS, target_body=None)
        assert done.outcome == Outcome.SUCCESS, done
        assert done.held_body == obj.body_id and done.steps > 0
        assert done.height_above_table >= 0.10 and all(scene.panda.fingers_touching(obj.body_id))
    finally:
        scene.close()


def test_any_object_held_is_the_success_the_physics_decides(kinematics, cache_dir) -> None:
    """Told the wrong target, a pick that lifts another object still succeeds: ``held_body``
    is the object in the air between the fingers, and the reason says it was not the
    target."""
    config = SceneConfig(clutter_fraction=1.0)
    scene = TabletopScene(config=config, cache_dir=cache_dir)
    try:
        objects = scene.reset(0, kind="clutter")
        obj, other = objects[0], objects[1]
        rng = np.random.default_rng(0)
        plan, points = oracle_plan(scene, kinematics, obj, rng)
        result = execute_plan(scene, plan, obstacle_points_world=points, target_body=other.body_id)
        assert result.outcome == Outcome.SUCCESS, result
        assert result.held_body == obj.body_id
        assert f"not the target {other.category} (body {other.body_id})" in result.reason
        T = scene.T_world_obj(obj.body_id)
        lowest = (np.concatenate(obj.instance.collision_pieces) @ T[2, :3] + T[2, 3]).min()
        assert lowest - TABLE_TOP_Z >= 0.10 and all(scene.panda.fingers_touching(obj.body_id))
        assert result.height_above_table == pytest.approx(lowest - TABLE_TOP_Z)
    finally:
        scene.close()


def test_without_a_target_the_object_at_the_grasp_is_judged(kinematics, cache_dir) -> None:
    """With no target named, the object judged (tipped, reasons) is the one the plan's grasp
    point is on: for oracle plans of several objects in clutter, the one planned for."""
    scene = TabletopScene(config=SceneConfig(clutter_fraction=1.0), cache_dir=cache_dir)
    checked = 0
    try:
        for seed in range(3):
            objects = scene.reset(seed, kind="clutter")
            for obj in objects[:2]:
                plan, _ = oracle_plan(scene, kinematics, obj, np.random.default_rng(seed))
                nearest = _nearest_object(scene, plan.T_world_grasp[:3, 3])
                assert nearest == obj.body_id, (seed, obj.category, nearest)
                checked += 1
    finally:
        scene.close()
    assert checked == 6


def test_planning_failures_map_to_outcomes() -> None:
    for reason in PlanFailureReason:
        result = result_of_failure(PlanFailure(reason, "why"))
        assert isinstance(result, ExecutionResult)
        assert result.outcome.name == reason.name and result.reason == "why"


def _pick(scene, planner, seed: int) -> tuple[ExecutionResult, object]:
    obj = scene.reset(seed, kind="single")[0]
    rng = np.random.default_rng(seed)
    estimate = oracle_estimate(
        category=obj.category,
        symmetry=obj.symmetry,
        T_frame_obj=scene.T_world_obj(obj.body_id),
        frame="world",
        size=obj.size,
    )
    points = scene_points_world(scene, target_body=obj.body_id, rng=rng)
    plan = planner.plan(
        estimate, scene_points_world=points, q_current=scene.panda.joint_positions(), rng=rng
    )
    if isinstance(plan, PlanFailure):
        return result_of_failure(plan), obj
    result = execute_plan(
        scene,
        plan,
        obstacle_points_world=points,
        table_plane_world=TABLE_PLANE,
        target_body=obj.body_id,
    )
    return result, obj


def _fits_gripper(scene: TabletopScene, obj) -> bool:
    """Whether a resting box shows a horizontal side the 8 cm gripper can span (7.5 cm
    with clearance): flat boxes up to 9 cm wide exist that no parallel gripper can pick."""
    R = scene.T_world_obj(obj.body_id)[:3, :3]
    horizontal = np.abs(R[2]) < 0.5
    return bool(np.min(obj.size[horizontal]) <= 0.075)


@pytest.mark.slow
@pytest.mark.parametrize("category", ["mug", "bowl", "bottle", "can", "box"])
def test_oracle_picks_succeed(kinematics: PandaKinematics, cache_dir, category: str) -> None:
    """At least 9 of 10 seeded single-object picks succeed with the oracle planner, and a
    success leaves the object in the air, off the table, between both fingers."""
    scene = single_scene(category, cache_dir)
    planner = make_planner("oracle", kinematics=kinematics)
    successes, attempts, seed = 0, 0, 0
    try:
        while attempts < 10:
            result, obj = _pick(scene, planner, seed)
            seed += 1
            if category == "box" and not _fits_gripper(scene, obj):
                # Graspable across its thickness, but the table is in the way as it lies;
                # a box too wide every way is not graspable at all.
                fits = np.min(obj.size) <= 0.075
                expected = Outcome.NOT_GRASPABLE_AS_PLACED if fits else Outcome.NO_GRASP_FOUND
                assert result.outcome == expected, result
                continue
            attempts += 1
            if result.outcome != Outcome.SUCCESS:
                continue
            successes += 1
            assert result.held_body == obj.body_id
            table_contacts = p.getContactPoints(
                bodyA=obj.body_id, bodyB=scene.table_id, physicsClientId=scene.client
            )
            assert not table_contacts
            assert result.height_above_table >= 0.10
            assert all(scene.panda.fingers_touching(obj.body_id))
            assert 0.0 < scene.panda.finger_width() < 0.08
            T_hand = p.getLinkState(
                scene.panda.body_id, GRASPTARGET_LINK, physicsClientId=scene.client
            )[4]
            assert np.linalg.norm(np.asarray(T_hand) - scene.T_world_obj(obj.body_id)[:3, 3]) < 0.15
    finally:
        scene.close()
    assert successes >= 9, f"{successes}/10 {category} picks succeeded"
