"""The model-free planner on synthetic single views: grasps across the object, fingers that
straddle it and miss the obstacles, reachable joints, clear failures."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.rigid import invert, make_T, rot_z
from grasping.antipodal import AntipodalConfig, AntipodalPlanner
from grasping.frames import rotation_angle
from grasping.gripper import MAX_OPENING
from grasping.kinematics import PandaKinematics
from grasping.planners import PLANNERS, GraspPlan, PlanFailure, PlanFailureReason, make_planner
from grasping.scoring import swept_collisions

HOME_Q = np.array([0.0, -1.7, 0.0, -3.0, 0.0, 1.6, np.pi / 4])
CAMERA = np.array([1.0, -0.35, 0.55])
"""In front of the robot, looking down at ~35 deg: the top and two sides are seen."""
PLANE = (np.array([0.0, 0.0, 1.0]), 0.0)


@pytest.fixture(scope="module")
def planner() -> AntipodalPlanner:
    return AntipodalPlanner(kinematics=PandaKinematics())


def _seen(points: np.ndarray, normals: np.ndarray, rng, noise: float = 5e-4) -> np.ndarray:
    """The points a camera at CAMERA sees on a convex object (normals facing it), noisy."""
    facing = np.sum(normals * (CAMERA - points), axis=1) > 0.0
    return points[facing] + rng.normal(0.0, noise, (int(facing.sum()), 3))


def _box_view(size, T_world_obj, rng, spacing: float = 0.003) -> np.ndarray:
    """(N, 3) the visible faces of a box of extents ``size`` at ``T_world_obj``."""
    half = 0.5 * np.asarray(size)
    points, normals = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu = np.arange(-half[u], half[u] + 1e-9, spacing)
        gv = np.arange(-half[v], half[v] + 1e-9, spacing)
        uu, vv = np.meshgrid(gu, gv, indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.zeros((uu.size, 3))
            face[:, u], face[:, v], face[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
            n = np.zeros_like(face)
            n[:, axis] = sign
            points.append(face)
            normals.append(n)
    p, n = np.concatenate(points), np.concatenate(normals)
    R, t = T_world_obj[:3, :3], T_world_obj[:3, 3]
    return _seen(p @ R.T + t, n @ R.T, rng)


def _cylinder_view(radius, height, centre, rng, spacing: float = 0.003) -> np.ndarray:
    """(N, 3) the visible side and top of an upright cylinder standing at ``centre``."""
    angles = np.arange(0.0, 2 * np.pi, spacing / radius)
    z = np.arange(0.0, height + 1e-9, spacing)
    aa, zz = np.meshgrid(angles, z, indexing="ij")
    side = np.stack([radius * np.cos(aa), radius * np.sin(aa), zz], axis=-1).reshape(-1, 3)
    side_n = np.stack([np.cos(aa), np.sin(aa), np.zeros_like(aa)], axis=-1).reshape(-1, 3)
    g = np.arange(-radius, radius + 1e-9, spacing)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    inside = gx**2 + gy**2 <= radius**2
    top = np.stack([gx[inside], gy[inside], np.full(inside.sum(), height)], axis=-1)
    top_n = np.tile([0.0, 0.0, 1.0], (len(top), 1))
    points = np.concatenate([side, top]) + np.asarray(centre)
    return _seen(points, np.concatenate([side_n, top_n]), rng)


def _table(keep_out: np.ndarray, margin: float = 0.01) -> np.ndarray:
    """Table points on a 1 cm grid, none under the object (its points' footprint)."""
    x, y = np.meshgrid(np.arange(0.2, 0.81, 0.01), np.arange(-0.35, 0.36, 0.01))
    grid = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)
    lo, hi = keep_out[:, :2].min(axis=0) - margin, keep_out[:, :2].max(axis=0) + margin
    under = np.all((grid[:, :2] >= lo) & (grid[:, :2] <= hi), axis=1)
    return grid[~under]


