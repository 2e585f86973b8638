"""Closed-form inverse kinematics of the Panda arm, the seventh joint the free parameter.

The Panda's kinematics, read from its URDF (``panda_link0`` to ``panda_grasptarget``): joint
i turns about the z axis of a frame placed by a fixed transform A_i = (R_i, p_i) from the
previous one, T_i(q_i) = A_i RotZ(q_i), and ``panda_grasptarget`` sits 0.107 + 0.105 m along
the flange's z, turned -45 deg about it. With q7 given, the rest is solved in closed form
(the geometric route of He & Liu, "Analytical inverse kinematics for Franka Emika Panda",
ICRA 2021, in our own derivation on the URDF's frames):

1. frame 7 from the goal; with q7, frame 6 and its origin O6, the wrist point;
2. q4 from the distance between the shoulder O2 (where the axes of joints 1-3 meet) and O6,
   which depends on q4 alone: P cos q4 + Q sin q4 = K, two roots;
3. q6 from the shoulder-to-wrist vector seen from frame 6 against the same vector seen
   from frame 3 (a function of q4): one scalar equation in q6, two roots; then q5;
4. R_0_3 = RotZ(q1) RotY(q2) RotZ(q3) (a ZYZ Euler triple: joint 2's fixed rotations
   conjugate its z turn into a y turn), two branches.

Up to 2 x 2 x 2 = 8 configurations per goal and q7; ``solve`` tries a grid of q7 values
and keeps, per goal, the valid configuration (FK within tolerance, every joint inside its
limits) nearest a reference. Everything is batched numpy: no iteration, no autograd.
"""

from __future__ import annotations

import numpy as np

from geometry.rigid import rot_x, rot_z

__all__ = [
    "GRASP_OFFSET",
    "JOINT_LOWER",
    "JOINT_UPPER",
    "fk",
    "ik_branches",
    "solve",
]

_HALF_PI = 0.5 * np.pi


# Fixed parts of the seven joints' transforms, straight from the URDF (xyz, rpy = (r, 0, 0)).
_R = np.stack(
    [
        np.eye(3),
        rot_x(-_HALF_PI),
        rot_x(_HALF_PI),
        rot_x(_HALF_PI),
        rot_x(-_HALF_PI),
        rot_x(_HALF_PI),
        rot_x(_HALF_PI),
    ]
)
_P = np.array(
    [
        [0.0, 0.0, 0.333],
        [0.0, 0.0, 0.0],
        [0.0, -0.316, 0.0],
        [0.0825, 0.0, 0.0],
        [-0.0825, 0.384, 0.0],
        [0.0, 0.0, 0.0],
        [0.088, 0.0, 0.0],
    ]
)
GRASP_OFFSET = np.eye(4)
"""``panda_grasptarget`` in the frame of joint 7: 0.107 m to the flange, 0.105 m to the
point between the finger pads, turned -45 deg about z (``panda_hand_joint``)."""
GRASP_OFFSET[:3, :3] = np.array(
    [
        [np.cos(-np.pi / 4), -np.sin(-np.pi / 4), 0.0],
        [np.sin(-np.pi / 4), np.cos(-np.pi / 4), 0.0],
        [0.0, 0.0, 1.0],
    ]
)
GRASP_OFFSET[:3, 3] = [0.0, 0.0, 0.107 + 0.105]
_GRASP_OFFSET_INV = np.linalg.inv(GRASP_OFFSET)

JOINT_LOWER = np.array([-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671])
"""The URDF's lower joint limits, radians."""
JOINT_UPPER = np.array([2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671])
"""The URDF's upper joint limits, radians."""

_SHOULDER = _P[0]
"""O2: where the axes of joints 1, 2 and 3 meet, in the base frame."""
_A, _B, _H = 0.0825, 0.384, 0.316
"""The elbow offset, the forearm and the upper arm, metres."""


