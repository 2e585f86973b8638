"""The Panda wrapper: joint control, the coupled gripper, the grasp frame, the home pose."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from envs.camera import CameraIntrinsics, ViewpointSampler, render
from envs.categories import instance_seed, make_instance
from envs.panda import GRASPTARGET_LINK, HOME_Q, MAX_WIDTH
from envs.scene import SceneConfig, TabletopScene
from envs.transforms import T_from_pos_quat_xyzw, pos_quat_xyzw_from_T
from geometry.rigid import make_T


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    with TabletopScene(None, cache_dir=tmp_path_factory.mktemp("objects")) as s:
        yield s


def _ik(scene, T_world_grasptarget) -> np.ndarray:
    position, quat_xyzw = pos_quat_xyzw_from_T(T_world_grasptarget)
    q = p.calculateInverseKinematics(
        scene.panda.body_id,
        GRASPTARGET_LINK,
        position,
        quat_xyzw,
        maxNumIterations=200,
        residualThreshold=1e-6,
        physicsClientId=scene.client,
    )
    return np.array(q[:7])


def test_gripper_closed_on_nothing_reads_empty(scene):
    scene.reset(None)
    panda = scene.panda
    assert np.isclose(panda.finger_width(), MAX_WIDTH)
    width = panda.close_gripper(force=20.0)
    assert width < 1e-3
    assert panda.fingers_touching(scene.table_id) == (False, False)
    states = p.getJointStates(panda.body_id, [9, 10], physicsClientId=scene.client)
    assert abs(states[0][0] - states[1][0]) < 1e-3  # the gear keeps the fingers together
    assert panda.open_gripper() > MAX_WIDTH - 1e-3


def test_reset_and_move_to_joints(scene):
    scene.reset(None)
    panda = scene.panda
    np.testing.assert_allclose(panda.joint_positions(), HOME_Q, atol=1e-9)
    target = HOME_Q + np.array([0.3, 0.5, -0.2, 0.6, 0.1, -0.3, 0.2])
    assert panda.move_to_joints(target, max_steps=1200)
    np.testing.assert_allclose(panda.joint_positions(), target, atol=3e-3)
    with pytest.raises(ValueError, match="7 finite numbers"):
        panda.set_arm_targets(np.zeros(6))


def test_grasptarget_frame_is_between_the_fingers(scene):
    scene.reset(None)
    panda = scene.panda
    T_world_gt = panda.T_world_grasptarget()
    hand = p.getLinkState(
        panda.body_id, 8, computeForwardKinematics=True, physicsClientId=scene.client
    )
    T_hand_gt = np.linalg.inv(T_from_pos_quat_xyzw(hand[4], hand[5])) @ T_world_gt
    np.testing.assert_allclose(T_hand_gt[:3, 3], [0.0, 0.0, 0.105], atol=1e-6)
    left, right = (
        np.array(
            p.getLinkState(
                panda.body_id, j, computeForwardKinematics=True, physicsClientId=scene.client
            )[4]
        )
        for j in (9, 10)
    )
    mid = np.linalg.inv(T_world_gt) @ np.append(0.5 * (left + right), 1.0)
    assert np.linalg.norm(mid[:2]) < 1e-3  # the pads close towards the frame's z axis


def test_grasp_of_a_box_reads_held(scene):
    scene.reset(None)
    # A box whose middle extent (y) fits the 8 cm opening with room to spare.
    box = next(
        b
        for i in range(50)
        if (b := make_instance("box", instance_seed("train", i))).size[1] < 0.065
    )
    obj = scene.add_object(box, make_T(np.eye(3), [0.5, 0.0, 0.5 * box.size[2] + 0.002]))
    scene.settle()
    panda = scene.panda
    # Gripper pointing down, pads 1 cm under the top (the fingertips stay off the table),
    # closing along world y across the box's y extent.
    T_grasp = make_T(np.diag([1.0, -1.0, -1.0]), [0.5, 0.0, box.size[2] - 0.01])
    T_above = T_grasp.copy()
    T_above[2, 3] += 0.15
    panda.reset_joints(_ik(scene, T_above))
    assert panda.move_to_joints(_ik(scene, T_grasp), max_steps=1200)
    width = panda.close_gripper(force=20.0)
    assert panda.fingers_touching(obj.body_id) == (True, True)
    assert abs(width - box.size[1]) < 5e-3
    assert panda.move_to_joints(_ik(scene, T_above), max_steps=1200)
    assert scene.T_world_obj(obj.body_id)[2, 3] > 0.1
    assert (
        panda.fingers_touching(obj.body_id) == (True, True) and 0 < panda.finger_width() < MAX_WIDTH
    )


def test_home_pose_never_hides_the_workspace(cache_dir):
    config = SceneConfig(clutter_fraction=1.0)
    sampler = ViewpointSampler()
    with (
        TabletopScene(8, config=config, cache_dir=cache_dir) as with_robot,
        TabletopScene(8, config=config, with_robot=False, cache_dir=cache_dir) as without,
    ):
        rng = np.random.default_rng(2)
        for _ in range(6):
            T_world_cam = sampler.sample(rng)
            a = render(with_robot.client, CameraIntrinsics(), T_world_cam)
            b = render(without.client, CameraIntrinsics(), T_world_cam)
            for obj_a, obj_b in zip(with_robot.objects, without.objects):
                assert obj_a.instance.key == obj_b.instance.key
                assert (a.seg == obj_a.body_id).sum() == (b.seg == obj_b.body_id).sum()
