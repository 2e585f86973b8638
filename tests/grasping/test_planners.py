"""Planners on synthetic pose distributions: plans reach their grasps, failures are outcomes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from geometry.rigid import make_T, rot_z
from grasping.frames import rotation_angle
from grasping.kinematics import PandaKinematics
from grasping.planners import (
    GraspPlan,
    PlanFailure,
    PlanFailureReason,
    RobustPlanner,
    make_planner,
    oracle_estimate,
)
from grasping.reach import PlannerConfig
from perception.symmetry import Symmetry

HOME_Q = np.array([0.0, -1.7, 0.0, -3.0, 0.0, 1.6, np.pi / 4])
CATEGORIES = {
    "mug": ((0.11, 0.08, 0.095), Symmetry.none()),
    "bowl": ((0.13, 0.13, 0.05), Symmetry.continuous(flip=False)),
    "bottle": ((0.06, 0.06, 0.19), Symmetry.continuous(flip=False)),
    "can": ((0.06, 0.06, 0.1), Symmetry.continuous(flip=True)),
    "box": ((0.11, 0.06, 0.045), Symmetry.box()),
}


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _table() -> np.ndarray:
    x, y = np.meshgrid(np.arange(0.2, 0.81, 0.01), np.arange(-0.35, 0.36, 0.01))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)


def _upright(size, x: float = 0.5, y: float = 0.05, yaw: float = 0.3) -> np.ndarray:
    return make_T(rot_z(yaw), np.array([x, y, 0.5 * size[2]]))


def _spread_estimate(category, size, symmetry, T_world_obj, spread, rng, num=48):
    """An estimate whose samples turn about the object's z axis by up to +-spread."""
    yaws = rng.uniform(-spread, spread, num)
    samples = np.stack([T_world_obj @ make_T(rot_z(a), np.zeros(3)) for a in yaws])
    estimate = oracle_estimate(
        category=category, symmetry=symmetry, T_frame_obj=T_world_obj, frame="world", size=size
    )
    return dataclasses.replace(
        estimate, samples_T_frame_obj=samples, log_likelihoods=rng.normal(0.0, 10.0, num)
    )


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_oracle_plan_reaches_its_grasp(kinematics: PandaKinematics, category: str) -> None:
    size, symmetry = CATEGORIES[category]
    size = np.asarray(size)
    rng = np.random.default_rng(0)
    estimate = oracle_estimate(
        category=category, symmetry=symmetry, T_frame_obj=_upright(size), frame="world", size=size
    )
    plan = make_planner("oracle", kinematics=kinematics).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=rng
    )
    assert isinstance(plan, GraspPlan), plan
    for q, T_goal in (
        (plan.q_grasp, plan.T_world_grasp),
        (plan.q_pregrasp, plan.T_world_pregrasp),
        (plan.q_lift, plan.T_world_lift),
    ):
        T = kinematics.fk(q)
        assert np.linalg.norm(T[:3, 3] - T_goal[:3, 3]) <= 2e-3
        assert rotation_angle(T[:3, :3], T_goal[:3, :3]) <= np.deg2rad(1.0)
        assert kinematics.within_limits(q)
    back = plan.T_world_grasp[:3, 3] - plan.T_world_pregrasp[:3, 3]
    assert back @ plan.T_world_grasp[:3, 2] >= 0.08 - 1e-9
    assert np.allclose(plan.q_approach[0], plan.q_pregrasp) and np.allclose(
        plan.q_approach[-1], plan.q_grasp
    )
    assert plan.T_world_lift[2, 3] - plan.T_world_grasp[2, 3] == pytest.approx(0.15)
    assert plan.robustness == 1.0 and 0.0 < plan.width < plan.opening <= 0.08
    num = len(plan.candidates)
    assert plan.candidate_scores.shape == plan.reachable.shape == (num,)
    assert plan.reachable[plan.chosen]
    assert np.allclose(plan.candidates.T_world_grasp[plan.chosen], plan.T_world_grasp)
    assert plan.candidate_scores[plan.chosen] == np.max(plan.candidate_scores[plan.reachable])
    assert {"score", "ik", "total"} <= set(plan.timing_ms)


