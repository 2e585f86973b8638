"""The slide pre-grasp in a pick (``PipelineConfig.pre_grasp='slide'``): an object refused
as it lies is pressed towards the nearest free table edge, a fresh frame is perceived and
the grasp planned again with the table's edges known; the record counts the strokes."""

from __future__ import annotations

import numpy as np
import pytest

from envs.categories import box_instance
from envs.scene import TABLE_Y, SceneConfig, TabletopScene
from flowgrasp.pipeline import Pipeline, PipelineConfig
from geometry.rigid import make_T, rot_z

EXTENTS = np.array([0.20, 0.12, 0.03])


def test_a_refused_flat_box_is_slid_towards_the_edge_and_planned_again(tmp_path) -> None:
    config = PipelineConfig(
        perception="oracle", estimator="oracle", planner="mean", pre_grasp="slide"
    )
    pipeline = Pipeline(config)
    scene = TabletopScene(config=SceneConfig(split="test", max_objects=6), cache_dir=tmp_path)
    box = box_instance(EXTENTS, mass=0.3)
    scene.add_object(box, make_T(rot_z(0.5 * np.pi + 0.2), np.array([0.45, 0.15, 0.017])))
    scene.settle()
    pipeline.scene = scene
    body = scene.objects[0].body_id
    before = scene.T_world_obj(body)
    planned = []
    plan = pipeline.planner.plan

    def spy(estimate, **kwargs):
        planned.append(kwargs.get("table_extent"))
        return plan(estimate, **kwargs)

    pipeline.planner.plan = spy
    try:
        record = pipeline.attempt(scene, seed=0, index=0, rng=np.random.default_rng(0))
        assert record.slides >= 1, record
        assert record.reason.startswith("slide 1 "), record.reason
        # Refused as it lay (no extent), then planned from the new frame with the edges.
        assert planned[0] is None and planned[-1] is not None, (planned, record.reason)
        assert planned[-1].y == TABLE_Y
        # Whatever came after, the object was moved: the pick is no refusal.
        assert not record.refused
        if record.outcome != "SUCCESS":
            after = scene.T_world_obj(body)
            assert after[1, 3] - before[1, 3] > 0.3, "towards the nearer (+y) edge"
            assert after[1, 3] < TABLE_Y[1], "still on the table"
    finally:
        scene.close()


def test_an_unknown_pre_grasp_is_refused() -> None:
    with pytest.raises(ValueError, match="pre_grasp"):
        PipelineConfig(pre_grasp="tip")
