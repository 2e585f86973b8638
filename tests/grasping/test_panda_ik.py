"""The closed-form Panda IK: its FK is the URDF chain's, its branches contain the joints a
pose came from, solutions reach their goals inside the limits, and unreachable goals are
reported, never returned."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.rigid import make_T, rot_x
from grasping import panda_ik
from grasping.frames import rotation_angle
from grasping.kinematics import Q_READY, PandaKinematics


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def _random_q(num: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(panda_ik.JOINT_LOWER, panda_ik.JOINT_UPPER, (num, 7))


def test_fk_is_the_urdf_chains(kinematics) -> None:
    q = _random_q(200, 0)
    np.testing.assert_allclose(panda_ik.fk(q), kinematics.chain_fk(q), atol=1e-6)
    np.testing.assert_allclose(kinematics.fk(q), kinematics.chain_fk(q), atol=1e-6)


def test_the_branches_hold_the_joints_a_pose_came_from() -> None:
    q = _random_q(300, 1)
    branches = panda_ik.ik_branches(panda_ik.fk(q), q[:, 6])
    assert branches.shape == (300, 8, 7)
    nearest = np.nanmin(np.linalg.norm(branches - q[:, None], axis=-1), axis=1)
    assert np.all(nearest < 1e-6), nearest.max()


def test_every_finite_branch_reaches_the_goal() -> None:
    q = _random_q(100, 2)
    T = panda_ik.fk(q)
    branches = panda_ik.ik_branches(T, q[:, 6])
    finite = np.all(np.isfinite(branches), axis=-1)
    reached = panda_ik.fk(np.where(finite[..., None], branches, 0.0))
    pos = np.linalg.norm(reached[..., :3, 3] - T[:, None, :3, 3], axis=-1)
    assert finite.sum() >= 300  # most goals have several arm configurations
    assert np.all(pos[finite] < 1e-6)


def test_solve_reaches_random_reachable_poses_within_tolerance_and_limits() -> None:
    q_true = _random_q(400, 3)
    T = panda_ik.fk(q_true)
    q, ok = panda_ik.solve(T, Q_READY)
    assert ok.mean() >= 0.97, ok.mean()  # a fixed q7 grid can miss a pose near a limit
    reached = panda_ik.fk(q[ok])
    assert np.all(np.linalg.norm(reached[:, :3, 3] - T[ok, :3, 3], axis=-1) <= 2e-3)
    assert np.all(rotation_angle(reached[:, :3, :3], T[ok, :3, :3]) <= np.deg2rad(1.0))
    assert np.all((q[ok] >= panda_ik.JOINT_LOWER) & (q[ok] <= panda_ik.JOINT_UPPER))
    # From the configuration it came from, the pose is found again exactly there.
    q_back, ok_back = panda_ik.solve(T, q_true)
    assert ok_back.all()
    np.testing.assert_allclose(q_back, q_true, atol=1e-8)


def test_unreachable_poses_are_reported_not_returned() -> None:
    far = make_T(rot_x(np.pi), np.array([1.4, 0.0, 0.3]))  # beyond the arm's 0.95 m reach
    inside_base = make_T(rot_x(np.pi), np.array([0.0, 0.0, 0.05]))
    q, ok = panda_ik.solve(np.stack([far, inside_base, panda_ik.fk(Q_READY)]), Q_READY)
    assert ok.tolist() == [False, False, True]
    assert np.all(np.isnan(q[:2])) and np.all(np.isfinite(q[2]))
    assert np.all(np.isnan(panda_ik.ik_branches(far, 0.0)))


@pytest.mark.parametrize("solver", ["analytic", "numeric"])
def test_both_solvers_give_valid_grasp_paths(solver) -> None:
    kin = PandaKinematics(solver=solver)
    T_grasp = np.stack(
        [make_T(rot_x(np.pi), np.array([x, y, 0.1])) for x, y in [(0.5, 0.0), (0.4, 0.2)]]
    )
    T_pre = T_grasp.copy()
    T_pre[:, 2, 3] += 0.1
    T_lift = T_grasp.copy()
    T_lift[:, 2, 3] += 0.15
    ik = kin.solve_grasps(
        T_world_pregrasp=T_pre,
        T_world_grasp=T_grasp,
        T_world_lift=T_lift,
        q_current=Q_READY,
        rng=np.random.default_rng(0),
    )
    assert ik.ok.all()
    for q, T_goal in ((ik.q_pregrasp, T_pre), (ik.q_grasp, T_grasp), (ik.q_lift, T_lift)):
        T = kin.fk(q)
        assert np.all(np.linalg.norm(T[:, :3, 3] - T_goal[:, :3, 3], axis=-1) <= 2e-3)
        assert np.all(kin.within_limits(q))
    assert np.all(kin._line_deviation(ik.q_approach) <= kin.line_tolerance)


def test_a_bad_solver_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown IK solver"):
        PandaKinematics(solver="magic")
