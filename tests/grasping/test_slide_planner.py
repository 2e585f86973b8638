"""Choosing the slide from the pose estimate: towards the nearest edge that every sample
can be brought past, within the arm's reach, pressing on every sample's top, never through
another object."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from geometry.rigid import make_T, rot_z
from grasping.planners import oracle_estimate
from grasping.slide import SlidePlan, SlidePlannerConfig, SlideRefusal, plan_slide
from grasping.support import TableExtent
from perception.symmetry import Symmetry

FLAT_BOX = np.array([0.20, 0.12, 0.03])
EXTENT = TableExtent(x=(-0.2, 1.0), y=(-0.45, 0.45))
TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)
CFG = SlidePlannerConfig()


def _estimate(
    y: float, yaw: float = 0.5 * np.pi, spread: float = 0.0, seed: int = 0, x: float = 0.45
):
    T = make_T(rot_z(yaw), np.array([x, y, 0.5 * FLAT_BOX[2]]))
    estimate = oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=T, frame="world", size=FLAT_BOX
    )
    if not spread:
        return estimate
    rng = np.random.default_rng(seed)
    samples = np.stack(
        [
            make_T(rot_z(yaw + a), T[:3, 3] + np.r_[rng.normal(0, 0.003, 2), 0.0])
            for a in rng.uniform(-spread, spread, 32)
        ]
    )
    return dataclasses.replace(estimate, samples_T_frame_obj=samples, log_likelihoods=np.zeros(32))


def _footprints(estimate) -> np.ndarray:
    """(M, 8, 3) bbox corners of the fused pose and every sample."""
    signs = np.array([[i >> k & 1 for k in range(3)] for i in range(8)]) - 0.5
    T = np.concatenate([estimate.T_world_obj[None], estimate.samples_T_world_obj])
    return np.einsum("mij,kj->mki", T[:, :3, :3], signs * FLAT_BOX) + T[:, None, :3, 3]


def _plan(estimate, points=None, config=None):
    points = np.zeros((0, 3)) if points is None else points
    return plan_slide(
        estimate,
        table_extent=EXTENT,
        scene_points_world=points,
        table_plane_world=TABLE,
        config=config,
    )


@pytest.mark.parametrize(("y", "side"), [(0.15, 1.0), (-0.15, -1.0)])
def test_it_slides_towards_the_nearest_side_edge(y, side) -> None:
    estimate = _estimate(y)
    plan = _plan(estimate)
    assert isinstance(plan, SlidePlan), plan
    np.testing.assert_allclose(plan.direction_world, [0.0, side, 0.0], atol=1e-9)
    corners = _footprints(estimate)
    lead = float((side * corners[..., 1]).max())
    need = EXTENT.y[1] + CFG.overhang - lead
    # Enough with no slip, a tenth more where the centre allows, never off the table.
    assert need <= plan.distance <= need * (1 + CFG.slip) + 1e-9
    assert side * y + plan.distance <= EXTENT.y[1] - CFG.centre_margin + 1e-9
    # Pressed behind the centre, on the top.
    assert plan.contact_world[2] == pytest.approx(FLAT_BOX[2])
    assert side * (plan.contact_world[1] - y) == pytest.approx(-CFG.press_behind)


def test_every_sample_overhangs_and_is_pressed_on_its_top() -> None:
    estimate = _estimate(0.15, spread=0.1)
    plan = _plan(estimate)
    assert isinstance(plan, SlidePlan), plan
    corners = _footprints(estimate)
    along = plan.distance * plan.direction_world[1]
    reach = corners[..., 1].max(axis=1) + along
    assert np.all(reach >= EXTENT.y[1] + CFG.overhang - 1e-9), "each sample overhangs enough"
    centres = np.concatenate([[0.15], estimate.samples_T_world_obj[:, 1, 3]])
    assert np.all(centres + along <= EXTENT.y[1] - CFG.centre_margin + 1e-9)
    # The sample that leads least sets the need; the slip's tenth more where room allows.
    need = EXTENT.y[1] + CFG.overhang - corners[..., 1].max(axis=1).min()
    assert need - 1e-9 <= along <= need * (1 + CFG.slip) + 1e-9
    for c in corners:  # the contact lies inside each sample's footprint
        lo, hi = c[:, :2].min(axis=0), c[:, :2].max(axis=0)
        assert np.all(plan.contact_world[:2] > lo) and np.all(plan.contact_world[:2] < hi)


def test_a_slide_through_another_object_is_not_chosen() -> None:
    estimate = _estimate(0.15)
    # A can standing on the way to the +y edge: only its observed points are known.
    theta = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([0.45 + 0.03 * np.cos(theta), 0.32 + 0.03 * np.sin(theta)], 1)
    can = np.concatenate([np.c_[ring, np.full(24, z)] for z in (0.03, 0.06, 0.09)])
    plan = _plan(estimate, can)
    assert isinstance(plan, SlidePlan), plan
    assert plan.direction_world[1] < -0.99, "the far -y edge instead"
    # Blocked both ways: refused, with the reason per edge.
    both = np.concatenate([can, can * np.array([1.0, -1.0, 1.0])])
    refusal = _plan(estimate, both)
    assert isinstance(refusal, SlideRefusal)
    assert "+y: 72 observed points of other objects in the way" in refusal.detail
    assert "-y: 72 observed points" in refusal.detail
    # A few stray points (unsegmented edge pixels, noise) are no object.
    assert isinstance(_plan(estimate, can[:20]), SlidePlan)
    # The table itself (points on its plane) is no obstacle.
    table = np.stack([np.full(50, 0.45), np.linspace(0.0, 0.45, 50), np.zeros(50)], 1)
    assert isinstance(_plan(estimate, table), SlidePlan)


def _lead_reach(estimate, plan) -> float:
    """Horizontal distance from the base of the slid fused footprint's leading corner (past
    the +y edge) nearest it, metres."""
    end = _footprints(estimate)[0] + plan.distance * plan.direction_world
    leading = end[end[:, 1] >= end[:, 1].max() - 0.01]
    return float(np.linalg.norm(leading[:, :2], axis=1).min())


def test_far_from_the_base_the_drag_slants_towards_it() -> None:
    """Straight out to the +y edge the overhang would end 0.73 m from the base, past the
    reach radius: the drag turns towards the base, the shortest heading whose overhang ends
    within, its component along the edge's normal still enough for the overhang."""
    estimate = _estimate(0.15, x=0.6)
    straight = _plan(estimate, config=dataclasses.replace(CFG, headings=(0.0,)))
    np.testing.assert_allclose(straight.direction_world, [0.0, 1.0, 0.0], atol=1e-9)
    assert _lead_reach(estimate, straight) > CFG.reach_radius
    plan = _plan(estimate)
    assert isinstance(plan, SlidePlan), plan
    assert plan.direction_world[0] < -0.3, "slanted towards the base"
    assert _lead_reach(estimate, plan) <= CFG.reach_radius
    within = []
    for heading in CFG.headings:
        one = _plan(estimate, config=dataclasses.replace(CFG, headings=(heading,)))
        if isinstance(one, SlidePlan) and _lead_reach(estimate, one) <= CFG.reach_radius:
            within.append(one.distance)
    assert plan.distance == pytest.approx(min(within))
    lead = float(_footprints(estimate)[..., 1].max())
    assert lead + plan.distance * plan.direction_world[1] >= EXTENT.y[1] + CFG.overhang - 1e-9
    # Never to end beside the base: a box already there is refused with that reason.
    near = _plan(_estimate(0.15, x=0.26), config=dataclasses.replace(CFG, headings=(0.8,)))
    assert isinstance(near, SlideRefusal) and "beside the robot's base" in near.detail


def test_a_box_too_short_along_the_drag_is_refused_with_the_reason() -> None:
    """Its 9 cm side along every drag cannot reach 3.5 cm past an edge with its centre
    1.5 cm inside: 3.5 + 1.5 > 9 / 2 (a long side must point at an edge)."""
    short = oracle_estimate(
        category="box",
        symmetry=Symmetry.box(),
        T_frame_obj=make_T(np.eye(3), np.array([0.45, 0.15, 0.015])),
        frame="world",
        size=np.array([0.09, 0.085, 0.03]),
    )
    refusal = _plan(short)
    assert isinstance(refusal, SlideRefusal), refusal
    assert "its centre would go within 1.5 cm of the edge" in refusal.detail


def test_a_camera_frame_estimate_is_refused() -> None:
    estimate = dataclasses.replace(_estimate(0.15), frame="cam")
    with pytest.raises(ValueError, match="world-frame"):
        _plan(estimate)
