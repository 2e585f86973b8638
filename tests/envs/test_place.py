"""Placing a held object: the hand's way down from the estimate, the guarded descent that
stops when the table takes the weight, and a judge that rejects what is not placed as asked."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pybullet as p
import pytest
from execute_helpers import TABLE_PLANE, oracle_plan, single_scene

from envs.execute import Outcome, execute_plan
from envs.place import choose_place, execute_place, judge_place
from envs.scene import TABLE_TOP_Z
from envs.transforms import pos_quat_xyzw_from_T
from geometry.rigid import invert, make_T, rot_x, rot_z
from grasping.gripper import FINGER_THICKNESS, MAX_OPENING
from grasping.kinematics import PandaKinematics
from grasping.place import (
    RELEASE_KEEP_OFF,
    PlaceConfig,
    PlacePlan,
    PlaceTarget,
    landing_errors,
    plan_place,
    release_opening,
    target_poses,
)
from grasping.planners import oracle_estimate
from perception.symmetry import Symmetry


@pytest.fixture(scope="module")
def kinematics():
    return PandaKinematics()


def _pick(category, seed, cache_dir, kinematics):
    scene = single_scene(category, cache_dir)
    scene.reset(seed)
    obj = scene.objects[0]
    rng = np.random.default_rng(seed)
    estimate = oracle_estimate(
        category=obj.category,
        symmetry=obj.symmetry,
        T_frame_obj=scene.T_world_obj(obj.body_id),
        frame="world",
        size=obj.size,
    )
    plan, points = oracle_plan(scene, kinematics, obj, rng)
    result = execute_plan(
        scene,
        plan,
        obstacle_points_world=points,
        table_plane_world=TABLE_PLANE,
        target_body=obj.body_id,
    )
    assert result.outcome == Outcome.SUCCESS, result.reason
    return scene, obj, estimate, plan, rng


@pytest.mark.parametrize(
    ("category", "seed", "yaw", "flipped"),
    [("can", 3, None, False), ("mug", 4, 1.57, False), ("can", 3, None, True)],
)
def test_a_held_object_is_set_down_where_the_target_asks(
    category, seed, yaw, flipped, cache_dir, kinematics
):
    scene, obj, estimate, grasp, rng = _pick(category, seed, cache_dir, kinematics)
    if flipped:  # a can estimated upside down (the same can): set down upside down
        T = estimate.T_world_obj @ make_T(rot_x(math.pi), np.zeros(3))
        estimate = dataclasses.replace(
            estimate, T_frame_obj=T, samples_T_frame_obj=T[None], log_likelihoods=np.zeros(1)
        )
    x, y = scene.T_world_obj(obj.body_id)[:2, 3]
    target = PlaceTarget(xy=(x - 0.05, y + (0.15 if y < 0 else -0.15)), yaw=yaw)
    plans = plan_place(
        estimate,
        grasp,
        target,
        kinematics=kinematics,
        q_current=scene.panda.joint_positions(),
        rng=rng,
        table_z=TABLE_TOP_Z,
    )
    assert isinstance(plans, list) and plans, plans
    assert all(isinstance(p, PlacePlan) and p.confidence == 1.0 for p in plans)  # the truth
    plan, blocked = choose_place(
        scene, plans, obstacle_points_world=np.zeros((0, 3)), table_plane_world=TABLE_PLANE
    )
    assert plan is not None, blocked
    result = execute_place(scene, plan, held_body=obj.body_id)
    assert result.placed and result.contact, result.reason  # stopped by the wrist sensor
    verdict = judge_place(scene, obj.body_id, target, obj.symmetry)
    assert verdict.success, verdict.reason
    assert scene.panda.fingers_touching(obj.body_id) == (False, False)


def test_the_judge_rejects_an_object_upside_down_or_turned_off_its_yaw(cache_dir):
    scene = single_scene("mug", cache_dir)
    scene.reset(4)
    obj = scene.objects[0]
    T = scene.T_world_obj(obj.body_id)
    at = PlaceTarget(xy=tuple(T[:2, 3]), yaw=float(math.atan2(T[1, 0], T[0, 0])))
    assert judge_place(scene, obj.body_id, at, obj.symmetry).success
    turned = PlaceTarget(xy=at.xy, yaw=at.yaw + math.radians(30))
    verdict = judge_place(scene, obj.body_id, turned, obj.symmetry)
    assert not verdict.success and 29 < verdict.angle_deg < 31, verdict
    away = PlaceTarget(xy=(at.xy[0] + 0.05, at.xy[1]), yaw=at.yaw)
    assert "5.0 cm from the target" in judge_place(scene, obj.body_id, away, obj.symmetry).reason
    # Upside down (and lifted clear of the table): no target accepts it.
    flipped = T @ make_T(rot_x(math.pi), np.zeros(3))
    flipped[2, 3] += 0.2
    T_com = flipped @ invert(obj.T_com_obj)  # PyBullet's base frame is the centre of mass
    position, quat = pos_quat_xyzw_from_T(T_com)
    p.resetBasePositionAndOrientation(obj.body_id, position, quat, physicsClientId=scene.client)
    upright_only = PlaceTarget(xy=tuple(flipped[:2, 3]))
    verdict = judge_place(scene, obj.body_id, upright_only, obj.symmetry)
    assert not verdict.success and verdict.angle_deg > 170 and not verdict.on_table, verdict


def test_samples_that_disagree_lower_the_confidence():
    T = make_T(rot_z(0.3), np.array([0.5, 0.1, 0.05]))
    off = T.copy()
    off[:3, 3] += np.array([0.05, 0.0, 0.0])  # this sample: the object 5 cm further along x
    target_T = make_T(rot_z(1.0), np.array([0.4, -0.2, 0.05]))
    estimate = oracle_estimate(
        category="can",
        symmetry=Symmetry.continuous(flip=True),
        T_frame_obj=T,
        frame="world",
        size=np.array([0.06, 0.06, 0.1]),
    )
    two = type(estimate)(
        **{
            **estimate.__dict__,
            "samples_T_frame_obj": np.stack([T, off]),
            "log_likelihoods": np.zeros(2),
        }
    )
    distance, angle = landing_errors(two, target_T)
    np.testing.assert_allclose(distance, [0.0, 0.05], atol=1e-9)
    np.testing.assert_allclose(angle, [0.0, 0.0], atol=1e-6)


def test_a_place_target_refuses_what_is_no_place():
    with pytest.raises(ValueError, match="two finite metres"):
        PlaceTarget(xy=(0.5, float("nan")))
    with pytest.raises(ValueError, match="finite radians"):
        PlaceTarget(xy=(0.5, 0.0), yaw=float("inf"))
    with pytest.raises(ValueError, match="tolerances must be positive"):
        PlaceTarget(xy=(0.5, 0.0), tolerance_m=0.0)


def test_a_way_down_through_the_table_is_refused_before_anything_moves(cache_dir, kinematics):
    scene, obj, estimate, grasp, rng = _pick("can", 3, cache_dir, kinematics)
    x, y = scene.T_world_obj(obj.body_id)[:2, 3]
    plans = plan_place(
        estimate,
        grasp,
        PlaceTarget(xy=(x - 0.05, y + 0.15)),
        kinematics=kinematics,
        q_current=scene.panda.joint_positions(),
        rng=rng,
        table_z=TABLE_TOP_Z,
    )
    # The table believed 20 cm higher: every way down meets it.
    high = (TABLE_PLANE[0], TABLE_PLANE[1] - 0.2)
    before = scene.panda.joint_positions()
    plan, blocked = choose_place(
        scene, plans, obstacle_points_world=np.zeros((0, 3)), table_plane_world=high
    )
    assert plan is None and "is blocked" in blocked, blocked
    np.testing.assert_array_equal(scene.panda.joint_positions(), before)


def test_an_object_that_may_be_turned_over_is_as_well_placed_upside_down():
    target = PlaceTarget(xy=(0.5, 0.0))
    can = target_poses(target, Symmetry.continuous(flip=True), 0.05, PlaceConfig())
    cup = target_poses(target, Symmetry.continuous(flip=False), 0.05, PlaceConfig())
    assert len(can) == 2 * len(cup) == 2 * PlaceConfig().yaws
    assert np.all(cup[:, 2, 2] > 0.999)  # upright only
    assert np.sum(can[:, 2, 2] < -0.999) == len(cup)  # as many upside down


def _grasp(kind, opening):
    return SimpleNamespace(name=kind, opening=opening)


def test_the_release_opens_as_wide_as_the_held_object_lets_the_fingers_go():
    cup = np.array([0.06, 0.06, 0.1])
    # A rim pinch: the inner finger's back stays off the far wall (6 cm inside).
    rim = release_opening(_grasp("rim", 0.03), cup)
    assert rim == pytest.approx(2 * (0.06 - FINGER_THICKNESS - RELEASE_KEEP_OFF))
    assert 0.03 < rim < MAX_OPENING
    # A narrow cup bounds it below the approach opening: the approach's stands.
    assert release_opening(_grasp("rim", 0.03), np.array([0.04, 0.04, 0.1])) == 0.03
    assert release_opening(_grasp("rim", 0.03), np.array([0.1, 0.1, 0.1])) == MAX_OPENING
    assert release_opening(_grasp("side", 0.07), cup) == MAX_OPENING
    assert release_opening(_grasp("handle", 0.025), cup) == 0.025
