"""Collisions while moving: the physics measures them (the planner could not know), the arm
stops where it hit, and fingers may touch what they grasp among."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from execute_helpers import oracle_plan, single_scene, static_box

from envs.arm_geometry import ObservedObstacles, panda_model
from envs.execute import ExecutionConfig, Outcome, execute_plan
from envs.motion import checked_paths, contact_watch
from grasping.gripper import PALM_Z
from grasping.kinematics import PandaKinematics


@pytest.fixture(scope="module")
def kinematics() -> PandaKinematics:
    return PandaKinematics()


def test_unseen_obstacle_on_the_way_is_hit_not_refused(kinematics, cache_dir) -> None:
    """A fixed box that no camera saw, hanging where the hand passes halfway to the
    pre-grasp, is not refused before moving; the arm hits it and stops there: COLLISION,
    naming the link and the box."""
    scene = single_scene("can", cache_dir)
    try:
        obj = scene.reset(5, kind="single")[0]
        rng = np.random.default_rng(5)
        plan, points = oracle_plan(scene, kinematics, obj, rng)
        obstacles = ObservedObstacles(
            points,
            table_plane_world=None,
            margin=0.005,
            arm_frames=panda_model().panda_frames(
                scene.panda, scene.panda.joint_positions()[None], finger_width=0.08
            )[0],
        )
        path, _, blocked = checked_paths(
            scene.panda, plan, obstacles, opening=plan.opening, step=np.deg2rad(3.0)
        )
        assert not blocked
        q_mid = path[len(path) // 2]
        T_mid = kinematics.fk(q_mid)
        box = static_box(scene, T_mid[:3, 3] - 0.08 * T_mid[:3, 2], 0.04)
        T_obj = scene.T_world_obj(obj.body_id)
        result = execute_plan(scene, plan, obstacle_points_world=points, target_body=obj.body_id)
        assert result.outcome == Outcome.COLLISION, result
        assert "on the way to the pre-grasp" in result.reason and f"body {box}" in result.reason
        assert "panda_" in result.reason and result.steps > 0
        # Stopped at the box: nowhere near the pre-grasp, the target untouched.
        reached = scene.panda.T_world_grasptarget()[:3, 3]
        assert np.linalg.norm(reached - plan.T_world_pregrasp[:3, 3]) > 0.05
        assert np.linalg.norm(scene.T_world_obj(obj.body_id)[:3, 3] - T_obj[:3, 3]) < 1e-3
    finally:
        scene.close()


def test_hand_hitting_something_unseen_on_the_approach_stops(kinematics, cache_dir) -> None:
    """A small fixed block just in front of the palm at the grasp, between the open fingers
    (unseen: not among the observed points), is reached in the last millimetres of the
    approach: the hand's contact stops the motion as a COLLISION during the approach."""
    scene = single_scene("can", cache_dir)
    try:
        obj = scene.reset(6, kind="single")[0]
        rng = np.random.default_rng(6)
        plan, points = oracle_plan(scene, kinematics, obj, rng)
        assert plan.opening > 0.03
        # Without the target (the block would sit inside it), the fingers close on air.
        scene.remove_object(obj.body_id)
        T = plan.T_world_grasp
        block = static_box(scene, T[:3, 3] + (PALM_Z + 0.002) * T[:3, 2], 0.005)
        result = execute_plan(scene, plan, obstacle_points_world=points)
        assert result.outcome == Outcome.COLLISION, result
        assert "during the approach" in result.reason
        assert "panda_hand" in result.reason and f"body {block}" in result.reason
    finally:
        scene.close()


def test_arm_contacts_count_but_finger_contacts_may_not(cache_dir) -> None:
    """The contact watch reports a hand touching a block and, only where fingers are not
    allowed (the transit), a finger touching one; it names the link and the body."""
    scene = single_scene("can", cache_dir)
    try:
        scene.reset(None)
        q = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785])
        scene.panda.reset_joints(q, finger_width=0.08)
        T = scene.panda.T_world_grasptarget()
        finger = static_box(scene, T[:3, 3] + 0.045 * T[:3, 1] - 0.01 * T[:3, 2], 0.004)
        scene.panda.step()
        kwargs = dict(min_force=ExecutionConfig().contact_force, target_body=None)
        transit = contact_watch(scene, allow_fingers=False, **kwargs)
        approach = contact_watch(scene, allow_fingers=True, **kwargs)
        hit = transit()
        assert "panda_leftfinger" in hit and f"body {finger}" in hit
        assert approach() == ""
        p.removeBody(finger, physicsClientId=scene.client)
        palm = static_box(scene, T[:3, 3] + (PALM_Z - 0.003) * T[:3, 2], 0.005)
        scene.panda.step()
        assert "panda_hand" in approach() and f"body {palm}" in approach()
    finally:
        scene.close()


def test_the_contact_stop_is_the_force_a_real_arm_reacts_to(cache_dir) -> None:
    """A plate laid on the arm: 0.3 kg (~3 N) stops a motion at the old 1 N threshold but
    not at the Panda's reflex of 20 N (the default); 4 kg (~39 N) stops it at 20 N."""
    from envs.categories import box_instance
    from envs.scene import SceneConfig, TabletopScene
    from geometry.rigid import make_T

    assert ExecutionConfig().contact_force == 20.0
    scene = TabletopScene(config=SceneConfig(split="test"), cache_dir=cache_dir)
    c, panda = scene.client, scene.panda
    try:
        reported = {}
        for mass in (0.3, 4.0):
            scene.reset(None)
            top = max(range(8), key=lambda j: p.getAABB(panda.body_id, j, physicsClientId=c)[1][2])
            lo, hi = (np.array(v) for v in p.getAABB(panda.body_id, top, physicsClientId=c))
            plate = box_instance((0.12, 0.12, 0.01), mass=mass)
            centre = (lo + hi) / 2
            # Laid on (0.5 mm above), not dropped: an impact's spike is not the weight.
            scene.add_object(plate, make_T(np.eye(3), [centre[0], centre[1], hi[2] + 0.0055]))
            watches = {
                force: contact_watch(scene, allow_fingers=False, min_force=force, target_body=None)
                for force in (1.0, 20.0)
            }
            seen = {force: [] for force in watches}
            for k in range(80):  # it rests on the arm a while, then slides off
                panda.step(1)
                for force, watch in watches.items():
                    seen[force].append(watch() if k >= 5 else "")
            reported[mass] = {force: [s for s in lines if s] for force, lines in seen.items()}
        assert reported[0.3][1.0] and not reported[0.3][20.0]
        assert reported[4.0][20.0] and "hit the box" in reported[4.0][20.0][0]
    finally:
        scene.close()
