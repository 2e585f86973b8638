"""A flat box wider than the opening, in PyBullet: refused as it lies before anything
moves, picked when it stands on its long edge."""

from __future__ import annotations

import numpy as np
import pytest
from execute_helpers import TABLE_PLANE, plan_oracle, sim_state

from envs.categories import box_instance
from envs.execute import Outcome, execute_plan, result_of_failure
from envs.scene import SceneConfig, TabletopScene
from geometry.rigid import make_T, rot_x, rot_z
from grasping.kinematics import PandaKinematics
from grasping.planners import GraspPlan, PlanFailure

EXTENTS = np.array([0.15, 0.10, 0.03])


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _flat_box():
    return box_instance(EXTENTS)


def _scene_with(T_world_obj: np.ndarray, cache_dir) -> tuple[TabletopScene, object]:
    scene = TabletopScene(config=SceneConfig(clutter_fraction=0.0), cache_dir=cache_dir)
    obj = scene.add_object(_flat_box(), T_world_obj)
    scene.settle()
    return scene, obj


def _plan(scene: TabletopScene, obj, kinematics, rng):
    return plan_oracle(scene, kinematics, obj, rng, table_plane_world=TABLE_PLANE)


def test_lying_on_its_face_it_is_refused_before_anything_moves(kinematics, tmp_path) -> None:
    T = make_T(rot_z(0.5), np.array([0.5, 0.1, 0.5 * EXTENTS[2] + 0.002]))
    scene, obj = _scene_with(T, tmp_path)
    try:
        before = sim_state(scene)
        plan, _ = _plan(scene, obj, kinematics, np.random.default_rng(0))
        assert isinstance(plan, PlanFailure), plan
        result = result_of_failure(plan)
        assert result.outcome == Outcome.NOT_GRASPABLE_AS_PLACED
        assert "cannot be grasped as it lies" in result.reason
        after = sim_state(scene)
        np.testing.assert_array_equal(after[0], before[0])
        np.testing.assert_array_equal(after[1][0], before[1][0])
    finally:
        scene.close()


def test_standing_on_its_long_edge_it_is_picked(kinematics, tmp_path) -> None:
    T = make_T(rot_z(0.5) @ rot_x(np.pi / 2), np.array([0.5, 0.1, 0.5 * EXTENTS[1] + 0.002]))
    scene, obj = _scene_with(T, tmp_path)
    try:
        rng = np.random.default_rng(1)
        assert abs(scene.T_world_obj(obj.body_id)[2, 2]) < 0.1, "it still stands"
        plan, points = _plan(scene, obj, kinematics, rng)
        assert isinstance(plan, GraspPlan), plan
        assert plan.width == pytest.approx(EXTENTS[2], abs=1e-3)
        result = execute_plan(
            scene,
            plan,
            obstacle_points_world=points,
            table_plane_world=TABLE_PLANE,
            target_body=obj.body_id,
        )
        assert result.outcome == Outcome.SUCCESS, result
        assert result.held_body == obj.body_id and result.height_above_table >= 0.10
    finally:
        scene.close()
