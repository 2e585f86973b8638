"""The composite planners (``robust+antipodal``, ``mean+antipodal``): the category-level plan
where there is one, the model-free plan where there is not, and the order a round tries
them in."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flowgrasp.eval.eval_grasp import EvalGraspConfig
from flowgrasp.pipeline import PipelineConfig, ranked_targets
from geometry.rigid import make_T, rot_z
from grasping.kinematics import PandaKinematics
from grasping.planners import (
    PLANNERS,
    FallbackPlanner,
    GraspPlan,
    PlanFailure,
    PlanFailureReason,
    make_planner,
    oracle_estimate,
)
from perception.symmetry import Symmetry
from tests.grasping.test_antipodal import CAMERA, HOME_Q, PLANE, _box_view, _table

BOX = np.array([0.05, 0.12, 0.08])
"""Only its 5 cm side fits the opening."""


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _T_box() -> np.ndarray:
    return make_T(rot_z(0.4), np.array([0.5, 0.05, 0.5 * BOX[2]]))


def _plan(planner, estimate, points):
    return planner.plan(
        estimate,
        scene_points_world=_table(points),
        q_current=HOME_Q,
        rng=np.random.default_rng(0),
        object_points_world=points,
        table_plane_world=PLANE,
        viewpoint_world=CAMERA,
    )


def _box_estimate(size: np.ndarray) -> object:
    return oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=_T_box(), frame="world", size=size
    )


@pytest.mark.parametrize("name", ["robust+antipodal", "mean+antipodal"])
def test_an_object_with_an_estimate_gets_the_category_level_plan(kinematics, name) -> None:
    points = _box_view(BOX, _T_box(), np.random.default_rng(1))
    plan = _plan(make_planner(name, kinematics=kinematics), _box_estimate(BOX), points)
    assert isinstance(plan, GraspPlan), plan
    assert not plan.fallback
    assert plan.planner == name.partition("+")[0]
    assert plan.name.startswith("box_")


def test_an_object_without_an_estimate_gets_the_model_free_plan(kinematics) -> None:
    points = _box_view(BOX, _T_box(), np.random.default_rng(1))
    plan = _plan(make_planner("robust+antipodal", kinematics=kinematics), None, points)
    assert isinstance(plan, GraspPlan), plan
    assert plan.fallback and plan.planner == "antipodal"
    assert plan.name.startswith("antipodal")


def test_a_failed_category_level_plan_falls_back(kinematics) -> None:
    # The estimate says a flat 15 x 10 x 3 cm box lying on its face (no template can take it
    # as it lies); the observed points are the upright 5 cm-wide box the fingers can close on.
    estimate = _box_estimate(np.array([0.15, 0.10, 0.03]))
    points = _box_view(BOX, _T_box(), np.random.default_rng(1))
    robust = _plan(make_planner("robust", kinematics=kinematics), estimate, points)
    assert isinstance(robust, PlanFailure)
    assert robust.reason == PlanFailureReason.NOT_GRASPABLE_AS_PLACED
    plan = _plan(make_planner("robust+antipodal", kinematics=kinematics), estimate, points)
    assert isinstance(plan, GraspPlan) and plan.fallback, plan


def test_when_both_fail_the_primary_failure_is_returned_with_the_fallbacks(kinematics) -> None:
    # A 10 cm cube fits the opening no way: the templates and the antipodal planner agree.
    cube = np.full(3, 0.10)
    T = make_T(rot_z(0.3), np.array([0.5, 0.0, 0.05]))
    points = _box_view(cube, T, np.random.default_rng(3))
    estimate = oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=T, frame="world", size=cube
    )
    plan = _plan(make_planner("robust+antipodal", kinematics=kinematics), estimate, points)
    assert isinstance(plan, PlanFailure), plan
    assert plan.reason == PlanFailureReason.NO_GRASP_FOUND
    assert "the antipodal fallback:" in plan.detail


def test_an_unreachable_object_is_not_handed_to_the_fallback(kinematics) -> None:
    T = make_T(rot_z(0.4), np.array([1.6, 0.0, 0.04]))
    points = _box_view(BOX, T, np.random.default_rng(1))
    estimate = oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=T, frame="world", size=BOX
    )
    plan = _plan(make_planner("robust+antipodal", kinematics=kinematics), estimate, points)
    assert isinstance(plan, PlanFailure)
    assert plan.reason == PlanFailureReason.OBJECT_UNREACHABLE
    assert "fallback" not in plan.detail


def test_a_round_tries_every_category_level_plan_before_a_fallback_plan(kinematics) -> None:
    points = _box_view(BOX, _T_box(), np.random.default_rng(1))
    planner = make_planner("robust+antipodal", kinematics=kinematics)
    template = _plan(planner, _box_estimate(BOX), points)
    fallback = _plan(planner, None, points)
    assert isinstance(template, GraspPlan) and isinstance(fallback, GraspPlan)
    failed = PlanFailure(PlanFailureReason.IK_FAILED, "no joints")
    high = dataclasses.replace(fallback, score=10.0)  # a higher score does not jump the queue
    order = ranked_targets({1: high, 2: failed, 3: template, 4: fallback})
    assert order == [3, 1, 4]


def test_the_composites_are_registered_and_need_a_pose_estimator() -> None:
    assert PLANNERS["robust+antipodal"] is FallbackPlanner
    assert PLANNERS["mean+antipodal"].primary is PLANNERS["mean"]
    assert not FallbackPlanner.needs_estimate  # unknown objects are planned too
    with pytest.raises(ValueError, match="plans from a pose estimate"):
        PipelineConfig(planner="robust+antipodal", estimator="none")
    with pytest.raises(ValueError, match="plans from a pose estimate"):
        EvalGraspConfig(compare=("mean+antipodal:none",))
    PipelineConfig(planner="robust+antipodal", estimator="rfm")
    EvalGraspConfig(planner="robust+antipodal", compare=("mean+antipodal:rfm:oracle",))
