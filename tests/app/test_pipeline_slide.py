"""The slide pre-grasp in a pick (``PipelineConfig.pre_grasp='slide'``): an object refused
as it lies is pressed towards the nearest free table edge, a fresh frame is perceived and
the grasp planned again with the table's edges known; the record counts the strokes."""

from __future__ import annotations

import numpy as np
import pytest

from envs.categories import box_instance
from envs.scene import TABLE_Y, SceneConfig, TabletopScene
from flowgrasp import pre_grasp
from flowgrasp.pipeline import Pipeline, PipelineConfig
from geometry.rigid import make_T, rot_z

EXTENTS = np.array([0.20, 0.12, 0.03])


def test_a_refused_flat_box_is_slid_towards_the_edge_and_picked(tmp_path, monkeypatch) -> None:
    """A 20 x 12 x 3 cm box, its long side along the -y edge 15 cm off: refused as it lies,
    slid (physics: friction under the pressing fingertips), then picked by the overhang."""
    config = PipelineConfig(
        perception="oracle", estimator="oracle", planner="mean", pre_grasp="slide"
    )
    pipeline = Pipeline(config)
    scene = TabletopScene(config=SceneConfig(split="test", max_objects=6), cache_dir=tmp_path)
    box = box_instance(EXTENTS, mass=0.3)
    scene.add_object(box, make_T(rot_z(0.0), np.array([0.5, -0.15, 0.017])))
    scene.settle()
    pipeline.scene = scene
    body = scene.objects[0].body_id
    planned = []
    plan = pipeline.planner.plan

    def spy(estimate, **kwargs):
        planned.append(kwargs.get("table_extent"))
        return plan(estimate, **kwargs)

    pipeline.planner.plan = spy
    slides = []
    execute = pre_grasp.execute_slide

    def slide_spy(scene, plan, **kwargs):
        slides.append(plan)
        return execute(scene, plan, **kwargs)

    monkeypatch.setattr(pre_grasp, "execute_slide", slide_spy)
    try:
        record = pipeline.attempt(scene, seed=0, index=0, rng=np.random.default_rng(0))
        assert record.slides >= 1, record
        assert record.reason.startswith("slide 1 "), record.reason
        # Refused as it lay (no extent), then planned from the new frame with the edges.
        assert planned[0] is None and planned[-1] is not None, (planned, record.reason)
        assert planned[-1].y == TABLE_Y
        assert not record.refused
        assert record.outcome == "SUCCESS", record.reason
        assert record.grasp is not None and record.grasp.startswith("box"), record.grasp
        # It went towards the nearer (-y) edge, slanted towards the base, before the lift.
        assert slides and slides[0].direction_world[1] < -0.7, slides
        assert slides[0].direction_world[0] <= 0.0, slides
        assert body not in [o.body_id for o in scene.objects], "taken off the table"
    finally:
        scene.close()


def test_an_unknown_pre_grasp_is_refused() -> None:
    with pytest.raises(ValueError, match="pre_grasp"):
        PipelineConfig(pre_grasp="tip")
