"""Rigid transforms in numpy: the one home of ``make_T``, ``rot_x/y/z``, ``invert``, ``apply``.

Transforms are (..., 4, 4) homogeneous matrices named by their frames (``T_a_b`` maps points
in frame b to frame a, so ``T_a_c = T_a_b @ T_b_c``); rotations are (..., 3, 3); angles in
radians, lengths in metres. The rotations about one axis are right-handed (a positive angle
turns counter-clockwise seen from the axis' positive end). This module imports numpy only,
so perception, grasping, envs and the apps can all use it.
"""

from __future__ import annotations

import numpy as np


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) float64 transform from rotations and translations.

    Args:
        R: (..., 3, 3) rotations ``R_a_b``.
        t: (..., 3) translations, metres: the origin of frame b in frame a.

    The leading batch dimensions of ``R`` and ``t`` broadcast: one (3, 3) rotation with
    (N, 3) translations gives (N, 4, 4); (3, 3) with (3,) gives one (4, 4).
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def rot_x(angle) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (..., rad; a float gives (3, 3)) about x (y turns
    towards z)."""
    R, c, s = _about(angle, 0)
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def rot_y(angle) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (..., rad) about y (z turns towards x)."""
    R, c, s = _about(angle, 1)
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def rot_z(angle) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (..., rad) about z (x turns towards y)."""
    R, c, s = _about(angle, 2)
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


def _about(angle, axis: int):
    """Zeroed (..., 3, 3) float64 with 1 on ``axis``'s diagonal, and cos, sin of ``angle``."""
    angle = np.asarray(angle, dtype=np.float64)
    R = np.zeros(angle.shape + (3, 3))
    R[..., axis, axis] = 1.0
    return R, np.cos(angle), np.sin(angle)


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """(..., 4, 4) float64 ``T_b_a`` from rigid ``T_a_b`` (..., 4, 4), batched.

    Uses ``R^T`` and ``-R^T t`` rather than a general matrix inverse; the bottom row of
    ``T_a_b`` is not read.
    """
    R = T_a_b[..., :3, :3]
    t = T_a_b[..., :3, 3]
    R_inv = np.swapaxes(R, -1, -2)
    return make_T(R_inv, -np.einsum("...ij,...j->...i", R_inv, t))


def apply(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(..., 3) points in frame a from ``points_b`` (..., 3) in frame b.

    Args:
        T_a_b: (4, 4) one transform (not batched).
        points_b: (..., 3) points, e.g. (N, 3), metres.
    """
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]