def test_robust_planner_prefers_the_narrow_side_under_yaw_spread(kinematics) -> None:
    size = np.array([0.07, 0.05, 0.035])
    rng = np.random.default_rng(1)
    estimate = _spread_estimate("box", size, Symmetry.box(), _upright(size), np.deg2rad(20), rng)
    plan = make_planner("robust", kinematics=kinematics).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=rng
    )
    assert isinstance(plan, GraspPlan), plan
    assert plan.name == "box_z_across_y"
    assert plan.robustness > 0.95


def test_robust_planner_holds_a_mug_by_the_rim_when_the_handle_is_hidden(kinematics) -> None:
    """Samples spread over every yaw (the handle unseen): a rim pinch survives, a handle
    pinch holds only under the few samples that put the handle where it is."""
    size = np.array([0.11, 0.08, 0.095])
    rng = np.random.default_rng(2)
    estimate = _spread_estimate("mug", size, Symmetry.none(), _upright(size), np.pi, rng)
    plan = make_planner("robust", kinematics=kinematics).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=rng
    )
    assert isinstance(plan, GraspPlan), plan
    assert plan.name == "rim"
    handle = np.array([n == "handle" for n in plan.candidates.name])
    assert plan.candidates.robustness[handle].max() < 0.3 < plan.robustness


def test_random_planner_picks_feasible_grasps_at_random(kinematics) -> None:
    size, symmetry = CATEGORIES["can"]
    size = np.asarray(size)
    estimate = oracle_estimate(
        category="can", symmetry=symmetry, T_frame_obj=_upright(size), frame="world", size=size
    )
    planner = make_planner("random", kinematics=kinematics)
    chosen = set()
    for seed in range(4):
        plan = planner.plan(
            estimate, scene_points_world=_table(), q_current=HOME_Q, rng=np.random.default_rng(seed)
        )
        assert isinstance(plan, GraspPlan), plan
        assert plan.reachable[plan.chosen] and plan.candidates.collisions[plan.chosen] == 0
        chosen.add(plan.chosen)
    assert len(chosen) > 1


def _failure(kinematics, estimate, points=None) -> PlanFailure:
    result = make_planner("robust", kinematics=kinematics).plan(
        estimate,
        scene_points_world=_table() if points is None else points,
        q_current=HOME_Q,
        rng=np.random.default_rng(0),
    )
    assert isinstance(result, PlanFailure), result
    return result


def test_failures_are_outcomes(kinematics: PandaKinematics) -> None:
    size, symmetry = CATEGORIES["can"]
    size = np.asarray(size)
    good = oracle_estimate(
        category="can", symmetry=symmetry, T_frame_obj=_upright(size), frame="world", size=size
    )
    empty = dataclasses.replace(
        good, samples_T_frame_obj=np.zeros((0, 4, 4)), log_likelihoods=np.zeros(0)
    )
    assert _failure(kinematics, None).reason == PlanFailureReason.EMPTY_ESTIMATE
    assert _failure(kinematics, empty).reason == PlanFailureReason.EMPTY_ESTIMATE
    bad_size = dataclasses.replace(good, size=np.array([np.nan, 0.06, 0.1]))
    assert _failure(kinematics, bad_size).reason == PlanFailureReason.EMPTY_ESTIMATE

    far = oracle_estimate(
        category="can",
        symmetry=symmetry,
        T_frame_obj=_upright(size, x=2.5),
        frame="world",
        size=size,
    )
    assert _failure(kinematics, far).reason == PlanFailureReason.OBJECT_UNREACHABLE
    # Within the reach sphere but not with the hand pointing anywhere useful.
    edge = oracle_estimate(
        category="can",
        symmetry=symmetry,
        T_frame_obj=_upright(size, x=0.97, y=0.0),
        frame="world",
        size=size,
    )
    assert _failure(kinematics, edge).reason == PlanFailureReason.IK_FAILED

    huge = np.array([0.2, 0.15, 0.1])
    too_wide = oracle_estimate(
        category="box",
        symmetry=Symmetry.box(),
        T_frame_obj=_upright(huge),
        frame="world",
        size=huge,
    )
    assert _failure(kinematics, too_wide).reason == PlanFailureReason.NO_GRASP_FOUND
    # Observed points all around the can block every approach.
    cage = np.random.default_rng(3).uniform(-0.15, 0.15, (4000, 3)) + _upright(size)[:3, 3]
    cage = cage[np.linalg.norm((cage - _upright(size)[:3, 3])[:, :2], axis=1) > 0.05]
    blocked = _failure(kinematics, good, points=np.concatenate([_table(), cage]))
    assert blocked.reason == PlanFailureReason.NO_GRASP_FOUND
    assert blocked.candidates is not None and np.all(blocked.candidates.collisions > 0)


