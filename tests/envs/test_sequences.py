"""Scripted sequence motion: closed-form frames that move what they say, and nothing else."""

from __future__ import annotations

import numpy as np
import pytest

from envs.sequences import Motion
from geometry.rigid import make_T, rot_z


def _start(kind, rate=3.0, seed=0):
    poses = {
        1: make_T(rot_z(0.3), [0.5, 0.1, 0.05]),
        2: make_T(rot_z(-1.0), [0.4, -0.1, 0.04]),
    }
    camera = make_T(rot_z(0.2), [0.0, 0.0, 0.8])
    return Motion.start(kind, rate, camera, poses, np.random.default_rng(seed))


def test_turntable_turns_every_object_about_the_pivot():
    m = _start("turntable")
    pivot = m.pivot
    for f in (0, 1, 7):
        poses = m.poses(f)
        for b, T0 in m.poses0.items():
            T = poses[b]
            # Same height and distance from the axis; turned by rate * f about z.
            assert T[2, 3] == pytest.approx(T0[2, 3])
            r0, r = np.linalg.norm((T0[:3, 3] - pivot)[:2]), np.linalg.norm((T[:3, 3] - pivot)[:2])
            assert r == pytest.approx(r0)
            turn = T[:3, :3] @ T0[:3, :3].T
            angle = np.degrees(np.arctan2(turn[1, 0], turn[0, 0]))
            assert angle == pytest.approx(m.sign * 3.0 * f)
        np.testing.assert_allclose(m.camera(f), m.T_world_cam0)


def test_orbit_moves_the_camera_as_the_turntable_moves_the_objects_the_other_way():
    orbit, table = _start("orbit"), _start("turntable")
    f = 5
    for b in orbit.poses0:
        np.testing.assert_allclose(orbit.poses(f)[b], orbit.poses0[b])
        # Seen from the camera, an orbit by +a is the objects turning by -a.
        seen_orbit = np.linalg.inv(orbit.camera(f)) @ orbit.poses(f)[b]
        back = table.poses(-f)[b] if table.sign == orbit.sign else table.poses(f)[b]
        seen_table = np.linalg.inv(table.camera(f)) @ back
        np.testing.assert_allclose(seen_orbit, seen_table, atol=1e-9)


def test_slide_goes_and_comes_back():
    m = _start("slide", rate=1.0)
    T0 = m.poses0[1]
    shift = [m.poses(f)[1][:2, 3] - T0[:2, 3] for f in (0, 5, 10, 15, 20)]
    lengths = [np.linalg.norm(s) for s in shift]
    assert lengths == pytest.approx([0.0, 0.05, 0.10, 0.05, 0.0])
    np.testing.assert_allclose(m.poses(7)[1][:3, :3], T0[:3, :3])


def test_bad_motion_raises():
    with pytest.raises(ValueError, match="unknown sequence kind"):
        _start("spin")
    with pytest.raises(ValueError, match="rate"):
        _start("orbit", rate=0.0)
    with pytest.raises(ValueError, match="at least one object"):
        Motion.start("orbit", 1.0, np.eye(4), {}, np.random.default_rng(0))


def test_the_occluder_crosses_between_camera_and_objects_in_the_middle_half():
    import pybullet as p

    from envs.sequences import Occluder

    m = _start("occluder")
    client = p.connect(p.DIRECT)
    try:
        board = Occluder(client)
        frames = 20
        assert board.pose(m, 2, frames)[2, 3] < -1.0  # out of sight before
        assert board.pose(m, 18, frames)[2, 3] < -1.0  # and after
        camera, pivot = m.camera(10)[:3, 3], m.pivot
        sides = []
        for f in (5, 10, 15):
            T = board.pose(m, f, frames)
            # Halfway from the camera to the objects (in plan), across the line between.
            along = (
                (T[:2, 3] - camera[:2]) @ (pivot - camera)[:2] / np.sum((pivot - camera)[:2] ** 2)
            )
            assert along == pytest.approx(0.5)
            offset = np.cross(
                np.append((pivot - camera)[:2], 0), np.append(T[:2, 3] - camera[:2], 0)
            )
            sides.append(np.sign(offset[2]) if abs(offset[2]) > 1e-9 else 0.0)
        assert sides[0] == -sides[2] and sides[1] == 0.0  # it crosses the line of sight
        board.place(m, 10, frames)
        position, _ = p.getBasePositionAndOrientation(board.body, physicsClientId=client)
        np.testing.assert_allclose(position, board.pose(m, 10, frames)[:3, 3], atol=1e-9)
        board.remove()
        assert p.getNumBodies(physicsClientId=client) == 0
    finally:
        p.disconnect(client)
