"""Objects graspable in principle but not as they lie: the planner says so before anything
moves (``NOT_GRASPABLE_AS_PLACED``), from the estimate and the table plane alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from geometry.rigid import make_T, rot_x, rot_z
from grasping.kinematics import PandaKinematics
from grasping.planners import GraspPlan, PlanFailure, PlanFailureReason, make_planner
from grasping.planners import oracle_estimate as _oracle
from grasping.support import meets_plane
from grasping.templates import MAX_WIDTH, make_templates
from perception.symmetry import Symmetry

HOME_Q = np.array([0.0, -1.7, 0.0, -3.0, 0.0, 1.6, np.pi / 4])
FLAT_BOX = np.array([0.15, 0.10, 0.03])
"""Wider than the 8 cm opening across both of its faces; 3 cm thick."""
TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _table_points() -> np.ndarray:
    x, y = np.meshgrid(np.arange(0.2, 0.81, 0.01), np.arange(-0.35, 0.36, 0.01))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)


def _lying(yaw: float = 0.4) -> np.ndarray:
    """The flat box on its 15 x 10 cm face."""
    return make_T(rot_z(yaw), np.array([0.5, 0.05, 0.5 * FLAT_BOX[2]]))


def _on_long_edge(yaw: float = 0.4) -> np.ndarray:
    """The flat box standing on its 15 x 3 cm edge: canonical z horizontal, y up."""
    return make_T(rot_z(yaw) @ rot_x(np.pi / 2), np.array([0.5, 0.05, 0.5 * FLAT_BOX[1]]))


def _estimate(T_world_obj: np.ndarray, size: np.ndarray = FLAT_BOX, category: str = "box"):
    symmetry = Symmetry.box() if category == "box" else Symmetry.continuous(flip=True)
    return _oracle(
        category=category, symmetry=symmetry, T_frame_obj=T_world_obj, frame="world", size=size
    )


def _plan(kinematics, estimate, planner="oracle", **kwargs):
    return make_planner(planner, kinematics=kinematics).plan(
        estimate,
        scene_points_world=kwargs.pop("points", _table_points()),
        q_current=HOME_Q,
        rng=np.random.default_rng(0),
        **kwargs,
    )


@pytest.mark.parametrize("plane", [None, TABLE])
@pytest.mark.parametrize("yaw", [0.0, 0.4, 2.0])
def test_a_flat_wide_box_lying_on_its_face_is_refused(kinematics, plane, yaw) -> None:
    result = _plan(kinematics, _estimate(_lying(yaw)), table_plane_world=plane)
    assert isinstance(result, PlanFailure), result
    assert result.reason == PlanFailureReason.NOT_GRASPABLE_AS_PLACED
    assert "as it lies" in result.detail and "meets the table" in result.detail
    # Nothing was scored or solved: the decision came before the candidates.
    assert result.candidates is None and "ik" not in result.timing_ms


def test_the_robust_planner_refuses_it_too(kinematics) -> None:
    rng = np.random.default_rng(1)
    T = _lying()
    samples = np.stack([T @ make_T(rot_z(a), np.zeros(3)) for a in rng.uniform(-0.3, 0.3, 32)])
    estimate = dataclasses.replace(
        _estimate(T), samples_T_frame_obj=samples, log_likelihoods=rng.normal(0, 5, 32)
    )
    result = _plan(kinematics, estimate, planner="robust", table_plane_world=TABLE)
    assert isinstance(result, PlanFailure), result
    assert result.reason == PlanFailureReason.NOT_GRASPABLE_AS_PLACED


def test_the_same_box_on_its_long_edge_is_planned(kinematics) -> None:
    plan = _plan(kinematics, _estimate(_on_long_edge()), table_plane_world=TABLE)
    assert isinstance(plan, GraspPlan), plan
    assert plan.width == pytest.approx(0.03)
    assert plan.T_world_grasp[2, 2] < -0.99, "a top grasp, closing across the 3 cm"
    assert plan.T_world_grasp[2, 3] > 0.05


def test_what_decides_is_the_table_plane(kinematics) -> None:
    """With the support plane far below (the box held up by something unseen), the grasps
    across its 3 cm thickness from the side are clear, and the box is planned."""
    low = (np.array([0.0, 0.0, 1.0]), 0.3)
    plan = _plan(kinematics, _estimate(_lying()), table_plane_world=low, points=np.zeros((0, 3)))
    assert isinstance(plan, GraspPlan), plan
    assert plan.width == pytest.approx(0.03)
    assert abs(plan.T_world_grasp[2, 2]) < 0.1, "approached from the side"


def test_too_wide_every_way_is_no_grasp_found(kinematics) -> None:
    """A box no way up fits the opening is not graspable at all: NO_GRASP_FOUND, not
    NOT_GRASPABLE_AS_PLACED (nothing a different placement could change)."""
    size = np.array([0.2, 0.15, 0.09])
    T = make_T(rot_z(0.4), np.array([0.5, 0.05, 0.045]))
    result = _plan(kinematics, _estimate(T, size))
    assert isinstance(result, PlanFailure) and result.reason == PlanFailureReason.NO_GRASP_FOUND
    assert "wider than" in result.detail


def test_meets_plane_of_every_flat_box_template() -> None:
    """Lying flat, every flat-box template that fits the opening closes across the 3 cm
    thickness from the side, and each of them puts a finger below the table."""
    templates = make_templates(category="box", size=FLAT_BOX, symmetry=Symmetry.box())
    assert len(templates) > 0 and templates.too_wide > 0
    assert np.all(templates.width <= MAX_WIDTH)
    assert set(templates.name) <= {"box_x_across_z", "box_y_across_z", "box_edge", "box_corner"}
    blocked = meets_plane(
        T_world_grasp=_lying() @ templates.T_obj_grasp,
        opening=templates.opening,
        approach_distance=0.1,
        plane_world=TABLE,
    )
    assert blocked.all()
    clear = meets_plane(
        T_world_grasp=_on_long_edge() @ templates.T_obj_grasp,
        opening=templates.opening,
        approach_distance=0.1,
        plane_world=TABLE,
    )
    assert clear.any() and not clear.all()


def test_a_lying_can_is_still_planned(kinematics) -> None:
    """A can on its side keeps grasps clear of the table (across the body from above)."""
    size = np.array([0.06, 0.06, 0.1])
    T = make_T(rot_z(0.3) @ rot_x(np.pi / 2), np.array([0.5, 0.05, 0.03]))
    plan = _plan(kinematics, _estimate(T, size, category="can"), table_plane_world=TABLE)
    assert isinstance(plan, GraspPlan), plan


def test_a_larger_flat_box_is_refused_with_its_reason(kinematics) -> None:
    """26 x 17 x 3 cm on its face: only the 3 cm thickness fits the opening, and every grasp
    across it meets the table; the refusal says so and names the spans that are too wide."""
    size = np.array([0.26, 0.17, 0.03])
    T = make_T(rot_z(0.2), np.array([0.5, 0.0, 0.015]))
    result = _plan(kinematics, _estimate(T, size), table_plane_world=TABLE)
    assert isinstance(result, PlanFailure), result
    assert result.reason == PlanFailureReason.NOT_GRASPABLE_AS_PLACED
    assert "26.0 x 17.0 x 3.0 cm" in result.detail
    assert "meets the table" in result.detail and "wider than the" in result.detail