def test_planning_a_camera_frame_estimate_raises(kinematics) -> None:
    # A camera-frame pose planned as if it were a world pose would grasp thin air.
    size, symmetry = CATEGORIES["can"]
    size = np.asarray(size)
    cam = oracle_estimate(
        category="can", symmetry=symmetry, T_frame_obj=_upright(size), frame="cam", size=size
    )
    with pytest.raises(ValueError, match="world-frame estimate"):
        make_planner("robust", kinematics=kinematics).plan(
            cam, scene_points_world=_table(), q_current=HOME_Q, rng=np.random.default_rng(0)
        )


def test_a_plan_times_each_stage_and_the_stages_add_up(kinematics: PandaKinematics) -> None:
    from flowgrasp.bench import PLAN_STAGES

    size, symmetry = CATEGORIES["mug"]
    size = np.asarray(size)
    rng = np.random.default_rng(3)
    estimate = _spread_estimate("mug", size, symmetry, _upright(size), 0.3, rng)
    plan = make_planner("robust", kinematics=kinematics).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=rng
    )
    assert isinstance(plan, GraspPlan), plan
    t = plan.timing_ms
    assert set(PLAN_STAGES) <= set(t) and all(t[s] >= 0.0 for s in PLAN_STAGES)
    # The scoring stages lie inside 'score', the IK stages inside 'ik', both inside 'total'.
    assert t["prior"] + t["samples"] + t["robustness"] + t["sweep"] <= t["score"] + 1e-6
    ik_stages = ("ik_pregrasp", "ik_approach", "fk_check", "ik_lift")
    assert sum(t[s] for s in ik_stages) <= t["ik"] + 1e-6
    assert t["score"] + t["ik"] <= t["total"] + 1e-6


def test_voxel_thinning_keeps_the_first_point_of_each_voxel_in_order() -> None:
    from grasping.cloud import voxel_thin as _voxel_thin

    rng = np.random.default_rng(5)
    points = rng.uniform([-0.5, -0.5, -0.01], [0.5, 0.5, 0.3], (20_000, 3))
    points = np.concatenate([points, points[:500] + 1e-4])  # repeats in occupied voxels
    thin = _voxel_thin(points, 0.01)
    cells = np.floor(points / 0.01).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)  # the row-wise reference
    np.testing.assert_array_equal(thin, points[np.sort(first)])
    assert len(np.unique(np.floor(thin / 0.01), axis=0)) == len(thin)  # one per voxel
    assert _voxel_thin(np.zeros((0, 3)), 0.01).shape == (0, 3)


def test_grasp_kinds_keep_only_the_templates_asked_for(kinematics) -> None:
    """A task that needs the handle: with grasp_kinds ('handle',) the mug is held by its
    handle; a kind the category has no template of is a NO_GRASP_FOUND that names it."""
    size, symmetry = CATEGORIES["mug"]
    size = np.asarray(size)
    estimate = oracle_estimate(
        category="mug", symmetry=symmetry, T_frame_obj=_upright(size), frame="world", size=size
    )
    every = make_planner("oracle", kinematics=kinematics).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=np.random.default_rng(0)
    )
    assert isinstance(every, GraspPlan) and every.name != "handle"
    config = PlannerConfig(grasp_kinds=("handle",))
    plan = make_planner("oracle", kinematics=kinematics, config=config).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=np.random.default_rng(0)
    )
    assert isinstance(plan, GraspPlan), plan
    assert set(plan.candidates.name) == {"handle"}
    config = PlannerConfig(grasp_kinds=("neck",))
    failure = make_planner("oracle", kinematics=kinematics, config=config).plan(
        estimate, scene_points_world=_table(), q_current=HOME_Q, rng=np.random.default_rng(0)
    )
    assert isinstance(failure, PlanFailure)
    assert failure.reason == PlanFailureReason.NO_GRASP_FOUND
    assert "of the kinds asked for (neck)" in failure.detail
    with pytest.raises(ValueError, match="grasp_kinds"):
        PlannerConfig(grasp_kinds=("",))