def _plan(planner, points, scene=None, **kwargs):
    return planner.plan(
        None,
        scene_points_world=_table(points) if scene is None else scene,
        q_current=HOME_Q,
        rng=np.random.default_rng(0),
        object_points_world=points,
        table_plane_world=PLANE,
        viewpoint_world=CAMERA,
        **kwargs,
    )


def _assert_reachable(kinematics: PandaKinematics, plan: GraspPlan) -> None:
    for q, T_goal in (
        (plan.q_pregrasp, plan.T_world_pregrasp),
        (plan.q_grasp, plan.T_world_grasp),
        (plan.q_lift, plan.T_world_lift),
    ):
        T = kinematics.fk(q)
        assert np.linalg.norm(T[:3, 3] - T_goal[:3, 3]) <= 2e-3
        assert rotation_angle(T[:3, :3], T_goal[:3, :3]) <= np.deg2rad(1.0)
        assert kinematics.within_limits(q)
    assert np.all(kinematics.within_limits(plan.q_approach))


def test_it_is_registered_and_plans_without_an_estimate() -> None:
    assert PLANNERS["antipodal"] is AntipodalPlanner
    assert not AntipodalPlanner.needs_estimate
    # The rest plan from an estimate (the composites 'X+antipodal' only where they have one).
    assert all(cls.needs_estimate for name, cls in PLANNERS.items() if "antipodal" not in name)


@pytest.mark.parametrize("yaw", [0.4, 1.3])
def test_a_box_is_grasped_across_its_narrow_side(planner, yaw: float) -> None:
    # 5 x 12 x 8 cm: only the 5 cm side fits the 8 cm opening.
    size = np.array([0.05, 0.12, 0.08])
    T_world_box = make_T(rot_z(yaw), np.array([0.5, 0.05, 0.04]))
    points = _box_view(size, T_world_box, np.random.default_rng(1))
    plan = _plan(planner, points)
    assert isinstance(plan, GraspPlan), plan
    assert plan.planner == "antipodal" and plan.name.startswith("antipodal")
    assert 0.0 < plan.robustness <= 1.0
    T_box_grasp = invert(T_world_box) @ plan.T_world_grasp
    closing = T_box_grasp[:3, 1]
    assert abs(closing[0]) >= np.cos(np.deg2rad(15.0)), closing
    # The closing line passes through the box, and the open fingers straddle it.
    centre = T_box_grasp[:3, 3]
    assert np.all(np.abs(centre) <= 0.5 * size + 0.003), centre
    assert size[0] + 0.004 <= plan.opening <= MAX_OPENING + 1e-9
    faces = centre[0] + closing[0] * np.array([-0.5, 0.5]) * plan.opening
    assert faces.min() < -0.5 * size[0] and faces.max() > 0.5 * size[0], faces
    _assert_reachable(planner.kinematics, plan)


def test_a_cylinder_is_grasped_across_its_axis(planner) -> None:
    radius, height, base = 0.03, 0.10, np.array([0.5, -0.05, 0.0])
    points = _cylinder_view(radius, height, base, np.random.default_rng(2))
    plan = _plan(planner, points)
    assert isinstance(plan, GraspPlan), plan
    T = plan.T_world_grasp
    closing, origin = T[:3, 1], T[:3, 3]
    assert abs(closing[2]) <= np.sin(np.deg2rad(20.0)), closing
    assert 0.0 <= origin[2] <= height
    # Both open fingers' inner faces lie outside the cylinder, on either side of its axis.
    faces = origin + np.array([-0.5, 0.5])[:, None] * plan.opening * closing
    off_axis = faces[:, :2] - base[:2]
    assert np.all(np.linalg.norm(off_axis, axis=1) >= radius - 1e-3), faces
    assert off_axis[0] @ off_axis[1] < 0.0
    across = np.array([-closing[1], closing[0]]) / np.linalg.norm(closing[:2])
    line_offset = (origin[:2] - base[:2]) @ across
    assert abs(line_offset) <= 0.012, line_offset
    _assert_reachable(planner.kinematics, plan)


