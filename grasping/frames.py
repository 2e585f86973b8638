"""Small numpy helpers for rigid transforms, used by the templates, the scoring and the planners.

Transforms are (..., 4, 4) homogeneous matrices named by their frames (``T_a_b`` maps frame b
to frame a); rotations are (..., 3, 3). Angles in radians.
"""

from __future__ import annotations

import numpy as np


def rot_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` about x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` about z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) transform from rotations (..., 3, 3) and translations (..., 3)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """(..., 4, 4) ``T_b_a`` from ``T_a_b`` without a general matrix inverse."""
    R = T_a_b[..., :3, :3]
    t = T_a_b[..., :3, 3]
    R_inv = np.swapaxes(R, -1, -2)
    return make_T(R_inv, -np.einsum("...ij,...j->...i", R_inv, t))


def grasp_rotation(*, approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """(..., 3, 3) grasp-frame rotation with z = ``approach`` and y = ``closing``.

    ``closing`` is made orthogonal to ``approach`` (Gram-Schmidt); x = y cross z completes
    a right-handed frame. Both inputs are (..., 3) and need not be unit length.
    """
    z = approach / np.linalg.norm(approach, axis=-1, keepdims=True)
    y = closing - np.sum(closing * z, axis=-1, keepdims=True) * z
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """(...) geodesic angle between rotations (..., 3, 3), radians.

    From the chordal distance, ``||R_a - R_b||_F = 2 sqrt(2) sin(angle / 2)``, which stays
    accurate near zero where the arccos of the trace loses half the digits.
    """
    chord = np.linalg.norm(R_a - R_b, axis=(-2, -1)) / (2.0 * np.sqrt(2.0))
    return 2.0 * np.arcsin(np.clip(chord, 0.0, 1.0))