def test_later_options_are_in_the_fingerprint_only_when_set() -> None:
    from flowgrasp.eval.episodes import pipeline_fingerprint
    from flowgrasp.pipeline import PipelineConfig

    every = pipeline_fingerprint(PipelineConfig(), None)
    assert "grasp_kinds" not in every  # records made before the option keep their prints
    assert "min_robustness" not in every
    handle = pipeline_fingerprint(PipelineConfig(grasp_kinds=("handle",)), None)
    assert handle["grasp_kinds"] == ["handle"]
    strict = pipeline_fingerprint(PipelineConfig(min_robustness=0.5), None)
    assert strict["min_robustness"] == 0.5
    with pytest.raises(ValueError, match="min_robustness"):
        PipelineConfig(min_robustness=1.5)


@pytest.mark.parametrize("category", ["mug", "bottle", "can"])
def test_the_lazy_sweep_picks_what_checking_every_candidate_picks(kinematics, category) -> None:
    """Walls of points next to the object block part of the ranking: checking the hand's
    path only as the ranking is walked (a few candidates a batch) gives the same plan as
    checking all of them first."""
    size, symmetry = CATEGORIES[category]
    size = np.asarray(size)
    rng = np.random.default_rng(5)
    T = _upright(size, yaw=0.7)
    estimate = _spread_estimate(category, size, symmetry, T, 0.3, rng)
    wall = np.random.default_rng(6).uniform([-0.02, -0.12, 0.0], [0.0, 0.12, 0.12], (1500, 3))
    points = np.concatenate([_table(), wall + T[:3, 3] + [0.11, 0.0, -T[2, 3]]])
    plans = {}
    for chunk in (1, 4, 10_000):
        planner = make_planner(
            "robust", kinematics=kinematics, config=PlannerConfig(sweep_chunk=chunk)
        )
        plans[chunk] = planner.plan(
            estimate, scene_points_world=points, q_current=HOME_Q, rng=np.random.default_rng(0)
        )
    every = plans[10_000]
    assert isinstance(every, GraspPlan), every
    assert np.all(every.candidates.collisions >= 0)  # one batch: every candidate checked
    assert np.any(every.candidates.collisions > 0)  # the wall blocks some
    for chunk in (1, 4):
        lazy = plans[chunk]
        assert isinstance(lazy, GraspPlan)
        np.testing.assert_array_equal(lazy.T_world_grasp, every.T_world_grasp)
        np.testing.assert_array_equal(lazy.q_grasp, every.q_grasp)
        checked = lazy.candidates.collisions >= 0
        assert checked.sum() < len(checked)  # the point: most are never checked
        np.testing.assert_array_equal(
            lazy.candidates.collisions[checked], every.candidates.collisions[checked]
        )


class _EveryCandidateFirst(RobustPlanner):
    """The robust planner scoring and sweeping every candidate before ranking them."""

    lazy = False


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_lazy_scoring_plans_what_scoring_every_candidate_plans(kinematics, category) -> None:
    size, symmetry = CATEGORIES[category]
    size = np.asarray(size)
    estimate = _spread_estimate(
        category, size, symmetry, _upright(size, yaw=1.1), 0.4, np.random.default_rng(7)
    )
    plans = [
        cls(kinematics=kinematics).plan(
            estimate, scene_points_world=_table(), q_current=HOME_Q, rng=np.random.default_rng(0)
        )
        for cls in (RobustPlanner, _EveryCandidateFirst)
    ]
    lazy, every = plans
    assert isinstance(lazy, GraspPlan) and isinstance(every, GraspPlan), plans
    np.testing.assert_array_equal(lazy.T_world_grasp, every.T_world_grasp)
    np.testing.assert_array_equal(lazy.q_approach, every.q_approach)
    assert lazy.score == every.score and lazy.robustness == every.robustness
    scored = np.isfinite(lazy.candidates.robustness)
    assert np.all(np.isfinite(every.candidates.robustness))
    np.testing.assert_array_equal(
        lazy.candidates.robustness[scored], every.candidates.robustness[scored]
    )
