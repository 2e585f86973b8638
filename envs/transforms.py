"""The one place that converts between PyBullet's positions + quaternions and transforms.

Transforms are (4, 4) homogeneous matrices named by their frames (``T_world_obj`` maps
object-frame points to the world frame; the rigid-transform helpers are in
``geometry.rigid``). PyBullet speaks positions plus ``quat_xyzw``; every conversion between
the two lives here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.rigid import make_T


def T_from_pos_quat_xyzw(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a (3,) position and a (4,) PyBullet quaternion (x, y, z, w)."""
    R = Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix()
    return make_T(R, np.asarray(position, dtype=float))


def pos_quat_xyzw_from_T(T: np.ndarray) -> tuple[list[float], list[float]]:
    """The (position, quat_xyzw) lists PyBullet expects for the (4, 4) transform ``T``."""
    quat_xyzw = Rotation.from_matrix(T[:3, :3]).as_quat()
    return [float(v) for v in T[:3, 3]], [float(v) for v in quat_xyzw]
