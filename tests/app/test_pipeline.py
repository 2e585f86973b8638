"""The pick pipeline: perceptions, frames of the estimates, what planning may read."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flowgrasp.eval.truth import pose_error, true_T_cam_obj
from flowgrasp.pipeline import Pipeline, PipelineConfig
from grasping.cloud import voxel_thin
from grasping.plan_types import GraspPlan
from perception.frames.depth_filter import flying_pixels


def test_oracle_estimates_are_camera_frame_and_map_to_the_true_world_pose():
    pipeline = Pipeline(PipelineConfig(perception="oracle", estimator="oracle"))
    seed = 3
    scene = pipeline.new_scene(seed, kind="clutter", num_objects=3)
    try:
        T_world_cam = pipeline.camera_pose(seed, 0)
        perceived = pipeline.perceive(scene, T_world_cam, np.random.default_rng(0))
        np.testing.assert_array_equal(perceived.T_world_cam, T_world_cam)
        assert len(perceived.estimates) >= 2
        for o in perceived.objects:
            estimate = o.estimate
            assert estimate.frame == "cam"
            T_true = true_T_cam_obj(scene, o.body_id, T_world_cam)
            np.testing.assert_allclose(estimate.T_cam_obj, T_true, atol=1e-9)
            world = estimate.transformed(T_world_cam)
            assert world.frame == "world"
            np.testing.assert_allclose(world.T_world_obj, scene.T_world_obj(o.body_id), atol=1e-6)
            assert pose_error(estimate, T_true) == pytest.approx((0.0, 0.0))
            assert o.category == scene.object(o.body_id).category
    finally:
        scene.close()


@pytest.mark.parametrize("planner", ["mean", "oracle"])
def test_the_planner_gets_the_estimate_in_the_world_frame(planner):
    # 'mean' plans on the perceived (camera-frame) estimate moved to the world, 'oracle' on
    # the true world pose: either way the grasp lies on the object, not 0.7 m away.
    pipeline = Pipeline(PipelineConfig(perception="oracle", estimator="oracle", planner=planner))
    seed = 2  # a can (seeds 0 and 1 hold flat boxes, NOT_GRASPABLE_AS_PLACED as they lie)
    scene = pipeline.new_scene(seed, kind="single")
    try:
        rng = np.random.default_rng(0)
        perceived = pipeline.perceive(scene, pipeline.camera_pose(seed, 0), rng)
        (instance,) = perceived.estimates
        plan = pipeline.plan(scene, perceived, instance, rng)
        assert isinstance(plan, GraspPlan), plan
        body = perceived.object(instance).body_id
        gap = np.linalg.norm(plan.T_world_grasp[:3, 3] - scene.T_world_obj(body)[:3, 3])
        assert gap < 0.5 * np.linalg.norm(scene.object(body).size), gap
    finally:
        scene.close()


class _Blindfold:
    """A scene whose objects cannot be read: the predicted perception must not need them."""

    def __init__(self, scene) -> None:
        self.panda = scene.panda

    def __getattr__(self, name):
        raise AssertionError(f"the predicted perception read scene.{name}")


def test_predicted_perception_reads_nothing_of_the_scene_but_the_robot():
    pipeline = Pipeline(PipelineConfig())
    seed = 4
    scene = pipeline.new_scene(seed, kind="clutter", num_objects=4)
    try:
        rgbd = pipeline.observe(scene, pipeline.camera_pose(seed, 0), np.random.default_rng(0))
        found = pipeline.perception.find(rgbd, _Blindfold(scene), torch.Generator().manual_seed(0))
        assert len(found.instances) >= 3
        # Matching is evaluation, done afterwards with the truth: most instances are objects.
        perceived = pipeline.perceive_frame(scene, rgbd, torch.Generator().manual_seed(0))
        matched = [o for o in perceived.objects if o.body_id is not None]
        assert len(matched) >= 3
        right = sum(o.category == scene.object(o.body_id).category for o in matched)
        assert right >= len(matched) - 1
    finally:
        scene.close()


def test_a_garbage_segmentation_buffer_changes_nothing_the_predicted_perception_finds():
    # The simulator's body ids shifted by 60 pixels (the robot's among them): a perception
    # that read them anywhere (the robot's self-filter included) would find other masks.
    pipeline = Pipeline(PipelineConfig())
    seed = 6
    scene = pipeline.new_scene(seed, kind="clutter", num_objects=4)
    try:
        rgbd = pipeline.observe(scene, pipeline.camera_pose(seed, 0), np.random.default_rng(0))
        assert (rgbd.seg == scene.panda.body_id).sum() > 500, "the robot should be in view"
        clean = pipeline.perceive_frame(scene, rgbd, torch.Generator().manual_seed(0))
        rgbd.seg = np.roll(rgbd.seg, 60, axis=1)
        garbage = pipeline.perceive_frame(scene, rgbd, torch.Generator().manual_seed(0))
        assert len(clean.objects) >= 3
        np.testing.assert_array_equal(clean.found.labels, garbage.found.labels)
        np.testing.assert_array_equal(clean.found.ignore, garbage.found.ignore)
        for a, b in zip(clean.objects, garbage.objects, strict=True):
            assert a.category == b.category
            np.testing.assert_array_equal(a.estimate.T_cam_obj, b.estimate.T_cam_obj)
        # The self-filter is the robot's model: it finds the robot's pixels with depth.
        robot = (np.roll(rgbd.seg, -60, axis=1) == scene.panda.body_id) & (rgbd.depth > 0)
        ignore = clean.found.ignore
        assert (ignore & robot).sum() >= 0.97 * robot.sum()
        objects = np.isin(np.roll(rgbd.seg, -60, axis=1), [o.body_id for o in scene.objects])
        assert not (ignore & objects).any()
    finally:
        scene.close()


def test_obstacles_are_the_observed_points_without_the_target_and_the_robot():
    pipeline = Pipeline(PipelineConfig(perception="oracle"))
    seed = 5
    scene = pipeline.new_scene(seed, kind="clutter", num_objects=3)
    try:
        perceived = pipeline.perceive(
            scene, pipeline.camera_pose(seed, 0), np.random.default_rng(0)
        )
        target = perceived.objects[0]
        mask = perceived.obstacle_mask(target.id)
        assert not np.any(mask & target.instance.mask)
        assert not np.any(mask & perceived.found.ignore)
        # Every other object's returns are obstacles, but for the flying pixels at its
        # edges (perception.frames.depth_filter): a few, never most.
        flying = flying_pixels(perceived.rgbd.depth)
        assert not np.any(mask & flying)
        others = [o for o in perceived.objects if o.id != target.id]
        for o in others:
            valid = o.instance.mask & (perceived.rgbd.depth > 0)
            assert np.all(mask[valid & ~flying])
            assert (valid & flying).sum() < 0.1 * valid.sum()
        # The shared obstacle cloud (deprojected and sorted by voxel once for the frame)
        # is each object's own deprojection and thinning.
        for o in perceived.objects:
            own = perceived.rgbd.points_world(perceived.obstacle_mask(o.id))
            np.testing.assert_array_equal(perceived.obstacle_points(o.id), own)
            np.testing.assert_array_equal(
                perceived.obstacle_points(o.id, voxel=0.01), voxel_thin(own, 0.01)
            )
    finally:
        scene.close()


def test_an_oracle_estimator_needs_the_oracle_perception():
    with pytest.raises(ValueError, match="perception 'oracle'"):
        PipelineConfig(estimator="oracle")


def test_an_unknown_sensor_is_refused_when_the_config_is_made():
    with pytest.raises(ValueError, match="unknown sensor 'kinect'"):
        PipelineConfig(sensor="kinect")


def test_an_object_of_no_known_category_is_not_picked_but_reported():
    from envs.categories import instance_seed
    from envs.ood_shapes import make_ood_instance

    pipeline = Pipeline(PipelineConfig())
    seed = 12
    scene = pipeline.new_scene(seed, kind="single")
    try:
        # A bracket (rejected by the shipped head in 9 of 10 held-out views) alone.
        scene.reset(seed, instances=[make_ood_instance("bracket", instance_seed("test", 3))])
        q_before = scene.panda.joint_positions()
        record = pipeline.attempt(scene, seed=seed, index=0, rng=np.random.default_rng(0))
        assert record.outcome == "UNKNOWN_OBJECT", record
        assert record.predicted_category == "unknown" and "no known category" in record.reason
        np.testing.assert_allclose(scene.panda.joint_positions(), q_before, atol=1e-6)
        assert len(scene.objects) == 1  # nothing was attempted, nothing taken away
    finally:
        scene.close()
