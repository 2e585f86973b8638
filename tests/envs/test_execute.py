"""Grasp execution in PyBullet: the grasp frame, collision-checked paths, oracle picks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as p
import pytest

from envs.categories import CATEGORY_NAMES, make_instance
from envs.execute import (
    ExecutionResult,
    Outcome,
    execute_plan,
    result_of_failure,
    scene_points_world,
)
from envs.panda import FINGER_JOINTS, GRASPTARGET_LINK
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from grasping.frames import make_T, rot_x, rotation_angle
from grasping.kinematics import PandaKinematics
from grasping.planners import (
    GraspPlan,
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


def _scene(category: str, cache_dir) -> TabletopScene:
    config = SceneConfig(categories=(category,), clutter_fraction=0.0)
    return TabletopScene(config=config, cache_dir=cache_dir)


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


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_shape_priors_match_the_generated_objects(category: str) -> None:
    """The planner's category prior, built from the size alone, lies on the real surface of
    generated instances to within a few millimetres (bottles' shoulders, which vary by
    +-2 cm in height between instances, account for the tail)."""
    for seed in range(3):
        instance = make_instance(category, seed)
        surface = instance.visual.sample(2000, seed=seed)
        distance = np.abs(ShapePrior(category, instance.size).distance(surface))
        assert np.median(distance) < 2e-3, (seed, np.median(distance))
        assert np.percentile(distance, 90) < 8e-3, (seed, np.percentile(distance, 90))


def test_grasp_frame_matches_pybullet(kinematics: PandaKinematics, cache_dir) -> None:
    """pytorch-kinematics FK equals PyBullet's panda_grasptarget; its z axis points from the
    hand to the fingertips and its y axis is the finger travel direction."""
    scene = _scene("can", cache_dir)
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


def test_blocked_path_is_refused_without_moving_anything(kinematics, cache_dir) -> None:
    """A pre-grasp inside the table is caught before execution, and the check leaves the
    simulation exactly as it was."""
    scene = _scene("can", cache_dir)
    try:
        obj = scene.reset(3, kind="single")[0]
        rng = np.random.default_rng(0)
        estimate = oracle_estimate(
            category=obj.category,
            symmetry=obj.symmetry,
            T_frame_obj=scene.T_world_obj(obj.body_id),
            frame="world",
            size=obj.size,
        )
        plan = make_planner("oracle", kinematics=kinematics).plan(
            estimate,
            scene_points_world=scene_points_world(scene, target_body=obj.body_id, rng=rng),
            q_current=scene.panda.joint_positions(),
            rng=rng,
        )
        assert isinstance(plan, GraspPlan)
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
        q_before = scene.panda.joint_positions()
        T_before = scene.T_world_obj(obj.body_id)
        result = execute_plan(scene, bad, target_body=obj.body_id)
        assert result.outcome == Outcome.PATH_IN_COLLISION
        assert "table" in result.reason and result.steps == 0
        assert np.array_equal(scene.panda.joint_positions(), q_before)
        assert np.array_equal(scene.T_world_obj(obj.body_id), T_before)
    finally:
        scene.close()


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
    plan = planner.plan(
        estimate,
        scene_points_world=scene_points_world(scene, target_body=obj.body_id, rng=rng),
        q_current=scene.panda.joint_positions(),
        rng=rng,
    )
    if isinstance(plan, PlanFailure):
        return result_of_failure(plan), obj
    return execute_plan(scene, plan, target_body=obj.body_id), obj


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
    scene = _scene(category, cache_dir)
    planner = make_planner("oracle", kinematics=kinematics)
    successes, attempts, seed = 0, 0, 0
    try:
        while attempts < 10:
            result, obj = _pick(scene, planner, seed)
            seed += 1
            if category == "box" and not _fits_gripper(scene, obj):
                assert result.outcome == Outcome.NO_GRASP_FOUND, result
                continue
            attempts += 1
            if result.outcome != Outcome.SUCCESS:
                continue
            successes += 1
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
