"""Grasp frames in numpy: the grasp rotation, and the geodesic angle between two rotations.

Rotations are (..., 3, 3); angles in radians. The rigid transforms themselves (``make_T``,
``invert``, ...) are in ``geometry.rigid``.
"""

from __future__ import annotations

import numpy as np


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
