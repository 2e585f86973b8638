"""The slide pre-grasp in PyBullet: the fingertips press a flat box and drag it by friction
until it overhangs the table's edge, and only as far as the physics lets them."""

from __future__ import annotations

import numpy as np
import pytest
from execute_helpers import NO_POINTS, TABLE_PLANE, sim_state

from envs.categories import box_instance
from envs.execute import scene_points_world
from envs.scene import TABLE_TOP_Z, TABLE_Y, SceneConfig, TabletopScene
from envs.slide import SlideConfig, SlideOutcome, execute_slide
from geometry.rigid import make_T, rot_z
from grasping.slide import OVERHANG, SlidePlan

EXTENTS = np.array([0.20, 0.12, 0.03])
MASS, FRICTION = 0.6, 0.4
"""The heaviest box the category draws, at its lowest friction: the hardest to drag."""
TOWARDS_EDGE = np.array([0.0, 1.0, 0.0])


def _box_scene(cache_dir, yaw: float = 0.5 * np.pi + 0.3) -> tuple[TabletopScene, int]:
    """The box lying flat, its long side 17 deg off the direction of the drag."""
    scene = TabletopScene(config=SceneConfig(clutter_fraction=0.0), cache_dir=cache_dir)
    box = box_instance(EXTENTS, mass=MASS, friction=FRICTION)
    T = make_T(rot_z(yaw), np.array([0.5, 0.15, TABLE_TOP_Z + 0.5 * EXTENTS[2] + 0.002]))
    obj = scene.add_object(box, T)
    scene.settle()
    return scene, obj.body_id


def _footprint(scene: TabletopScene, body: int) -> np.ndarray:
    """(4, 3) the box's bottom corners, world frame."""
    signs = np.array([[-1, -1, -1], [-1, 1, -1], [1, -1, -1], [1, 1, -1]])
    T = scene.T_world_obj(body)
    return (0.5 * signs * EXTENTS) @ T[:3, :3].T + T[:3, 3]


def _plan_to_overhang(scene: TabletopScene, body: int, overhang: float) -> SlidePlan:
    """Press 3 cm behind the top's centre and drag until the box would reach ``overhang``
    past the +y edge, were it to follow the fingertips exactly (the test knows the pose)."""
    T = scene.T_world_obj(body)
    top = T[:3, 3] + np.array([0.0, 0.0, 0.5 * EXTENTS[2]])
    lead = float(_footprint(scene, body)[:, 1].max())
    return SlidePlan(top - 0.03 * TOWARDS_EDGE, TOWARDS_EDGE, TABLE_Y[1] + overhang - lead)


def test_a_pressed_box_is_dragged_until_it_overhangs_the_edge_and_stays_on(cache_dir) -> None:
    """Each stroke is planned from where the box lies (the test knows; the pipeline will
    perceive it) to reach 2 cm past the overhang needed; the box lags the fingertips (the
    slip the module documents), so a second stroke may be needed, never a fourth."""
    scene, body = _box_scene(cache_dir)
    try:
        before = scene.T_world_obj(body)
        strokes, overhang = 0, -np.inf
        while overhang < OVERHANG and strokes < 3:
            plan = _plan_to_overhang(scene, body, OVERHANG + 0.02)
            result = execute_slide(
                scene, plan, obstacle_points_world=NO_POINTS, table_plane_world=TABLE_PLANE
            )
            assert result.outcome == SlideOutcome.SLID, result
            assert result.mean_force == pytest.approx(SlideConfig().press_force, rel=0.3)
            strokes += 1
            lead = float(_footprint(scene, body)[:, 1].max())
            moved = lead - (TABLE_Y[1] + overhang) if strokes > 1 else None
            overhang = lead - TABLE_Y[1]
            assert moved is None or moved > 0, "a second stroke moved it on"
        assert overhang >= OVERHANG, f"overhangs {overhang * 1e2:.1f} cm after {strokes} strokes"
        after = scene.T_world_obj(body)
        # Still resting flat on the table, its centre well inside the edge.
        assert after[1, 3] < TABLE_Y[1] - 0.02
        assert after[2, 3] == pytest.approx(before[2, 3], abs=2e-3)
        assert after[2, 2] > np.cos(np.deg2rad(3.0))
        assert abs(after[0, 3] - before[0, 3]) < 0.03, "it went where it was pushed"
    finally:
        scene.close()


def test_too_light_a_press_rubs_over_the_box_and_leaves_it_behind(cache_dir) -> None:
    # 5 N < 1.5 m g: the table holds the box harder than the fingertips drag it.
    scene, body = _box_scene(cache_dir)
    try:
        before = scene.T_world_obj(body)
        result = execute_slide(
            scene,
            _plan_to_overhang(scene, body, OVERHANG + 0.02),
            obstacle_points_world=NO_POINTS,
            table_plane_world=TABLE_PLANE,
            config=SlideConfig(press_force=5.0),
        )
        assert result.outcome == SlideOutcome.LOST_CONTACT, result
        moved = scene.T_world_obj(body)[:3, 3] - before[:3, 3]
        assert np.linalg.norm(moved) < 0.1
        assert float(_footprint(scene, body)[:, 1].max()) < TABLE_Y[1]
    finally:
        scene.close()


def test_pressing_where_nothing_is_finds_no_contact(cache_dir) -> None:
    scene, body = _box_scene(cache_dir)
    try:
        before = scene.T_world_obj(body)
        empty = np.array([0.5, -0.15, TABLE_TOP_Z + 0.03])
        plan = SlidePlan(empty, TOWARDS_EDGE, 0.1)
        # The box is no target here: the arm keeps clear of it.
        points = scene_points_world(scene, target_body=-1, rng=np.random.default_rng(0))
        result = execute_slide(
            scene, plan, obstacle_points_world=points, table_plane_world=TABLE_PLANE
        )
        assert result.outcome == SlideOutcome.NO_CONTACT, result
        assert result.dragged == 0.0
        np.testing.assert_allclose(scene.T_world_obj(body), before, atol=1e-3)
    finally:
        scene.close()


def test_a_drag_through_observed_points_is_refused_before_moving(cache_dir) -> None:
    scene, body = _box_scene(cache_dir)
    try:
        before = sim_state(scene)
        plan = _plan_to_overhang(scene, body, OVERHANG)
        # A column of points where the hand passes halfway along the drag.
        halfway = plan.contact_world + 0.5 * plan.distance * plan.direction_world
        column = halfway + np.linspace(0.03, 0.15, 13)[:, None] * np.array([0.0, 0.0, 1.0])
        result = execute_slide(
            scene, plan, obstacle_points_world=column, table_plane_world=TABLE_PLANE
        )
        assert result.outcome == SlideOutcome.PATH_IN_COLLISION, result
        assert "drag" in result.reason
        after = sim_state(scene)
        np.testing.assert_array_equal(after[0], before[0])
        np.testing.assert_array_equal(after[1][0], before[1][0])
    finally:
        scene.close()
