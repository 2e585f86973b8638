"""An object that leaves the table is taken out and recorded; the episode goes on."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from envs.execute import ExecutionResult, Outcome
from envs.scene import TABLE_TOP_Z
from flowgrasp.pipeline import Pipeline, PipelineConfig


@pytest.fixture(scope="module")
def pipeline():
    return Pipeline(PipelineConfig(perception="oracle", estimator="oracle", planner="oracle"))


def _push_off(scene, body: int) -> None:
    # Past the table's far edge and below its top, as if knocked off and falling.
    p.resetBasePositionAndOrientation(
        body, [1.3, 0.0, TABLE_TOP_Z - 0.2], [0, 0, 0, 1], physicsClientId=scene.client
    )


@pytest.mark.parametrize("outcome", [Outcome.MISSED, Outcome.SUCCESS])
def test_clear_after_takes_out_what_was_knocked_off(pipeline, outcome):
    scene = pipeline.new_scene(4, kind="clutter", num_objects=3)
    target, other, pushed = (o.body_id for o in scene.objects)
    category = scene.object(pushed).category
    _push_off(scene, pushed)
    held = target if outcome == Outcome.SUCCESS else None
    knocked = pipeline.clear_after(scene, ExecutionResult(outcome, "test", held_body=held))
    assert knocked == [category]
    kept = [other] if outcome == Outcome.SUCCESS else [target, other]
    assert [o.body_id for o in scene.objects] == kept


def test_an_attempt_that_knocks_an_object_off_records_it(pipeline, monkeypatch):
    scene = pipeline.new_scene(6, kind="clutter", num_objects=2)
    bodies = [o.body_id for o in scene.objects]

    def execute(scene, perceived, plan, instance_id):  # shoves the other object off the table
        body_id = perceived.object(instance_id).body_id
        (bystander,) = (b for b in bodies if b != body_id)
        _push_off(scene, bystander)
        return ExecutionResult(Outcome.MISSED, "pushed its neighbour away")

    monkeypatch.setattr(pipeline, "execute", execute)
    record = pipeline.attempt(scene, seed=6, index=0, rng=np.random.default_rng(0))
    assert record.outcome == "MISSED"
    assert len(record.knocked_off) == 1 and record.to_dict()["knocked_off"] == record.knocked_off
    assert len(scene.objects) == 1


def test_an_object_that_falls_off_at_reset_is_not_placed(pipeline, monkeypatch):
    new_scene = Pipeline.new_scene

    def dropping(self, seed, **kwargs):  # the first settle loses the last object
        scene = new_scene(self, seed, **kwargs)
        _push_off(scene, scene.objects[-1].body_id)
        scene.settle(max_steps=1)
        return scene

    monkeypatch.setattr(Pipeline, "new_scene", dropping)

    def execute(scene, perceived, plan, instance_id):  # the physics: it holds its target
        held = perceived.object(instance_id).body_id
        return ExecutionResult(Outcome.SUCCESS, "", held_body=held)

    monkeypatch.setattr(pipeline, "execute", execute)
    attempts, placed = pipeline.run_episode(8, kind="clutter", num_objects=3)
    assert placed == 2
    assert [a.outcome for a in attempts] == ["SUCCESS", "SUCCESS"]
    assert pipeline.scene.objects == []
