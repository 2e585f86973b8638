"""The pick pipeline's frames: estimates are camera-frame, planners get world-frame ones."""

from __future__ import annotations

import numpy as np
import pytest

from flowgrasp.pipeline import Pipeline, PipelineConfig, pose_error
from grasping.plan_types import GraspPlan


def test_oracle_estimates_are_camera_frame_and_map_to_the_true_world_pose():
    pipeline = Pipeline(PipelineConfig(estimator="oracle"))
    seed = 3
    scene = pipeline.new_scene(seed, kind="clutter", num_objects=3)
    try:
        T_world_cam = pipeline.camera_pose(seed, 0)
        perceived = pipeline.perceive(scene, T_world_cam, np.random.default_rng(0))
        np.testing.assert_array_equal(perceived.observation.T_world_cam, T_world_cam)
        assert len(perceived.estimates) >= 2
        views = {o.body_id: o for o in perceived.observation.objects}
        for body_id, estimate in perceived.estimates.items():
            assert estimate.frame == "cam"
            np.testing.assert_allclose(estimate.T_cam_obj, views[body_id].T_cam_obj, atol=1e-9)
            world = estimate.transformed(T_world_cam)
            assert world.frame == "world"
            np.testing.assert_allclose(world.T_world_obj, scene.T_world_obj(body_id), atol=1e-6)
            assert pose_error(estimate, views[body_id].T_cam_obj) == pytest.approx((0.0, 0.0))
    finally:
        scene.close()


@pytest.mark.parametrize("planner", ["mean", "oracle"])
def test_the_planner_gets_the_estimate_in_the_world_frame(planner):
    # 'mean' plans on the perceived (camera-frame) estimate moved to the world, 'oracle' on
    # the true world pose: either way the grasp lies on the object, not 0.7 m away.
    pipeline = Pipeline(PipelineConfig(estimator="oracle", planner=planner))
    seed = 0
    scene = pipeline.new_scene(seed, kind="single")
    try:
        rng = np.random.default_rng(0)
        perceived = pipeline.perceive(scene, pipeline.camera_pose(seed, 0), rng)
        (body_id,) = perceived.estimates
        plan = pipeline.plan(scene, perceived, body_id, rng)
        assert isinstance(plan, GraspPlan), plan
        T_world_obj = scene.T_world_obj(body_id)
        gap = np.linalg.norm(plan.T_world_grasp[:3, 3] - T_world_obj[:3, 3])
        assert gap < 0.5 * np.linalg.norm(scene.object(body_id).size), gap
    finally:
        scene.close()
