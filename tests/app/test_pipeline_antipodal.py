"""The model-free baseline in the pipeline: no pose estimator loaded or run, every instance
with enough points planned (unknown categories too), and its own eval-grasp column."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flowgrasp.eval.eval_grasp import EvalGraspConfig
from flowgrasp.pipeline import Pipeline, PipelineConfig

ROOT = Path(__file__).resolve().parents[2]


def test_estimator_none_needs_a_planner_that_plans_without_an_estimate():
    with pytest.raises(ValueError, match=r"plans from a pose estimate.*\['antipodal'\]"):
        PipelineConfig(estimator="none")
    with pytest.raises(ValueError, match="plans from a pose estimate"):
        EvalGraspConfig(compare=("mean:none",))
    PipelineConfig(planner="antipodal", estimator="none")
    PipelineConfig(planner="antipodal", estimator="rfm")  # runs the estimator, ignores it
    EvalGraspConfig(compare=("antipodal:none", "antipodal:none:oracle"))


@pytest.fixture
def no_pose_estimates(monkeypatch):
    """Any pose estimate raises: 'none' must not run the estimator."""
    from perception.estimator import PoseEstimator

    def refuse(*args, **kwargs):
        raise AssertionError("estimator 'none' ran the pose estimator")

    monkeypatch.setattr(PoseEstimator, "estimate_batch", refuse)


@pytest.mark.slow
@pytest.mark.parametrize(("category", "seed"), [("can", 3), ("box", 4)])
def test_antipodal_picks_without_a_pose_estimator(no_pose_estimates, category: str, seed: int):
    pipeline = Pipeline(PipelineConfig(planner="antipodal", estimator="none"))
    try:
        (attempt,), placed = pipeline.run_episode(seed, kind="single", category=category)
        assert placed == 1
        assert attempt.outcome == "SUCCESS", attempt
        assert attempt.category == category  # the truth, for the per-category rates
        assert attempt.grasp.startswith("antipodal") and 0.0 < attempt.robustness <= 1.0
        assert attempt.rot_err_deg is None  # no estimate, no pose error
        assert pipeline._estimator is None
    finally:
        pipeline.scene.close()


def _bracket_attempt(config: PipelineConfig):
    """One attempt at a bracket, which the category head calls unknown (the robust planner
    refuses it)."""
    from envs.categories import instance_seed
    from envs.ood_shapes import make_ood_instance

    pipeline = Pipeline(config)
    seed = 12
    scene = pipeline.new_scene(seed, kind="single")
    try:
        scene.reset(seed, instances=[make_ood_instance("bracket", instance_seed("test", 3))])
        return pipeline.attempt(scene, seed=seed, index=0, rng=np.random.default_rng(0))
    finally:
        scene.close()


@pytest.mark.slow
def test_an_object_of_no_known_category_is_still_planned(no_pose_estimates):
    record = _bracket_attempt(PipelineConfig(planner="antipodal", estimator="none"))
    assert record.predicted_category == "unknown"
    assert record.outcome != "UNKNOWN_OBJECT", record
    assert record.grasp is not None or record.outcome in (
        "NO_GRASP_FOUND",
        "NOT_GRASPABLE_AS_PLACED",
        "IK_FAILED",
    ), record


@pytest.mark.slow
def test_eval_grasp_reports_the_antipodal_column(tmp_path):
    out = tmp_path / "single.json"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "flowgrasp.cli",
            "eval-grasp",
            "--scene",
            "single",
            "--episodes",
            "2",
            "--workers",
            "1",
            "--compare",
            "antipodal:none",
            "--json",
            str(out),
        ],
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        check=True,
        capture_output=True,
        timeout=900,
    )
    reports = json.loads(out.read_text())["columns"]
    assert set(reports) == {"robust:rfm:predicted", "antipodal:none:predicted"}
    mine = reports["antipodal:none:predicted"]
    assert mine["planner"] == "antipodal" and mine["estimator"] == "none"
    assert mine["attempts"] == 2 == sum(mine["outcomes"].values())
    assert "estimate" not in mine["timing_ms"] or mine["timing_ms"]["estimate"] < 5.0
    assert "antipodal:none:predicted" in out.with_suffix(".md").read_text().splitlines()[0]
    records = [json.loads(line) for line in out.with_suffix(".records.jsonl").open()]
    prints = {r["column"]: r["fingerprint"] for r in records}
    assert prints["antipodal:none:predicted"]["num_candidates"] is None


@pytest.mark.slow
def test_the_fallback_composite_takes_an_object_of_no_known_category():
    """``robust+antipodal`` runs the pose estimator, and the bracket the category head calls
    unknown (which ``robust`` refuses) goes to the model-free planner instead of ending the
    pick as UNKNOWN_OBJECT."""
    record = _bracket_attempt(PipelineConfig(planner="robust+antipodal"))
    assert record.predicted_category == "unknown"
    assert record.outcome != "UNKNOWN_OBJECT", record
    assert record.grasp is not None and record.grasp.startswith("antipodal"), record
    assert record.rot_err_deg is None  # no estimate of an unknown object
