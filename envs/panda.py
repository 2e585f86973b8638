"""The Franka Panda in PyBullet: joint control, a gear-coupled gripper and grasp-frame queries.

Arm joints 0-6 (position control at the Panda's torque limits), fingers 9 and 10 (0-0.04 m
each, 8 cm opening). PyBullet ignores the URDF's ``<mimic>``, so a JOINT_GEAR constraint
(gear ratio -1) keeps the fingers symmetric. ``panda_grasptarget`` (link 11) sits 0.105 m
past ``panda_hand`` between the finger pads: the grasp frame the planner reasons about.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from envs.transforms import T_from_pos_quat_xyzw, pos_quat_xyzw_from_T

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
"""The Panda model every package uses (kinematics in ``grasping`` included)."""
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
GRASPTARGET_LINK = 11
HAND_JOINT = 8
"""``panda_hand_joint``: the fixed joint between the flange and the hand (the wrist sensor)."""
MAX_WIDTH = 0.08
"""Full gripper opening, metres."""
ARM_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
"""Panda joint torque limits, N m."""
HOME_Q = np.array([0.0, -1.7, 0.0, -3.0, 0.0, 1.6, np.pi / 4])
"""Folded back over the base: every link stays at x < 0.25 m and z < 0.7 m, clear of the
workspace (x 0.35-0.65 m) and of cameras looking at it from the front and the sides."""
_FINGER_SPEED = 0.1  # m/s per finger; slow enough not to bat a light object away


class Panda:
    """A fixed-base Panda in one PyBullet client.

    Methods that take ``max_steps`` run the simulation themselves (1/240 s a step) until
    their motion is done or the cap is hit.
    """

    def __init__(self, client: int, *, T_world_base: np.ndarray | None = None) -> None:
        """Load the Panda at ``T_world_base`` ((4, 4), identity: the world origin) in HOME_Q,
        gripper open.

        Args:
            client: PyBullet physics client id.
        """
        self.client = client
        self.on_step: Callable[[], None] | None = None
        """Called after every simulation step the arm takes (a viewer streams from it)."""
        self._wrist_sensor = False
        position, quat_xyzw = pos_quat_xyzw_from_T(
            np.eye(4) if T_world_base is None else T_world_base
        )
        self.body_id = p.loadURDF(
            str(PANDA_URDF),
            position,
            quat_xyzw,
            useFixedBase=True,
            flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES,
            physicsClientId=client,
        )
        gear = p.createConstraint(
            self.body_id,
            FINGER_JOINTS[0],
            self.body_id,
            FINGER_JOINTS[1],
            jointType=p.JOINT_GEAR,
            jointAxis=[1, 0, 0],
            parentFramePosition=[0, 0, 0],
            childFramePosition=[0, 0, 0],
            physicsClientId=client,
        )
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=client)
        for link in FINGER_JOINTS:
            p.changeDynamics(
                self.body_id,
                link,
                lateralFriction=1.0,
                spinningFriction=0.1,
                physicsClientId=client,
            )
        infos = [p.getJointInfo(self.body_id, j, physicsClientId=client) for j in ARM_JOINTS]
        self.lower_limits = np.array([info[8] for info in infos])
        """(7,) arm joint lower limits, rad."""
        self.upper_limits = np.array([info[9] for info in infos])
        """(7,) arm joint upper limits, rad."""
        self._finger_force = 20.0
        self.reset_joints(HOME_Q)

    # -- state ---------------------------------------------------------------------------
    def reset_joints(self, q: np.ndarray, finger_width: float = MAX_WIDTH) -> None:
        """Teleport the arm to joint angles ``q`` ((7,), rad) and the gripper to
        ``finger_width`` (metres, 0-0.08), at rest, and hold them there."""
        q = self._check_q(q)
        for j, angle in zip(ARM_JOINTS, q):
            p.resetJointState(self.body_id, j, float(angle), 0.0, physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body_id, j, 0.5 * finger_width, 0.0, physicsClientId=self.client)
        self.set_arm_targets(q)
        self.set_finger_target(finger_width, self._finger_force)

    def joint_positions(self) -> np.ndarray:
        """(7,) arm joint angles, rad."""
        states = p.getJointStates(self.body_id, ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        """(7,) arm joint velocities, rad/s."""
        states = p.getJointStates(self.body_id, ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def finger_width(self) -> float:
        """Distance between the finger pads, metres (0 closed, 0.08 open)."""
        states = p.getJointStates(self.body_id, FINGER_JOINTS, physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    def T_world_grasptarget(self) -> np.ndarray:
        """(4, 4) pose of the grasp frame (link 11's frame, not its centre of mass)."""
        state = p.getLinkState(
            self.body_id,
            GRASPTARGET_LINK,
            computeForwardKinematics=True,
            physicsClientId=self.client,
        )
        return T_from_pos_quat_xyzw(state[4], state[5])

    def fingers_touching(self, body_id: int) -> tuple[bool, bool]:
        """Whether the (left, right) finger has a contact with body ``body_id`` (as of the
        last simulation step)."""
        return tuple(
            len(
                p.getContactPoints(
                    bodyA=self.body_id, bodyB=body_id, linkIndexA=link, physicsClientId=self.client
                )
            )
            > 0
            for link in FINGER_JOINTS
        )

    # -- control -------------------------------------------------------------------------
    def set_arm_targets(self, q: np.ndarray, max_velocity: float | None = None) -> None:
        """Command position-control targets ``q`` ((7,), rad) for the arm; the motion
        happens as the simulation steps. ``max_velocity`` (rad/s) caps each joint's speed."""
        q = self._check_q(q)
        for j, angle, force in zip(ARM_JOINTS, q, ARM_FORCES):
            kwargs = {} if max_velocity is None else {"maxVelocity": max_velocity}
            p.setJointMotorControl2(
                self.body_id,
                j,
                p.POSITION_CONTROL,
                targetPosition=float(angle),
                force=force,
                physicsClientId=self.client,
                **kwargs,
            )

    def move_to_joints(
        self,
        q: np.ndarray,
        *,
        max_steps: int = 720,
        tolerance: float = 2e-3,
        max_velocity: float | None = 1.5,
    ) -> bool:
        """Drive the arm to ``q`` ((7,), rad) under position control, stepping the simulation.

        Returns:
            True once every joint is within ``tolerance`` rad of its target and the arm is
            (nearly) at rest; False if ``max_steps`` steps were not enough (blocked, or too far).
        """
        q = self._check_q(q)
        self.set_arm_targets(q, max_velocity=max_velocity)
        for _ in range(max_steps):
            self.step()
            error = np.abs(self.joint_positions() - q).max()
            if error < tolerance and np.abs(self.joint_velocities()).max() < 0.05:
                return True
        return False

    def open_gripper(self, *, width: float = MAX_WIDTH, max_steps: int = 240) -> float:
        """Open the fingers to ``width`` metres (fully by default), stepping the simulation;
        returns the final width (m)."""
        return self._move_fingers(
            float(np.clip(width, 0.0, MAX_WIDTH)), self._finger_force, max_steps
        )

    def close_gripper(self, force: float = 20.0, *, max_steps: int = 240) -> float:
        """Close the fingers with ``force`` newtons per finger until they stop (on an object
        or on each other), stepping the simulation; returns the final width (m). The force
        keeps acting afterwards, so a held object stays squeezed while the arm moves."""
        self._finger_force = float(force)
        return self._move_fingers(0.0, self._finger_force, max_steps)

    def wrist_force(self) -> np.ndarray:
        """(3,) force the hand bears at its wrist flange (``panda_hand_joint``'s reaction
        force, N, in that joint's frame): a wrist force sensor, as a real arm estimates it
        from its joint torques. Its change tells when a held object meets a support. The
        sensor is switched on at the first call; it reads after the next step."""
        if not self._wrist_sensor:
            p.enableJointForceTorqueSensor(
                self.body_id, HAND_JOINT, True, physicsClientId=self.client
            )
            self._wrist_sensor = True
        state = p.getJointState(self.body_id, HAND_JOINT, physicsClientId=self.client)
        return np.asarray(state[2][:3], dtype=float)

    def step(self, num_steps: int = 1) -> None:
        """Advance the simulation ``num_steps`` steps of 1/240 s (calling ``on_step`` after
        each, if set)."""
        for _ in range(num_steps):
            p.stepSimulation(physicsClientId=self.client)
            if self.on_step is not None:
                self.on_step()

    def set_finger_target(self, width: float, force: float) -> None:
        """Command the fingers towards an opening of ``width`` metres (0 to 0.08) with
        ``force`` newtons per finger, without stepping: they move as the simulation runs.
        A rim pinch uses a partial opening so the inner finger clears the far wall."""
        for j in FINGER_JOINTS:
            p.setJointMotorControl2(
                self.body_id,
                j,
                p.POSITION_CONTROL,
                targetPosition=0.5 * width,
                force=force,
                maxVelocity=_FINGER_SPEED,
                physicsClientId=self.client,
            )

    # -- helpers -------------------------------------------------------------------------
    def _move_fingers(self, width: float, force: float, max_steps: int) -> float:
        self.set_finger_target(width, force)
        previous = self.finger_width()
        still = 0
        for _ in range(max_steps):
            self.step()
            current = self.finger_width()
            # Done at the target, or once the fingers have stopped moving for 1/12 s.
            still = still + 1 if abs(current - previous) < 1e-5 else 0
            previous = current
            if abs(current - width) < 1e-4 or still >= 20:
                break
        return self.finger_width()

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise ValueError(f"arm joint angles must be 7 finite numbers, got {q!r}")
        return q
