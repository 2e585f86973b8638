"""A pick the planner refuses as the object lies reaches the attempt record as its own
outcome, with its reason, and the report counts it; the planner sees the object's points."""

from __future__ import annotations

import numpy as np
import pytest

from envs.categories import box_instance
from envs.scene import SceneConfig, TabletopScene
from flowgrasp.eval.eval_grasp import summarise
from flowgrasp.pipeline import Pipeline, PipelineConfig
from geometry.rigid import make_T, rot_z

EXTENTS = np.array([0.15, 0.10, 0.03])


def _flat_box_scene(pipeline: Pipeline, cache_dir) -> TabletopScene:
    scene = TabletopScene(config=SceneConfig(split="test", max_objects=6), cache_dir=cache_dir)
    instance = box_instance(EXTENTS)
    scene.add_object(instance, make_T(rot_z(0.3), np.array([0.5, 0.0, 0.017])))
    scene.settle()
    pipeline.scene = scene
    return scene


@pytest.mark.parametrize("planner", ["oracle", "mean"])
def test_a_flat_box_attempt_records_not_graspable_as_placed(planner, tmp_path):
    pipeline = Pipeline(PipelineConfig(perception="oracle", estimator="oracle", planner=planner))
    scene = _flat_box_scene(pipeline, tmp_path)
    try:
        before = scene.T_world_obj(scene.objects[0].body_id)
        record = pipeline.attempt(scene, seed=0, index=0, rng=np.random.default_rng(0))
        assert record.outcome == "NOT_GRASPABLE_AS_PLACED", record
        assert "cannot be grasped as it lies" in record.reason
        assert record.category == "box" and record.grasp is None
        np.testing.assert_allclose(scene.T_world_obj(scene.objects[0].body_id), before, atol=1e-4)
        episode = {"seed": 0, "placed": 1, "attempts": [record.to_dict()]}
        names = {"scene": "single", "planner": planner, "estimator": "oracle"}
        report = summarise([episode], perception="oracle", **names)
        assert report["failures"] == {"NOT_GRASPABLE_AS_PLACED": 1}
    finally:
        scene.close()


def test_the_planner_gets_the_objects_own_points(tmp_path, monkeypatch):
    pipeline = Pipeline(PipelineConfig(perception="oracle", estimator="oracle", planner="mean"))
    scene = _flat_box_scene(pipeline, tmp_path)
    seen = {}
    plan = pipeline.planner.plan

    def spy(estimate, **kwargs):
        seen.update(kwargs)
        return plan(estimate, **kwargs)

    monkeypatch.setattr(pipeline.planner, "plan", spy)
    try:
        rng = np.random.default_rng(0)
        perceived = pipeline.perceive(scene, pipeline.camera_pose(0, 0), rng)
        (instance,) = perceived.estimates
        pipeline.plan(scene, perceived, instance, rng)
        points = seen["object_points_world"]
        assert len(points) == len(perceived.object(instance).points_cam) > 100
        # The box's own points, in the world: on its top face or its sides.
        T_obj_world = np.linalg.inv(scene.T_world_obj(scene.objects[0].body_id))
        local = points @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
        assert np.all(np.abs(local) <= 0.5 * EXTENTS + 0.01)
        normal, d = seen["table_plane_world"]
        assert normal[2] > 0.99 and abs(d) < 0.01
    finally:
        scene.close()
