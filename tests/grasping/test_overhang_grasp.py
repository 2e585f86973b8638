"""A flat box overhanging the table's edge: with the table's extent known, the grasp across
its thickness from beyond the edge is planned; over the table, or with the plane taken to
hold everywhere, it is still refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from geometry.rigid import make_T, rot_x, rot_z
from grasping.kinematics import PandaKinematics
from grasping.planners import (
    GraspPlan,
    PlanFailure,
    PlanFailureReason,
    make_planner,
    oracle_estimate,
)
from grasping.support import TableExtent, meets_plane
from perception.symmetry import Symmetry

HOME_Q = np.array([0.0, -1.7, 0.0, -3.0, 0.0, 1.6, np.pi / 4])
FLAT_BOX = np.array([0.20, 0.12, 0.03])
TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)
EXTENT = TableExtent(x=(-0.2, 1.0), y=(-0.6, 0.6))


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _at(y_face: float) -> np.ndarray:
    """The box lying flat, its long side along world y, its end face at ``y_face``."""
    centre = np.array([0.45, y_face - 0.5 * FLAT_BOX[0], 0.5 * FLAT_BOX[2]])
    return make_T(rot_z(np.pi / 2), centre)


def _plan(kinematics, T_world_obj, extent):
    estimate = oracle_estimate(
        category="box",
        symmetry=Symmetry.box(),
        T_frame_obj=T_world_obj,
        frame="world",
        size=FLAT_BOX,
    )
    return make_planner("oracle", kinematics=kinematics).plan(
        estimate,
        scene_points_world=np.zeros((0, 3)),
        q_current=HOME_Q,
        rng=np.random.default_rng(0),
        table_plane_world=TABLE,
        table_extent=extent,
    )


OVERHANG = 0.065
"""How far the box's end reaches past the edge: its centre stays 3.5 cm inside."""


def test_overhanging_the_edge_it_is_planned_across_its_thickness(kinematics) -> None:
    plan = _plan(kinematics, _at(EXTENT.y[1] + OVERHANG), EXTENT)
    assert isinstance(plan, GraspPlan), plan
    assert plan.width == pytest.approx(FLAT_BOX[2])
    assert abs(plan.T_world_grasp[2, 2]) < 0.1, "approached from the side"
    assert plan.T_world_grasp[1, 3] > EXTENT.y[1] + 0.03, "the fingers close beyond the edge"


@pytest.mark.parametrize(("overhang", "extent"), [(-0.02, EXTENT), (OVERHANG, None)])
def test_over_the_table_or_with_an_endless_plane_it_is_refused(kinematics, overhang, extent):
    result = _plan(kinematics, _at(EXTENT.y[1] + overhang), extent)
    assert isinstance(result, PlanFailure), result
    assert result.reason == PlanFailureReason.NOT_GRASPABLE_AS_PLACED


def test_a_hand_below_the_plane_meets_the_table_only_where_it_is_over_it(kinematics) -> None:
    """The planned hand goes below the plane beyond the edge: clear. Moved 3 cm towards
    the table, or with the table 3 cm wider, part of it below the plane is over the
    table: it meets it."""
    plan = _plan(kinematics, _at(EXTENT.y[1] + OVERHANG), EXTENT)
    T = plan.T_world_grasp[None]
    kwargs = {"opening": np.array([plan.opening]), "approach_distance": 0.1, "plane_world": TABLE}
    assert meets_plane(T_world_grasp=T, **kwargs).all(), "it goes below the plane"
    assert not meets_plane(T_world_grasp=T, extent=EXTENT, **kwargs).any()
    shifted = T.copy()
    shifted[:, 1, 3] -= 0.03
    assert meets_plane(T_world_grasp=shifted, extent=EXTENT, **kwargs).all()
    wider = TableExtent(x=EXTENT.x, y=(EXTENT.y[0], EXTENT.y[1] + 0.03))
    assert meets_plane(T_world_grasp=T, extent=wider, **kwargs).all()


def test_a_bad_extent_is_refused() -> None:
    with pytest.raises(ValueError, match="low < high"):
        TableExtent(x=(1.0, -0.2), y=(-0.6, 0.6))
    with pytest.raises(ValueError, match="finite"):
        TableExtent(x=(-0.2, np.nan), y=(-0.6, 0.6))


def test_an_object_known_to_rest_is_extended_down_to_the_plane() -> None:
    """A box seen as a 2 cm slab whose bottom floats 3 cm above the table: known to lie on
    it, it grows to the plane and every pose moves down by half the gap; tilted past 15 deg
    or within 5 mm of the plane it is left as it is."""
    from grasping.support import rest_on_plane

    slab = np.array([0.20, 0.12, 0.02])
    T = make_T(rot_z(0.3), np.array([0.45, 0.2, 0.04]))
    samples = np.stack([T, make_T(rot_z(0.35), np.array([0.46, 0.2, 0.041]))])
    estimate = oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=T, frame="world", size=slab
    )
    estimate = dataclasses.replace(
        estimate, samples_T_frame_obj=samples, log_likelihoods=np.zeros(2)
    )
    rested = rest_on_plane(estimate, TABLE)
    np.testing.assert_allclose(rested.size, [0.20, 0.12, 0.05])
    np.testing.assert_allclose(rested.T_world_obj[:3, 3], [0.45, 0.2, 0.025])
    np.testing.assert_allclose(rested.samples_T_world_obj[:, 2, 3], [0.025, 0.026])
    np.testing.assert_allclose(rested.T_world_obj[:3, :3], T[:3, :3])
    bottom = rested.T_world_obj[2, 3] - 0.5 * rested.size[2]
    assert bottom == pytest.approx(0.0)
    tilted = dataclasses.replace(estimate, T_frame_obj=make_T(rot_x(0.5), T[:3, 3]))
    assert rest_on_plane(tilted, TABLE) is tilted
    low = dataclasses.replace(estimate, T_frame_obj=make_T(T[:3, :3], [0.45, 0.2, 0.013]))
    assert rest_on_plane(low, TABLE) is low
