"""Rigid transforms for the simulation, and the one place that converts PyBullet quaternions.

Transforms are (4, 4) homogeneous matrices named by their frames (``T_world_obj`` maps
object-frame points to the world frame). PyBullet speaks positions plus ``quat_xyzw``; every
conversion between the two lives here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation in metres."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rot_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` rad about x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` rad about y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` rad about z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform (``T_b_a`` from ``T_a_b``)."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (..., 3) points through the (4, 4) transform ``T``."""
    return points @ T[:3, :3].T + T[:3, 3]


def T_from_pos_quat_xyzw(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a (3,) position and a (4,) PyBullet quaternion (x, y, z, w)."""
    R = Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix()
    return make_T(R, np.asarray(position, dtype=float))


def pos_quat_xyzw_from_T(T: np.ndarray) -> tuple[list[float], list[float]]:
    """The (position, quat_xyzw) lists PyBullet expects for the (4, 4) transform ``T``."""
    quat_xyzw = Rotation.from_matrix(T[:3, :3]).as_quat()
    return [float(v) for v in T[:3, 3]], [float(v) for v in quat_xyzw]