def test_an_object_wider_than_the_opening_every_way_is_a_clear_failure(planner) -> None:
    T_world_cube = make_T(rot_z(0.3), np.array([0.5, 0.0, 0.05]))
    points = _box_view(np.full(3, 0.10), T_world_cube, np.random.default_rng(3))
    plan = _plan(planner, points)
    assert isinstance(plan, PlanFailure), plan
    assert plan.reason == PlanFailureReason.NO_GRASP_FOUND
    assert "wider than the 7.5 cm the gripper closes across" in plan.detail
    assert "frames sampled" in plan.detail


def test_the_fingers_miss_obstacle_points_beside_the_object(planner) -> None:
    # Walls of points (6 cm tall) 1.2 cm from the box's +-x faces leave no room for a finger: the
    # grasp must close across y, its hand clear of every wall point.
    size = np.array([0.05, 0.05, 0.08])
    T_world_box = make_T(rot_z(0.2), np.array([0.5, 0.0, 0.04]))
    points = _box_view(size, T_world_box, np.random.default_rng(4))
    gy, gz = np.meshgrid(np.arange(-0.06, 0.061, 0.004), np.arange(0.0, 0.061, 0.004))
    walls = []
    for sign in (-1.0, 1.0):
        wall = np.stack([np.full(gy.size, sign * (0.025 + 0.012)), gy.ravel(), gz.ravel()], -1)
        walls.append(wall @ T_world_box[:3, :3].T + [0.5, 0.0, 0.0])
    walls = np.concatenate(walls)
    scene = np.concatenate([_table(np.concatenate([points, walls])), walls])
    plan = _plan(planner, points, scene=scene)
    assert isinstance(plan, GraspPlan), plan
    closing_box = T_world_box[:3, :3].T @ plan.T_world_grasp[:3, 1]
    assert abs(closing_box[1]) >= np.cos(np.deg2rad(15.0)), closing_box
    hits = swept_collisions(
        T_world_grasp=plan.candidates.T_world_grasp,
        opening=plan.candidates.opening,
        points_world=walls,
        approach_distance=planner.config.approach_distance,
        margin=0.0,
    )
    assert hits.max() == 0


def test_too_few_points_is_an_empty_estimate(planner) -> None:
    plan = _plan(planner, np.random.default_rng(5).uniform(0.4, 0.5, (10, 3)))
    assert isinstance(plan, PlanFailure)
    assert plan.reason == PlanFailureReason.EMPTY_ESTIMATE and "observed points" in plan.detail
    none = planner.plan(None, scene_points_world=np.zeros((0, 3)), q_current=HOME_Q, rng=None)
    assert none.reason == PlanFailureReason.EMPTY_ESTIMATE


def test_it_ignores_a_pose_estimate_and_needs_no_viewpoint() -> None:
    planner = make_planner("antipodal")
    size = np.array([0.05, 0.12, 0.08])
    T_world_box = make_T(rot_z(0.4), np.array([0.5, 0.05, 0.04]))
    points = _box_view(size, T_world_box, np.random.default_rng(1))
    plan = planner.plan(
        "not an estimate",
        scene_points_world=_table(points),
        q_current=HOME_Q,
        rng=np.random.default_rng(0),
        object_points_world=points,
    )
    assert isinstance(plan, GraspPlan), plan
    closing = T_world_box[:3, :3].T @ plan.T_world_grasp[:3, 1]
    assert abs(closing[0]) >= np.cos(np.deg2rad(15.0))


@pytest.mark.parametrize(
    "bad",
    [{"voxel": 0.0}, {"friction": -1.0}, {"depths": ()}, {"weights": (1.0, 0.0, 0.0)}],
)
def test_bad_settings_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        AntipodalConfig(**bad)
