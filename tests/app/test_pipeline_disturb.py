"""A pick whose target is pushed after its plan: the first plan misses, the closed loop looks
again, tracks the target and takes it."""

from __future__ import annotations

import pytest

from flowgrasp.eval.eval_grasp import EvalGraspConfig, _columns, _name
from flowgrasp.pipeline import Pipeline, PipelineConfig


def _first_attempt(config: PipelineConfig, seed: int, category: str):
    pipeline = Pipeline(config)
    attempts = []
    try:
        pipeline.run_episode(
            seed, kind="single", num_objects=1, category=category, on_attempt=attempts.append
        )
    finally:
        pipeline.scene.close()
    return attempts[0]


@pytest.mark.slow
def test_the_closed_loop_takes_a_pushed_bowl_the_open_loop_misses():
    # Development seed 1: a bowl pushed 5.4 cm and turned after its plan.
    opened = _first_attempt(PipelineConfig(disturb=True), 1, "bowl")
    closed = _first_attempt(PipelineConfig(disturb=True, closed_loop=True), 1, "bowl")
    assert opened.pushed_cm == closed.pushed_cm and opened.pushed_cm > 4.0
    assert not opened.relooked and not opened.success
    assert closed.relooked and closed.replanned and closed.success
    # Without the push, the closed loop looks again and keeps its plan (nothing moved).
    still = _first_attempt(PipelineConfig(closed_loop=True), 1, "bowl")
    assert still.pushed_cm is None and still.relooked and not still.replanned and still.success


def test_the_closed_loop_needs_a_tracker_and_disturb_a_single_object():
    with pytest.raises(ValueError, match="no tracker"):
        PipelineConfig(closed_loop=True, estimator="oracle", perception="oracle")
    with pytest.raises(ValueError, match="--scene single"):
        EvalGraspConfig(disturb=True, scene="clutter")
    cfg = EvalGraspConfig(disturb=True, compare=("robust:oracle:oracle",))
    # Each column runs open and closed loop, but the oracle has no tracker to close it.
    assert [_name(c) for c in _columns(cfg)] == [
        "robust:rfm:predicted",
        "robust:rfm:predicted+closed",
        "robust:oracle:oracle",
    ]


@pytest.mark.slow
def test_the_closed_loop_reads_no_truth_of_its_second_look(monkeypatch):
    # The second look's instances lose their match to the scene's bodies (evaluation's
    # truth): a closed loop that continued the target, tracked or planned with them would
    # now act otherwise. It plans the same grasp.
    from flowgrasp import pipeline as pipeline_module

    def plan_of(blind: bool):
        looks = []
        real = pipeline_module.truth.match_objects

        def match(scene, rgbd, labels, objects):
            real(scene, rgbd, labels, objects)
            looks.append(objects)
            if blind and len(looks) > 1:  # the first look's match picks what is pushed
                for o in objects:
                    o.body_id, o.T_cam_obj_true = None, None

        monkeypatch.setattr(pipeline_module.truth, "match_objects", match)
        planned = []
        pipeline = Pipeline(PipelineConfig(disturb=True, closed_loop=True))
        real_execute = pipeline.execute
        pipeline.execute = lambda scene, perceived, plan, target, **kw: (
            planned.append(plan) or real_execute(scene, perceived, plan, target, **kw)
        )
        try:
            pipeline.run_episode(1, kind="single", num_objects=1, category="bowl")
        finally:
            pipeline.scene.close()
        assert len(looks) >= 2
        return planned[0]

    seen, blind = plan_of(False), plan_of(True)
    import numpy as np

    np.testing.assert_allclose(blind.T_world_grasp, seen.T_world_grasp, atol=1e-9)