def fk(q: np.ndarray) -> np.ndarray:
    """``T_base_grasptarget`` (..., 4, 4) for joints q (..., 7), radians."""
    q = np.asarray(q, dtype=float)
    R = np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3)).copy()
    p = np.zeros(q.shape[:-1] + (3,))
    turns = rot_z(q)
    for i in range(7):
        p = p + np.einsum("...ij,j->...i", R, _P[i])
        R = R @ _R[i] @ turns[..., i, :, :]
    T = np.zeros(q.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T @ GRASP_OFFSET


def _angle_roots(P: np.ndarray, Q: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two solutions x of P cos x + Q sin x = K (NaN where there is none)."""
    norm = np.hypot(P, Q)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = K / norm
    spread = np.arccos(np.where(np.abs(ratio) <= 1.0, ratio, np.nan))
    centre = np.arctan2(Q, P)
    return centre + spread, centre - spread


def _wrap(q: np.ndarray) -> np.ndarray:
    return (q + np.pi) % (2.0 * np.pi) - np.pi


def ik_branches(T_base_goal: np.ndarray, q7: np.ndarray) -> np.ndarray:
    """Every closed-form configuration reaching ``T_base_goal`` with the seventh joint at q7.

    Args:
        T_base_goal: (..., 4, 4) goals of ``panda_grasptarget`` in the base frame.
        q7: (...) the seventh joint per goal, radians (broadcast against the goals' batch).

    Returns:
        (..., 8, 7) joints, radians, each angle wrapped to [-pi, pi) (joint 6 to its range
        [-pi/2, 3 pi/2)); NaN rows where a branch has no solution (the wrist out of reach).
        Limits and FK are not checked here (``solve`` does).
    """
    T_base_goal = np.asarray(T_base_goal, dtype=float)
    q7 = np.asarray(q7, dtype=float)
    batch = np.broadcast_shapes(T_base_goal.shape[:-2], q7.shape)
    T7 = np.broadcast_to(T_base_goal, batch + (4, 4)) @ _GRASP_OFFSET_INV
    q7 = np.broadcast_to(q7, batch)
    R7, O7 = T7[..., :3, :3], T7[..., :3, 3]
    # 1. frame 6 (after joint 6 turned) and the wrist point O6 = O7 - R6 p7.
    R6 = R7 @ np.swapaxes(rot_z(q7), -1, -2) @ _R[6].T
    O6 = O7 - np.einsum("...ij,j->...i", R6, _P[6])
    v = O6 - _SHOULDER
    # 2. q4: |O6 - O2|^2 = 2a^2 + h^2 + b^2 + 2(hb - a^2) cos q4 - 2a(b + h) sin q4.
    L2 = np.sum(v * v, axis=-1)
    P4 = np.full(batch, 2.0 * (_H * _B - _A * _A))
    Q4 = np.full(batch, -2.0 * _A * (_B + _H))
    K4 = L2 - (2.0 * _A * _A + _H * _H + _B * _B)
    w = np.einsum("...ji,...j->...i", R6, v)  # the shoulder-to-wrist vector in frame 6
    out = []
    for q4 in _angle_roots(P4, Q4, K4):
        q4 = _wrap(q4)
        c4, s4 = np.cos(q4), np.sin(q4)
        # The same vector in frame 3, then brought to frame 5 (before joint 5 turned).
        d = np.stack([_A - _A * c4 - _B * s4, np.zeros_like(q4), _H - _A * s4 + _B * c4], -1)
        u = np.einsum("...ji,...j->...i", rot_z(q4), d @ _R[3])  # RotZ(q4)^T A4^T d
        u5 = u @ _R[4]  # A5^T u
        # 3. RotZ(q5) A6 RotZ(q6) w = u5: the z rows give s6 w_x + c6 w_y = u5_z.
        for q6 in _angle_roots(w[..., 1], w[..., 0], u5[..., 2]):
            m = np.einsum("ij,...j->...i", _R[5], np.einsum("...ij,...j->...i", rot_z(q6), w))
            q5 = np.arctan2(u5[..., 1], u5[..., 0]) - np.arctan2(m[..., 1], m[..., 0])
            # 4. R3 = R6 (A4 RotZ(q4) A5 RotZ(q5) A6 RotZ(q6))^T = RotZ(q1) RotY(q2) RotZ(q3).
            R36 = _R[3] @ rot_z(q4) @ _R[4] @ rot_z(q5) @ _R[5] @ rot_z(q6)
            R3 = R6 @ np.swapaxes(R36, -1, -2)
            c2 = np.clip(R3[..., 2, 2], -1.0, 1.0)
            for sign in (1.0, -1.0):
                q2 = sign * np.arccos(c2)
                q1 = np.arctan2(sign * R3[..., 1, 2], sign * R3[..., 0, 2])
                q3 = np.arctan2(sign * R3[..., 2, 1], -sign * R3[..., 2, 0])
                q = _wrap(np.stack([q1, q2, q3, q4, q5, q6, q7], -1))
                q[np.any(np.isnan(q), axis=-1)] = np.nan  # no such branch: the whole row
                q[..., 5] = np.where(q[..., 5] < -_HALF_PI, q[..., 5] + 2 * np.pi, q[..., 5])
                out.append(q)
    return np.stack(out, axis=-2)


def solve(
    T_base_goal: np.ndarray,
    q_reference: np.ndarray,
    *,
    q7_values: np.ndarray | None = None,
    pos_tolerance: float = 2e-3,
    rot_tolerance: float = np.deg2rad(1.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Per goal, the valid closed-form configuration nearest ``q_reference``.

    Args:
        T_base_goal: (N, 4, 4) goals of ``panda_grasptarget``, base frame.
        q_reference: (7,) or (N, 7) the configuration to stay near (the current joints, or
            the previous waypoint's solution along a path).
        q7_values: (S,) seventh-joint values to try; default: the reference's q7 and 24
            values spread over the joint's range.
        pos_tolerance, rot_tolerance: largest FK error accepted, metres and radians.

    Returns:
        q (N, 7) and ok (N,): False where no branch of any q7 reaches the goal inside the
        joint limits (that row of q is NaN).
    """
    T_base_goal = np.asarray(T_base_goal, dtype=float)
    num = len(T_base_goal)
    q_reference = np.broadcast_to(np.asarray(q_reference, dtype=float), (num, 7))
    if q7_values is None:
        grid = np.linspace(JOINT_LOWER[6], JOINT_UPPER[6], 24)
        q7 = np.concatenate([q_reference[:, 6:7], np.broadcast_to(grid, (num, 24))], axis=1)
    else:
        q7 = np.broadcast_to(np.asarray(q7_values, dtype=float), (num, len(q7_values)))
    q = ik_branches(T_base_goal[:, None], q7)  # (N, S, 8, 7)
    finite = np.all(np.isfinite(q), axis=-1)
    inside = np.all((q >= JOINT_LOWER - 1e-9) & (q <= JOINT_UPPER + 1e-9), axis=-1)
    T = fk(np.where(finite[..., None], q, 0.0))
    goal = T_base_goal[:, None, None]
    pos_err = np.linalg.norm(T[..., :3, 3] - goal[..., :3, 3], axis=-1)
    cos = (np.einsum("...ij,...ij->...", T[..., :3, :3], goal[..., :3, :3]) - 1.0) / 2.0
    rot_err = np.arccos(np.clip(cos, -1.0, 1.0))
    valid = finite & inside & (pos_err <= pos_tolerance) & (rot_err <= rot_tolerance)
    cost = np.linalg.norm(q - q_reference[:, None, None], axis=-1)
    cost = np.where(valid, cost, np.inf).reshape(num, -1)
    best = np.argmin(cost, axis=1)
    ok = np.isfinite(cost[np.arange(num), best])
    q_best = np.clip(q.reshape(num, -1, 7)[np.arange(num), best], JOINT_LOWER, JOINT_UPPER)
    q_best[~ok] = np.nan
    return q_best, ok
