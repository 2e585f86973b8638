"""The arm's own geometry model against PyBullet, and the path check against observed points."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from envs.arm_geometry import BASE_LINK, SELF_FILTER, SHAPE_MARGIN, ObservedObstacles, panda_model
from envs.panda import HOME_Q, Panda
from geometry.rigid import make_T, rot_z
from grasping.support import TableExtent

AABB_MARGIN = 0.004
"""PyBullet grows every link's AABB by this much (the base's, unrotated, shows it)."""


@pytest.fixture()
def panda():
    client = p.connect(p.DIRECT)
    # A base moved and turned off the origin, so frames cannot match by accident.
    arm = Panda(client, T_world_base=make_T(rot_z(0.4), np.array([0.1, -0.2, 0.05])))
    yield arm
    p.disconnect(client)


def _world(T: np.ndarray, points_shape: np.ndarray) -> np.ndarray:
    return points_shape @ T[:3, :3].T + T[:3, 3]


def _along_ray(hull, direction: np.ndarray, distance: float) -> np.ndarray:
    """The point on the ray from the hull's centre along ``direction`` where the hull's
    signed distance is ``distance`` (bisection: it grows monotonically along the ray)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if hull.signed_distance((hull.centre + mid * direction)[None])[0] < distance:
            lo = mid
        else:
            hi = mid
    return hull.centre + lo * direction


def test_hulls_are_placed_where_pybullet_puts_the_links(panda: Panda) -> None:
    """For random joints and finger widths, every link's AABB computed from our hull's box,
    placed by our FK and grown by PyBullet's margin, is PyBullet's ``getAABB`` to 0.1 mm."""
    model = panda_model()
    assert {h.link for h in model.hulls} == {BASE_LINK, 0, 1, 2, 3, 4, 5, 6, 8, 9, 10}
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(panda.lower_limits, panda.upper_limits)
        width = rng.uniform(0.0, 0.08)
        panda.reset_joints(q, finger_width=width)
        frames = model.panda_frames(panda, q[None], finger_width=width)[0]
        for hull, T in zip(model.hulls, frames):
            half = 0.5 * (hull.bounds[1] - hull.bounds[0]) + AABB_MARGIN
            centre = _world(T, hull.bounds.mean(axis=0))
            extent = np.abs(T[:3, :3]) @ half
            lo, hi = map(np.asarray, p.getAABB(panda.body_id, hull.link, panda.client))
            assert np.allclose(lo, centre - extent, atol=1e-4), hull.name
            assert np.allclose(hi, centre + extent, atol=1e-4), hull.name


def test_hull_distances_match_pybullet(panda: Panda) -> None:
    """Near every link, the hull's signed distance (less PyBullet's 1 mm shape margin) is
    PyBullet's closest-point distance for most points and never more than it: the model
    never claims clearance the physics does not have."""
    model = panda_model()
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.6])
    panda.reset_joints(q, finger_width=0.04)
    frames = model.panda_frames(panda, q[None], finger_width=0.04)[0]
    radius = 0.001
    probe = p.createMultiBody(
        0.0,
        p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=panda.client),
        basePosition=[5.0, 5.0, 5.0],
        physicsClientId=panda.client,
    )
    rng = np.random.default_rng(1)
    for hull, T in zip(model.hulls, frames):
        local = hull.vertices[rng.integers(len(hull.vertices), size=30)]
        local = local + rng.normal(0.0, 0.01, size=local.shape)
        ours = hull.signed_distance(local) - SHAPE_MARGIN
        theirs = []
        for x in _world(T, local):
            p.resetBasePositionAndOrientation(probe, x.tolist(), [0, 0, 0, 1], panda.client)
            hits = p.getClosestPoints(
                probe, panda.body_id, 0.1, linkIndexB=hull.link, physicsClientId=panda.client
            )
            theirs.append(min(h[8] for h in hits) + radius)
        diff = ours - np.asarray(theirs)
        assert diff.max() < 2e-4, (hull.name, diff.max())
        assert np.median(np.abs(diff)) < 2e-4, (hull.name, np.median(diff))


def _path(*qs: np.ndarray) -> np.ndarray:
    return np.stack(qs)


def test_points_within_the_margin_block_exactly_their_configuration(panda: Panda) -> None:
    """A point just inside the margin of the hand at one configuration of a path blocks that
    configuration (and names the hand); just outside, the path is free."""
    model = panda_model()
    q_near = np.array([0.2, 0.3, 0.0, -1.8, 0.0, 2.1, 0.8])
    path = _path(HOME_Q, HOME_Q + 0.1, q_near, HOME_Q)
    frames = model.panda_frames(panda, path, finger_width=0.08)
    hand = next(i for i, h in enumerate(model.hulls) if h.name == "panda_hand")
    hull, T = model.hulls[hand], frames[2, hand]
    margin = 0.005
    # Along a ray out of the hull, find where the signed distance reaches a given value.
    direction = np.array([0.3, 0.9, -0.2]) / np.linalg.norm([0.3, 0.9, -0.2])
    for offset, blocked in ((-5e-4, True), (5e-4, False)):
        point = _world(T, _along_ray(hull, direction, margin + SHAPE_MARGIN + offset))
        obstacles = ObservedObstacles(
            point[None], table_plane_world=None, margin=margin, arm_frames=frames[0]
        )
        first, what = obstacles.first_collision(frames)
        if blocked:
            assert first == 2 and "panda_hand" in what and "observed points" in what
        else:
            assert (first, what) == (len(path), "")


