"""The pushed sequence's actor: the Panda pushes one object across the table by contact,
the script moves nothing, and taking the actor out puts everything back."""

from __future__ import annotations

import numpy as np
import pytest

from envs.arm_push import PUSH_HEIGHT, ArmPush
from envs.scene import TABLE_TOP_Z, TabletopScene
from envs.sequences import Motion, set_frame, start_actor
from geometry.rigid import make_T, rot_z
from grasping.slide import FINGERTIP_DEPTH

FRAMES, RATE = 10, 2.0
"""Frames played and the fingers' centimetres a frame: 18 cm of the push line's 15."""


def test_the_arm_pushes_one_object_across_the_table_by_contact(cache_dir, monkeypatch):
    with TabletopScene(cache_dir=cache_dir) as scene:
        scene.reset(2, kind="clutter")
        poses0 = {o.body_id: scene.T_world_obj(o.body_id) for o in scene.objects}
        camera = make_T(rot_z(np.pi), [1.2, 0.1, 0.6])  # across the table from the robot
        motion = Motion.start("pushed", RATE, camera, poses0, np.random.default_rng(2))
        assert motion.poses(5) == {} and np.allclose(motion.camera(5), camera)
        q_home = scene.panda.joint_positions()
        push = start_actor(motion, scene)
        assert isinstance(push, ArmPush)
        body = push.body_id
        # Staged: fingers closed, fingertips at the start behind the object, nothing moved.
        T_hand = scene.panda.T_world_grasptarget()
        tips = T_hand[:3, 3] + FINGERTIP_DEPTH * T_hand[:3, 2]  # along the approach
        assert np.linalg.norm(tips - push.start_world) < 0.005
        assert abs(tips[2] - (TABLE_TOP_Z + PUSH_HEIGHT)) < 0.005
        # Leaning forward along the push, so the fingers lead the palm.
        assert T_hand[:3, 2] @ push.direction_world > 0.3
        assert scene.panda.finger_width() < 0.005
        for b, T in poses0.items():
            assert np.linalg.norm(scene.T_world_obj(b)[:3, 3] - T[:3, 3]) < 0.002, b
        # Towards the camera first: the hand is behind the object as the camera sees it.
        towards = camera[:2, 3] - poses0[body][:2, 3]
        assert push.direction_world[:2] @ towards > 0
        # No teleport: only the physics moves the objects while the frames play.
        monkeypatch.setattr(scene, "set_pose", lambda *a: pytest.fail("an object was set"))
        touched = False
        for f in range(FRAMES):
            set_frame(motion, scene, f, FRAMES, push)
            touched |= _hand_touches(scene, body)
        monkeypatch.undo()
        T = scene.T_world_obj(body)
        shift = T[:3, 3] - poses0[body][:3, 3]
        # The fingers travel 15 cm, first to the object's side (its half-extent + 2.5 cm):
        # measured 7.4 cm for this bowl.
        assert touched and shift @ push.direction_world > 0.06, shift
        assert abs(shift[2]) < 0.01  # slid, not tipped or lifted
        assert push.travelled == pytest.approx(0.15)
        push.remove()
        np.testing.assert_allclose(scene.panda.joint_positions(), q_home, atol=1e-9)
        for b, T0 in poses0.items():
            np.testing.assert_allclose(scene.T_world_obj(b), T0, atol=1e-9)


def _hand_touches(scene, body: int) -> bool:
    """Whether the hand or a finger (links 8-10) touches ``body`` (as of the last step)."""
    import pybullet as p

    contacts = p.getContactPoints(
        bodyA=scene.panda.body_id, bodyB=body, physicsClientId=scene.client
    )
    return any(c[3] in (8, 9, 10) for c in contacts)


def test_a_scene_without_the_robot_cannot_be_pushed(cache_dir):
    with TabletopScene(with_robot=False, cache_dir=cache_dir) as scene:
        scene.reset(2, kind="clutter")
        poses0 = {o.body_id: scene.T_world_obj(o.body_id) for o in scene.objects}
        motion = Motion.start("pushed", RATE, np.eye(4), poses0, np.random.default_rng(2))
        with pytest.raises(ValueError, match="needs the scene's robot"):
            start_actor(motion, scene)
