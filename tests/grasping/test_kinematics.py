"""Panda IK: FK of every accepted solution reaches its goal; joint limits hold."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from geometry.rigid import make_T, rot_x, rot_z
from grasping.frames import rotation_angle
from grasping.kinematics import Q_READY, PandaKinematics

HOME_Q = np.array([0.0, -1.7, 0.0, -3.0, 0.0, 1.6, np.pi / 4])
"""The simulation's folded-back start pose (seeds far from every goal)."""


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _goals(rng: np.random.Generator, num: int) -> np.ndarray:
    """Top-down and tilted grasp poses over the tabletop workspace."""
    goals = []
    for _ in range(num):
        R = rot_z(rng.uniform(-np.pi, np.pi)) @ rot_x(np.pi + rng.uniform(-0.6, 0.6))
        t = np.array([rng.uniform(0.35, 0.65), rng.uniform(-0.2, 0.2), rng.uniform(0.03, 0.15)])
        goals.append(make_T(R, t))
    return np.stack(goals)


def _errors(kinematics: PandaKinematics, q: np.ndarray, T_goal: np.ndarray):
    T = kinematics.fk(q)
    return (
        np.linalg.norm(T[:, :3, 3] - T_goal[:, :3, 3], axis=1),
        rotation_angle(T[:, :3, :3], T_goal[:, :3, :3]),
    )


def test_fk_of_ik_reaches_every_goal(kinematics: PandaKinematics) -> None:
    rng = np.random.default_rng(0)
    T_grasp = _goals(rng, 24)
    T_pre = T_grasp.copy()
    T_pre[:, :3, 3] -= 0.1 * T_grasp[:, :3, 2]
    T_lift = T_grasp.copy()
    T_lift[:, 2, 3] += 0.15
    ik = kinematics.solve_grasps(
        T_world_pregrasp=T_pre,
        T_world_grasp=T_grasp,
        T_world_lift=T_lift,
        q_current=HOME_Q,
        rng=rng,
    )
    assert ik.ok.mean() >= 0.9
    for q, T_goal in ((ik.q_pregrasp, T_pre), (ik.q_grasp, T_grasp), (ik.q_lift, T_lift)):
        pos, rot = _errors(kinematics, q[ik.ok], T_goal[ik.ok])
        assert pos.max() <= 2e-3
        assert rot.max() <= np.deg2rad(1.0)
        assert np.all(q[ik.ok] >= kinematics.joint_lower)
        assert np.all(q[ik.ok] <= kinematics.joint_upper)
    # Joint interpolation through the approach waypoints stays on the straight line.
    q_way = ik.q_approach[ik.ok]
    s = np.linspace(0, 1, 11)[:, None, None, None]
    path = q_way[None, :, :-1] + s * (q_way[None, :, 1:] - q_way[None, :, :-1])
    p = kinematics.fk(path)[..., :3, 3]
    a, b = T_pre[ik.ok, :3, 3], T_grasp[ik.ok, :3, 3]
    d = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    a, d = a[None, :, None], d[None, :, None]
    off_line = p - a - np.sum((p - a) * d, axis=-1, keepdims=True) * d
    assert np.linalg.norm(off_line, axis=-1).max() < kinematics.line_tolerance + 1e-3


def test_ik_round_trip_of_reachable_configurations(kinematics: PandaKinematics) -> None:
    """Goals made by FK of random in-limit configurations are solved from the ready pose."""
    rng = np.random.default_rng(1)
    q_true = np.clip(
        Q_READY + rng.normal(0.0, 0.4, size=(16, 7)), kinematics.joint_lower, kinematics.joint_upper
    )
    T_goal = kinematics.fk(q_true)
    ik = kinematics.solve_grasps(
        T_world_pregrasp=T_goal,
        T_world_grasp=T_goal,
        T_world_lift=T_goal,
        q_current=Q_READY,
        rng=rng,
    )
    assert ik.ok.mean() >= 0.9
    pos, rot = _errors(kinematics, ik.q_grasp[ik.ok], T_goal[ik.ok])
    assert pos.max() <= 2e-3 and rot.max() <= np.deg2rad(1.0)


def test_unreachable_goals_are_rejected(kinematics: PandaKinematics) -> None:
    rng = np.random.default_rng(2)
    T_far = make_T(rot_x(np.pi), np.array([1.6, 0.0, 0.1]))[None]
    ik = kinematics.solve_grasps(
        T_world_pregrasp=T_far, T_world_grasp=T_far, T_world_lift=T_far, q_current=Q_READY, rng=rng
    )
    assert not ik.ok.any()
    empty = np.zeros((0, 4, 4))
    none = kinematics.solve_grasps(
        T_world_pregrasp=empty, T_world_grasp=empty, T_world_lift=empty, q_current=Q_READY, rng=rng
    )
    assert none.ok.shape == (0,)


def test_base_pose_moves_the_world_frame() -> None:
    """With the base moved, FK and IK live in the world frame."""
    T_world_base = make_T(rot_z(0.5), np.array([0.2, -0.1, 0.0]))
    moved = PandaKinematics(T_world_base=T_world_base)
    at_origin = PandaKinematics()
    assert np.allclose(moved.fk(Q_READY), T_world_base @ at_origin.fk(Q_READY))


def test_planning_never_imports_pybullet() -> None:
    code = (
        "import sys, grasping.planners, grasping.kinematics; "
        "grasping.kinematics.panda_urdf_path().read_bytes(); "
        "assert 'pybullet' not in sys.modules and 'envs' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_chain_building_is_quiet(capfd: pytest.CaptureFixture) -> None:
    PandaKinematics()
    assert "Unknown tag" not in capfd.readouterr().err
