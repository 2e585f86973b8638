"""The held sequence's actor: the Panda grasps one object from above and lifts, carries and
turns it in its hand by friction alone; taking the actor out puts everything back."""

from __future__ import annotations

import numpy as np
import pytest

from envs.arm_hold import CARRY, LIFT, TURN, ArmHold
from envs.camera import look_at
from envs.scene import TabletopScene
from envs.sequences import Motion, set_frame, start_actor

FRAMES, RATE = 16, 2.0
"""Frames played and the hand's centimetres a frame: 30 cm of the path's 27."""


def test_the_arm_lifts_carries_and_turns_one_object_in_its_hand(cache_dir, monkeypatch):
    with TabletopScene(cache_dir=cache_dir) as scene:
        scene.reset(3, kind="clutter")
        poses0 = {o.body_id: scene.T_world_obj(o.body_id) for o in scene.objects}
        camera = look_at(np.array([1.2, 0.1, 0.6]), np.array([0.5, 0.0, 0.05]))
        motion = Motion.start("held", RATE, camera, poses0, np.random.default_rng(3))
        assert motion.poses(5) == {}
        q_home = scene.panda.joint_positions()
        hold = start_actor(motion, scene)
        assert isinstance(hold, ArmHold)
        body = hold.body_id
        # Staged: grasped where it stood, between both fingers, nothing moved yet.
        assert scene.panda.fingers_touching(body) == (True, True)
        for b, T in poses0.items():
            assert np.linalg.norm(scene.T_world_obj(b)[:3, 3] - T[:3, 3]) < 0.005, b
        monkeypatch.setattr(scene, "set_pose", lambda *a: pytest.fail("an object was set"))
        heights, hand = [], []
        for f in range(FRAMES):
            set_frame(motion, scene, f, FRAMES, hold)
            heights.append(scene.T_world_obj(body)[2, 3] - poses0[body][2, 3])
            hand.append(scene.panda.T_world_grasptarget())
        monkeypatch.undo()
        assert hold.travelled == pytest.approx(LIFT + CARRY)
        T = scene.T_world_obj(body)
        # Held all the way: up by the lift, across by the carry, turned with the hand (the
        # object keeps its place in the hand within 1 cm).
        assert scene.panda.fingers_touching(body) == (True, True)
        assert heights[-1] == pytest.approx(LIFT, abs=0.01) and heights[3] > 0.04
        across = np.linalg.norm(T[:2, 3] - poses0[body][:2, 3])
        assert across == pytest.approx(CARRY, abs=0.01)
        T_hand_obj0 = np.linalg.inv(hand[0]) @ poses0[body]
        T_hand_obj = np.linalg.inv(hand[-1]) @ T
        assert np.linalg.norm(T_hand_obj[:3, 3] - T_hand_obj0[:3, 3]) < 0.01
        slip = T_hand_obj[:3, :3].T @ T_hand_obj0[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(slip) - 1) / 2, -1, 1))) < 5.0
        # So it turned as the hand did: TURN about the vertical.
        turn = T[:3, :3] @ poses0[body][:3, :3].T
        assert turn[2, 2] == pytest.approx(1.0, abs=0.01)
        assert abs(np.arctan2(turn[1, 0], turn[0, 0])) == pytest.approx(TURN, abs=np.deg2rad(5))
        hold.remove()
        np.testing.assert_allclose(scene.panda.joint_positions(), q_home, atol=1e-9)
        for b, T0 in poses0.items():
            np.testing.assert_allclose(scene.T_world_obj(b), T0, atol=1e-9)