def test_the_arms_own_points_are_not_obstacles(panda: Panda) -> None:
    """Points on the arm where it stands (as a camera sees it) are dropped, so the path
    starting there is free; the same points block that configuration for an arm that
    stands elsewhere."""
    model = panda_model()
    q = np.array([0.2, 0.3, 0.0, -1.8, 0.0, 2.1, 0.8])
    frames = model.panda_frames(panda, q[None], finger_width=0.04)[0]
    rng = np.random.default_rng(2)
    points = np.concatenate(
        [
            _world(T, h.vertices) + rng.normal(0, 0.003, h.vertices.shape)
            for h, T in zip(model.hulls, frames)
        ]
    )
    own = ObservedObstacles(points, table_plane_world=None, margin=0.005, arm_frames=frames)
    assert len(own.points) == 0
    assert own.first_collision(frames[None]) == (1, "")
    home = model.panda_frames(panda, HOME_Q[None], finger_width=0.04)[0]
    other = ObservedObstacles(points, table_plane_world=None, margin=0.005, arm_frames=home)
    assert len(other.points) > 0.5 * len(points)
    assert other.first_collision(frames[None])[0] == 0
    assert SELF_FILTER > 0.005


def test_table_plane_blocks_links_near_it_but_not_the_base(panda: Panda) -> None:
    """A plane just within the margin below the lowest link blocks it, just beyond it does
    not, either orientation of the normal means the same plane, and the base standing on
    the plane is exempt."""
    model = panda_model()
    q = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 2.2, 0.8])
    frames = model.panda_frames(panda, q[None], finger_width=0.04)
    lowest = min(
        _world(T, h.vertices)[:, 2].min()
        for h, T in zip(model.hulls, frames[0])
        if h.link != BASE_LINK
    )
    up = np.array([0.0, 0.0, 1.0])
    for offset, blocked in ((-4e-4, True), (4e-4, False)):
        height = lowest - (0.005 + SHAPE_MARGIN + offset)
        for plane in ((up, -height), (-2.0 * up, 2.0 * height)):
            obstacles = ObservedObstacles(
                np.zeros((0, 3)), table_plane_world=plane, margin=0.005, arm_frames=frames[0]
            )
            first, what = obstacles.first_collision(frames)
            assert (first == 0) == blocked, (offset, plane)
            assert ("table plane" in what) == blocked
    # The plane through the base's underside: the base touches it, the rest stays clear.
    home = model.panda_frames(panda, HOME_Q[None], finger_width=0.04)
    heights = [_world(T, h.vertices)[:, 2].min() for h, T in zip(model.hulls, home[0])]
    assert model.hulls[0].link == BASE_LINK and min(heights[1:]) > heights[0] + 0.05
    on_table = ObservedObstacles(
        np.zeros((0, 3)), table_plane_world=(up, -heights[0]), margin=0.005, arm_frames=home[0]
    )
    assert on_table.first_collision(home) == (1, "")
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        ObservedObstacles(
            np.zeros((4, 2)), table_plane_world=None, margin=0.005, arm_frames=home[0]
        )
    with pytest.raises(ValueError, match="normal"):
        ObservedObstacles(
            np.zeros((0, 3)), table_plane_world=(np.zeros(3), 0.0), margin=0.005, arm_frames=home[0]
        )


def test_beyond_the_tables_extent_links_may_go_below_its_plane(panda: Panda) -> None:
    """The same links below the plane block the path where the table is under them, and
    not where its extent ends before them (an arm reaching past the table's edge)."""
    model = panda_model()
    q = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 2.2, 0.8])
    frames = model.panda_frames(panda, q[None], finger_width=0.04)
    low = np.concatenate(
        [
            _world(T, h.vertices)
            for h, T in zip(model.hulls, frames[0])
            if h.link != BASE_LINK and _world(T, h.vertices)[:, 2].min() < 0.3
        ]
    )
    plane = (np.array([0.0, 0.0, 1.0]), -float(low[:, 2].min()) - 0.05)
    x, y = low[:, 0], low[:, 1]
    under = TableExtent(x=(x.min() - 0.1, x.max() + 0.1), y=(y.min() - 0.1, y.max() + 0.1))
    short = TableExtent(x=(x.min() - 0.5, x.min() - 0.01), y=under.y)
    for extent, blocked in ((None, True), (under, True), (short, False)):
        obstacles = ObservedObstacles(
            np.zeros((0, 3)),
            table_plane_world=plane,
            margin=0.005,
            arm_frames=frames[0],
            table_extent=extent,
        )
        first, what = obstacles.first_collision(frames)
        assert (first == 0) == blocked, extent
        assert ("table plane" in what) == blocked
